"""What the three scenes share: the command line, the frame loop, live and scripted input, the HUD,
the GGUI renderer and its no-Vulkan fallback, off-screen PNG export and per-frame stats.

A scene subclasses :class:`Scene`: it builds its world, turns input into generator parameters and
says what to draw. Data flows one way: input -> scene -> world -> :class:`Painter` (one kernel that
maps the world's render field to screen positions and colours) -> renderer.
"""
import time

_STARTED = time.perf_counter()  # start-to-first-frame is measured from the scene module's import

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
import textwrap  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402

import numpy as np  # noqa: E402
import taichi as ti  # noqa: E402

import taichi_quantum as tq  # noqa: E402
from taichi_quantum.cli import OneLineParser, check_output_folder, non_negative_int, positive_int  # noqa: E402,F401
from taichi_quantum.runtime import ARCHS, PRECISIONS  # noqa: E402

#: Environment variable that picks the renderer like ``--renderer`` (the flag wins).
RENDERER_ENV = "TQ_RENDERER"
RENDERERS = ("auto", "ggui", "fallback")
BUTTONS = ("LMB", "RMB", "MMB")
#: Particles further than this many view sizes from the view's centre mean the state exploded.
EXPLODED_VIEWS = 50.0
OFFSCREEN_FRAME_DT = 1 / 60  # off screen every frame advances the clock by this much (deterministic)
MAX_FRAME_DT = 0.25  # a window frame that took longer (a stall) is simulated as this long
HUD_PANEL = (0.01, 0.01, 0.46, 0.56)  # GGUI window HUD panel: x, y from the top-left, width, height

COMMON_CONTROLS = (
    ("space", "pause / resume"),
    ("r", "reset the particles (after a divergence too)"),
    ("p", "save a screenshot PNG into --out"),
    ("g", "gravity on / off"),
    ("i", "fixed delta with render interpolation / the old all-frame mode"),
    ("h", "hide / show the HUD"),
    ("esc", "quit"),
)

# Key names of GGUI, ti.GUI (X11 keysyms) and scripts, mapped to one spelling.
_KEY_ALIASES = {" ": "space", "escape": "escape", "esc": "escape", "bracketleft": "[", "bracketright": "]",
                "comma": ",", "period": ".", "minus": "-", "equal": "=", "plus": "+", "kp_add": "+",
                "kp_subtract": "-"}


def key_name(raw: str) -> str:
    """One spelling for a key or button: ``'LMB'``, ``'space'``, ``'escape'``, ``'g'``, ``'['`` ..."""
    if raw in BUTTONS:
        return raw
    low = raw.lower()
    return _KEY_ALIASES.get(low, _KEY_ALIASES.get(raw, low))


# -- input ---------------------------------------------------------------------------------------
@dataclass
class InputState:
    """The user's input for one frame. pointer: window coordinates in [0, 1] (origin bottom-left);
    held: mouse buttons held now; pressed: keys and buttons pressed during this frame, in order."""
    pointer: tuple = (0.5, 0.5)
    held: frozenset = frozenset()
    pressed: tuple = ()


class ScriptedInput:
    """Input replayed from a script, so a headless run moves the pointer, clicks and presses keys.

    A script is a dict (JSON file for ``--script``)::

        {"pointer": [[frame, x, y], ...],          # key frames, linear in between, window coords 0..1
         "hold":    [["LMB", first, last], ...],   # a button held for frames first..last-1
         "keys":    [[frame, "g"], ...]}           # a key pressed at a frame
    """

    def __init__(self, script: dict):
        self.script = check_script(script)
        path = sorted(self.script.get("pointer", []), key=lambda p: p[0])
        self._frames = np.array([p[0] for p in path], dtype=float)
        self._xy = np.array([p[1:] for p in path], dtype=float).reshape(-1, 2)

    def poll(self, frame: int) -> InputState:
        pointer = (0.5, 0.5)
        if len(self._frames):
            pointer = (float(np.interp(frame, self._frames, self._xy[:, 0])),
                       float(np.interp(frame, self._frames, self._xy[:, 1])))
        held = frozenset(b for b, first, last in self.script.get("hold", []) if first <= frame < last)
        pressed = [b for b, first, _ in self.script.get("hold", []) if first == frame]
        pressed += [key_name(k) for f, k in self.script.get("keys", []) if f == frame]
        return InputState(pointer, held, tuple(pressed))


def check_script(script) -> dict:
    """Validate a script dict; ValueError names the offending entry."""
    if not isinstance(script, dict):
        raise ValueError("a script must be a JSON object with 'pointer', 'hold' and/or 'keys'")
    unknown = set(script) - {"pointer", "hold", "keys"}
    if unknown:
        raise ValueError(f"unknown script entries {sorted(unknown)}: use 'pointer', 'hold', 'keys'")

    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    for p in script.get("pointer", []):
        if not (isinstance(p, list) and len(p) == 3 and all(number(v) for v in p)):
            raise ValueError(f"script pointer entries must be [frame, x, y], got {p!r}")
    for h in script.get("hold", []):
        if not (isinstance(h, list) and len(h) == 3 and h[0] in BUTTONS and number(h[1]) and number(h[2])):
            raise ValueError(f"script hold entries must be [button ({'/'.join(BUTTONS)}), first, last], got {h!r}")
    for k in script.get("keys", []):
        if not (isinstance(k, list) and len(k) == 2 and number(k[0]) and isinstance(k[1], str)):
            raise ValueError(f"script keys entries must be [frame, key], got {k!r}")
    return script


# -- the view and the painter --------------------------------------------------------------------
class View:
    """The world rectangle shown in the window: centre (m) and height (m); the width follows the
    window's aspect ratio so circles stay round."""

    def __init__(self, center, height: float, size):
        self.height = float(height)
        self.width = self.height * size[0] / size[1]
        self.origin = np.array([center[0] - self.width / 2, center[1] - self.height / 2])

    def to_world(self, pointer) -> np.ndarray:
        return self.origin + np.array([pointer[0] * self.width, pointer[1] * self.height])

    def to_screen(self, xy) -> np.ndarray:
        return (np.asarray(xy, dtype=float) - self.origin) / np.array([self.width, self.height])

    def contains(self, xy, margin: float = 0.0) -> np.ndarray:
        u = self.to_screen(xy)
        return np.all((u >= -margin) & (u <= 1 + margin), axis=-1)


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
        self._tree = fb.finalize()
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

    @ti.kernel
    def paint(self, src: ti.template(), n: ti.i32, ox: ti.f32, oy: ti.f32, sx: ti.f32, sy: ti.f32,
              mode: ti.i32, now: ti.f32, inv_dt: ti.f32, scale: ti.f32) -> ti.f32:
        """Fill pos/colour; return the largest distance of a particle from the view centre in view
        sizes (1e6 for a non-finite one), for the scene's explosion check."""
        extent = ti.f32(0.0)
        for i in range(self.capacity):
            if i < n:
                p = src[i]
                u = ti.Vector([(p.x - ox) * sx, (p.y - oy) * sy])
                self.pos[i] = u
                if mode == 0:
                    self.colour[i] = self.palette[self.kind[i]]
                elif mode == 1:
                    self.colour[i] = self.ramp((now - self.birth[i]) / scale)
                else:
                    self.colour[i] = self.ramp((p - self.prev[i]).norm() * inv_dt / scale)
                self.prev[i] = p
                d = ti.max(ti.abs(u.x - ti.f32(0.5)), ti.abs(u.y - ti.f32(0.5)))
                if not d < ti.f32(1e6):  # also true for NaN
                    d = ti.f32(1e6)
                ti.atomic_max(extent, d)
            else:
                self.pos[i] = ti.Vector([-10.0, -10.0], ti.f32)
        return extent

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


def hex_colours(rgb: np.ndarray) -> np.ndarray:
    """(n, 3) floats in [0, 1] -> 0xRRGGBB integers (ti.GUI's colour format)."""
    c = np.clip(rgb * 255.0, 0, 255).astype(np.uint32)
    return (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]


# -- renderers -----------------------------------------------------------------------------------
def _hud_text(gui, lines, alert: str | None) -> None:
    """HUD lines at the top-left of a ti.GUI canvas, the alert (divergence) in red below them."""
    y = 0.985
    step = 17.0 / gui.res[1]
    rows = list(lines) + (alert.split("\n") if alert else [])
    if rows:  # a dark box behind the text keeps it legible over the particles
        w = min(1.0, (12 + 7.6 * max(len(r) for r in rows)) / gui.res[0])
        bottom = max(0.0, 1.0 - (8 + 17.0 * len(rows)) / gui.res[1])
        gui.triangle((0.0, 1.0), (w, 1.0), (0.0, bottom), color=0x0C0C14)
        gui.triangle((w, 1.0), (w, bottom), (0.0, bottom), color=0x0C0C14)
    for line in lines:
        gui.text(line, (0.01, y), font_size=15, color=0xF0F0F0)
        y -= step
    if alert:
        for line in alert.split("\n"):
            gui.text(line, (0.01, y), font_size=16, color=0xFF5050)
            y -= step


class GGUIRenderer:
    """Taichi GGUI (Vulkan): a window, or off screen (``show_window=False``) with the HUD printed on
    the saved frames by a ti.GUI compositor (GGUI's own widgets are not drawn off screen)."""

    name = "ggui"

    def __init__(self, title: str, size, offscreen: bool):
        self.window = ti.ui.Window(title, tuple(size), vsync=False, show_window=not offscreen)
        self.canvas = self.window.get_canvas()
        self.offscreen = offscreen
        self.size = tuple(size)
        self.gui = None if offscreen else self.window.get_gui()
        self._compositor = None
        self._hud = ([], None)

    @property
    def running(self) -> bool:
        return self.window.running

    def poll(self) -> InputState:
        pressed = tuple(key_name(e.key) for e in self.window.get_events(ti.ui.PRESS))
        held = frozenset(b for b in BUTTONS if self.window.is_pressed(b))
        return InputState(tuple(self.window.get_cursor_pos()), held, pressed)

    def begin(self, background) -> None:
        self.canvas.set_background_color(tuple(background))

    def circles(self, painter: Painter, n: int, radius_px: float) -> None:
        self.canvas.circles(painter.pos, radius=radius_px / self.size[1], per_vertex_color=painter.colour)

    def marker(self, painter: Painter, radius_px: float) -> None:
        self.canvas.circles(painter.marker_pos, radius=radius_px / self.size[1],
                            per_vertex_color=painter.marker_colour)

    def lines(self, painter: Painter, colour, width_px: float) -> None:
        if painter.n_lines:
            self.canvas.lines(painter.pos, width=width_px / self.size[1], indices=painter.lines,
                              color=tuple(colour))

    def hud(self, lines, alert, widgets=None, panel=None) -> None:
        panel = panel or HUD_PANEL
        if self.gui is None:
            self._hud = (lines, alert)
            return
        with self.gui.sub_window("taichi_quantum", *panel) as w:
            for line in lines:
                w.text(line)
            if alert:
                w.text(alert, color=(1.0, 0.35, 0.35))
            if widgets is not None:
                widgets(w)

    def end(self, path: str | None = None) -> None:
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
        self.window.destroy()


class FallbackRenderer:
    """ti.GUI: needs no Vulkan (X11 for a window, nothing at all off screen); circles and lines are
    drawn from NumPy copies of the painter's fields, and the HUD is text (keys only, no widgets)."""

    name = "fallback"

    def __init__(self, title: str, size, offscreen: bool):
        self.gui = ti.GUI(title, res=tuple(size), show_gui=not offscreen)
        self.offscreen = offscreen
        self.size = tuple(size)
        self._pos = None

    @property
    def running(self) -> bool:
        return self.gui.running

    def poll(self) -> InputState:
        pressed = tuple(key_name(e.key) for e in self.gui.get_events(ti.GUI.PRESS))
        held = frozenset(b for b in BUTTONS if self.gui.is_pressed(b))
        return InputState(tuple(self.gui.get_cursor_pos()), held, pressed)

    def begin(self, background) -> None:
        c = np.clip(np.asarray(background) * 255, 0, 255).astype(int)
        self.gui.clear(int(c[0]) << 16 | int(c[1]) << 8 | int(c[2]))
        self._pos = None

    def _positions(self, painter: Painter) -> np.ndarray:
        if self._pos is None:
            self._pos = painter.pos.to_numpy()
        return self._pos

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

    def hud(self, lines, alert, widgets=None, panel=None) -> None:
        _hud_text(self.gui, lines, alert)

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


# -- the scene interface ---------------------------------------------------------------------------
@dataclass
class Options:
    """Settings a scene is built from (parsed from the command line by :func:`parse_args`)."""
    particles: int
    integrator: str
    delta: float
    seed: int = 0
    size: tuple = (800, 600)
    extra: dict = field(default_factory=dict)


class Scene:
    """Base of the scenes. Subclasses set the class attributes and implement ``build``, ``reset``,
    ``handle``, ``draw``; the rest have sensible defaults."""

    name = ""
    title = ""
    summary = ""
    controls: tuple = ()  # (key, action) pairs besides COMMON_CONTROLS
    default_integrator = "rk4"
    default_particles = 1000
    particles_help = "number of particles"
    default_size = (800, 600)
    default_delta = 1 / 240
    view_center = (0.0, 0.0)
    view_height = 2.0
    background = (0.04, 0.04, 0.07)
    energy_meaningful = True
    explosion_check = True  # particles EXPLODED_VIEWS view sizes away count as a divergence
    script: dict = {}  # default scripted input of headless runs

    def __init__(self, options: Options):
        self.options = options
        self.rng = np.random.default_rng(options.seed)
        self.view = View(self.view_center, self.view_height, options.size)
        self.world: tq.World | None = None
        self.painter: Painter | None = None
        self.build()

    def build(self) -> None:
        """Create ``self.world`` (with only the generators this scene needs) and ``self.painter``."""
        raise NotImplementedError

    def reset(self) -> None:
        """Put the particles back in their initial state (without recompiling anything)."""
        raise NotImplementedError

    def handle(self, inp: InputState, pointer: np.ndarray, over_hud: bool) -> None:
        """Apply this frame's input; pointer is in world coordinates (m). over_hud: the pointer is on
        the HUD panel (clicks there belong to the widgets)."""

    def before_simulate(self, frame_dt: float) -> None:
        """Called before each simulated frame (not while paused or diverged)."""

    def after_simulate(self) -> None:
        """Called after each simulated frame."""

    def paint(self, frame_dt: float) -> float:
        """Fill the painter from the world; returns the explosion measure (see ``Painter.paint``)."""
        return self.painter.paint(self.world.render_field, self.world.count, *self.view.origin,
                                  1.0 / self.view.width, 1.0 / self.view.height, COLOUR_KIND, 0.0,
                                  1.0 / frame_dt, 1.0)

    def draw(self, renderer) -> None:
        raise NotImplementedError

    def hud(self) -> list:
        """Scene-specific HUD lines."""
        return []

    def widgets(self, ui) -> None:
        """Scene-specific GGUI widgets (``ui`` is a GGUI sub-window)."""

    def stats(self) -> dict:
        """Scene-specific per-frame stats columns (same keys every frame)."""
        return {}

    def close(self) -> None:
        if self.world is not None:
            self.world.close()
        if self.painter is not None:
            self.painter.destroy()


# -- the frame loop --------------------------------------------------------------------------------
class App:
    """The frame loop: input, common controls, simulate, paint, draw, HUD, export, stats."""

    def __init__(self, scene: Scene, renderer, args, script: ScriptedInput | None):
        self.scene, self.renderer, self.args, self.script = scene, renderer, args, script
        self.world = scene.world
        self.delta = scene.world.delta
        self.paused = False
        self.show_hud = not args.no_hud
        self.alert: str | None = None  # the divergence message shown on screen
        self.diverged_message = ""
        self.fps = 0.0
        self.ticks = 0
        self.energy = None
        self.frame = 0
        self.frame_dt = OFFSCREEN_FRAME_DT  # the clock time of the current frame (s)
        self.repaint = True  # the world changed since the painter last looked at it
        self.first_frame_s = None
        self.rows = []
        self._stats_file = None

    # -- controls ----------------------------------------------------------------------------------
    def toggle_interpolation(self) -> None:
        self.world.delta = None if self.world.delta is not None else self.delta

    def reset(self) -> None:
        self.scene.reset()
        self.alert = None
        self.repaint = True

    def common_keys(self, inp: InputState) -> bool:
        """Apply the common controls; False when the user asked to quit."""
        for key in inp.pressed:
            if key == "escape":
                return False
            if key == "space":
                self.paused = not self.paused
            elif key == "r":
                self.reset()
            elif key == "g":
                self.world.gravity_enabled = not self.world.gravity_enabled
            elif key == "i":
                self.toggle_interpolation()
            elif key == "h":
                self.show_hud = not self.show_hud
        return True

    def common_widgets(self, ui) -> None:
        gravity = ui.checkbox("gravity (g)", self.world.gravity_enabled)
        if gravity != self.world.gravity_enabled:
            self.world.gravity_enabled = gravity
        fixed = ui.checkbox("fixed delta + interpolation (i)", self.world.delta is not None)
        if fixed != (self.world.delta is not None):
            self.toggle_interpolation()
        if ui.button("resume (space)" if self.paused else "pause (space)"):
            self.paused = not self.paused
        if ui.button("reset (r)"):
            self.reset()
        self.scene.widgets(ui)

    def hud_lines(self) -> list:
        w = self.world
        mode = f"delta {w.delta * 1e3:.3g} ms, interpolated (i)" if w.delta is not None else "all-frame mode (i)"
        lines = [f"{self.scene.title}",
                 f"{self.fps:5.1f} fps   {self.ticks} ticks/frame",
                 mode,
                 f"{w.count:,} particles   {w.integrator}",
                 f"gravity {'on' if w.gravity_enabled else 'off'} (g)"]
        if self.energy is not None:
            lines.append(f"energy {self.energy['total']:.5g} J (kinetic {self.energy['kinetic']:.4g})")
        lines += self.scene.hud()
        if self.paused:
            lines.append("PAUSED (space)")
        return lines

    # -- one frame ---------------------------------------------------------------------------------
    def read_input(self) -> InputState:
        live = InputState() if self.args.offscreen else self.renderer.poll()
        if self.script is None:
            return live
        scripted = self.script.poll(self.frame)
        if not self.script.script.get("pointer"):
            scripted.pointer = live.pointer
        return InputState(scripted.pointer, scripted.held | live.held, live.pressed + scripted.pressed)

    def over_hud(self, pointer) -> bool:
        if self.args.offscreen or self.renderer.name != "ggui" or not self.show_hud:
            return False
        x, y, w, h = HUD_PANEL  # from the top-left; the pointer is from the bottom-left
        return x <= pointer[0] <= x + w and 1 - y - h <= pointer[1] <= 1 - y

    def simulate(self, frame_dt: float) -> float:
        start = time.perf_counter()
        try:
            self.scene.before_simulate(frame_dt)
            self.ticks = self.world.simulate(frame_dt)
            self.scene.after_simulate()
        except tq.SimulationDiverged as err:
            self.alert = textwrap.fill(f"SIMULATION DIVERGED: {err.cause}", 56) + "\npress r to reset"
            self.diverged_message = str(err)
        return (time.perf_counter() - start) * 1e3

    def check_energy(self, saving: bool) -> None:
        """Energy for the HUD and stats: on written frames off screen, every 10th frame in a window
        (an O(N^2) kernel for the charges)."""
        if not self.scene.energy_meaningful or self.alert:
            self.energy = None
            return
        if not (saving if self.args.offscreen else self.frame % 10 == 0 or self.energy is None):
            return
        self.energy = self.world.energy()
        if not math.isfinite(self.energy["total"]):
            self.alert = "SIMULATION DIVERGED: the energy is not finite\npress r to reset"
            self.diverged_message = "simulation diverged: the energy is not finite"

    def frame_path(self, inp: InputState) -> str | None:
        a = self.args
        if "p" in inp.pressed:
            path = os.path.join(a.out, f"{self.scene.name}_screenshot_{self.frame:05d}.png")
            print(f"screenshot: {path}")
            return path
        if a.offscreen and self.frame % a.every == 0:
            return os.path.join(a.out, f"{self.scene.name}_{self.frame:05d}.png")
        return None

    def run(self) -> int:
        """Run until esc, a closed window or ``--frames``; returns the exit status."""
        a = self.args
        os.makedirs(a.out, exist_ok=True)
        last = time.perf_counter()
        while a.frames is None or self.frame < a.frames:
            if not a.offscreen and not self.renderer.running:
                break
            inp = self.read_input()
            if not self.common_keys(inp):
                break
            pointer = self.scene.view.to_world(inp.pointer)
            self.scene.handle(inp, pointer, self.over_hud(inp.pointer))
            now = time.perf_counter()
            frame_dt = OFFSCREEN_FRAME_DT if a.offscreen else min(max(now - last, 1e-4), MAX_FRAME_DT)
            wall_dt, last = now - last, now
            self.frame_dt = frame_dt
            sim_ms = 0.0
            path = self.frame_path(inp)
            if not self.paused and self.alert is None:
                sim_ms = self.simulate(frame_dt)
                self.check_energy(path is not None)
                self.repaint = True
            self.paint()
            draw_start = time.perf_counter()
            if path is not None or not a.offscreen:
                self.draw(path)
            draw_ms = (time.perf_counter() - draw_start) * 1e3
            if path is not None and self.first_frame_s is None:
                self.first_frame_s = time.perf_counter() - _STARTED
            if self.frame > 0:
                self.fps = 1.0 / wall_dt if self.fps == 0 else 0.9 * self.fps + 0.1 / max(wall_dt, 1e-6)
            self.record(path, sim_ms, draw_ms, wall_dt)
            self.frame += 1
            if self.alert is not None and a.offscreen:
                print(f"{self.scene.name}: {self.diverged_message}", file=sys.stderr)
                return 1
        return 0

    def paint(self) -> None:
        """Update the painter every frame the world changed (speed colours difference consecutive
        frames; paused, the last colours stay) and check for an explosion."""
        if not self.repaint:
            return
        self.repaint = False
        extent = self.scene.paint(self.frame_dt)
        if self.scene.explosion_check and extent > EXPLODED_VIEWS and self.alert is None:
            self.alert = (f"SIMULATION DIVERGED: particles are {extent:.3g} view sizes\naway (exploding)\n"
                          "press r to reset")
            self.diverged_message = (f"simulation diverged at tick {self.world.ticks}: particles are "
                                     f"{extent:.3g} view sizes from the view (the energy is exploding)")

    def draw(self, path: str | None) -> None:
        r = self.renderer
        r.begin(self.scene.background)
        if self.alert is None:
            self.scene.draw(r)
        if self.show_hud or self.alert:
            r.hud(self.hud_lines() if self.show_hud else [], self.alert,
                  self.common_widgets if self.show_hud else None)
        r.end(path)

    def record(self, path, sim_ms, draw_ms, wall_dt) -> None:
        w = self.world
        e = (self.energy or {}) if (path or not self.args.offscreen) else {}
        row = {"frame": self.frame, "time": round(w.time, 9), "tick_time": round(w.tick_time, 9),
               "ticks": self.ticks if not self.paused else 0, "total_ticks": w.ticks, "count": w.count,
               "kinetic": e.get("kinetic", ""), "potential": e.get("potential", ""), "energy": e.get("total", ""),
               "sim_ms": round(sim_ms, 3), "draw_ms": round(draw_ms, 3), "wall_ms": round(wall_dt * 1e3, 3),
               "gravity": int(w.gravity_enabled), "interpolated": int(w.delta is not None),
               "paused": int(self.paused), "diverged": int(self.alert is not None),
               "image": os.path.basename(path) if path else ""}
        row.update(self.scene.stats())
        if self.args.offscreen:  # a window may run for hours: its rows go only to --log
            self.rows.append(row)
        if self._stats_file is None and self.args.log:
            self._stats_file = open(self.args.log, "w", newline="")
            self._writer = csv.DictWriter(self._stats_file, fieldnames=list(row))
            self._writer.writeheader()
        if self._stats_file is not None:
            self._writer.writerow(row)
            self._stats_file.flush()  # a test reads it while the window is open

    def close(self) -> None:
        if self._stats_file is not None:
            self._stats_file.close()

    def summary(self) -> dict:
        walls = [r["wall_ms"] for r in self.rows[1:]]
        return {"scene": self.scene.name, "renderer": self.renderer.name, "size": list(self.args.size),
                "frames": self.frame, "every": self.args.every, "seed": self.args.seed,
                "integrator": self.args.integrator, "delta": self.delta, "particles": self.world.count,
                "arch": self.args.arch, "precision": self.args.precision,
                "first_frame_s": self.first_frame_s,
                "fps": (1e3 * len(walls) / sum(walls)) if walls and sum(walls) > 0 else None,
                "sim_ms_mean": float(np.mean([r["sim_ms"] for r in self.rows])) if self.rows else None,
                "draw_ms_mean": float(np.mean([r["draw_ms"] for r in self.rows if r["image"]] or [0.0]))}


# -- command line ----------------------------------------------------------------------------------
def _delta(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, e.g. 0.004166, got {text!r}") from None
    if not math.isfinite(value) or not 0 < value <= 0.1:
        raise argparse.ArgumentTypeError(f"must be in (0, 0.1] s, got {text}")
    return value


def _size(text: str) -> tuple:
    m = re.fullmatch(r"(\d+)[xX](\d+)", text.strip())
    if not m:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 800x600, got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if not (64 <= w <= 4096 and 64 <= h <= 4096):
        raise argparse.ArgumentTypeError(f"width and height must be in 64..4096, got {w}x{h}")
    return w, h


def _controls_text(scene_cls) -> str:
    rows = list(COMMON_CONTROLS) + list(scene_cls.controls)
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def build_parser(scene_cls) -> argparse.ArgumentParser:
    w, h = scene_cls.default_size
    epilog = (f"controls (window; off screen the same keys can come from --script):\n{_controls_text(scene_cls)}\n\n"
              "script file (JSON, window coordinates 0..1 from the bottom-left, frames from 0):\n"
              '  {"pointer": [[frame, x, y], ...], "hold": [["LMB", first, last], ...], "keys": [[frame, "g"], ...]}\n'
              "  pointer: key frames, linear in between; hold: a mouse button (LMB/RMB/MMB) held for frames\n"
              "  first..last-1; keys: a key pressed at a frame. Without --script, --offscreen plays the scene's\n"
              "  default script.\n\n"
              f"renderer: GGUI (Vulkan) by default; without Vulkan the ti.GUI fallback is used (also forced by\n"
              f"  --renderer fallback or {RENDERER_ENV}=fallback). Software Vulkan: apt-get install mesa-vulkan-drivers.\n"
              "off screen: DIR gets NAME_00000.png ... (every K-th frame), NAME_stats.csv (per frame: time, ticks,\n"
              "  count, energy, timings, scene columns) and NAME_summary.json (fps, start-to-first-frame time).")
    p = OneLineParser(prog=f"python -m scenes.{scene_cls.name}", description=f"{scene_cls.title}: {scene_cls.summary}",
                epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", choices=[a for a in ARCHS], default="cpu", help="Taichi backend (default cpu)")
    p.add_argument("--integrator", choices=list(tq.INTEGRATORS), default=scene_cls.default_integrator,
                   help=f"integrator (default {scene_cls.default_integrator})")
    p.add_argument("--particles", type=positive_int, metavar="N", default=scene_cls.default_particles,
                   help=f"{scene_cls.particles_help} (default {scene_cls.default_particles})")
    p.add_argument("--precision", choices=list(PRECISIONS), default="f32", help="real type (default f32)")
    p.add_argument("--delta", type=_delta, metavar="SECONDS", default=scene_cls.default_delta,
                   help=f"fixed tick length in s (default {scene_cls.default_delta:.6g}); key i toggles all-frame mode")
    p.add_argument("--offscreen", action="store_true", help="render without a window and write PNG frames to --out")
    p.add_argument("--frames", type=non_negative_int, metavar="N", default=None,
                   help="frames to run (default: 120 off screen, unlimited in a window; 0 = unlimited in a window)")
    p.add_argument("--out", default="out", metavar="DIR", help="folder for frames, stats and screenshots (default out)")
    p.add_argument("--every", type=positive_int, metavar="K", default=1, help="off screen, write every K-th frame (default 1)")
    p.add_argument("--size", type=_size, metavar="WxH", default=(w, h), help=f"window / image size WxH (default {w}x{h})")
    p.add_argument("--seed", type=non_negative_int, metavar="S", default=0, help="random seed of the initial state (default 0)")
    p.add_argument("--script", default=None, metavar="FILE", help="JSON input script (see below); default: the scene's own off screen")
    p.add_argument("--renderer", choices=list(RENDERERS), default=None,
                   help=f"auto (GGUI, else fallback), ggui or fallback (default: ${RENDERER_ENV} or auto)")
    p.add_argument("--no-hud", action="store_true", help="start with the HUD hidden (key h)")
    p.add_argument("--log", default=None, metavar="FILE", help="also write the per-frame stats CSV to this file (window too)")
    p.add_argument("--threads", type=positive_int, metavar="N", default=None, help="CPU threads for Taichi (default: all)")
    return p


def parse_args(scene_cls, argv=None) -> argparse.Namespace:
    """Parse and check the command line; bad input prints one line and exits with status 2."""
    p = build_parser(scene_cls)
    args = p.parse_args(argv)
    check_output_folder(p, args.out)
    if args.renderer is None:
        env = os.environ.get(RENDERER_ENV, "auto") or "auto"
        if env not in RENDERERS:
            p.error(f"{RENDERER_ENV} must be one of {', '.join(RENDERERS)}, got {env!r}")
        args.renderer = env
    if args.frames is None:
        args.frames = 120 if args.offscreen else None
    elif args.frames == 0:
        if args.offscreen:
            p.error("argument --frames: must be >= 1 off screen")
        args.frames = None
    args.script_data = None
    if args.script is not None:
        try:
            with open(args.script) as fh:
                args.script_data = check_script(json.load(fh))
        except OSError as err:
            p.error(f"argument --script: cannot read {args.script!r}: {err.strerror}")
        except (ValueError, json.JSONDecodeError) as err:
            p.error(f"argument --script: {args.script!r}: {str(err).splitlines()[0]}")
    return args


def options_from(args) -> Options:
    return Options(particles=args.particles, integrator=args.integrator, delta=args.delta, seed=args.seed,
                   size=args.size)


def script_from(args, scene_cls) -> ScriptedInput | None:
    """--script if given, else the scene's default script off screen, else none (live input only)."""
    if args.script_data is not None:
        return ScriptedInput(args.script_data)
    return ScriptedInput(scene_cls.script) if args.offscreen else None


def write_outputs(app: App) -> dict:
    """Off screen: the stats CSV and the summary JSON next to the frames; returns the summary."""
    out, name = app.args.out, app.scene.name
    with open(os.path.join(out, f"{name}_stats.csv"), "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(app.rows[0]))
        writer.writeheader()
        writer.writerows(app.rows)
    summary = app.summary()
    with open(os.path.join(out, f"{name}_summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    return summary


def run(scene_cls, argv=None, init: bool = True) -> int:
    """Run a scene from command-line arguments; returns the exit status.

    init=False keeps the current Taichi runtime (tests run scenes inside their own session).
    """
    args = parse_args(scene_cls, argv)
    if init:
        tq.init(arch=args.arch, precision=args.precision, threads=args.threads)
    script = script_from(args, scene_cls)
    try:
        renderer = make_renderer(args.renderer, scene_cls.title, args.size, args.offscreen)
    except RuntimeError as err:
        print(f"python -m scenes.{scene_cls.name}: {err}", file=sys.stderr)
        return 1
    scene = app = None
    try:
        scene = scene_cls(options_from(args))
        app = App(scene, renderer, args, script)
        status = app.run()
        if args.offscreen:
            summary = write_outputs(app)
            fps = f"{summary['fps']:.1f} fps" if summary["fps"] else "fps n/a"
            print(f"{scene.name}: {app.frame} frames ({renderer.name}, {fps}) -> "
                  f"{os.path.join(args.out, scene.name)}_*.png, {scene.name}_stats.csv, {scene.name}_summary.json")
        return status
    finally:
        if app is not None:
            app.close()
        if scene is not None:
            scene.close()
        renderer.close()


def main(scene_cls) -> None:
    """Entry point of ``python -m scenes.NAME``."""
    sys.exit(run(scene_cls, sys.argv[1:]))
