"""The ``implicit`` workload: implicit Euler's cost per tick against stiffness and size.

* Hanging sheets (``builders.hanging_sheet``: structural and shear springs, top row fixed, random
  initial velocities, dt = 1/60 s, f64, the solver's default tolerance 1e-6): 32x32, 64x64 and
  128x128 particles at k/m = 1e4 and 1e8; ms per tick through ``run()``, CG iterations of the last
  tick, and whether every tick converged.
* The studies' bank of 256 independent oscillators (fixed springs only): implicit_euler against rk4,
  µs per tick through ``run()``.
* The springs scene's world (``workloads.springs_scene_world``, f32, 1/240 s ticks) with
  implicit_euler at 300, 26,000 and 100,000 N/m (the default, a middle value and the keys' cap):
  ms per tick; real time needs four ticks per 1/60 s frame.
"""
from __future__ import annotations

import time
import warnings

import numpy as np

import taichi_quantum as tq
from taichi_quantum.builders import hanging_sheet, oscillator_bank
from taichi_quantum.errors import ConvergenceWarning

from .harness import Result
from .workloads import springs_scene_world

SHEETS = (32, 64, 128)
SCENE_STIFFNESS = (300.0, 26_000.0, 100_000.0)
SCENE_TICK = 1 / 240
STIFFNESS = (1e4, 1e8)
SHEET_DT = 1 / 60
BANK = 256


def _sheet_row(side: int, k: float, ticks: int, repeats: int) -> Result:
    with hanging_sheet(side, k, check_every=0) as world:
        start = time.perf_counter()
        world.run(1, SHEET_DT)  # compiles, and the first tick's solve
        compile_s = time.perf_counter() - start
        failures = world.solver.failures
        times = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)  # counted below, not printed
            for _ in range(repeats):
                start = time.perf_counter()
                world.run(ticks, SHEET_DT)
                times.append((time.perf_counter() - start) / ticks * 1e3)
        times = np.array(times)
        converged = world.solver.failures == failures
        return Result("implicit", "engine", "implicit_euler", f"sheet {side}x{side}, k/m={k:.0e}", "ms/tick",
                      float(np.median(times)), float(times.min()), float(times.max()), repeats, compile_s,
                      extra={"kind": "sheet", "side": side, "k_per_m": k, "iterations": world.solver.iterations,
                             "converged": converged, "failures": world.solver.failures - failures})


def _bank_row(integrator: str, ticks: int, repeats: int) -> Result:
    w = np.linspace(1.0, 10.0, BANK)
    world, _ = oscillator_bank(w, integrator=integrator, check_every=0)
    with world:
        world.run(1, 1e-2)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            world.run(ticks, 1e-2)
            times.append((time.perf_counter() - start) / ticks * 1e6)
        times = np.array(times)
        return Result("implicit", "engine", integrator, f"bank {BANK}", "µs/tick", float(np.median(times)),
                      float(times.min()), float(times.max()), repeats, extra={"kind": "bank"})


def _scene_rows(repeats: int) -> list[Result]:
    rows = []
    with springs_scene_world() as world:
        world.integrator = "implicit_euler"
        for k in SCENE_STIFFNESS:
            world.generators[0].stiffness = k
            world.run(40, SCENE_TICK)
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                world.run(40, SCENE_TICK)
                times.append((time.perf_counter() - start) / 40 * 1e3)
            times = np.array(times)
            rows.append(Result("implicit", "engine", "implicit_euler", f"springs scene, {k:,.0f} N/m", "ms/tick",
                               float(np.median(times)), float(times.min()), float(times.max()), repeats,
                               extra={"kind": "scene", "stiffness": k, "iterations": world.solver.iterations,
                                      "real_time": bool(np.median(times) * 4 <= 1e3 / 60)}))
    return rows


def bench_implicit(repeats: int = 3, sheets=SHEETS) -> list[Result]:
    """The scene rows (f32), the sheet rows (f64) and the bank rows; re-initialises Taichi (the caller
    restores its own runtime afterwards)."""
    tq.init(arch="cpu", precision="f32")
    rows = _scene_rows(repeats)
    tq.init(arch="cpu", precision="f64")
    for side in sheets:
        for k in STIFFNESS:
            rows.append(_sheet_row(side, k, ticks=max(1, 4096 // (side * side) * 4), repeats=repeats))
    rows += [_bank_row(name, ticks=1000, repeats=repeats) for name in ("implicit_euler", "rk4")]
    return rows


if __name__ == "__main__":
    for row in bench_implicit():
        print(f"{row.integrator:15s} {row.size:28s} {row.value:10.3f} {row.unit} {row.extra}")
