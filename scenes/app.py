"""The scene interface and the frame loop the three scenes share: :class:`Options` (what a scene is
built from), :class:`Scene` (the base a scene subclasses), :class:`App` (input, common controls,
simulate, paint, draw, HUD, export, stats) and :func:`write_outputs` (the off-screen stats CSV,
summary JSON and, with ``--gif``, the clip).

A scene subclasses :class:`Scene`: it builds its world, turns input into generator parameters and
says what to draw. Data flows one way: input -> scene -> world -> :class:`~scenes.render.Painter`
(one kernel that maps the world's render field to screen positions and colours) -> renderer.
Imports go down only: ``scenes.input``, ``scenes.clip`` and ``scenes.render`` below, ``scenes.cli`` above.
"""
import csv
import json
import math
import os
import sys
import textwrap
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

import taichi_quantum as tq
from taichi_quantum.builders import TICK

from .clip import Clip
from .input import InputState, ScriptedInput
from .render import COLOUR_KIND, Painter, View

_STARTED = time.perf_counter()  # start-to-first-frame is measured from the import of the scenes' app

#: Particles further than this many view sizes from the view's centre mean the state exploded.
EXPLODED_VIEWS = 50.0
OFFSCREEN_FRAME_DT = 1 / 60  # off screen every frame advances the clock by this much (deterministic)
#: In the all-frame mode (``i``, one tick of the whole frame) a window frame that took longer (a
#: stall) is simulated as this long; with a fixed delta the world's tick cap bounds a frame's work
#: and counts what it drops in ``world.dropped_time``.
MAX_FRAME_DT = 0.25
RATIO_WINDOW_S = 1.0  # the simulated / real time ratio is measured over the last second of frames
SLOW_MOTION_BELOW = 0.95  # the HUD says "slow motion" below this simulated / real time ratio

COMMON_CONTROLS = (
    ("space", "pause / resume"),
    ("r", "reset the particles (after a divergence too)"),
    ("p", "save a screenshot PNG into --out"),
    ("g", "gravity on / off"),
    ("i", "fixed delta with render interpolation / the old all-frame mode"),
    ("h", "hide / show the HUD"),
    ("esc", "quit"),
)


def step_damping(damping: float, direction: int, steps: int = 10) -> float:
    """One key press of the damping (fraction of velocity kept per second): one of ``steps`` steps
    up or down, in [0, 1], landing on the grid k / steps exactly (five presses down from 0.5 give
    exactly 0.0, not 2.8e-17)."""
    return min(1.0, max(0.0, (round(damping * steps) + direction) / steps))


# -- the scene interface ---------------------------------------------------------------------------
@dataclass
class Options:
    """Settings a scene is built from (parsed from the command line by :func:`scenes.cli.parse_args`)."""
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
    default_delta = TICK
    view_center = (0.0, 0.0)
    view_height = 2.0
    background = (0.04, 0.04, 0.07)
    energy_meaningful = True
    explosion_check = True  # particles EXPLODED_VIEWS view sizes away count as a divergence
    #: The world's cap on the ticks of one frame: 12 ticks of 1/240 s keep real time down to 20 frames/s;
    #: a slower frame runs 12 and the world drops (and counts) the rest: slow motion, never a spiral.
    max_ticks_per_frame = 12
    exploded_views = EXPLODED_VIEWS  # see explosion_check; the painter keeps the last frame within it
    reset_requested = False  # set by ``handle`` to have the app reset (clearing a divergence alert)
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
        """Fill the painter from the world; returns the explosion measure (see ``Painter.paint``).
        frame_dt: the simulated time the frame advanced (speeds are distances over it)."""
        return self.painter.paint(self.world.render_field, self.world.count, *self.view.origin,
                                  1.0 / self.view.width, 1.0 / self.view.height, COLOUR_KIND, 0.0,
                                  1.0 / frame_dt, 1.0)

    def draw(self, renderer) -> None:
        raise NotImplementedError

    def resize(self, size) -> None:
        """The window was resized: the view keeps its centre and height and widens or narrows with
        the window, so circles stay round."""
        self.view = View(self.view_center, self.view_height, size)

    def time_scale(self) -> float:
        """Simulated seconds per clock second the scene asks for (1: real time; the springs slow an
        unstable integrator down so its growth can be watched)."""
        return 1.0

    def energy_every_frame(self) -> bool:
        """Whether a window's HUD should update the energy every frame (default every 10th)."""
        return False

    def divergence_alert(self, what: str, tick: int, time_s: float) -> str:
        """The on-screen alert after a divergence: ``what`` was found at ``tick`` (``time_s`` s)."""
        return textwrap.fill(f"SIMULATION DIVERGED at t = {time_s:.3g} s (tick {tick}): {what}", 56) + \
            "\npress r to reset"

    def divergence_message(self, what: str, tick: int, time_s: float) -> str:
        """One line for stderr off screen (the same figures as the alert)."""
        return f"simulation diverged at tick {tick} (t = {time_s:.6g} s): {what}"

    def hud(self, compact: bool = False) -> list:
        """Scene-specific HUD lines; compact: leave out what the widgets show (GGUI window)."""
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
        self.resets = 0  # r presses (and reset buttons) so far
        self.notice: str | None = None  # a passing message on screen (compiling, screenshot saved)
        self._notice_until = 0.0  # perf_counter time the notice goes (inf: until the next frame's work)
        self._compiled = {scene.world.integrator}  # integrators this process has run (compiled)
        self.frame_dt = OFFSCREEN_FRAME_DT  # the clock time of the current frame (s)
        self.sim_dt = OFFSCREEN_FRAME_DT  # the simulated time the current frame advanced (s)
        self.sim_ratio = 1.0  # simulated seconds per real second over the last RATIO_WINDOW_S (HUD, stats)
        self._marks = deque()  # (clock s, world.time s) after each simulated frame, for sim_ratio
        self._clock = 0.0  # off screen the frames' clock (OFFSCREEN_FRAME_DT each), in a window unused
        self.repaint = True  # the world changed since the painter last looked at it
        self.first_frame_s = None
        self.rows = []
        self._stats_file = None
        self.clip = Clip(args.gif) if getattr(args, "gif", None) and args.offscreen else None  # --gif

    # -- controls ----------------------------------------------------------------------------------
    def toggle_interpolation(self) -> None:
        self.world.delta = None if self.world.delta is not None else self.delta

    def reset(self) -> None:
        self.scene.reset()
        self.resets += 1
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

    @property
    def compact(self) -> bool:
        """The HUD has widgets (a GGUI window): its text leaves out what they show."""
        return not self.args.offscreen and self.renderer.name == "ggui"

    def hud_lines(self) -> list:
        """The HUD text. Off screen (PNG frames) it gives the simulated time and the frame, not the
        wall clock, and no key legend; in a GGUI window the widgets show the toggles."""
        w, compact = self.world, self.compact
        delta = f"delta {w.delta * 1e3:.3g} ms" if w.delta is not None else "all-frame mode"
        lines = [] if compact else [self.scene.title]
        if self.args.offscreen:
            lines.append(f"t = {w.time:.3f} s   frame {self.frame}   {self.ticks} ticks/frame")
        else:
            lines.append(f"{self.fps:5.1f} fps   {self.ticks} ticks/frame")
        if not self.args.offscreen or self.sim_ratio < SLOW_MOTION_BELOW:
            lines.append(self.time_line())
        lines += [f"{w.count:,} particles   {delta}", f"integrator {w.integrator}"]
        if not compact:
            lines.append(f"gravity {'on' if w.gravity_enabled else 'off'}, "
                         f"{'interpolated' if w.delta is not None else 'no interpolation'}")
        if self.energy is not None:
            lines.append(f"energy {self.energy['total']:.5g} J (kinetic {self.energy['kinetic']:.4g})")
        lines += self.scene.hud(compact)
        if self.paused:
            lines.append("PAUSED (space)")
        return lines

    def say(self, message: str, seconds: float = 4.0) -> None:
        """Show a notice (yellow, top right) for ``seconds`` (inf: until cleared)."""
        self.notice, self._notice_until = message, time.perf_counter() + seconds

    def dropped_ticks(self) -> int:
        """Ticks the world's cap dropped so far (its ``dropped_time`` in ticks)."""
        delta = self.world.delta or self.delta
        return round(self.world.dropped_time / delta) if delta else 0

    def time_line(self) -> str:
        """The HUD's honest clock: real time, or the slow-motion factor and the ticks dropped."""
        if self.sim_ratio < SLOW_MOTION_BELOW:
            return f"slow motion x{self.sim_ratio:.2f}, {self.dropped_ticks():,} ticks dropped"
        return f"real time (simulated / real x{self.sim_ratio:.2f})"

    def measure_ratio(self, clock: float) -> None:
        """Update ``sim_ratio``: simulated seconds (``world.time``) over clock seconds (wall time in a
        window, the frames' clock off screen) across the frames of the last ``RATIO_WINDOW_S``."""
        marks = self._marks
        marks.append((clock, self.world.time))
        while len(marks) > 2 and clock - marks[1][0] >= RATIO_WINDOW_S:
            marks.popleft()
        if len(marks) >= 2 and clock > marks[0][0]:
            self.sim_ratio = (marks[-1][1] - marks[0][1]) / (clock - marks[0][0])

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
        """The pointer is on a panel drawn last frame (its clicks belong to the widgets)."""
        return not self.args.offscreen and self.renderer.over_panel(pointer)

    def simulate(self, frame_dt: float) -> float:
        start = time.perf_counter()
        try:
            self.scene.before_simulate(frame_dt)
            self.ticks = self.world.simulate(frame_dt)
            self.scene.after_simulate()
        except tq.SimulationDiverged as err:
            self.diverged(f"{err.cause}", err.tick, err.time)
        return (time.perf_counter() - start) * 1e3

    def check_energy(self, saving: bool) -> None:
        """Energy for the HUD and stats: on written frames off screen, every 10th frame in a window
        (an O(N^2) kernel for the charges)."""
        if not self.scene.energy_meaningful or self.alert:
            self.energy = None
            return
        every = self.frame % 10 == 0 or self.energy is None or self.scene.energy_every_frame()
        if not (saving if self.args.offscreen else every):
            return
        self.energy = self.world.energy()
        if not math.isfinite(self.energy["total"]):
            self.diverged("the energy is not finite", self.world.ticks, self.world.tick_time)

    def diverged(self, what: str, tick: int, time_s: float) -> None:
        """Stop simulating and say so: on screen (the scene's alert; the last sane frame stays) and,
        off screen, on stderr."""
        self.alert = self.scene.divergence_alert(what, tick, time_s)
        self.diverged_message = self.scene.divergence_message(what, tick, time_s)

    def frame_path(self, inp: InputState) -> str | None:
        a = self.args
        if "p" in inp.pressed:
            path = os.path.join(a.out, f"{self.scene.name}_screenshot_{self.frame:05d}.png")
            print(f"screenshot: {path}")
            self.say(f"screenshot saved: {os.path.abspath(path)}")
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
            if not a.offscreen and tuple(self.renderer.size) != tuple(self.args.size):
                self.args.size = tuple(self.renderer.size)  # the window was resized
                self.scene.resize(self.args.size)
                self.repaint = True
            pointer = self.scene.view.to_world(inp.pointer)
            self.scene.handle(inp, pointer, self.over_hud(inp.pointer))
            if self.scene.reset_requested:
                self.scene.reset_requested = False
                self.reset()
            now = time.perf_counter()
            wall_dt, last = now - last, now
            # the first window frame follows the start-up (compiling), not a frame of the scene
            frame_dt = OFFSCREEN_FRAME_DT if a.offscreen or self.frame == 0 else max(wall_dt, 1e-4)
            frame_dt *= self.scene.time_scale()
            if self.world.delta is None:
                frame_dt = min(frame_dt, MAX_FRAME_DT)
            self.frame_dt = frame_dt
            sim_ms = 0.0
            path = self.frame_path(inp)
            self._clock += OFFSCREEN_FRAME_DT
            if self.notice is not None and time.perf_counter() > self._notice_until:
                self.notice = None
            fresh = self.world.integrator not in self._compiled and not a.offscreen
            if fresh and self._notice_until != math.inf and not self.paused and self.alert is None:
                # the first tick of an integrator compiles its kernels (seconds): say so first
                self.say(f"compiling {self.world.integrator} (first use, a few seconds) ...", math.inf)
            elif not self.paused and self.alert is None:
                self._compiled.add(self.world.integrator)
                if self._notice_until == math.inf:
                    self._notice_until = 0.0  # the compile notice goes after this frame's work
                before = self.world.time
                sim_ms = self.simulate(frame_dt)
                self.sim_dt = self.world.time - before if self.world.time > before else frame_dt
                self.measure_ratio(self._clock if a.offscreen else now)
                self.check_energy(path is not None)
                self.repaint = True
            else:
                self._marks.clear()  # paused time is neither simulated nor slow motion
            self.paint()
            draw_start = time.perf_counter()
            if path is not None or not a.offscreen:
                self.draw(path)
            draw_ms = (time.perf_counter() - draw_start) * 1e3
            if path is not None and self.clip is not None:
                self.clip.offer(path, self.world.time)  # the time the HUD shows on this frame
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
        limit = self.scene.exploded_views if self.scene.explosion_check else math.inf
        self.scene.painter.limit = limit  # beyond it the painter keeps the last frame on screen
        extent = self.scene.paint(self.sim_dt)
        if extent > limit and self.alert is None:
            self.diverged(f"particles are {extent:.3g} view sizes from the view (exploding)", self.world.ticks,
                          self.world.tick_time)

    def draw(self, path: str | None) -> None:
        r = self.renderer
        r.begin(self.scene.background)
        self.scene.draw(r)  # after a divergence: the last frame the painter kept
        if self.show_hud or self.alert or self.notice:
            r.hud(self.hud_lines() if self.show_hud else [], self.alert,
                  self.common_widgets if self.show_hud else None, notice=self.notice, title=self.scene.title)
        r.end(path)

    def record(self, path, sim_ms, draw_ms, wall_dt) -> None:
        w = self.world
        e = (self.energy or {}) if (path or not self.args.offscreen) else {}
        row = {"frame": self.frame, "time": round(w.time, 9), "tick_time": round(w.tick_time, 9),
               "ticks": self.ticks if not self.paused else 0, "total_ticks": w.ticks, "count": w.count,
               "kinetic": e.get("kinetic", ""), "potential": e.get("potential", ""), "energy": e.get("total", ""),
               "dropped_time": round(w.dropped_time, 9), "sim_ratio": round(self.sim_ratio, 4),
               "sim_ms": round(sim_ms, 3), "draw_ms": round(draw_ms, 3), "wall_ms": round(wall_dt * 1e3, 3),
               "gravity": int(w.gravity_enabled), "interpolated": int(w.delta is not None),
               "paused": int(self.paused), "diverged": int(self.alert is not None),
               "hud": int(self.show_hud), "resets": self.resets, "notice": self.notice or "",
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
                "dropped_time": self.world.dropped_time,
                "sim_ratio": self.world.time / self._clock if self.args.offscreen and self._clock else None,
                "fps": (1e3 * len(walls) / sum(walls)) if walls and sum(walls) > 0 else None,
                "sim_ms_mean": float(np.mean([r["sim_ms"] for r in self.rows])) if self.rows else None,
                "draw_ms_mean": float(np.mean([r["draw_ms"] for r in self.rows if r["image"]] or [0.0]))}


def write_outputs(app: App) -> dict:
    """Off screen: the stats CSV and the summary JSON next to the frames; returns the summary."""
    out, name = app.args.out, app.scene.name
    with open(os.path.join(out, f"{name}_stats.csv"), "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(app.rows[0]))
        writer.writeheader()
        writer.writerows(app.rows)
    summary = app.summary()
    if app.clip is not None:
        summary["gif"] = app.clip.save()
    with open(os.path.join(out, f"{name}_summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    return summary

