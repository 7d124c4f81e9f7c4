"""Soak test (a benchmark-style script, not a unit test): ``python -m scenes.soak``.

Runs each scene's physics headless -- the scene classes of ``scenes/`` with their default set-up
(fountain: 100,000 particles, drag, gravity and respawn; charges: pairwise magnetism, the pointer
charge and damping, walls; springs: the grid with pinned particles and the mouse spring) and their
default scripted input replayed in a loop, but no drawing -- for ``--ticks`` ticks (default 10^6)
and reports, per scene: ticks per second, the resident memory (RSS) after warm-up and at the end
(their difference is the growth), and whether the state stayed finite (the engine's divergence
checks run every ``check_every`` ticks, and the whole state is checked on the host at every report
and at the end). Exit status 0 when every scene stayed finite, 1 when one diverged, 2 for bad flags.

Progress: a ``rich`` bar per scene (ticks, ticks per second, RSS, finite) on a terminal; otherwise
(a log, CI, a pipe) one plain line every ``--report-every`` seconds. The table and the ``--json``
lines are plain prints either way, so a pipe can parse them.
"""
from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeRemainingColumn

import taichi_quantum as tq
from taichi_quantum.cli import OneLineParser, positive_int
from taichi_quantum.runtime import ARCHS, PRECISIONS

from .app import OFFSCREEN_FRAME_DT, Options
from .catalog import SCENES
from .input import ScriptedInput

WARMUP_FRAMES = 30  # compiles every kernel before the clock and the memory baseline start
BAR_EVERY_S = 0.25  # a terminal's bar is redrawn this often (the host finite check stays at --report-every)


def rss_mib() -> float:
    """Resident set size of this process now, MiB (Linux /proc; peak RSS elsewhere)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


class LineProgress:
    """Progress as plain lines (not a terminal): one per ``update``, which comes every ``every`` s."""

    def __init__(self, every: float, log=print):
        self.every, self.log = every, log

    def start(self, name: str, ticks: int) -> None:
        self.name = name

    def update(self, done: int, ticks_per_s: float, rss: float, finite: bool) -> None:
        self.log(f"  {self.name}: {done:,} ticks, {ticks_per_s:,.0f} ticks/s, RSS {rss:.1f} MiB, "
                 f"{'finite' if finite else 'NOT FINITE'}", flush=True)

    def stop(self, done: int, ticks_per_s: float, rss: float, finite: bool) -> None:
        pass  # the table follows


class BarProgress:
    """Progress as a ``rich`` bar on a terminal, redrawn every ``BAR_EVERY_S``; it stays on screen."""

    every = BAR_EVERY_S

    def __init__(self, console: Console):
        self.console = console

    def start(self, name: str, ticks: int) -> None:
        self.bar = Progress(TextColumn("  {task.description:<8}"), BarColumn(bar_width=12), TaskProgressColumn(),
                            TextColumn("{task.fields[rate]} ticks/s  RSS {task.fields[rss]}  {task.fields[finite]}"),
                            TimeRemainingColumn(), console=self.console)  # fits 80 columns
        self.task = self.bar.add_task(name, total=ticks, rate="-", rss="-", finite="warming up")
        self.bar.start()

    def update(self, done: int, ticks_per_s: float, rss: float, finite: bool) -> None:
        self.bar.update(self.task, completed=done, rate=f"{ticks_per_s:,.0f}", rss=f"{rss:.0f} MiB",
                        finite="finite" if finite else "NOT FINITE")

    def stop(self, done: int, ticks_per_s: float, rss: float, finite: bool) -> None:
        self.update(done, ticks_per_s, rss, finite)  # the bar stays on screen with the final figures
        self.bar.stop()


def make_progress(report_every: float, console: Console | None = None):
    """A bar where stdout is a terminal (``rich`` decides), plain lines elsewhere."""
    console = console or Console()
    return BarProgress(console) if console.is_terminal else LineProgress(report_every)


def soak_scene(name: str, ticks: int, particles: int | None, integrator: str | None, report_every: float,
               progress=None) -> dict:
    """Run one scene's physics for at least ``ticks`` ticks; returns the measured figures. The state
    is checked on the host every ``report_every`` s; ``progress`` (default: plain lines then) is
    updated every ``progress.every`` s."""
    progress = progress or LineProgress(report_every)
    scene_cls = SCENES[name]
    options = Options(particles=particles or scene_cls.default_particles,
                          integrator=integrator or scene_cls.default_integrator, delta=scene_cls.default_delta)
    scene = scene_cls(options)
    script = ScriptedInput(scene_cls.script)
    period = 1 + max([f for f, *_ in scene_cls.script.get("pointer", [])] +
                     [f for *_, f in scene_cls.script.get("hold", [])] +
                     [f for f, _ in scene_cls.script.get("keys", [])] + [0])
    world = scene.world
    result = {"scene": name, "particles": world.count, "integrator": world.integrator, "delta": world.delta,
              "precision": tq.runtime.RUNTIME.precision, "arch": tq.runtime.RUNTIME.arch, "finite": True,
              "diverged": None}
    frame = 0

    def one_frame():
        nonlocal frame
        inp = script.poll(frame % period)  # the scene's default input, replayed in a loop
        scene.handle(inp, scene.content_point(inp.pointer), False)  # the default script: content fractions
        scene.before_simulate(OFFSCREEN_FRAME_DT)
        world.simulate(OFFSCREEN_FRAME_DT)
        scene.after_simulate()
        frame += 1

    def finite() -> bool:
        return bool(np.all(np.isfinite(world.positions())) and np.all(np.isfinite(world.velocities())))

    start_ticks, rss_start, t0 = world.ticks, None, time.perf_counter()
    progress.start(name, ticks)
    try:
        for _ in range(WARMUP_FRAMES):
            one_frame()
        start_ticks, rss_start = world.ticks, rss_mib()
        t0 = checked = shown = time.perf_counter()
        while world.ticks - start_ticks < ticks and result["finite"]:
            one_frame()
            now = time.perf_counter()
            if now - checked >= report_every:
                checked = now
                result["finite"] = finite()
            if now - shown >= progress.every:
                shown = now
                done = world.ticks - start_ticks
                progress.update(done, done / (now - t0), rss_mib(), result["finite"])
        result["finite"] = result["finite"] and finite()
    except tq.SimulationDiverged as err:
        result.update(finite=False, diverged=str(err))
    finally:
        elapsed = time.perf_counter() - t0
        done = world.ticks - start_ticks
        progress.stop(done, done / elapsed if elapsed else 0.0, rss_mib(), result["finite"])
        result.update(ticks=world.ticks - start_ticks, frames=frame, seconds=round(elapsed, 3),
                      simulated_s=round(world.tick_time, 3), rss_start_mib=None if rss_start is None else round(rss_start, 1),
                      rss_end_mib=round(rss_mib(), 1))
        scene.close()
    result["ticks_per_s"] = round(result["ticks"] / result["seconds"], 1) if result["seconds"] else 0.0
    result["rss_growth_mib"] = (round(result["rss_end_mib"] - result["rss_start_mib"], 1)
                                if result["rss_start_mib"] is not None else None)
    return result


def table(results: list) -> str:
    rows = ["| scene | particles | integrator | ticks | ticks/s | RSS start (MiB) | RSS end (MiB) | growth (MiB) | finite |",
            "|---|---:|---|---:|---:|---:|---:|---:|---|"]
    for r in results:
        rows.append(f"| {r['scene']} | {r['particles']:,} | {r['integrator']} | {r['ticks']:,} | {r['ticks_per_s']:,.0f} "
                    f"| {r['rss_start_mib']} | {r['rss_end_mib']} | {r['rss_growth_mib']} | "
                    f"{'yes' if r['finite'] else 'NO: ' + (r['diverged'] or 'non-finite state')} |")
    return "\n".join(rows)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m scenes.soak", description=__doc__.split("\n\n")[0],
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", choices=(*SCENES, "all"), default="all", help="which scene to soak (default all)")
    p.add_argument("--ticks", type=positive_int, default=1_000_000, metavar="N",
                   help="ticks per scene after warm-up (default 1,000,000)")
    p.add_argument("--particles", type=positive_int, default=None, metavar="N",
                   help="override the scenes' default particle counts")
    p.add_argument("--integrator", choices=list(tq.INTEGRATORS), default=None,
                   help="override the scenes' default integrators")
    p.add_argument("--arch", choices=list(ARCHS), default="cpu", help="Taichi backend (default cpu)")
    p.add_argument("--precision", choices=list(PRECISIONS), default="f32", help="real type (default f32, as the scenes)")
    p.add_argument("--threads", type=positive_int, default=None, metavar="N", help="CPU threads (default: all)")
    p.add_argument("--report-every", type=float, default=30.0, metavar="S",
                   help="check the state on the host (and, off a terminal, print a progress line) every S seconds")
    p.add_argument("--json", action="store_true", help="also print one JSON line per scene")
    return p


def main(argv=None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    if not (math.isfinite(args.report_every) and args.report_every > 0):
        p.error(f"argument --report-every: must be a positive number of seconds, got {args.report_every}")
    tq.init(arch=args.arch, precision=args.precision, threads=args.threads)
    results = []
    progress = make_progress(args.report_every)
    for name in SCENES if args.scene == "all" else (args.scene,):
        print(f"soak: {name} for {args.ticks:,} ticks ...", flush=True)
        results.append(soak_scene(name, args.ticks, args.particles, args.integrator, args.report_every, progress))
        if args.json:
            print(json.dumps(results[-1]), flush=True)
    print(table(results))
    return 0 if all(r["finite"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
