"""Semi-implicit (symplectic) Euler."""
import math

import taichi as ti

from .base import Integrator


class SemiImplicitEuler(Integrator):
    """Symplectic Euler: ``v += h a(x, v)`` first, then the new velocity moves the particle
    (a kick then a drift): |lambda| = 1 up to z = 2."""

    name, order, force_evals, symplectic, stability_limit = "semi_implicit_euler", 1, 1, True, 2.0
    steps = (("kick", 1.0), ("drift", 1.0))

    @classmethod
    def damped_stability_limit(cls, c):
        """``T_c = 1 + c - z^2``, ``D_c = c``: ``z^2 <= 2 (1 + c)``, from 2 undamped down to sqrt(2)
        at damping 0, where a tick is gradient descent (docs/theory.md#damped-semi-implicit-euler)."""
        return math.sqrt(2 * (1 + c))

    @ti.func
    def body(self, st: ti.template(), d: ti.template(), n, dt, damp):
        if ti.static(not st.fused):
            st.accelerations(d, n, 0)
        st.euler_update(d, n, dt, damp, True)
