"""Semi-implicit (symplectic) Euler."""
import taichi as ti

from . import theory
from .base import Integrator


@ti.data_oriented
class SemiImplicitEuler(Integrator):
    """Symplectic Euler: ``v += h a(x, v)`` first, then the new velocity moves the particle
    (a kick then a drift): |lambda| = 1 up to z = 2."""

    name, order, force_evals, symplectic, stability_limit = "semi_implicit_euler", 1, 1, True, 2.0

    @classmethod
    def amplification(cls, z):
        return theory.spectral_radius(theory.sequence([("kick", 1.0), ("drift", 1.0)], z))

    @ti.func
    def body(self, st: ti.template(), n, dt, damp):
        if ti.static(not st.fused):
            st.accelerations(n, 0)
        st.euler_update(n, dt, damp, True)
