"""Forest-Ruth: a fourth-order symplectic integrator (E. Forest and R. D. Ruth, 1990)."""
import taichi as ti

from .base import CachedAcceleration

#: theta = 1 / (2 - 2^(1/3)), the Yoshida/Forest-Ruth composition constant.
THETA = 1 / (2 - 2 ** (1 / 3))
#: Drift and kick fractions of the step, applied D K D K D K D.
DRIFTS = (THETA / 2, (1 - THETA) / 2, (1 - THETA) / 2, THETA / 2)
KICKS = (THETA, 1 - 2 * THETA, THETA)
#: Force evaluations per kick when a force depends on the velocity (see ``ForestRuth``).
VELOCITY_ITERATIONS = 3


class ForestRuth(CachedAcceleration):
    """Drift-kick form ``x += theta/2 h v; v += theta h a(x); x += (1-theta)/2 h v;
    v += (1-2 theta) h a(x); x += (1-theta)/2 h v; v += theta h a(x); x += theta/2 h v``: three
    force evaluations per tick, global order 4, |lambda| = 1 up to z = 1.5734 (a higher order and a
    smaller stability region than leapfrog's). It is the triple jump of the drift-kick-drift
    Verlet step over theta h, (1 - 2 theta) h, theta h (docs/theory.md#forest-ruth).

    Velocity-dependent forces (drag): a kick of c h sees the velocity extrapolated to the
    positions' time with the last acceleration, ``v + c h/2 a_old``, as in Verlet. That alone is
    an O(h^2) error, which leaves the composition second order (under linear drag too); the
    triple jump is fourth order only over a symmetric base step. So when a
    generator is ``velocity_dependent``, each kick solves the symmetric (implicit midpoint)
    kick ``v' = v + c h A(x, (v + v') / 2)`` by ``VELOCITY_ITERATIONS`` fixed-point steps started
    from that extrapolation (each gains a power of h; three give the O(h^5) kick a fourth-order
    method needs): 9 force evaluations per tick with drag, 3 without. The last acceleration is
    kept for the next tick."""

    name, order, force_evals, symplectic, stability_limit = "forest_ruth", 4, 3, True, 1.5734019
    steps = tuple(step for d, k in zip(DRIFTS, KICKS) for step in (("drift", d), ("kick", k))) + (("drift", DRIFTS[-1]),)

    @classmethod
    def damped_stability_limit(cls, c):
        """A palindrome (equal diagonal entries ``t``): ``|(1 + c) t| <= 1 + c`` is ``|t| <= 1``, the
        undamped limit for every c (docs/theory.md#damping-and-stability)."""
        return cls.stability_limit

    @classmethod
    def evals_per_tick(cls, velocity_dependent):
        """Each kick iterates ``VELOCITY_ITERATIONS`` times for the velocity under a
        velocity-dependent force: 9 evaluations per tick, 3 without."""
        return cls.force_evals * (VELOCITY_ITERATIONS if velocity_dependent else 1)

    @ti.func
    def kick_accel(self, st: ti.template(), d: ti.template(), i, xi, vi, a_old, c):
        """The acceleration of a kick of ``c`` (= fraction * h) at ``xi`` from velocity ``vi``. The
        iterations are a run-time loop, so the force code is compiled once per kick, not once per
        iteration (the compile times: docs/architecture.md#the-figures-behind-the-codes-choices)."""
        ai = a_old
        # ti.static: one evaluation when no force reads the velocity, the loop is then gone
        for _ in range(ti.static(VELOCITY_ITERATIONS if st.velocity_dependent else 1)):
            ai = st.accel(d, i, xi, vi + c / 2 * ai, 0)
        return ai

    @ti.func
    def body(self, st: ti.template(), d: ti.template(), n, dt, damp):
        if ti.static(st.fused):
            # Per-particle forces only: the seven sub-steps stay in registers.
            ti.loop_config(serialize=st.serial)
            for i in range(st.first(d), st.first(d) + n):
                xi, vi, ai = d.x[0, i], d.v[0, i], d.a[0, i]
                for k in ti.static(range(3)):
                    xi += ti.static(DRIFTS[k]) * dt * vi
                    ai = self.kick_accel(st, d, i, xi, vi, ai, ti.static(KICKS[k]) * dt)
                    vi += ti.static(KICKS[k]) * dt * ai
                d.x[0, i] = xi + ti.static(DRIFTS[3]) * dt * vi
                d.a[0, i] = ai
                d.v[0, i] = damp * vi
        else:
            for k in ti.static(range(3)):
                st.position_drift(d, n, ti.static(DRIFTS[k]) * dt, damp, False)
                st.prepare(d, 0)
                if ti.static(st.emitting()):
                    ti.loop_config(serialize=st.serial)
                    for i in range(st.first(d), st.first(d) + n):
                        c = ti.static(KICKS[k]) * dt
                        ai = self.kick_accel(st, d, i, d.x[0, i], d.v[0, i], d.a[0, i], c)
                        d.a[0, i] = ai
                        d.v[0, i] += c * ai
            st.position_drift(d, n, ti.static(DRIFTS[3]) * dt, damp, True)
