"""Forest-Ruth: a fourth-order symplectic integrator (E. Forest and R. D. Ruth, 1990)."""
import taichi as ti

from . import theory
from .base import CachedAcceleration

#: theta = 1 / (2 - 2^(1/3)), the Yoshida/Forest-Ruth composition constant.
THETA = 1 / (2 - 2 ** (1 / 3))
#: Drift and kick fractions of the step, applied D K D K D K D.
DRIFTS = (THETA / 2, (1 - THETA) / 2, (1 - THETA) / 2, THETA / 2)
KICKS = (THETA, 1 - 2 * THETA, THETA)


@ti.data_oriented
class ForestRuth(CachedAcceleration):
    """Drift-kick form ``x += theta/2 h v; v += theta h a(x); x += (1-theta)/2 h v;
    v += (1-2 theta) h a(x); x += (1-theta)/2 h v; v += theta h a(x); x += theta/2 h v``: three
    force evaluations per tick, global order 4, |lambda| = 1 up to z = 1.5734 (a higher order and a
    smaller stability region than leapfrog's). Velocity-dependent forces (drag) see the velocity
    extrapolated to the positions' time with the last acceleration, as in Verlet (each kick of
    c h sees ``v + c h/2 a_old``), which is second order; the last acceleration is kept for the
    next tick."""

    name, order, force_evals, symplectic, stability_limit = "forest_ruth", 4, 3, True, 1.5734019
    #: The extrapolated velocity is O(h^2) off, so drag makes the scheme second order (measured:
    #: linear drag, h = 4e-3..1e-3, observed order 2.00, error 6.7x Verlet's).
    velocity_order = 2

    @classmethod
    def amplification(cls, z):
        steps = []
        for d, k in zip(DRIFTS, KICKS):
            steps += [("drift", d), ("kick", k)]
        return theory.spectral_radius(theory.sequence(steps + [("drift", DRIFTS[-1])], z))

    @ti.func
    def body(self, st: ti.template(), n, dt, damp):
        if ti.static(st.fused):
            # Per-particle forces only: the seven sub-steps stay in registers.
            ti.loop_config(serialize=st.serial)
            for i in range(n):
                xi, vi, ai = st.x[0, i], st.v[0, i], st.a[0, i]
                for k in ti.static(range(3)):
                    xi += ti.static(DRIFTS[k]) * dt * vi
                    ai = st.accel(i, xi, vi + ti.static(KICKS[k] / 2) * dt * ai, 0)
                    vi += ti.static(KICKS[k]) * dt * ai
                st.x[0, i] = xi + ti.static(DRIFTS[3]) * dt * vi
                st.a[0, i] = ai
                st.v[0, i] = damp * vi
        else:
            for k in ti.static(range(3)):
                st.position_drift(n, ti.static(DRIFTS[k]) * dt, damp, False)
                st.accel_kick(n, ti.static(KICKS[k]) * dt, ti.static(KICKS[k] / 2) * dt, 1.0)
            st.position_drift(n, ti.static(DRIFTS[3]) * dt, damp, True)
