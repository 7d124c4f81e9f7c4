"""Force error against time per evaluation of ``Magnetism``'s Coulomb tree, with the opening angle
theta as the knob: the tree's counterpart of the integrators' work-precision study.

For each case (dimension, distribution; mixed +1/-1 charges at the charges scene's density and pair
law, ``bench.charges_tree.charges``) one world is built at theta = 0 and reused: the exact
accelerations first, then for each theta the tree's, and the RMS and largest relative error of the
tree against them (docs/theory.md#the-coulomb-tree). The time per evaluation is the median wall
time of one semi-implicit Euler tick (one force evaluation) over ``TIMED_TICKS`` ticks, after a tick
that compiled the kernels; theta = 0's row times the exact sum the same way.
"""
from __future__ import annotations

import statistics
import time

import taichi as ti

from taichi_quantum.bench.charges_tree import accelerations, charges, relative_errors, tree_world

#: The tick length (s): the charges start at rest and move little; it does not change the cost.
DT = 1e-3
#: Ticks timed per theta (each one force evaluation); the median is kept.
TIMED_TICKS = 5


def _seconds_per_evaluation(world) -> float:
    world.run(1, DT)  # warm-up (the kernels compiled in ``accelerations``; theta is an array write)
    times = []
    for _ in range(TIMED_TICKS):
        start = time.perf_counter()
        world.tick(DT)
        ti.sync()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def tree_error_study(cfg, progress) -> list[dict]:
    """Rows (case, dim, distribution, charges, theta, rms_error, max_error, seconds_per_eval) for
    every case of ``cfg.tree_cases`` ((dim, distribution) pairs) at ``cfg.tree_charges`` charges and
    every theta of ``cfg.tree_thetas``; theta 0 is the exact sum (errors 0)."""
    rows = []
    n = cfg.tree_charges
    for dim, kind in cfg.tree_cases:
        x, q = charges(n, dim, kind, seed=4, sign="mixed")
        world, gen = tree_world(x, q, 0.0)
        with world:
            exact = accelerations(world, x)
            case = f"{dim}-D {kind}"
            rows.append({"case": case, "dim": dim, "distribution": kind, "charges": n, "theta": 0.0,
                         "rms_error": 0.0, "max_error": 0.0, "seconds_per_eval": _seconds_per_evaluation(world)})
            progress.advance(f"tree {case} exact")
            for theta in cfg.tree_thetas:
                gen.theta = theta
                rms, worst = relative_errors(accelerations(world, x), exact)
                rows.append({"case": case, "dim": dim, "distribution": kind, "charges": n, "theta": theta,
                             "rms_error": rms, "max_error": worst, "seconds_per_eval": _seconds_per_evaluation(world)})
                progress.advance(f"tree {case} theta {theta:g}")
    return rows
