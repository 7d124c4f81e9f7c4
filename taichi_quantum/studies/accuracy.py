"""Error against run time (work-precision) and the fitted convergence orders.

For each problem one world is built (its kernels compile once per integrator) and reused: for each
integrator and step count ``n`` the particles are respawned in the initial state and advanced by one
``world.run(n, end_time / n)`` (on the CPU a small world runs it in one kernel launch, a large one
launches once per tick); the global error is the largest position error over the ensemble at the
end time. The wall time is the median over ``repeats`` runs (one run when it is longer than
``single_run_seconds``), after a warm-up tick that compiles the integrator's kernels. A sweep
stops refining at the rounding floor or after a run longer than its size's ``max_run_seconds``.
"""
from __future__ import annotations

import math
import time

import numpy as np
import taichi as ti

from taichi_quantum.integrators import REGISTRY

#: Errors used to fit the order: above the rounding floor (n steps add ~n eps each) and small enough
#: to be in the asymptotic range.
FIT_WINDOW = {"f64": (1e-11, 0.2), "f32": (1e-4, 0.2)}
#: The fit uses at most this many points: the smallest steps in the window.
FIT_POINTS = 4
#: A sweep stops refining once the error is below this for two step counts in a row (rounding only).
FLOOR = {"f64": 1e-12, "f32": 1e-6}


def theory_order(integrator: str) -> int:
    return REGISTRY[integrator].order


def evals_per_tick(name: str, velocity_dependent: bool) -> int:
    """Force evaluations per tick, as the integrator's class counts them (``evals_per_tick``: its
    ``force_evals``, more for a scheme that iterates for the velocity under a velocity-dependent force)."""
    return REGISTRY[name].evals_per_tick(velocity_dependent)


def _error(world, exact: np.ndarray) -> float:
    x = world.positions()
    if not np.all(np.isfinite(x)):
        return math.inf
    return float(np.max(np.linalg.norm(x - exact, axis=1)))


def _timed_run(world, problem, dt: float, steps: int) -> float:
    """Wall time (s) of one ``run(steps, dt)`` from the initial state (until its kernels finish)."""
    world.respawn(problem.ids, problem.x0, problem.v0)
    ti.sync()
    start = time.perf_counter()
    world.run(steps, dt)
    ti.sync()
    return time.perf_counter() - start


def _timed_tick_loop(world, problem, dt: float, steps: int) -> float:
    """Wall time (s) of ``steps`` calls of ``tick(dt)`` from the initial state (the old way)."""
    world.respawn(problem.ids, problem.x0, problem.v0)
    ti.sync()
    start = time.perf_counter()
    for _ in range(steps):
        world.tick(dt)
    ti.sync()
    return time.perf_counter() - start


def run_problem(problem, integrators, cfg, progress, precision: str, size: str = "small",
                max_run_seconds: float | None = None, tick_loop_steps: int = 0) -> tuple[list[dict], list[dict]]:
    """Rows ``problem, size, integrator, precision, dt, steps, error, seconds, ...`` for one problem,
    and (``tick_loop_steps`` > 0) rows comparing ``tick_loop_steps`` calls of ``tick`` with one
    ``run`` of as many ticks."""
    steps_list = [cfg.min_steps * 2 ** j for j in range(cfg.levels)]
    limit = cfg.max_run_seconds if max_run_seconds is None else max_run_seconds
    rows, loops = [], []
    world = problem.make_world()
    try:
        exact = problem.solution(world, steps_list[-1])
        for name in integrators:
            world.integrator = name
            world.respawn(problem.ids, problem.x0, problem.v0)
            world.run(1, problem.end_time / steps_list[0])  # compiles this integrator's kernels
            ti.sync()
            below_floor, too_long = 0, False
            for steps in steps_list:
                if below_floor >= 2 or too_long:
                    progress.advance(f"{problem.name} {size} {name}")
                    continue
                dt = problem.end_time / steps
                times = [_timed_run(world, problem, dt, steps)]
                while len(times) < cfg.repeats and times[0] <= cfg.single_run_seconds:
                    times.append(_timed_run(world, problem, dt, steps))
                seconds = float(np.median(times))
                error = _error(world, exact)
                below_floor = below_floor + 1 if error < FLOOR[precision] else 0
                too_long = seconds > limit
                rows.append({"problem": problem.name, "size": size, "integrator": name, "precision": precision,
                             "dt": dt, "steps": steps, "error": error, "seconds": seconds,
                             "force_evals": steps * evals_per_tick(name, problem.velocity_dependent),
                             "particles": len(problem.x0),
                             "seconds_min": float(min(times)), "runs": len(times)})
                progress.advance(f"{problem.name} {size} {name} n={steps}")
            if tick_loop_steps:
                dt = problem.end_time / tick_loop_steps
                loop = min(_timed_tick_loop(world, problem, dt, tick_loop_steps) for _ in range(3))
                batch = min(_timed_run(world, problem, dt, tick_loop_steps) for _ in range(3))
                loops.append({"problem": problem.name, "size": size, "integrator": name, "particles": len(problem.x0),
                              "steps": tick_loop_steps, "tick_loop_seconds": loop, "run_seconds": batch,
                              "speedup": loop / batch})
    finally:
        world.close()
    return rows, loops


def per_tick_cost(rows: list[dict], problem: str, size: str, name: str) -> tuple[float, float]:
    """(seconds per tick, fixed seconds per run) of one integrator from its f64 sweep: the per-tick
    cost is the median over runs of >= 256 ticks of their fastest repeat divided by the ticks (the
    longest run when none is that long); the fixed cost is the fastest short run (<= 16 ticks)
    less its ticks' share (nan for an implicit integrator, whose ticks are launched one by one).
    (nan, nan) without rows."""
    mine = [r for r in rows if r["problem"] == problem and r["size"] == size and r["integrator"] == name
            and r["precision"] == "f64"]
    if not mine:
        return math.nan, math.nan
    long_runs = [r["seconds_min"] / r["steps"] for r in mine if r["steps"] >= 256]
    if not long_runs:
        longest = max(mine, key=lambda r: r["steps"])
        long_runs = [longest["seconds_min"] / longest["steps"]]
    tick = float(np.median(long_runs))
    short = [r["seconds_min"] - r["steps"] * tick for r in mine if r["steps"] <= 16]
    if REGISTRY[name].implicit or not short:
        return tick, math.nan
    return tick, max(0.0, min(short))


def convergence_order(steps, errors) -> float:
    """Least-squares slope of log(error) against log(step): the observed convergence order."""
    return float(np.polyfit(np.log(steps), np.log(errors), 1)[0])


def fit_order(points: list[tuple[float, float]], precision: str, lower: float | None = None) -> tuple[float, int]:
    """Least-squares slope of log(error) against log(dt) over the FIT_POINTS smallest steps whose
    errors lie inside the fit window (the most asymptotic ones; ``lower`` raises the window's floor,
    e.g. to 100x a reference's own error); (nan, count) when fewer than 3 points qualify."""
    lo, hi = FIT_WINDOW[precision]
    lo = max(lo, lower or 0.0)
    use = sorted((dt, err) for dt, err in points if lo <= err <= hi and math.isfinite(err))[:FIT_POINTS]
    if len(use) < 3:
        return math.nan, len(use)
    steps, errors = zip(*use)
    return convergence_order(steps, errors), len(use)


def fit_orders(rows: list[dict], problems) -> list[dict]:
    """Fitted order per (problem, size, integrator) in f64, with the theory; ok when within 0.2 of it."""
    out = []
    checks = {p.name: p.check for p in problems}
    for problem, size in dict.fromkeys((r["problem"], r["size"]) for r in rows):
        check = checks.get(problem)
        floor = 100 * check["error_estimate"] if check else None
        names = list(dict.fromkeys(r["integrator"] for r in rows if r["problem"] == problem and r["size"] == size))
        particles = next(r["particles"] for r in rows if r["problem"] == problem and r["size"] == size)
        for name in names:
            points = [(r["dt"], r["error"]) for r in rows if r["problem"] == problem and r["size"] == size
                      and r["integrator"] == name and r["precision"] == "f64"]
            fitted, used = fit_order(points, "f64", floor)
            note = f"only {used} points in the fit window" if math.isnan(fitted) else ""
            ok = not math.isnan(fitted) and abs(fitted - theory_order(name)) <= 0.2
            out.append({"problem": problem, "size": size, "particles": particles, "integrator": name,
                        "fitted": fitted, "points": used, "theory": theory_order(name), "ok": ok, "note": note})
    return out


def fastest(rows: list[dict], targets=(1e-2, 1e-4, 1e-6, 1e-8, 1e-10)) -> list[dict]:
    """For each problem and size (f64) and target error, the integrator with the shortest measured
    run reaching it (that time, and the next-best integrator's), and those reaching it with the
    fewest force evaluations and with the fewest ticks (the ranking a fixed price per tick gives)."""
    out = []
    for problem, size in dict.fromkeys((r["problem"], r["size"]) for r in rows):
        mine = [r for r in rows if r["problem"] == problem and r["size"] == size and r["precision"] == "f64"]
        for target in targets:
            hits = [r for r in mine if r["error"] <= target]
            best = min(hits, key=lambda r: r["seconds"]) if hits else None
            cheapest = min(hits, key=lambda r: (r["force_evals"], r["seconds"])) if hits else None
            fewest = min(hits, key=lambda r: (r["steps"], r["seconds"])) if hits else None
            runner = (min((r for r in hits if r["integrator"] != best["integrator"]), key=lambda r: r["seconds"],
                          default=None) if best else None)
            out.append({"problem": problem, "size": size, "target": target,
                        "integrator": best["integrator"] if best else "",
                        "seconds": best["seconds"] if best else math.nan,
                        "steps": best["steps"] if best else 0,
                        "runner_up": runner["integrator"] if runner else "",
                        "runner_up_seconds": runner["seconds"] if runner else math.nan,
                        "fewest_evals": cheapest["integrator"] if cheapest else "",
                        "fewest_evals_count": cheapest["force_evals"] if cheapest else 0,
                        "fewest_ticks": fewest["integrator"] if fewest else ""})
    return out
