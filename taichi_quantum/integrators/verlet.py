"""Velocity Verlet."""
import taichi as ti

from .base import CachedAcceleration


class VelocityVerlet(CachedAcceleration):
    """Kick-drift-kick: ``v += h/2 a; x += h v; a = A(x, v + h/2 a_old); v += h/2 a``. The
    acceleration is reused by the next tick; velocity-dependent forces (drag) see the half-step
    velocity extrapolated to the end of the step with the old acceleration, so the scheme stays
    second order under drag."""

    name, order, force_evals, symplectic, stability_limit = "verlet", 2, 1, True, 2.0
    steps = (("kick", 0.5), ("drift", 1.0), ("kick", 0.5))

    @classmethod
    def damped_stability_limit(cls, c):
        """Time-reversible (equal diagonal entries ``t``): ``|(1 + c) t| <= 1 + c`` is ``|t| <= 1``,
        the undamped limit for every c (docs/theory.md#damping-and-stability)."""
        return cls.stability_limit

    @ti.func
    def body(self, st: ti.template(), d: ti.template(), n, dt, damp):
        if ti.static(st.fused):
            st.drift_accel_kick(d, n, dt, dt / 2, dt / 2, dt / 2, damp)
        else:
            st.drift(d, n, dt, dt / 2)
            st.accel_kick(d, n, dt / 2, dt / 2, damp)
