"""What reaches the screen: the two window renderers (:class:`GGUIRenderer`, Vulkan, with its ImGui
HUD panels; :class:`FallbackRenderer`, ti.GUI without Vulkan) and :func:`make_renderer`, which also
builds the software renderer (``scenes.splat_renderer``, with one of these as its window).

Data flows one way: world render field -> :class:`~scenes.painter.Painter` -> renderer. Imports
only ``scenes.input`` (a renderer polls the window into an :class:`~scenes.input.InputState`),
``scenes.panel`` (the panels' geometry), ``scenes.display`` (the keys GGUI drops), ``scenes.painter``,
``scenes.gui_text`` (the HUD's text on ti.GUI canvases), ``scenes.splat`` (the kernels that draw
many particles into an image) and ``scenes.splat_renderer``.
"""
import time

import numpy as np
import taichi as ti

from .display import X11Keys
from .gui_text import hud_column_px, hud_text, splash_text
from .input import BUTTONS, InputState, key_name
from .painter import Painter
from .panel import (ALERT_MAX_PX, FOLD_BELOW, MARGIN_PX, PAD_PX, PanelModel, PanelUI, forget_panels, hitboxes,
                    panel_height, panel_width, text_px, wrap)
from .splat_renderer import SplatRenderer
from .splat import (S_AMBIENT, S_DECOR, S_LIGHT, S_LINE, S_MARKER, S_MARKER_POS, S_MARKER_R, ImageField, Raster,
                    pack_rgba, splat)

#: Environment variable that picks the renderer like ``--renderer`` (the flag wins).
RENDERER_ENV = "TQ_RENDERER"
RENDERERS = ("auto", "ggui", "fallback", "splat")
#: GGUI draws this many circles or more by splatting them into an image (:func:`splat`): software
#: Vulkan draws many circles far slower than the splat and the image take
#: (docs/architecture.md#the-figures-behind-the-codes-choices).
SPLAT_FROM = 5000


def hex_colours(rgb: np.ndarray) -> np.ndarray:
    """(n, 3) floats in [0, 1] -> 0xRRGGBB integers (ti.GUI's colour format)."""
    c = np.clip(rgb * 255.0, 0, 255).astype(np.uint32)
    return (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]


# -- renderers -----------------------------------------------------------------------------------
class GGUIRenderer:
    """Taichi GGUI (Vulkan): a window, or off screen (``show_window=False``) with the HUD printed on
    the saved frames by a ti.GUI compositor (GGUI's own widgets are not drawn off screen).

    In a window the HUD is an ImGui panel in a column at the top left, sized to its content and to
    the window (:mod:`scenes.panel`); it can be moved and collapsed like any ImGui window, and
    :class:`~scenes.panel.PanelModel` keeps track of where it is. The alert or a notice goes in a
    panel of its own at the top right.
    """

    name = "ggui"
    centred_3d = True  # its 3-D scene (draw3d) looks through the window's centre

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
        self._scene = self._camera = self._marker = None  # GGUI's 3-D scene, made on the first 3-D frame
        self._image_field = ImageField()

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
        held = frozenset(b for b in BUTTONS if self.window.is_pressed(b)) | \
            (frozenset({"shift"}) if self.window.is_pressed(ti.ui.SHIFT) else frozenset())
        pointer = tuple(self.window.get_cursor_pos())
        shape = tuple(self.window.get_window_shape())
        if shape != self.size and min(shape) > 0:  # resized: the view follows (see App), and the image
            self.size = shape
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
            image = self._image_field.sized((*self.size, 4))
            splat(painter.pos, painter.colour, n, radius_px, self._background, image)
            self.canvas.set_image(image)
            return
        self._queue.append(lambda: self.canvas.circles(painter.pos, radius=radius_px / self.size[1],
                                                       per_vertex_color=painter.colour))

    def image(self, pixels: np.ndarray) -> None:
        """Show ``pixels`` (width, height, 3 or 4) uint8, y up, as the canvas's background."""
        self.canvas.set_image(self._image_field.of(pixels))

    def draw3d(self, frame) -> None:
        """A 3-D frame (:class:`~scenes.splat.Frame3D`) through GGUI's own scene: spheres, lines, a
        point light at the eye's side (fast where Vulkan runs on a GPU)."""
        if self._scene is None:
            self._scene, self._camera = self.window.get_scene(), ti.ui.Camera()
        cam, scene, st = frame.camera, self._scene, frame.style
        self._camera.position(*cam.eye)
        self._camera.lookat(*cam.target)
        self._camera.up(0.0, 1.0, 0.0)
        self._camera.fov(float(np.degrees(cam.fov)))
        scene.set_camera(self._camera)
        scene.ambient_light(tuple(float(st[S_AMBIENT]) for _ in range(3)))
        r, u, _ = cam.basis()
        scene.point_light(pos=tuple(cam.eye + cam.distance * (r * st[S_LIGHT] + u * st[S_LIGHT + 1])),
                          color=(0.9, 0.9, 0.9))
        pos, colour = frame.world.render_field, frame.painter.colour
        scene.particles(pos, radius=frame.radius, per_vertex_color=colour, index_count=frame.n)
        if st[S_MARKER_R] > 0:
            if self._marker is None:
                fb = ti.FieldsBuilder()
                self._marker = ti.Vector.field(3, ti.f32)
                fb.dense(ti.i, 1).place(self._marker)
                self._marker_tree = fb.finalize()
            self._marker.from_numpy(st[None, S_MARKER_POS:S_MARKER_POS + 3])
            scene.particles(self._marker, radius=float(st[S_MARKER_R]),
                            color=tuple(float(c) for c in st[S_MARKER:S_MARKER + 3]))
        if frame.n_lines:
            scene.lines(pos, width=1.0, indices=frame.painter.lines, vertex_count=frame.n,
                        color=tuple(float(c) for c in st[S_LINE:S_LINE + 3]), index_count=2 * frame.n_lines)
        d = frame.decor
        if d is not None and d.n_lines:
            scene.lines(d.points, width=1.0, indices=d.lines, color=tuple(float(c) for c in st[S_DECOR:S_DECOR + 3]),
                        index_count=2 * d.n_lines)
        self._queue.append(lambda: self.canvas.scene(scene))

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
        hud_text(self._compositor, lines, alert)
        self._compositor.show(path)

    def close(self) -> None:
        self._image_field.destroy()
        if self._marker is not None:
            self._marker_tree.destroy()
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
        self._raster = None  # the software renderer of the 3-D frames, made on the first

    @property
    def running(self) -> bool:
        return self.gui.running

    def poll(self) -> InputState:
        pressed = tuple(key_name(e.key) for e in self.gui.get_events(ti.GUI.PRESS))
        held = frozenset(b for b in BUTTONS if self.gui.is_pressed(b)) | \
            (frozenset({"shift"}) if self.gui.is_pressed(ti.GUI.SHIFT) else frozenset())
        return InputState(tuple(self.gui.get_cursor_pos()), held, pressed)

    def hud_rect(self):
        return 0.0, 0.0, float(hud_column_px(self.size)), float(self.size[1])

    def splash(self, title: str, lines) -> None:
        if self.offscreen:
            return
        self.gui.clear(0x080812)
        splash_text(self.gui, title, lines)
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

    def draw3d(self, frame) -> None:
        """A 3-D frame drawn by the software renderer (:class:`~scenes.splat.Raster`), shown as the
        canvas's image."""
        if self._raster is None:
            self._raster = Raster(self.size)
        elif self._raster.size != self.size:
            self._raster.resize(self.size)
        self.gui.set_image(frame.render(self._raster))

    def image(self, pixels: np.ndarray) -> None:
        """Show ``pixels`` (width, height, 3) uint8, y up, as the canvas (before the HUD's text)."""
        self.gui.set_image(pixels)

    def marker(self, painter: Painter, radius_px: float) -> None:
        pos = painter.marker_pos.to_numpy()[0]
        colour = hex_colours(painter.marker_colour.to_numpy())[0]
        self.gui.circle(pos, radius=radius_px, color=int(colour))

    def over_panel(self, pointer) -> bool:
        return False  # ti.GUI has no widgets: every click is the scene's

    def hud(self, lines, alert, widgets=None, notice=None, title="") -> None:
        hud_text(self.gui, lines, alert or notice)

    def end(self, path: str | None = None) -> None:
        if self.offscreen and path is None:
            return
        self.gui.show(path)

    def close(self) -> None:
        self.gui.close()


def _window(choice: str, title: str, size, offscreen: bool):
    """GGUI, or the ti.GUI fallback (``auto``, with one line saying why and how to get GGUI) when
    Vulkan is missing; ``ggui`` fails instead."""
    try:
        return GGUIRenderer(title, size, offscreen)
    except Exception as err:  # Taichi raises RuntimeError or its own GGUI exception types
        if choice == "ggui":
            raise RuntimeError(f"GGUI cannot start: {err}") from None
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"renderer: GGUI unavailable ({reason}); using the ti.GUI fallback "
              "(for GGUI install a Vulkan driver, e.g. `apt-get install mesa-vulkan-drivers` for software Vulkan)")
        return FallbackRenderer(title, size, offscreen)


def make_renderer(choice: str, title: str, size, offscreen: bool, dim: int = 2, arch: str = "cpu"):
    """The renderer ``choice`` asks for. ``auto``: a 3-D scene on the CPU backend gets the software
    renderer (GGUI's 3-D scene is slow on software Vulkan:
    docs/architecture.md#the-figures-behind-the-codes-choices), shown in a
    GGUI window; anything else GGUI, falling back to ti.GUI when Vulkan is missing. ``splat``: the
    software renderer for every frame, 2-D too (off screen it needs no Vulkan)."""
    if choice == "fallback":
        print("renderer: fallback ti.GUI (forced by --renderer fallback or TQ_RENDERER=fallback)")
        return FallbackRenderer(title, size, offscreen)
    if choice == "splat" or (choice == "auto" and dim == 3 and arch == "cpu"):
        return SplatRenderer(title, size, offscreen, None if offscreen else _window("auto", title, size, False),
                             parallel=arch != "cpu")
    return _window(choice, title, size, offscreen)
