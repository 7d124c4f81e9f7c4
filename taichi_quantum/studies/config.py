"""Sizes of the studies: ``FULL`` for the committed report (under 10 minutes on 2 cores), ``QUICK``
for CI (under a minute). Only sizes differ; every study runs the same code in both."""
from __future__ import annotations

from dataclasses import dataclass

from taichi_quantum.forces.tree import SCENE_THETA


@dataclass(frozen=True)
class StudyConfig:
    """How big each study is.

    particles: particles per exact work-precision problem at the small size (an ensemble of initial
    conditions; a whole ``run`` is one kernel launch on the CPU). large_particles, large_problems:
    the large ensemble (a tick is one launch of a parallel kernel, bound by its memory traffic and
    arithmetic) and the exact problems run at that size too. network_side, cluster_size: the
    reference problems (0 skips them). min_steps, levels: step counts ``min_steps * 2**j`` for
    ``j < levels``. repeats: timed runs per point (the median is kept) for runs shorter than
    single_run_seconds (a longer run is timed once). max_run_seconds, large_max_run_seconds: an
    integrator's sweep stops refining after a run longer than this (small, large size).
    tick_loop_steps: ticks of the ``tick()`` loop timed against ``run()`` at the small size.
    stability_ticks: ticks per amplification measurement.
    stiff_ticks, stiff_sweep_decades, stiff_bisections: ticks per stiffness run, the sweep's step
    (decades) and its refinement. extreme_ticks: ticks per
    extreme case; extreme_integrators, extreme_cases: ``None`` for all, else the integrator names and
    case keys (``extreme.CASES``) to run. long_ticks: ticks
    of the long energy-drift run, cut short after long_seconds per integrator (the ticks actually run
    are reported). f32_problems: problems repeated in float32. tree_charges, tree_cases, tree_thetas:
    the Coulomb tree's error study (``tree_error``): charges per case, (dim, distribution) cases and
    the opening angles (theta 0, the exact sum, is always measured). implicit_side,
    implicit_stiffness, implicit_ticks: implicit Euler's cost against stiffness
    (``implicit_cost``): the hanging sheet's side, its k/m values and the ticks timed per point.
    """

    name: str
    particles: int
    large_particles: int
    large_problems: tuple
    network_side: int
    cluster_size: int
    min_steps: int
    levels: int
    repeats: int
    single_run_seconds: float
    max_run_seconds: float
    large_max_run_seconds: float
    tick_loop_steps: int
    stability_ticks: int
    stiff_ticks: int
    stiff_sweep_decades: float
    stiff_bisections: int
    extreme_ticks: int
    extreme_integrators: tuple | None
    extreme_cases: tuple | None
    long_ticks: int
    long_seconds: float
    f32_problems: tuple
    tree_charges: int
    tree_cases: tuple
    tree_thetas: tuple
    implicit_side: int
    implicit_stiffness: tuple
    implicit_ticks: int


FULL = StudyConfig(name="full", particles=256, large_particles=65_536, large_problems=("oscillator", "drag", "orbit"),
                   network_side=6, cluster_size=12, min_steps=8, levels=9, repeats=3, single_run_seconds=0.3,
                   max_run_seconds=2.0, large_max_run_seconds=1.0, tick_loop_steps=512, stability_ticks=2000,
                   stiff_ticks=1000, stiff_sweep_decades=0.5, stiff_bisections=6, extreme_ticks=240,
                   extreme_integrators=None, extreme_cases=None, long_ticks=1_000_000, long_seconds=180.0,
                   f32_problems=("oscillator",), tree_charges=8192,
                   tree_cases=((2, "uniform"), (2, "clustered"), (3, "uniform"), (3, "clustered")),
                   tree_thetas=(0.15, SCENE_THETA, 0.3, 0.5, 0.7, 1.0),
                   implicit_side=64, implicit_stiffness=tuple(10.0 ** j for j in range(9)), implicit_ticks=10)

QUICK = StudyConfig(name="quick", particles=32, large_particles=65_536, large_problems=("oscillator",),
                    network_side=0, cluster_size=0, min_steps=8, levels=7, repeats=1, single_run_seconds=0.3,
                    max_run_seconds=0.5, large_max_run_seconds=0.05, tick_loop_steps=64, stability_ticks=2000,
                    stiff_ticks=200, stiff_sweep_decades=1.0, stiff_bisections=2, extreme_ticks=120,
                    extreme_integrators=None, extreme_cases=("zero_spring_rest", "big_dt"), long_ticks=20_000,
                    long_seconds=5.0, f32_problems=("oscillator",), tree_charges=3000,
                    tree_cases=((2, "uniform"), (2, "clustered")), tree_thetas=(SCENE_THETA, 0.7),
                    implicit_side=16, implicit_stiffness=(1e2, 1e5, 1e8), implicit_ticks=3)
