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
    point (the median is kept). stability_ticks: ticks per amplification measurement.
    stiff_ticks, stiff_sweep_decades, stiff_bisections: ticks per stiffness run, the sweep's step
    (decades) and its refinement. extreme_ticks: ticks per
    extreme case; extreme_integrators, extreme_cases: ``None`` for all, else the integrator names and
    case keys (``extreme.CASES``) to run. long_ticks: ticks
    of the long energy-drift run. f32_problems: problems repeated in float32.
    """

    name: str
    particles: int
    network_side: int
    cluster_size: int
    min_steps: int
    levels: int
    repeats: int
    stability_ticks: int
    stiff_ticks: int
    stiff_sweep_decades: float
    stiff_bisections: int
    extreme_ticks: int
    extreme_integrators: tuple | None
    extreme_cases: tuple | None
    long_ticks: int
    f32_problems: tuple


FULL = StudyConfig(name="full", particles=2048, network_side=8, cluster_size=16, min_steps=8, levels=10,
                   repeats=3, stability_ticks=2000, stiff_ticks=2000, stiff_sweep_decades=0.5, stiff_bisections=7, extreme_ticks=480,
                   extreme_integrators=None, extreme_cases=None, long_ticks=100_000, f32_problems=("oscillator", "orbit"))

QUICK = StudyConfig(name="quick", particles=32, network_side=0, cluster_size=0, min_steps=8, levels=7,
                    repeats=1, stability_ticks=2000, stiff_ticks=300, stiff_sweep_decades=1.0, stiff_bisections=3, extreme_ticks=120,
                    extreme_integrators=("semi_implicit_euler", "rk4"),
                    extreme_cases=("zero_spring_rest", "big_dt"), long_ticks=1000,
                    f32_problems=("oscillator",))
