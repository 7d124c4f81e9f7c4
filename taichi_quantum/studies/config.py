"""Sizes of the studies: ``FULL`` for the committed report (a few minutes on 2 cores), ``QUICK`` for
CI (well under a minute). Only sizes differ; every study runs the same code in both."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StudyConfig:
    """How big each study is.

    particles: particles per exact work-precision problem (an ensemble of initial conditions, so
    the kernels do real work). network_side, cluster_size: the reference problems (0 skips them).
    min_steps, levels: step counts ``min_steps * 2**j`` for ``j < levels``. repeats: timed runs per
    point (the median is kept). max_run_seconds: an integrator's sweep stops refining after a run
    longer than this (implicit Euler's ticks are CG solves, ~20x an explicit tick here). stability_ticks: ticks per amplification measurement.
    stiff_ticks, stiff_sweep_decades, stiff_bisections: ticks per stiffness run, the sweep's step
    (decades) and its refinement. extreme_ticks: ticks per
    extreme case; extreme_integrators, extreme_cases: ``None`` for all, else the integrator names and
    case keys (``extreme.CASES``) to run. long_ticks: ticks
    of the long energy-drift run, cut short after long_seconds per integrator (the ticks actually run
    are reported). f32_problems: problems repeated in float32.
    """

    name: str
    particles: int
    network_side: int
    cluster_size: int
    min_steps: int
    levels: int
    repeats: int
    max_run_seconds: float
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


FULL = StudyConfig(name="full", particles=256, network_side=6, cluster_size=12, min_steps=8, levels=9,
                   repeats=3, max_run_seconds=2.0, stability_ticks=2000, stiff_ticks=1000, stiff_sweep_decades=0.5,
                   stiff_bisections=6, extreme_ticks=240, extreme_integrators=None, extreme_cases=None,
                   long_ticks=50_000, long_seconds=60.0, f32_problems=("oscillator",))

QUICK = StudyConfig(name="quick", particles=32, network_side=0, cluster_size=0, min_steps=8, levels=7,
                    repeats=1, max_run_seconds=0.5, stability_ticks=2000, stiff_ticks=200, stiff_sweep_decades=1.0,
                    stiff_bisections=2, extreme_ticks=120, extreme_integrators=None,
                    extreme_cases=("zero_spring_rest", "big_dt"), long_ticks=500, long_seconds=5.0,
                    f32_problems=("oscillator",))
