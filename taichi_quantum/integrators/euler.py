"""Explicit (forward) Euler."""
import taichi as ti

from .base import Integrator


@ti.data_oriented
class Euler(Integrator):
    """Explicit (forward) Euler: ``x += h v; v += h a(x, v)``, both from the old state.

    R(w) = 1 + w, so on the oscillator |lambda| = sqrt(1 + z^2) > 1: the energy grows every tick."""

    name, order, force_evals, stability_limit = "euler", 1, 1, 0.0

    @classmethod
    def stability_function(cls, w):
        return 1 + w

    @ti.func
    def body(self, st: ti.template(), n, dt, damp):
        if ti.static(not st.fused):
            st.accelerations(n, 0)
        st.euler_update(n, dt, damp, False)
