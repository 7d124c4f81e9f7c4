"""What reaches the screen: the :class:`Painter` (one kernel that maps the world's render field to screen positions
and colours), the two renderers (:class:`GGUIRenderer`, Vulkan; :class:`FallbackRenderer`, ti.GUI
without Vulkan), :func:`make_renderer` and the HUD text drawn on ti.GUI canvases.

Data flows one way: world render field -> :class:`Painter` -> renderer. Imports only ``scenes.input``
(a renderer polls the window into an :class:`~scenes.input.InputState`), ``scenes.panel`` (the
panels' geometry) and ``scenes.display`` (the keys GGUI drops).
"""
import time

import numpy as np
import taichi as ti
from taichi.ui.utils import get_field_info

from .display import X11Keys
from .input import BUTTONS, InputState, key_name
from .panel import (ALERT_MAX_PX, FOLD_BELOW, MARGIN_PX, PAD_PX, PanelModel, PanelUI, forget_panels, hitboxes,
                    panel_height, panel_width, text_px, wrap)

#: Environment variable that picks the renderer like ``--renderer`` (the flag wins).
RENDERER_ENV = "TQ_RENDERER"
RENDERERS = ("auto", "ggui", "fallback")
#: ti.GUI's HUD text (off screen and the fallback window): font 15 px, about 7.6 px a character.
GUI_CHAR_PX, GUI_ROW_PX = 7.6, 17.0
#: GGUI draws this many circles or more by splatting them into an image (:func:`splat`): software
#: Vulkan (lavapipe) took 215 ms for 100,000 circles at 800x600, the splat and the image 10-25 ms.
SPLAT_FROM = 5000


# -- the view and the painter --------------------------------------------------------------------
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

    def __init__(self, capacity: int, palette, gradient=None, kinds=None, lines=None):
        """palette: RGB per kind; gradient: three RGB stops for age/speed colours; kinds: (capacity,)
        palette indices (default 0); lines: (M, 2) particle ids of the segments to draw."""
        self.capacity = capacity
        lines = np.zeros((0, 2), np.int32) if lines is None else np.asarray(lines, np.int32).reshape(-1, 2)
        self.n_lines = len(lines)
        fb = ti.FieldsBuilder()
        self.pos = ti.Vector.field(2, ti.f32)
        self.colour = ti.Vector.field(3, ti.f32)
        self.prev = ti.Vector.field(2, ti.f32)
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
            d = ti.max(ti.abs((p.x - ox) * sx - ti.f32(0.5)), ti.abs((p.y - oy) * sy - ti.f32(0.5)))
            if not d < ti.f32(1e6):  # also true for NaN
                d = ti.f32(1e6)
            ti.atomic_max(self._extent[None], d)
        for i in range(self.capacity):
            if self._extent[None] <= limit:
                if i < n:
                    p = src[i]
                    p = ti.Vector([ti.min(ti.max(p.x, x0), x1), ti.min(ti.max(p.y, y0), y1)])
                    self.pos[i] = ti.Vector([(p.x - ox) * sx, (p.y - oy) * sy])
                    if mode == 0:
                        self.colour[i] = self.palette[self.kind[i]]
                    elif mode == 1:
                        self.colour[i] = self.ramp((now - self.birth[i]) / scale)
                    else:
                        self.colour[i] = self.ramp((p - self.prev[i]).norm() * inv_dt / scale)
                    self.prev[i] = p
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
            self.prev[i] = ti.Vector([xy[t, 0], xy[t, 1]])


@ti.kernel
def splat(pos: ti.template(), colour: ti.template(), n: ti.i32, radius: ti.f32, background: ti.u32,
          image: ti.types.ndarray(dtype=ti.u32, ndim=2)):
    """Draw ``n`` discs of ``radius`` px at window coordinates ``pos`` (colours ``colour``) into
    ``image`` (width, height) of packed RGBA8, y up, as GGUI's ``set_image`` takes it: a pixel is
    covered when its centre lies within the disc, the way GGUI fills its circles. The particle loop
    runs serially, so later particles cover earlier ones, as GGUI draws them, and the image is the
    same on every run; with a few pixels per particle that costs a few ms for 100,000."""
    w, h = image.shape[0], image.shape[1]
    for i, j in ti.ndrange(w, h):
        image[i, j] = background
    reach = ti.cast(ti.ceil(radius), ti.i32)
    r2 = radius * radius
    ti.loop_config(serialize=True)
    for k in range(n):
        p = ti.Vector([pos[k].x * w, pos[k].y * h])
        if -radius < p.x < w + radius and -radius < p.y < h + radius:
            c = ti.cast(ti.min(ti.max(colour[k], 0.0), 1.0) * 255.0 + 0.5, ti.u32)
            packed = c[0] | (c[1] << 8) | (c[2] << 16) | ti.u32(0xFF000000)
            cx, cy = ti.cast(ti.floor(p.x), ti.i32), ti.cast(ti.floor(p.y), ti.i32)
            for dx, dy in ti.ndrange((-reach, reach + 1), (-reach, reach + 1)):
                x, y = cx + dx, cy + dy
                d = ti.Vector([x + 0.5 - p.x, y + 0.5 - p.y])
                if 0 <= x < w and 0 <= y < h and d.dot(d) <= r2:
                    image[x, y] = packed


def pack_rgba(rgb) -> int:
    """RGB floats in [0, 1] -> one RGBA8 pixel as :func:`splat` writes it (alpha 255)."""
    c = np.clip(np.round(np.asarray(rgb, dtype=float) * 255), 0, 255).astype(int)
    return int(c[0]) | int(c[1]) << 8 | int(c[2]) << 16 | 0xFF000000


def hex_colours(rgb: np.ndarray) -> np.ndarray:
    """(n, 3) floats in [0, 1] -> 0xRRGGBB integers (ti.GUI's colour format)."""
    c = np.clip(rgb * 255.0, 0, 255).astype(np.uint32)
    return (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]


# -- renderers -----------------------------------------------------------------------------------
def hud_column_px(size) -> int:
    """The width of the HUD's column off screen and in the fallback window (ti.GUI text)."""
    return panel_width(size[0])


def _hud_text(gui, lines, alert: str | None) -> None:
    """HUD lines in a column at the top-left of a ti.GUI canvas (:func:`hud_column_px` wide, the
    lines wrapped to it), the alert (divergence) in red below them."""
    column = hud_column_px(gui.res)
    lines = wrap(lines, column, GUI_CHAR_PX, 12)
    alerts = wrap(alert.split("\n"), column, GUI_CHAR_PX, 12) if alert else []
    rows = lines + alerts
    if rows:  # a dark box behind the text keeps it legible over the particles
        w = min(1.0, (12 + GUI_CHAR_PX * max(len(r) for r in rows)) / gui.res[0])
        bottom = max(0.0, 1.0 - (8 + GUI_ROW_PX * len(rows)) / gui.res[1])
        gui.triangle((0.0, 1.0), (w, 1.0), (0.0, bottom), color=0x0C0C14)
        gui.triangle((w, 1.0), (w, bottom), (0.0, bottom), color=0x0C0C14)
    y, step = 0.985, GUI_ROW_PX / gui.res[1]
    for line in lines:
        gui.text(line, (0.01, y), font_size=15, color=0xF0F0F0)
        y -= step
    for line in alerts:
        gui.text(line, (0.01, y), font_size=16, color=0xFF5050)
        y -= step


def _splash_text(gui, title: str, lines) -> None:
    """The start-up message in the middle of a ti.GUI canvas."""
    rows = [title, *wrap(lines, min(ALERT_MAX_PX, gui.res[0] - 2 * MARGIN_PX), GUI_CHAR_PX, 12)]
    y = 0.5 + 0.5 * GUI_ROW_PX * len(rows) / gui.res[1]
    for line in rows:
        x = max(0.01, 0.5 - 0.5 * GUI_CHAR_PX * len(line) / gui.res[0])
        gui.text(line, (x, y), font_size=15, color=0xF0F0F0)
        y -= GUI_ROW_PX / gui.res[1]


class GGUIRenderer:
    """Taichi GGUI (Vulkan): a window, or off screen (``show_window=False``) with the HUD printed on
    the saved frames by a ti.GUI compositor (GGUI's own widgets are not drawn off screen).

    In a window the HUD is an ImGui panel in a column at the top left, sized to its content and to
    the window (:mod:`scenes.panel`); it can be moved and collapsed like any ImGui window, and
    :class:`~scenes.panel.PanelModel` keeps track of where it is. The alert or a notice goes in a
    panel of its own at the top right.
    """

    name = "ggui"

    def __init__(self, title: str, size, offscreen: bool):
        if not offscreen:
            forget_panels()
        self.window = ti.ui.Window(title, tuple(size), vsync=False, show_window=not offscreen)
        self.canvas = self.window.get_canvas()
        self.offscreen = offscreen
        self.size = tuple(size)
        self.created = tuple(size)  # GGUI turns a panel's fractions into pixels with this size, always
        self.gui = None if offscreen else self.window.get_gui()
        self._keys = None if offscreen else X11Keys()
        self._image = np.zeros(self.size, np.uint32)  # the splat target (width, height), RGBA8
        self._image_info = get_field_info(self._image)
        self._background = pack_rgba((0, 0, 0))
        self._queue = []
        self.panel = PanelModel()
        self.more = False  # small windows: the "all controls" box unfolds the rarely used rows
        self._shown = None  # the HUD panel's rect, if it was drawn last frame
        self._boxes = []  # its widgets' hitboxes (panel coordinates)
        self._widget_rows = 0
        self._others, self._drawn = [], []  # the alert / notice panel's rect, this frame and last
        self._splashes = 0
        self.fit = {}  # how the HUD's text and labels fit its panel, last frame (stats)
        self._compositor = None
        self._hud = ([], None)

    @property
    def running(self) -> bool:
        return self.window.running

    @property
    def dragging(self) -> bool:
        return self.panel.dragging

    def poll(self) -> InputState:
        """This frame's input; it also tells the panel model what the left button did."""
        pressed = tuple(key_name(e.key) for e in self.window.get_events(ti.ui.PRESS))
        pressed += self._keys.poll()  # digits and punctuation: GGUI does not report them
        held = frozenset(b for b in BUTTONS if self.window.is_pressed(b))
        pointer = tuple(self.window.get_cursor_pos())
        shape = tuple(self.window.get_window_shape())
        if shape != self.size and min(shape) > 0:  # resized: the view follows (see App), and the image
            self.size = shape
            self._image = np.zeros(self.size, np.uint32)
            self._image_info = get_field_info(self._image)
            self.panel.resized(self.size)
        if self._shown is not None:
            px, py = pointer[0] * self.size[0], (1.0 - pointer[1]) * self.size[1]
            self.panel.pointer(px, py, "LMB" in pressed, "LMB" in held, time.perf_counter(), self._boxes, self.size)
        return InputState(pointer, held, pressed)

    def hud_rect(self):
        """The HUD panel's rectangle (px from the top-left) the scene's view must leave free."""
        if self.gui is None:
            return 0.0, 0.0, float(hud_column_px(self.size)), float(self.size[1])
        if self.panel.w == 0:  # before its first frame: where it will be
            return float(MARGIN_PX), float(MARGIN_PX), float(panel_width(self.size[0])), self.size[1] - 2.0 * MARGIN_PX
        return self.panel.rect

    def splash(self, title: str, lines) -> None:
        """A frame that says what the start-up is doing (building, compiling), before it does it."""
        if self.gui is None:
            return
        w, h = self.size
        width = min(ALERT_MAX_PX, w - 2 * MARGIN_PX)
        text = wrap(lines, width)
        height = min(panel_height(len(text), 0), h - 2 * MARGIN_PX)
        cw, ch = self.created
        self._splashes += 1
        self.canvas.set_background_color((0.03, 0.03, 0.05))
        with self.gui.sub_window(f"{title}##splash{self._splashes}", (w - width) / 2 / cw, (h - height) / 2 / ch,
                                 width / cw, height / ch) as g:
            for line in text:
                g.text(line)
        self.window.show()

    def begin(self, background) -> None:
        self.canvas.set_background_color(tuple(background))
        self._background = pack_rgba(background)
        self._queue = []  # canvas calls, made in end(): a splatted image must come first (GGUI draws in order)
        self._others = []
        self._shown = None  # set again by hud() if the HUD panel is drawn this frame (h hides it)

    def circles(self, painter: Painter, n: int, radius_px: float) -> None:
        """GGUI's circles, or from :data:`SPLAT_FROM` particles on, the particles splatted into an
        image shown as the canvas's background (the scene's lines and markers go on top of it)."""
        if n >= SPLAT_FROM:
            splat(painter.pos, painter.colour, n, radius_px, self._background, self._image)
            self.canvas.canvas.set_image(self._image_info)  # packed RGBA8 already: no conversion kernel
            return
        self._queue.append(lambda: self.canvas.circles(painter.pos, radius=radius_px / self.size[1],
                                                       per_vertex_color=painter.colour))

    def marker(self, painter: Painter, radius_px: float) -> None:
        self._queue.append(lambda: self.canvas.circles(painter.marker_pos, radius=radius_px / self.size[1],
                                                       per_vertex_color=painter.marker_colour))

    def lines(self, painter: Painter, colour, width_px: float) -> None:
        if painter.n_lines:
            self._queue.append(lambda: self.canvas.lines(painter.pos, width=width_px / self.size[1],
                                                         indices=painter.lines, color=tuple(colour)))

    def over_panel(self, pointer) -> bool:
        """Whether the pointer (window coordinates from the bottom-left) is on a panel drawn last
        frame, or the left button is still held from a press on the HUD panel."""
        if self.panel.dragging:
            return True
        px, py = pointer[0] * self.size[0], (1.0 - pointer[1]) * self.size[1]
        rects = ([self.panel.rect] if self._shown is not None else []) + self._drawn
        return any(x <= px <= x + w and y <= py <= y + h for x, y, w, h in rects)

    def hud(self, lines, alert, widgets=None, notice=None, title="taichi_quantum") -> None:
        """The HUD panel (text lines, then the widgets) at the top left, and the alert (red) or a
        notice (yellow) in a panel of its own at the top right, never scrolled out of view."""
        if self.gui is None:
            self._hud = (lines, alert or notice)
            return
        width = panel_width(self.size[0])
        small = self.size[0] < FOLD_BELOW[0] or self.size[1] < FOLD_BELOW[1]
        text = wrap(lines, width)
        if text or widgets is not None:
            self.panel.size_to(width, panel_height(len(text), self._widget_rows), self.size)
            ui = PanelUI(None, width)
            with self.gui.sub_window(f"{title}##hud{self.panel.seat}", *self.panel.fractions(self.created)) as g:
                for line in text:
                    g.text(line)
                ui = PanelUI(g, width, folded=small and not self.more)
                if widgets is not None:
                    widgets(ui)
                if small:
                    self.more = ui.checkbox("all controls", self.more)
            if len(ui.rows) != self._widget_rows:
                self._widget_rows = len(ui.rows)
                self.panel.size_to(width, panel_height(len(text), self._widget_rows), self.size)
            self._shown = self.panel.rect
            self._boxes = hitboxes(len(text), ui.rows, self.panel.w)
            self.fit = {"panel_x": self.panel.x, "panel_y": self.panel.y, "panel_w": self.panel.w,
                        "panel_h": self.panel.h, "collapsed": int(self.panel.collapsed),
                        "text_over": max((text_px(t) + 2 * PAD_PX - self.panel.w for t in text), default=-self.panel.w),
                        "label_over": ui.widest_label(), "folded": ui.left_out}
        message, colour = (alert, (1.0, 0.35, 0.35)) if alert else (notice, (1.0, 0.85, 0.3))
        if message:
            self._message(message, colour, "alert" if alert else "notice")

    def _message(self, message: str, colour, kind: str) -> None:
        """The alert or notice panel: top right, as wide as its text (wrapped to the window), below
        the HUD panel where the two would overlap."""
        w, h = self.size
        text = wrap(message.split("\n"), min(ALERT_MAX_PX, w - 2 * MARGIN_PX))
        width = min(max(text_px(t) for t in text) + 2 * PAD_PX + 2, w - 2 * MARGIN_PX)
        height = panel_height(len(text), 0)
        x, y = w - MARGIN_PX - width, MARGIN_PX
        if self._shown is not None:
            px, py, pw, ph = self._shown
            if x < px + pw and px < x + width and y < py + ph and py < y + height:
                y = min(py + ph + MARGIN_PX, max(MARGIN_PX, h - MARGIN_PX - height))
        cw, ch = self.created  # one panel per place and size: ImGui places a panel once
        with self.gui.sub_window(f"{kind}##{x:.0f},{y:.0f},{width:.0f},{height:.0f}", x / cw, y / ch,
                                 width / cw, height / ch) as g:
            for line in text:
                g.text(line, color=colour)
        self._others.append((x, y, width, height))
        self.fit["message_over"] = max(text_px(t) + 2 * PAD_PX for t in text) - width

    def end(self, path: str | None = None) -> None:
        for draw in self._queue:
            draw()
        self._queue = []
        self._drawn = self._others
        if not self.offscreen:
            if path:
                self.window.save_image(path)
            self.window.show()
            return
        if path is None:
            return
        lines, alert = self._hud
        if not lines and not alert:
            self.window.save_image(path)
            return
        img = self.window.get_image_buffer_as_numpy()
        if self._compositor is None:
            self._compositor = ti.GUI("hud", self.size, show_gui=False)
        self._compositor.set_image(np.ascontiguousarray(img[:, :, :3]))
        _hud_text(self._compositor, lines, alert)
        self._compositor.show(path)

    def close(self) -> None:
        if self._compositor is not None:
            self._compositor.close()
        if self._keys is not None:
            self._keys.close()
        self.window.destroy()


class FallbackRenderer:
    """ti.GUI: needs no Vulkan (X11 for a window, nothing at all off screen); circles and lines are
    drawn from NumPy copies of the painter's fields, and the HUD is text (keys only, no widgets)."""

    name = "fallback"
    dragging = False

    def __init__(self, title: str, size, offscreen: bool):
        self.gui = ti.GUI(title, res=tuple(size), show_gui=not offscreen)
        self.offscreen = offscreen
        self.size = tuple(size)
        self.fit = {}
        self._pos = None

    @property
    def running(self) -> bool:
        return self.gui.running

    def poll(self) -> InputState:
        pressed = tuple(key_name(e.key) for e in self.gui.get_events(ti.GUI.PRESS))
        held = frozenset(b for b in BUTTONS if self.gui.is_pressed(b))
        return InputState(tuple(self.gui.get_cursor_pos()), held, pressed)

    def hud_rect(self):
        return 0.0, 0.0, float(hud_column_px(self.size)), float(self.size[1])

    def splash(self, title: str, lines) -> None:
        if self.offscreen:
            return
        self.gui.clear(0x080812)
        _splash_text(self.gui, title, lines)
        self.gui.show()

    def begin(self, background) -> None:
        c = np.clip(np.asarray(background) * 255, 0, 255).astype(int)
        self.gui.clear(int(c[0]) << 16 | int(c[1]) << 8 | int(c[2]))
        self._pos = None

    def _positions(self, painter: Painter) -> np.ndarray:
        if self._pos is None or self._pos[0] is not painter:
            self._pos = (painter, painter.pos.to_numpy())
        return self._pos[1]

    def lines(self, painter: Painter, colour, width_px: float) -> None:
        if painter.n_lines:
            pos = self._positions(painter)
            seg = painter.lines.to_numpy()[:2 * painter.n_lines].reshape(-1, 2)
            c = hex_colours(np.asarray([colour]))[0]
            self.gui.lines(pos[seg[:, 0]], pos[seg[:, 1]], radius=max(0.5, width_px / 2), color=int(c))

    def circles(self, painter: Painter, n: int, radius_px: float) -> None:
        pos = self._positions(painter)[:n]
        shown = np.all((pos > -0.01) & (pos < 1.01), axis=1)  # ti.GUI draws every circle given
        colours = hex_colours(painter.colour.to_numpy()[:n][shown])
        if shown.any():
            self.gui.circles(pos[shown], radius=radius_px, color=colours)

    def marker(self, painter: Painter, radius_px: float) -> None:
        pos = painter.marker_pos.to_numpy()[0]
        colour = hex_colours(painter.marker_colour.to_numpy())[0]
        self.gui.circle(pos, radius=radius_px, color=int(colour))

    def over_panel(self, pointer) -> bool:
        return False  # ti.GUI has no widgets: every click is the scene's

    def hud(self, lines, alert, widgets=None, notice=None, title="") -> None:
        _hud_text(self.gui, lines, alert or notice)

    def end(self, path: str | None = None) -> None:
        if self.offscreen and path is None:
            return
        self.gui.show(path)

    def close(self) -> None:
        self.gui.close()


def make_renderer(choice: str, title: str, size, offscreen: bool):
    """The renderer ``choice`` asks for; ``auto`` tries GGUI and falls back, with one line saying why
    and how to get GGUI, when Vulkan is missing."""
    if choice == "fallback":
        print("renderer: fallback ti.GUI (forced by --renderer fallback or TQ_RENDERER=fallback)")
        return FallbackRenderer(title, size, offscreen)
    try:
        return GGUIRenderer(title, size, offscreen)
    except Exception as err:  # Taichi raises RuntimeError or its own GGUI exception types
        if choice == "ggui":
            raise RuntimeError(f"GGUI cannot start: {err}") from None
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"renderer: GGUI unavailable ({reason}); using the ti.GUI fallback "
            "(for GGUI install a Vulkan driver, e.g. `apt-get install mesa-vulkan-drivers` for software Vulkan)")
        return FallbackRenderer(title, size, offscreen)
