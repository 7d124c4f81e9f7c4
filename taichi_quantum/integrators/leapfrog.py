"""Leapfrog with staggered velocities."""
import math

import taichi as ti

from .base import CachedAcceleration


class Leapfrog(CachedAcceleration):
    """Drift-kick leapfrog whose stored velocity leads the positions by ``lead`` (h/2 after a
    tick): a tick drifts ``x += h v`` and kicks a full ``v += h A(x, v - h/2 a_old... )`` at the new
    positions (drag sees the velocity extrapolated to x's time, as in Verlet). Before the first tick
    after a change (or of another length) the lead is brought to h/2 by a half kick; ``velocities()``
    and the energy take it out again (``v - lead * a``), and so does a change of the forces."""

    name, order, force_evals, symplectic, stability_limit = "leapfrog", 2, 1, True, 2.0
    #: (on ``(x_n, v_{n+1/2} / w)``: the damping hits the staggered velocity the next drift uses)
    steps = (("drift", 1.0), ("kick", 1.0))

    def __init__(self):
        super().__init__()
        self._lead = 0.0

    @property
    def lead(self) -> float:
        return self._lead

    @classmethod
    def damped_stability_limit(cls, c):
        """``T_c = 1 + c - c z^2``, ``D_c = c``: ``c z^2 <= 2 (1 + c)``; no bound at ``c = 0``, where
        no particle moves after the first tick (docs/theory.md#damping-and-stability)."""
        return math.sqrt(2 * (1 + c) / c) if c > 0 else math.inf

    def begin_batch(self, st, ctx):
        super().begin_batch(st, ctx)
        if self._lead != ctx.dt / 2:
            st.kick(ctx.n, ctx.dt / 2 - self._lead)
            self._lead = ctx.dt / 2

    def invalidate(self, st, n):
        if self._lead != 0.0 and n:
            st.kick(n, -self._lead)
        self._lead = 0.0
        super().invalidate(st, n)

    def checkpoint(self):
        return {"acc_valid": self.acc_valid, "lead": self._lead}

    def restore(self, acc_valid, lead):
        self.acc_valid, self._lead = acc_valid, lead

    @ti.func
    def body(self, st: ti.template(), d: ti.template(), n, dt, damp):
        if ti.static(st.fused):
            st.drift_accel_kick(d, n, dt, 0.0, dt, dt / 2, damp)
        else:
            st.drift(d, n, dt, 0.0)
            st.accel_kick(d, n, dt, dt / 2, damp)
