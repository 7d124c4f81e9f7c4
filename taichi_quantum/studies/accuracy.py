"""Error against run time (work-precision) and the fitted convergence orders.

For each problem one world is built (its kernels compile once per integrator) and reused: for each
integrator and step count ``n`` the particles are respawned in the initial state and ticked ``n``
times of ``end_time / n``; the global error is the largest position error over the ensemble at the
end time. The wall time is the median over ``repeats`` runs, after a warm-up tick that compiles the
integrator's kernels. A sweep stops refining at the rounding floor or after a run longer than
``cfg.max_run_seconds``.
"""
from __future__ import annotations

import math
import time

import numpy as np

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


def _error(world, exact: np.ndarray) -> float:
    x = world.positions()
    if not np.all(np.isfinite(x)):
        return math.inf
    return float(np.max(np.linalg.norm(x - exact, axis=1)))


def _timed_run(world, problem, dt: float, steps: int) -> float:
    """Wall time (s) of ``steps`` ticks from the initial state."""
    world.respawn(problem.ids, problem.x0, problem.v0)
    start = time.perf_counter()
    for _ in range(steps):
        world.tick(dt)
    world.positions()  # the last tick has finished once its results are read back
    return time.perf_counter() - start


def run_problem(problem, integrators, cfg, progress, precision: str) -> list[dict]:
    """Rows ``problem, integrator, precision, dt, steps, error, seconds, force_evals`` for one problem."""
    steps_list = [cfg.min_steps * 2 ** j for j in range(cfg.levels)]
    rows = []
    world = problem.make_world()
    try:
        exact = problem.solution(world, steps_list[-1])
        for name in integrators:
            world.integrator = name
            world.respawn(problem.ids, problem.x0, problem.v0)
            world.tick(problem.end_time / steps_list[0])  # compiles this integrator's kernels
            world.positions()
            below_floor, too_long = 0, False
            for steps in steps_list:
                if below_floor >= 2 or too_long:
                    progress.advance(f"{problem.name} {name}")
                    continue
                dt = problem.end_time / steps
                times = [_timed_run(world, problem, dt, steps) for _ in range(cfg.repeats)]
                seconds = float(np.median(times))
                error = _error(world, exact)
                below_floor = below_floor + 1 if error < FLOOR[precision] else 0
                too_long = seconds > cfg.max_run_seconds
                rows.append({"problem": problem.name, "integrator": name, "precision": precision, "dt": dt,
                             "steps": steps, "error": error, "seconds": seconds,
                             "force_evals": steps * REGISTRY[name].force_evals, "particles": len(problem.x0),
                             "seconds_min": float(min(times))})
                progress.advance(f"{problem.name} {name} n={steps}")
    finally:
        world.close()
    return rows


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
    """Fitted order per (problem, integrator) in f64, with the theory; ok when within 0.2 of it."""
    out = []
    for problem in problems:
        floor = 100 * problem.check["error_estimate"] if problem.check else None
        names = list(dict.fromkeys(r["integrator"] for r in rows if r["problem"] == problem.name))
        for name in names:
            points = [(r["dt"], r["error"]) for r in rows
                      if r["problem"] == problem.name and r["integrator"] == name and r["precision"] == "f64"]
            fitted, used = fit_order(points, "f64", floor)
            note = f"only {used} points in the fit window" if math.isnan(fitted) else ""
            ok = not math.isnan(fitted) and abs(fitted - theory_order(name)) <= 0.2
            out.append({"problem": problem.name, "integrator": name, "fitted": fitted, "points": used,
                        "theory": theory_order(name), "ok": ok, "note": note})
    return out


def fastest(rows: list[dict], targets=(1e-2, 1e-4, 1e-6, 1e-8, 1e-10)) -> list[dict]:
    """For each problem (f64) and target error, the integrator with the shortest measured run
    reaching it (and that time)."""
    out = []
    for problem in dict.fromkeys(r["problem"] for r in rows):
        mine = [r for r in rows if r["problem"] == problem and r["precision"] == "f64"]
        for target in targets:
            hits = [r for r in mine if r["error"] <= target]
            best = min(hits, key=lambda r: r["seconds"]) if hits else None
            out.append({"problem": problem, "target": target, "integrator": best["integrator"] if best else "",
                        "seconds": best["seconds"] if best else math.nan,
                        "steps": best["steps"] if best else 0})
    return out
