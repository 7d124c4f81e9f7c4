"""The frame loop the scenes share: :class:`App` (input, common controls, simulate, energy, paint,
draw, HUD, export, stats) and :func:`write_outputs` (the off-screen stats CSV, summary JSON and,
with ``--gif``, the clip). The scene interface (:class:`~scenes.scene.Scene`, the
:class:`~scenes.scene.Options` it is built from) is ``scenes.scene``'s; this module's public names
include ``Options``, since a caller of the loop builds one.

Imports go down only: ``scenes.input``, ``scenes.clip``, ``scenes.panel``, ``scenes.pacing`` and
``scenes.scene`` below, ``scenes.cli`` above.
"""
import csv
import json
import math
import os
import sys
import time

import numpy as np

import taichi_quantum as tq

from .clip import Clip
from .input import InputState, ScriptedInput
from .pacing import FramePacer, Recent, age_text, finite
from .panel import FOLD_BELOW, free_area
from .scene import Options, Scene

__all__ = ["App", "COMMON_CONTROLS", "MAX_FRAME_DT", "OFFSCREEN_FRAME_DT", "Options", "SLOW_MOTION_BELOW",
           "write_outputs"]

_STARTED = time.perf_counter()  # start-to-first-frame is measured from the import of the scenes' app

OFFSCREEN_FRAME_DT = 1 / 60  # off screen every frame advances the clock by this much (deterministic)
#: In the all-frame mode (``i``, one tick of the whole frame) a window frame that took longer (a
#: stall) is simulated as this long; with a fixed delta the world's tick cap bounds a frame's work
#: and counts what it drops in ``world.dropped_time``.
MAX_FRAME_DT = 0.25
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


# -- the frame loop --------------------------------------------------------------------------------
class App:
    """The frame loop: input, common controls, simulate, energy, paint, draw, HUD, export, stats."""

    def __init__(self, scene: Scene, renderer, args, script: ScriptedInput | None):
        self.scene, self.renderer, self.args, self.script = scene, renderer, args, script
        self.world = scene.world
        self.delta = scene.world.delta
        self.cap = scene.world.max_ticks_per_frame  # the scene's own cap; a window frame may run fewer
        self.paused = False
        self.show_hud = not args.no_hud
        self.alert: str | None = None  # the divergence message shown on screen
        self.diverged_message = ""
        self.fps = 0.0  # frames drawn per second, the last second
        self.ticks = 0
        self.frame = 0
        self.resets = 0  # r presses (and reset buttons) so far
        self.notice: str | None = None  # a passing message on screen (compiling, screenshot saved)
        self._notice_until = 0.0  # perf_counter time the notice goes (inf: until the next frame's work)
        self._compiled = {scene.world.integrator}  # integrators this process has run (compiled)
        self.sim_dt = OFFSCREEN_FRAME_DT  # the simulated time the current frame advanced (s)
        self.sim_ratio = 1.0  # simulated seconds per clock second over the last second (HUD, stats)
        self.recent = Recent()
        self._all_frame = self.world.delta is None  # the mode the recent figures were measured in
        self.pacer = FramePacer(self.cap)
        self.meter = scene.energy_meter()
        self._clock = 0.0  # off screen the frames' clock (OFFSCREEN_FRAME_DT each), in a window unused
        self._layout = None  # the (window size, HUD rectangle) the scene's view was fitted to
        self.repaint = True  # the world changed since the painter last looked at it
        self.first_frame_s = None
        self.hud_text: list = []  # the HUD's lines as last drawn (stats)
        self.energy_ms = 0.0  # what the energy meter took this frame
        self.cpu_dt = 0.0  # the process's CPU time over the last frame (s)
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
        self.meter.forget()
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
        fixed = ui.checkbox("fixed delta + interpolation (i)", self.world.delta is not None, short="fixed delta (i)")
        if fixed != (self.world.delta is not None):
            self.toggle_interpolation()
        if ui.button("resume (space)" if self.paused else "pause (space)", rare=True):
            self.paused = not self.paused
        if ui.button("reset (r)", rare=True):
            self.reset()
        self.scene.widgets(ui)

    @property
    def compact(self) -> bool:
        """The HUD has widgets (a GGUI window): its text leaves out what they show."""
        window = getattr(self.renderer, "window", None)  # the software renderer shows its image in one
        return not self.args.offscreen and "ggui" in (self.renderer.name, getattr(window, "name", None))

    @property
    def running(self) -> bool:
        """The world is simulated this frame (not paused, not stopped by a divergence)."""
        return not self.paused and self.alert is None

    @property
    def small(self) -> bool:
        """A small window or image: the HUD's lines short, its rarely read ones left out."""
        w, h = self.renderer.size
        return w < FOLD_BELOW[0] or h < FOLD_BELOW[1]

    def hud_lines(self) -> list:
        """The HUD text, every figure of this frame: paused, the time stands and no tick runs;
        stopped by a divergence, so does everything that follows the simulation. Off screen (PNG
        frames) it gives the simulated time and the frame, not the wall clock, and no key legend; in
        a GGUI window the widgets show the toggles. Small windows get the short lines."""
        w, compact, off, small = self.world, self.compact, self.args.offscreen, self.small
        state = "paused" if self.paused else "stopped" if self.alert else \
            f"{self.ticks} ticks" + ("" if small else "/frame")
        lines = [] if compact else [self.scene.title]
        lines.append(f"t = {w.time:.3f} s, frame {self.frame}" if off else f"{self.fps:.1f} frames/s, {state}")
        if off:
            lines.append(state)
        if not off or self.sim_ratio < SLOW_MOTION_BELOW or not self.running:
            lines += self.time_lines()
        delta = f"delta {w.delta * 1e3:.3g} ms" if w.delta is not None else "all-frame mode"
        lines.append(f"{w.count:,} particles" if small else f"{w.count:,} particles, {delta}")
        if not small:
            lines.append(f"integrator {w.integrator}")
        if not compact and not small:
            lines.append(f"gravity {'on' if w.gravity_enabled else 'off'}, "
                         f"{'interpolated' if w.delta is not None else 'step = frame'}")
        lines += self.energy_lines()
        lines += self.scene.hud(compact, self.running, small)
        if self.paused:
            lines.append("PAUSED (space)")
        return lines

    def energy_lines(self) -> list:
        m, small = self.meter, self.small
        if not self.scene.energy_meaningful or self.alert:
            return []
        if m.value is None:
            done = getattr(m, "progress", None)
            return [] if self.args.offscreen else [f"energy: measuring ({done:.0%} of the pairs)" if done is not None
                                                   else "energy: measuring ..."]
        e, age = m.value, age_text(m, time.perf_counter(), self.args.offscreen)
        if small:
            return [f"energy {e['total']:.4g} J, {age}"]
        return [f"energy {e['total']:.5g} J ({age})", f"  kinetic {e['kinetic']:.4g} J"]

    def say(self, message: str, seconds: float = 4.0) -> None:
        """Show a notice (yellow, top right) for ``seconds`` (inf: until cleared)."""
        self.notice, self._notice_until = message, time.perf_counter() + seconds

    def dropped_rate(self) -> float:
        """Ticks dropped per second of the clock, over the last second."""
        delta = self.world.delta or self.delta
        return self.recent.dropped_per_s / delta if delta else 0.0

    def time_lines(self) -> list:
        """The HUD's honest clock: paused, stopped, real time, or the slow-motion factor with the
        ticks dropped per second lately and what drops them (the scene's tick cap, or the wall-time
        budget of a window frame)."""
        small = self.small
        if self.paused:
            return ["paused: no time passes"]
        if self.alert:
            return ["stopped: diverged" if small else "stopped: the simulation diverged"]
        if self.sim_ratio >= SLOW_MOTION_BELOW:  # (two lines in a window, like slow motion: the panel keeps its size)
            if small:
                return [f"real time x{self.sim_ratio:.2f}"]
            return [f"real time (simulated / real x{self.sim_ratio:.2f})"] + \
                ([] if self.args.offscreen else ["no tick dropped lately"])
        lines = [f"slow motion x{self.sim_ratio:.2f}" if small else f"slow motion x{self.sim_ratio:.2f} (simulated / real)"]
        rate = self.dropped_rate()
        if rate > 0:
            tick, cap = self.pacer.tick_s, self.world.max_ticks_per_frame
            budget = not self.args.offscreen and cap < self.cap and tick
            why = f"budget: {cap} ticks a frame" if budget else f"cap {cap}/frame"  # (one row of the panel)
            lines.append(f"{rate:,.0f} ticks/s dropped" + ("" if small else f" ({why})"))
            if budget and tick > self.pacer.budget_s:  # one tick is more than a frame may take
                lines.append(f"a tick takes {tick:.1f} s: input is read once a tick" if not small else
                             f"a tick: {tick:.1f} s")
        return lines

    # -- one frame ---------------------------------------------------------------------------------
    def read_input(self) -> InputState:
        live = InputState() if self.args.offscreen else self.renderer.poll()
        if self.script is None:
            return live
        scripted = self.script.poll(self.frame)
        if not self.script.script.get("pointer"):
            scripted.pointer = live.pointer
        elif self.script.space == "content":  # a scene's own script: fractions of its content rectangle
            scripted.pointer = tuple(self.scene.view.to_screen(self.scene.content_point(scripted.pointer)))
        return InputState(scripted.pointer, scripted.held | live.held, live.pressed + scripted.pressed)

    def over_hud(self, pointer) -> bool:
        """The pointer is on a panel drawn last frame (its clicks belong to the widgets)."""
        return not self.args.offscreen and self.renderer.over_panel(pointer)

    def fit_view(self) -> None:
        """Fit the scene's view to the window beside the HUD, whenever the window's size or the
        HUD's place changed (a resize, a move let go, a collapse, h); not while the panel is dragged."""
        if self.renderer.dragging:
            return
        size = tuple(self.renderer.size)
        rect = tuple(self.renderer.hud_rect()) if self.show_hud else None
        if (size, rect) != self._layout:
            self._layout = (size, rect)
            self.args.size = size
            # GGUI's own 3-D scene centres its camera in the window: the picking camera must too
            centred = self.scene.dim == 3 and getattr(self.renderer, "centred_3d", False)
            self.scene.fit(size, None if centred else free_area(size, rect, self.scene.aspect))
            self.repaint = True

    def simulate(self, frame_dt: float) -> float:
        start = time.perf_counter()
        try:
            self.scene.before_simulate(frame_dt)
            self.ticks = self.world.simulate(frame_dt)
            self.scene.after_simulate()
        except tq.SimulationDiverged as err:
            self.diverged(f"{err.cause}", err.tick, err.time)
        return time.perf_counter() - start

    def measure_energy(self, saving: bool) -> None:
        """The HUD's energy, when its meter says so (see :class:`~scenes.pacing.EnergyMeter`)."""
        self.energy_ms = 0.0
        if not self.scene.energy_meaningful or self.alert or (self.paused and self.meter.value is not None):
            return
        self.meter.every_frame = self.scene.energy_every_frame()
        start = time.perf_counter()
        fresh = self.meter.update(self.world, saving, self.args.offscreen)
        self.energy_ms = (time.perf_counter() - start) * 1e3
        if fresh and not finite(self.meter.value):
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
            return path
        if a.offscreen and self.frame % a.every == 0:
            return os.path.join(a.out, f"{self.scene.name}_{self.frame:05d}.png")
        return None

    def run(self) -> int:
        """Run until esc, a closed window or ``--frames``; returns the exit status."""
        a = self.args
        os.makedirs(a.out, exist_ok=True)
        last, last_cpu = time.perf_counter(), time.process_time()
        while a.frames is None or self.frame < a.frames:
            start = time.perf_counter()
            if not a.offscreen and not self.renderer.running:
                break
            inp = self.read_input()
            if not self.common_keys(inp):
                break
            self.fit_view()
            pointer = self.scene.view.to_world(inp.pointer)
            self.scene.handle(inp, pointer, self.over_hud(inp.pointer))
            if self.scene.reset_requested:
                self.scene.reset_requested = False
                self.reset()
            now, cpu = time.perf_counter(), time.process_time()
            wall_dt, last = now - last, now
            self.cpu_dt, last_cpu = cpu - last_cpu, cpu  # the CPU time of all the process's threads
            # the first window frame follows the start-up (compiling), not a frame of the scene
            frame_dt = OFFSCREEN_FRAME_DT if a.offscreen or self.frame == 0 else max(wall_dt, 1e-4)
            frame_dt *= self.scene.time_scale()
            if self.world.delta is None:
                frame_dt = min(frame_dt, MAX_FRAME_DT)
            sim_s, warm = 0.0, self.frame > 0
            path = self.frame_path(inp)
            self._clock += OFFSCREEN_FRAME_DT
            clock = self._clock if a.offscreen else now
            if self.notice is not None and time.perf_counter() > self._notice_until:
                self.notice = None
            fresh = self.world.integrator not in self._compiled and not a.offscreen
            self.ticks = 0
            if fresh and self._notice_until != math.inf and self.running:
                # the first tick of an integrator compiles its kernels (seconds): say so first
                self.say(f"compiling {self.world.integrator} (first use, a few seconds) ...", math.inf)
            elif self.running:
                warm = warm and not fresh
                self._compiled.add(self.world.integrator)
                if self._notice_until == math.inf:
                    self._notice_until = 0.0  # the compile notice goes after this frame's work
                if self.frame == 0 and not a.offscreen:
                    self.renderer.splash(self.scene.title, [
                        f"compiling the {self.world.integrator} tick and the drawing kernels ...",
                        "(a cold start takes seconds; later runs load them from Taichi's cache)"])
                if not a.offscreen:
                    # the wall-time bound, less the energy measurement this frame is expected to take
                    self.world.max_ticks_per_frame = self.pacer.allowed(self.meter.expected_s())
                if (self.world.delta is None) != self._all_frame:  # i, or a scene's restore (springs' u)
                    self._all_frame = not self._all_frame
                    self.recent.restart()  # the other mode's slow motion and dropped ticks are not this one's
                before = self.world.time
                sim_s = self.simulate(frame_dt)
                self.sim_dt = self.world.time - before if self.world.time > before else frame_dt
                self.recent.simulated(clock, self.world.time, self.world.dropped_time)
                self.repaint = True
            else:
                self.recent.restart()  # paused time is neither simulated nor slow motion
            if self.running and self.recent.ratio is not None:
                self.sim_ratio = self.recent.ratio
            self.measure_energy(path is not None)
            self.paint()
            draw_start = time.perf_counter()
            if path is not None or not a.offscreen:
                self.draw(path)
            draw_ms = (time.perf_counter() - draw_start) * 1e3
            if "p" in inp.pressed:  # after the frame was saved: the screenshot shows what was on screen
                self.say(f"screenshot saved: {os.path.abspath(path)}")
            if path is not None and self.clip is not None:
                self.clip.offer(path, self.world.time)  # the time the HUD shows on this frame
            if path is not None and self.first_frame_s is None:
                self.first_frame_s = time.perf_counter() - _STARTED
            self.recent.frame(clock)
            self.fps = self.recent.fps
            if warm and not a.offscreen:
                self.pacer.record(self.ticks, sim_s, time.perf_counter() - start, self.energy_ms / 1e3)
            self.record(path, sim_s * 1e3, draw_ms, wall_dt)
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
        self.hud_text = self.hud_lines() if self.show_hud else []
        if self.show_hud or self.alert or self.notice:
            r.hud(self.hud_text, self.alert, self.common_widgets if self.show_hud else None, notice=self.notice,
                  title=self.scene.title)
        r.end(path)

    def record(self, path, sim_ms, draw_ms, wall_dt) -> None:
        w, m = self.world, self.meter
        e = m.value or {}
        row = {"frame": self.frame, "time": round(w.time, 9), "tick_time": round(w.tick_time, 9),
               "ticks": self.ticks, "total_ticks": w.ticks, "count": w.count,
               "kinetic": e.get("kinetic", ""), "potential": e.get("potential", ""), "energy": e.get("total", ""),
               "energy_t": round(m.at, 9) if m.at is not None else "",
               "dropped_time": round(w.dropped_time, 9), "dropped_per_s": round(self.dropped_rate(), 3),
               "sim_ratio": round(self.sim_ratio, 4), "tick_cap": w.max_ticks_per_frame,
               "sim_ms": round(sim_ms, 3), "energy_ms": round(self.energy_ms, 3), "draw_ms": round(draw_ms, 3),
               "wall_ms": round(wall_dt * 1e3, 3), "cpu_ms": round(self.cpu_dt * 1e3, 3),
               "fps": round(self.fps, 3), "gravity": int(w.gravity_enabled), "interpolated": int(w.delta is not None),
               "paused": int(self.paused), "diverged": int(self.alert is not None),
               "hud": int(self.show_hud), "resets": self.resets, "notice": self.notice or "",
               "image": os.path.basename(path) if path else ""}
        row.update(self.scene.view.figures())
        fit = getattr(self.renderer, "fit", {})
        row.update({key: fit.get(key, "") for key in ("panel_x", "panel_y", "panel_w", "panel_h", "collapsed",
                                                       "text_over", "label_over", "message_over", "folded")})
        row["hud_text"] = " | ".join(self.hud_text)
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
                "wall_ms_median": float(np.median(walls)) if walls else None,
                "wall_ms_max": float(np.max(walls)) if walls else None,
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
