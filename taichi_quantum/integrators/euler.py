"""Explicit (forward) Euler."""
import math

import taichi as ti

from .base import Integrator


class Euler(Integrator):
    """Explicit (forward) Euler: ``x += h v; v += h a(x, v)``, both from the old state.

    R(w) = 1 + w, so on the oscillator |lambda| = sqrt(1 + z^2) > 1: the energy grows every tick."""

    name, order, force_evals, stability_limit = "euler", 1, 1, 0.0

    @classmethod
    def stability_function(cls, w):
        return 1 + w

    @classmethod
    def damped_stability_limit(cls, c):
        """``D_c = c (1 + z^2) <= 1``: ``z^2 <= (1 - c)/c`` (0 undamped); no bound at ``c = 0``,
        where no particle moves after the first tick (docs/theory.md#damping-and-stability)."""
        return math.sqrt((1 - c) / c) if c > 0 else math.inf

    @ti.func
    def body(self, st: ti.template(), d: ti.template(), n, dt, damp):
        if ti.static(not st.fused):
            st.accelerations(d, n, 0)
        st.euler_update(d, n, dt, damp, False)
