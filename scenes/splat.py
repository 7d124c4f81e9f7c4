"""The software renderer, Taichi kernels on whatever backend Taichi runs (it needs no Vulkan):

* :class:`Raster` draws a frame of depth-tested discs (shaded as spheres in 3-D, flat in 2-D),
  one marker disc in front of everything, and 1-pixel lines (between particles, and static
  decoration such as a ground grid or a box's edges) into an RGB8 image, seen through a
  :class:`~scenes.camera.Camera` (or, in 2-D, the window's own coordinates);
* :func:`splat` is the 2-D scenes' older path: flat discs written in particle order into a packed
  RGBA8 image.

Why the bits never change: every covered pixel keeps the smallest 64-bit key ``depth bits << 32 |
id`` (a positive float's bits order like the float), by an integer ``atomic_min`` when the discs
are drawn in parallel, so the winner of a pixel does not depend on which thread got there first;
the colour is then computed per pixel from the winner alone. The same inputs give the same image
on any thread count, serial or parallel.

Imports nothing of the project (it reads the camera's :meth:`~scenes.camera.Camera.packed` array).
"""
from dataclasses import dataclass

import numpy as np
import taichi as ti

EMPTY = np.iinfo(np.int64).max  # a pixel nothing covers
DISC_FLOOR_PX = 0.71  # a disc is never smaller than this, so a far particle still covers its pixel
MAX_LINE_STEPS = 8192  # a line is clipped to this many pixels (one far off screen costs no more)

# Indices into the ``style`` array (float32) of :meth:`Raster.draw`.
(S_BG, S_LINE, S_DECOR, S_MARKER, S_LIGHT) = (0, 3, 6, 9, 12)
S_AMBIENT, S_SPECULAR, S_FOG_NEAR, S_FOG_FAR, S_FOG_MAX = 15, 16, 17, 18, 19
S_SPHERES, S_MARKER_R, S_MARKER_POS = 20, 21, 22
STYLE_SIZE = 25


def style(background, line=(0.4, 0.5, 0.7), decor=(0.25, 0.27, 0.35), marker=(1.0, 1.0, 1.0),
          light=(-0.45, 0.6, 0.66), ambient: float = 0.28, specular: float = 0.35, fog=(0.0, 0.0, 0.0),
          spheres: bool = True, marker_radius: float = 0.0, marker_pos=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The frame's look as the kernel reads it: colours (RGB in [0, 1]) of the background, the lines
    between particles, the decoration and the marker; the light's direction in camera coordinates
    (x right, y up, z towards the viewer; normalised here), the ambient share and the highlight's
    strength; fog (near and far depth in m, the largest share of background it mixes in: depth
    cue); spheres (False: flat discs, 2-D); the marker's radius (world units; 0: none) and place."""
    light = np.asarray(light, dtype=float)
    light = light / np.linalg.norm(light)
    s = np.concatenate([background, line, decor, marker, light, [ambient, specular], fog,
                        [1.0 if spheres else 0.0, marker_radius], marker_pos]).astype(np.float32)
    assert len(s) == STYLE_SIZE
    return s


def flat_camera(size) -> np.ndarray:
    """The camera of a 2-D frame: window fractions (x, y) -> pixels, as
    :meth:`~scenes.camera.Camera.packed` lays a camera out (orthographic)."""
    w, h = size
    return np.array([0, 0, 1, 1, 0, 0, 0, 1, 0, 0, 0, -1, w, h, 0, 0, 0], np.float32)


@ti.func
def _point(a: ti.template(), i):
    """Row ``i`` of a (k, 2) or (k, 3) array as a 3-vector (z = 0 in 2-D)."""
    q = ti.Vector([a[i, 0], a[i, 1], 0.0], ti.f32)
    if a.shape[1] > 2:
        q[2] = a[i, 2]
    return q


@ti.func
def _project(p, cam: ti.template()):
    """(pixel x, pixel y, depth, px per world unit / focal) of world point p."""
    d = p - ti.Vector([cam[0], cam[1], cam[2]])
    x = d.dot(ti.Vector([cam[3], cam[4], cam[5]]))
    y = d.dot(ti.Vector([cam[6], cam[7], cam[8]]))
    z = d.dot(ti.Vector([cam[9], cam[10], cam[11]]))
    s = ti.f32(1.0)
    if cam[16] > 0.5:
        s = ti.f32(1.0) / ti.max(z, ti.f32(1e-6))
    return ti.Vector([cam[14] + cam[12] * x * s, cam[15] + cam[13] * y * s, z, s])


@ti.func
def _key(depth, k):
    d = ti.cast(ti.max(depth, 0.0), ti.f32)
    return (ti.cast(ti.bit_cast(d, ti.i32), ti.i64) << 32) | ti.cast(k, ti.i64)


@ti.func
def _disc(q, rpx, rad, k, sphere, front, key: ti.template(), serial: ti.template()):
    """Cover the pixels whose centre lies within rpx px of (q.x, q.y) with key ``k`` at the disc's
    (or, shaded as a sphere, the sphere's) depth; ``front``: at depth 0 (the marker). ``serial``:
    the caller's loop runs on one thread, so a plain compare and store does (no atomic)."""
    w, h = key.shape[0], key.shape[1]
    x0, x1 = ti.max(0, ti.cast(ti.floor(q.x - rpx), ti.i32)), ti.min(w - 1, ti.cast(ti.floor(q.x + rpx), ti.i32))
    y0, y1 = ti.max(0, ti.cast(ti.floor(q.y - rpx), ti.i32)), ti.min(h - 1, ti.cast(ti.floor(q.y + rpx), ti.i32))
    r2 = rpx * rpx
    for i in range(x0, x1 + 1):  # (two loops: an ndrange of run-time bounds divides per pixel)
        for j in range(y0, y1 + 1):
            dx, dy = i + ti.f32(0.5) - q.x, j + ti.f32(0.5) - q.y
            d2 = dx * dx + dy * dy
            if d2 <= r2:
                depth = q.z
                if front:
                    depth = ti.f32(0.0)
                elif sphere:
                    depth = q.z - rad * ti.sqrt(ti.max(ti.f32(0.0), 1 - d2 / r2))
                kk = _key(depth, k)
                if kk < key[i, j]:  # many covered pixels lose: a read is cheaper than the atomic
                    if ti.static(serial):
                        key[i, j] = kk
                    else:
                        ti.atomic_min(key[i, j], kk)


@ti.func
def _segment(a, b, k, cam: ti.template(), key: ti.template()):
    """A 1-pixel line from world point a to b (the part in front of the eye), depth interpolated
    perspective-correctly."""
    f = ti.Vector([cam[9], cam[10], cam[11]])
    e = ti.Vector([cam[0], cam[1], cam[2]])
    za, zb = (a - e).dot(f), (b - e).dot(f)
    near = ti.f32(1e-3)
    if za > near or zb > near:
        if za <= near:
            a = a + (b - a) * (near - za) / (zb - za)
        if zb <= near:
            b = b + (a - b) * (near - zb) / (za - zb)
        qa, qb = _project(a, cam), _project(b, cam)
        w, h = key.shape[0], key.shape[1]
        steps = ti.min(ti.cast(ti.ceil(ti.max(ti.abs(qb.x - qa.x), ti.abs(qb.y - qa.y))), ti.i32), MAX_LINE_STEPS)
        steps = ti.max(steps, 1)
        for t in range(steps + 1):
            u = ti.cast(t, ti.f32) / steps
            x, y = qa.x + (qb.x - qa.x) * u, qa.y + (qb.y - qa.y) * u
            i, j = ti.cast(ti.floor(x), ti.i32), ti.cast(ti.floor(y), ti.i32)
            if 0 <= i < w and 0 <= j < h:
                depth = qa.z + (qb.z - qa.z) * u
                if cam[16] > 0.5:  # 1/z is linear on the screen
                    depth = ti.f32(1.0) / ((1 - u) / qa.z + u / qb.z)
                ti.atomic_min(key[i, j], _key(depth, k))


@ti.func
def _rgb(st: ti.template(), at):
    return ti.Vector([st[at], st[at + 1], st[at + 2]])


@ti.kernel
def _draw(pos: ti.types.ndarray(dtype=ti.f32, ndim=2), colour: ti.types.ndarray(dtype=ti.f32, ndim=2), n: ti.i32,
          radius: ti.f32, lines: ti.types.ndarray(dtype=ti.i32, ndim=1), n_lines: ti.i32,
          decor: ti.types.ndarray(dtype=ti.f32, ndim=2), decor_lines: ti.types.ndarray(dtype=ti.i32, ndim=1),
          n_decor: ti.i32,
          cam: ti.types.ndarray(dtype=ti.f32, ndim=1), st: ti.types.ndarray(dtype=ti.f32, ndim=1),
          key: ti.types.ndarray(dtype=ti.i64, ndim=2), image: ti.types.ndarray(dtype=ti.u8, ndim=3),
          disc: ti.types.ndarray(dtype=ti.f32, ndim=2), serial: ti.template()):
    w, h = key.shape[0], key.shape[1]
    sphere = st[S_SPHERES] > 0.5
    ti.loop_config(serialize=serial)
    for k in range(n + 1):  # the particles, then the marker (in front of them)
        p = ti.Vector([st[S_MARKER_POS], st[S_MARKER_POS + 1], st[S_MARKER_POS + 2]])
        rad = st[S_MARKER_R]
        if k < n:
            p, rad = _point(pos, k), radius
        if rad > 0:
            q = _project(p, cam)
            if q.z > 1e-3:
                rpx = ti.max(rad * cam[13] * q.w, ti.f32(DISC_FLOOR_PX))
                if -rpx < q.x < w + rpx and -rpx < q.y < h + rpx:
                    _disc(q, rpx, rad, k, sphere, k == n, key, serial)
                    if k < n:  # for the shading pass, which finds k on its pixels
                        disc[k, 0], disc[k, 1], disc[k, 2] = q.x, q.y, rpx
    for s in range(n_lines):
        _segment(_point(pos, lines[2 * s]), _point(pos, lines[2 * s + 1]), n + 1 + s, cam, key)
    for s in range(n_decor):
        _segment(_point(decor, decor_lines[2 * s]), _point(decor, decor_lines[2 * s + 1]), n + 1 + n_lines + s,
                 cam, key)
    bg = _rgb(st, S_BG)
    light = _rgb(st, S_LIGHT)
    half = (light + ti.Vector([0.0, 0.0, 1.0], ti.f32)).normalized()
    for i, j in ti.ndrange(w, h):
        c = bg
        kk = key[i, j]
        if kk != ti.i64(EMPTY):
            key[i, j] = ti.i64(EMPTY)  # ready for the next frame (no pass of its own)
            k = ti.cast(kk & ti.i64(0xFFFFFFFF), ti.i32)
            depth = ti.bit_cast(ti.cast(kk >> 32, ti.i32), ti.f32)
            if k < n:
                c = ti.Vector([colour[k, 0], colour[k, 1], colour[k, 2]])
                if sphere:  # the sphere's normal at this pixel, in camera coordinates
                    rpx = disc[k, 2]
                    nx, ny = (i + ti.f32(0.5) - disc[k, 0]) / rpx, (j + ti.f32(0.5) - disc[k, 1]) / rpx
                    normal = ti.Vector([nx, ny, ti.sqrt(ti.max(ti.f32(0.0), 1 - nx * nx - ny * ny))])
                    diffuse = ti.max(ti.f32(0.0), normal.dot(light))
                    h1 = ti.max(ti.f32(0.0), normal.dot(half))
                    h8 = (h1 * h1) * (h1 * h1)
                    h8 = h8 * h8
                    shine = h8 * h8 * h8  # (n . h)^24 by squaring: pow() costs an exp and a log
                    c = c * (st[S_AMBIENT] + (1 - st[S_AMBIENT]) * diffuse) + st[S_SPECULAR] * shine
            elif k == n:
                c = _rgb(st, S_MARKER)
            elif k < n + 1 + n_lines:
                c = _rgb(st, S_LINE)
            else:
                c = _rgb(st, S_DECOR)
            if st[S_FOG_MAX] > 0 and k != n:  # farther things fade into the background: depth
                span = ti.max(st[S_FOG_FAR] - st[S_FOG_NEAR], ti.f32(1e-6))
                fog = ti.min(ti.max((depth - st[S_FOG_NEAR]) / span, ti.f32(0.0)), ti.f32(1.0)) * st[S_FOG_MAX]
                c = c * (1 - fog) + bg * fog
        for d in ti.static(range(3)):
            image[i, j, d] = ti.cast(ti.min(ti.max(c[d], ti.f32(0.0)), ti.f32(1.0)) * 255 + 0.5, ti.u8)


@ti.kernel
def _clear(key: ti.types.ndarray(dtype=ti.i64, ndim=2)):
    for i, j in ti.ndrange(key.shape[0], key.shape[1]):
        key[i, j] = ti.i64(EMPTY)


@ti.kernel
def _to_field(src: ti.types.ndarray(dtype=ti.u8, ndim=3), dst: ti.template()):
    for i, j in dst:
        for d in ti.static(range(dst.n)):
            dst[i, j][d] = src[i, j, d]


class ImageField:
    """A uint8 image as a Taichi field, the form GGUI's public ``canvas.set_image`` converts fast: it
    converts a NumPy image element by element, a field in a parallel kernel
    (docs/architecture.md#the-figures-behind-the-codes-choices). :meth:`of` copies pixels
    (width, height, channels) in; a new size makes a new field."""

    def __init__(self):
        self.field = None
        self._tree = None

    def sized(self, shape):
        """The field, (width, height, channels) = ``shape``, made anew if the shape changed."""
        if self.field is None or self.field.shape != tuple(shape[:2]) or self.field.n != shape[2]:
            self.destroy()
            fb = ti.FieldsBuilder()
            self.field = ti.Vector.field(shape[2], ti.u8)
            fb.dense(ti.ij, tuple(shape[:2])).place(self.field)
            self._tree = fb.finalize()
        return self.field

    def of(self, pixels: np.ndarray):
        """The field holding a copy of ``pixels``."""
        _to_field(pixels, self.sized(pixels.shape))
        return self.field

    def destroy(self) -> None:
        if self._tree is not None:
            self._tree.destroy()
            self._tree = self.field = None


class Raster:
    """A frame buffer (``size`` = (width, height) px) and the kernel that fills it.

    ``image`` is (width, height, 3) uint8 with y up (GGUI's ``set_image`` and ``ti.GUI`` take it
    so); :meth:`rows` gives it top row first for a PNG. ``draw`` takes arrays (NumPy or Taichi
    ndarrays, float32 / int32), so its kernel is compiled once, whatever the scene: positions
    (n, 2) or (n, 3), colours (n, 3), the line pairs into the positions (flat), a decoration's
    points (k, 3) and pairs."""

    _NO_POINTS = np.zeros((1, 3), np.float32)
    _NO_LINES = np.zeros(2, np.int32)

    def __init__(self, size, parallel: bool = False):
        """parallel: the discs' loop on all threads with integer atomics (a GPU); on a CPU one
        thread with plain stores does as well (docs/architecture.md#the-figures-behind-the-codes-choices)."""
        self.parallel = parallel
        self._disc = np.zeros((1, 3), np.float32)  # each disc drawn: its pixel centre and radius
        self.resize(size)

    def resize(self, size) -> None:
        self.size = (int(size[0]), int(size[1]))
        self.key = ti.ndarray(ti.i64, self.size)
        _clear(self.key)  # then each frame's last pass clears what it read
        self.image = np.zeros((*self.size, 3), np.uint8)

    def draw(self, camera: np.ndarray, st: np.ndarray, pos, colour, n: int, radius: float, lines=None,
             n_lines: int = 0, decor=None, decor_lines=None, n_decor: int = 0) -> np.ndarray:
        """Draw ``n`` discs of ``radius`` (world units; in 2-D, fractions of the window's height
        times its height in px per unit) at ``pos``, the lines and the decoration; returns
        ``image``. camera: :meth:`~scenes.camera.Camera.packed` or :func:`flat_camera`."""
        if len(self._disc) < n:
            self._disc = np.zeros((max(n, 2 * len(self._disc)), 3), np.float32)
        _draw(pos, colour, n, radius, self._NO_LINES if lines is None else lines, n_lines,
              self._NO_POINTS if decor is None else decor, self._NO_LINES if decor_lines is None else decor_lines,
              n_decor, camera, st, self.key, self.image, self._disc, not self.parallel)
        return self.image

    def rows(self) -> np.ndarray:
        """The image as (height, width, 3), the top row first (PIL's layout)."""
        return np.ascontiguousarray(self.image.transpose(1, 0, 2)[::-1])


@dataclass
class Frame3D:
    """What a 3-D scene hands a renderer each frame: the camera (a :class:`~scenes.camera.Camera`),
    the look (:func:`style`), the world (GGUI draws its ``render_field``), the particles' positions
    (n, 3) and colours (n, 3) as float32 arrays (``n`` spheres of ``radius`` m), the painter (GGUI
    draws its colour field), the line pairs between the particles (flat int32) and the decoration
    (a :class:`~scenes.scene3d.Decor`)."""
    camera: object
    style: np.ndarray
    world: object
    painter: object
    positions: np.ndarray
    colours: np.ndarray
    n: int
    radius: float
    lines: np.ndarray | None = None
    n_lines: int = 0
    decor: object = None

    def render(self, raster: Raster) -> np.ndarray:
        """The frame drawn by the software renderer (its image, width x height x 3, y up)."""
        d = self.decor
        return raster.draw(self.camera.packed(), self.style, self.positions, self.colours, self.n, self.radius,
                           self.lines, self.n_lines, d.points_np if d else None, d.lines_np if d else None,
                           d.n_lines if d else 0)


@ti.kernel
def splat(pos: ti.template(), colour: ti.template(), n: ti.i32, radius: ti.f32, background: ti.u32,
          image: ti.template()):
    """Draw ``n`` discs of ``radius`` px at window coordinates ``pos`` (colours ``colour``) into
    ``image``, a (width, height) field of RGBA8 vectors, y up, the form GGUI's ``set_image`` takes
    at the least cost: a pixel is covered when its centre lies within the disc, the way GGUI fills
    its circles. The particle loop runs serially, so later particles cover earlier ones, as GGUI
    draws them, and the image is the same on every run; with a few pixels per particle that costs a
    few ms for 100,000. ``background``: packed as :func:`pack_rgba` packs it."""
    w, h = image.shape[0], image.shape[1]
    bg = ti.Vector([background & 0xFF, (background >> 8) & 0xFF, (background >> 16) & 0xFF, 0xFF])
    for i, j in ti.ndrange(w, h):
        image[i, j] = ti.cast(bg, ti.u8)
    reach = ti.cast(ti.ceil(radius), ti.i32)
    r2 = radius * radius
    ti.loop_config(serialize=True)
    for k in range(n):
        p = ti.Vector([pos[k].x * w, pos[k].y * h])
        if -radius < p.x < w + radius and -radius < p.y < h + radius:
            c = ti.cast(ti.min(ti.max(colour[k], 0.0), 1.0) * 255.0 + 0.5, ti.u32)
            rgba = ti.cast(ti.Vector([c[0], c[1], c[2], 0xFF]), ti.u8)
            cx, cy = ti.cast(ti.floor(p.x), ti.i32), ti.cast(ti.floor(p.y), ti.i32)
            for dx, dy in ti.ndrange((-reach, reach + 1), (-reach, reach + 1)):
                x, y = cx + dx, cy + dy
                d = ti.Vector([x + 0.5 - p.x, y + 0.5 - p.y])
                if 0 <= x < w and 0 <= y < h and d.dot(d) <= r2:
                    image[x, y] = rgba


def pack_rgba(rgb) -> int:
    """RGB floats in [0, 1] -> one RGBA8 pixel as :func:`splat` writes it (alpha 255)."""
    c = np.clip(np.round(np.asarray(rgb, dtype=float) * 255), 0, 255).astype(int)
    return int(c[0]) | int(c[1]) << 8 | int(c[2]) << 16 | 0xFF000000
