"""The painter: one kernel per frame that fills a scene's drawable fields from the world's render
field: :class:`Painter` (screen positions in 2-D, colours by kind, age or speed, the line pairs
and one marker; in 3-D the colours only, the software renderer or GGUI's scene projecting the
world's positions themselves).

Data flows one way: world render field -> :class:`Painter` -> renderer. Imports nothing of the
project.
"""
import numpy as np
import taichi as ti

COLOUR_KIND, COLOUR_AGE, COLOUR_SPEED = 0, 1, 2


@ti.data_oriented
class Painter:
    """Screen positions and colours of a scene's particles, filled from the world's render field by
    one kernel per frame; slots at or beyond ``count`` are parked off the canvas, so GGUI can draw
    the whole field.

    pos (capacity,) window coordinates; colour (capacity,) RGB; kind (capacity,) palette index;
    birth (capacity,) s, and prev (capacity,) m, the last drawn positions, for age and speed colours.
    lines: (2 * n_lines,) particle ids, two per segment (springs). marker_pos, marker_colour: one
    marker (the pointer charge, the mouse spring's anchor), hidden off the canvas until ``mark``.
    """

    def __init__(self, capacity: int, palette, gradient=None, kinds=None, lines=None, dim: int = 2):
        """palette: RGB per kind; gradient: three RGB stops for age/speed colours; kinds: (capacity,)
        palette indices (default 0); lines: (M, 2) particle ids of the segments to draw; dim: the
        world's (3: ``paint3d`` fills the colours, ``prev`` holds world positions)."""
        self.capacity = capacity
        self.dim = dim
        lines = np.zeros((0, 2), np.int32) if lines is None else np.asarray(lines, np.int32).reshape(-1, 2)
        self.n_lines = len(lines)
        fb = ti.FieldsBuilder()
        self.pos = ti.Vector.field(2, ti.f32)
        self.colour = ti.Vector.field(3, ti.f32)
        self.prev = ti.Vector.field(dim, ti.f32)
        self.kind = ti.field(ti.i32)
        self.birth = ti.field(ti.f32)
        fb.dense(ti.i, capacity).place(self.pos, self.colour, self.prev, self.kind, self.birth)
        self.palette = ti.Vector.field(3, ti.f32)
        fb.dense(ti.i, len(palette)).place(self.palette)
        self.gradient = ti.Vector.field(3, ti.f32)  # three stops: value 0, 0.5, 1
        fb.dense(ti.i, 3).place(self.gradient)
        self.lines = ti.field(ti.i32)
        fb.dense(ti.i, max(1, 2 * self.n_lines)).place(self.lines)
        self.marker_pos = ti.Vector.field(2, ti.f32)
        self.marker_colour = ti.Vector.field(3, ti.f32)
        fb.dense(ti.i, 1).place(self.marker_pos, self.marker_colour)
        self._extent = ti.field(ti.f32)
        fb.place(self._extent)
        self._tree = fb.finalize()
        #: ``paint`` leaves the last frame on screen (positions and colours) when a particle lies
        #: more than this many view sizes from the view's centre: a blow-up shows its last sane frame.
        self.limit = float("inf")
        #: World rectangle ((x0, y0), (x1, y1)) the drawn positions are clamped to, or None: the
        #: charges' walls act once a frame, after the tick that rendered the positions.
        self.clamp_box = None
        # one upload kernel: Taichi compiles from_numpy and element writes once per field
        self._upload(np.asarray(palette, np.float32),
                     np.asarray(gradient if gradient is not None else [(0, 0, 0)] * 3, np.float32),
                     np.zeros(capacity, np.int32) if kinds is None else np.asarray(kinds, np.int32),
                     np.resize(lines.reshape(-1), max(1, 2 * self.n_lines)).astype(np.int32))
        self.mark(None)

    @ti.kernel
    def _upload(self, palette: ti.types.ndarray(), gradient: ti.types.ndarray(), kinds: ti.types.ndarray(),
                lines: ti.types.ndarray()):
        for i in range(palette.shape[0]):
            self.palette[i] = ti.Vector([palette[i, 0], palette[i, 1], palette[i, 2]])
        for i in range(3):
            self.gradient[i] = ti.Vector([gradient[i, 0], gradient[i, 1], gradient[i, 2]])
        for i in range(kinds.shape[0]):
            self.kind[i] = kinds[i]
        for i in range(lines.shape[0]):
            self.lines[i] = lines[i]

    @ti.kernel
    def _set_marker(self, x: ti.f32, y: ti.f32, r: ti.f32, g: ti.f32, b: ti.f32):
        self.marker_pos[0] = ti.Vector([x, y])
        self.marker_colour[0] = ti.Vector([r, g, b])

    @ti.kernel
    def set_kind(self, i: ti.i32, kind: ti.i32):
        self.kind[i] = kind

    @ti.kernel
    def _place(self, xy: ti.types.ndarray(), n: ti.i32):
        for i in range(self.capacity):
            self.pos[i] = ti.Vector([xy[i, 0], xy[i, 1]]) if i < n else ti.Vector([-10.0, -10.0], ti.f32)

    def place(self, screen_xy) -> None:
        """Put the first points at window coordinates ``screen_xy`` (k, 2) directly (outlines), the
        rest off the canvas."""
        xy = np.zeros((self.capacity, 2), np.float32)
        xy[:len(screen_xy)] = screen_xy
        self._place(xy, len(screen_xy))

    def destroy(self) -> None:
        if self._tree is not None:
            self._tree.destroy()
            self._tree = None

    @ti.func
    def ramp(self, value):
        """The three-stop gradient at value in [0, 1] (f32 throughout, whatever the default real)."""
        t = ti.min(ti.max(ti.cast(value, ti.f32), ti.f32(0.0)), ti.f32(1.0)) * ti.f32(2.0)
        c = self.gradient[0] + (self.gradient[1] - self.gradient[0]) * t
        if t > 1:
            c = self.gradient[1] + (self.gradient[2] - self.gradient[1]) * (t - ti.f32(1.0))
        return c

    @ti.func
    def _reach(self, d):
        """Count a particle ``d`` view or scene sizes out in the frame's extent (1e6 if not finite)."""
        reach = ti.f32(1e6)
        if d < ti.f32(1e6):  # false for NaN too
            reach = d
        ti.atomic_max(self._extent[None], reach)

    @ti.func
    def _shade(self, i, p, mode, now, inv_dt, scale):
        """Particle ``i``'s colour at ``p``: its kind's (mode 0), its age's (1) or its speed's since the
        last frame (2), on the ramp up to ``scale``; ``p`` is its previous position from now on."""
        if mode == 0:
            self.colour[i] = self.palette[self.kind[i]]
        elif mode == 1:
            self.colour[i] = self.ramp((now - self.birth[i]) / scale)
        else:
            self.colour[i] = self.ramp((p - self.prev[i]).norm() * inv_dt / scale)
        self.prev[i] = p

    def paint(self, src, n: int, ox: float, oy: float, sx: float, sy: float, mode: int, now: float,
              inv_dt: float, scale: float) -> float:
        """Fill pos/colour from ``src`` (the world's render field) unless a particle lies beyond
        ``limit`` view sizes (then the last frame stays); return the largest distance of a particle
        from the view centre in view sizes (1e6 for a non-finite one), for the explosion check."""
        (x0, y0), (x1, y1) = self.clamp_box if self.clamp_box is not None else ((-1e30, -1e30), (1e30, 1e30))
        return self._paint(src, n, ox, oy, sx, sy, mode, now, inv_dt, scale, min(self.limit, 1e30), x0, y0, x1, y1)

    @ti.kernel
    def _paint(self, src: ti.template(), n: ti.i32, ox: ti.f32, oy: ti.f32, sx: ti.f32, sy: ti.f32,
               mode: ti.i32, now: ti.f32, inv_dt: ti.f32, scale: ti.f32, limit: ti.f32, x0: ti.f32, y0: ti.f32,
               x1: ti.f32, y1: ti.f32) -> ti.f32:
        self._extent[None] = 0.0
        for i in range(n):  # first the extent, so a blown-up state never overwrites the last frame
            p = src[i]
            self._reach(ti.max(ti.abs((p.x - ox) * sx - ti.f32(0.5)), ti.abs((p.y - oy) * sy - ti.f32(0.5))))
        for i in range(self.capacity):
            if self._extent[None] <= limit:
                if i < n:
                    p = src[i]
                    p = ti.Vector([ti.min(ti.max(p.x, x0), x1), ti.min(ti.max(p.y, y0), y1)])
                    self.pos[i] = ti.Vector([(p.x - ox) * sx, (p.y - oy) * sy])
                    self._shade(i, p, mode, now, inv_dt, scale)
                else:
                    self.pos[i] = ti.Vector([-10.0, -10.0], ti.f32)
        return self._extent[None]

    def mark(self, screen_xy=None, colour=(1.0, 1.0, 1.0)) -> None:
        """Show the marker at window coordinates ``screen_xy`` (None hides it off the canvas)."""
        x, y = (-10.0, -10.0) if screen_xy is None else (float(screen_xy[0]), float(screen_xy[1]))
        self._set_marker(x, y, *(float(c) for c in colour))

    @ti.kernel
    def mark_born(self, ids: ti.types.ndarray(), xy: ti.types.ndarray(), now: ti.f32):
        """Respawned particles: birth time now, previous position the spawn point (no speed jump)."""
        for t in range(ids.shape[0]):
            i = ids[t]
            self.birth[i] = now
            for d in ti.static(range(self.dim)):
                self.prev[i][d] = xy[t, d]

    def paint3d(self, src: np.ndarray, n: int, centre, size: float, mode: int, now: float, inv_dt: float,
                scale: float) -> float:
        """The colours of a 3-D frame from ``src`` (the world's render positions, (n, 3) float32),
        unless a particle lies beyond ``limit`` scene sizes from ``centre`` (then the last frame
        stays); returns the largest
        distance of a particle from ``centre`` in scene sizes ``size`` (m), 1e6 for a non-finite one."""
        c = np.asarray(centre, np.float32)
        return self._paint3d(src, n, float(c[0]), float(c[1]), float(c[2]), 1.0 / size, mode, now, inv_dt, scale,
                             min(self.limit, 1e30))

    @ti.kernel
    def _paint3d(self, src: ti.types.ndarray(dtype=ti.f32, ndim=2), n: ti.i32, cx: ti.f32, cy: ti.f32, cz: ti.f32,
                 inv_size: ti.f32,
                 mode: ti.i32, now: ti.f32, inv_dt: ti.f32, scale: ti.f32, limit: ti.f32) -> ti.f32:
        self._extent[None] = ti.f32(0.0)
        centre = ti.Vector([cx, cy, cz])
        for i in range(n):
            self._reach(ti.cast((ti.Vector([src[i, 0], src[i, 1], src[i, 2]]) - centre).norm() * inv_size, ti.f32))
        for i in range(n):
            if self._extent[None] <= limit:
                self._shade(i, ti.Vector([src[i, 0], src[i, 1], src[i, 2]]), mode, now, inv_dt, scale)
        return self._extent[None]

