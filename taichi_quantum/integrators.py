"""Integrators: each one is a short list of stage kernels.

All of them advance the state ``(x, v)`` in row 0 of the particle fields by one tick ``dt``; the
acceleration of particle i is ``A_i(x, v) = g + F_i(x, v) / m_i`` (zero for a fixed particle), with the
force gathered from every registered generator inside the kernel that needs it. Damping is applied
once per tick after the step as ``v *= damping ** dt`` (see ``World.damping``).

Every tick is one kernel launch; its stages are parallel loops run one after the other inside it
(coupled = some generator reads other particles' positions, i.e. springs or magnetism):

=====================  ======================================  ================  ===========
integrator             scheme                                  loops per tick    force evals
=====================  ======================================  ================  ===========
euler                  x += dt v;  v += dt a(x, v)             2 (1)             1
semi_implicit_euler    v += dt a(x, v);  x += dt v             2 (1)             1
midpoint               stage at x + dt/2 v, then full step     2                 2
verlet                 kick dt/2, drift, a(x'), kick dt/2      2 (1)             1 (cached)
leapfrog               drift, a(x'), kick dt (v half a step    2 (1)             1 (cached)
                       ahead of x)
rk4                    the course's stage scheme               4 (1)             4
implicit_euler         linearised backward Euler, springs      3 + CG iters      1 + 1 per
                       implicit, matrix-free CG (implicit.py)  (3 kernels)       CG iter (K p)
=====================  ======================================  ================  ===========

(in brackets: when no generator is coupled, the stages are fused into one loop and the
intermediate stages never go through memory).
"""

import taichi as ti

from .runtime import RUNTIME
from .state import ParticleState

#: Worlds up to this capacity run their tick loops serially on the CPU (see ``StageKernels``).
SERIAL_CAPACITY = 128


class StageKernels:
    """The Taichi kernels of one world, specialised for its set of force generators.

    Each integrator's tick is *one* kernel launch: its stages are consecutive top-level loops of
    that kernel, which Taichi runs as parallel tasks one after the other (a barrier between them),
    so a tick pays Python's launch overhead once (in worlds of at most ``SERIAL_CAPACITY`` particles
    the loops run serially on the CPU: waking the thread pool would cost more than the work).
    Built again (recompiled on first use) only when a generator is added; every run-time parameter
    is a kernel argument or a field.
    """

    def __init__(self, state: ParticleState, generators: tuple):
        self.fused = fused = not any(g.coupled for g in generators)
        # A tiny world's tick is all launch overhead: each parallel loop costs a wake-up of the
        # thread pool (~15 us here), so on the CPU its loops run on the launching thread instead.
        self.serial = serial = RUNTIME.arch == "cpu" and state.capacity <= SERIAL_CAPACITY
        real, dim = state.real, state.dim
        x, v, a, inv_mass, gravity = state.x, state.v, state.a, state.inv_mass, state.gravity

        @ti.func
        def accel(i, xi, vi, s):
            """a_i = g + (sum of the generators' forces) / m_i; zero for a fixed particle."""
            f = ti.Vector.zero(real, dim)
            for gen in ti.static(generators):
                f += gen.force(i, xi, vi, s)
            acc = ti.Vector.zero(real, dim)
            if inv_mass[i] > 0:
                acc = gravity[None] + inv_mass[i] * f
            return acc

        # -- stages (each a parallel loop over the particles) ---------------------------------
        @ti.func
        def stage_accelerations(n, s):
            ti.loop_config(serialize=serial)
            for i in range(n):
                a[s, i] = accel(i, x[s, i], v[s, i], s)

        @ti.func
        def stage_euler_to(n, s, h):
            """a[s] at stage s, then Euler from the base state by h to stage s + 1. The positions
            written (row s + 1) are not the ones read (row s), so this is race-free in one loop."""
            ti.loop_config(serialize=serial)
            for i in range(n):
                ai = accel(i, x[s, i], v[s, i], s)
                a[s, i] = ai
                x[s + 1, i] = x[0, i] + h * v[s, i]
                v[s + 1, i] = v[0, i] + h * ai

        @ti.func
        def stage_euler_update(n, dt, damp, semi: ti.template()):
            ti.loop_config(serialize=serial)
            for i in range(n):
                xi, vi = x[0, i], v[0, i]
                ai = accel(i, xi, vi, 0) if ti.static(fused) else a[0, i]
                if ti.static(semi):
                    vi += dt * ai
                    xi += dt * vi
                else:
                    xi += dt * vi
                    vi += dt * ai
                x[0, i] = xi
                v[0, i] = damp * vi

        @ti.func
        def stage_drift(n, dt, kick):
            """v += kick * a (the cached acceleration at x), then x += dt v."""
            ti.loop_config(serialize=serial)
            for i in range(n):
                vi = v[0, i] + kick * a[0, i]
                v[0, i] = vi
                x[0, i] += dt * vi

        @ti.func
        def stage_accel_kick(n, kick, predict, damp):
            """a = A(x, v + predict * a_old), then v += kick * a. The stored velocity lags x by
            dt/2 here; velocity-dependent forces (drag) see it extrapolated to x's time with the
            cached acceleration (predict = dt/2): O(dt^2) instead of O(dt), which keeps Verlet and
            leapfrog second order under drag. Position-only forces ignore the velocity."""
            ti.loop_config(serialize=serial)
            for i in range(n):
                ai = accel(i, x[0, i], v[0, i] + predict * a[0, i], 0)
                a[0, i] = ai
                v[0, i] = damp * (v[0, i] + kick * ai)

        @ti.func
        def stage_drift_accel_kick(n, dt, kick0, kick1, predict, damp):
            """drift and accel_kick in one loop, for per-particle forces only."""
            ti.loop_config(serialize=serial)
            for i in range(n):
                a_old = a[0, i]
                vi = v[0, i] + kick0 * a_old
                xi = x[0, i] + dt * vi
                ai = accel(i, xi, vi + predict * a_old, 0)
                x[0, i] = xi
                a[0, i] = ai
                v[0, i] = damp * (vi + kick1 * ai)

        # -- one kernel per integrator tick -------------------------------------------------------
        @ti.kernel
        def euler(n: ti.i32, dt: real, damp: real):
            if ti.static(not fused):
                stage_accelerations(n, 0)
            stage_euler_update(n, dt, damp, False)

        @ti.kernel
        def semi_implicit_euler(n: ti.i32, dt: real, damp: real):
            if ti.static(not fused):
                stage_accelerations(n, 0)
            stage_euler_update(n, dt, damp, True)

        @ti.kernel
        def midpoint(n: ti.i32, dt: real, damp: real):
            stage_euler_to(n, 0, dt / 2)
            ti.loop_config(serialize=serial)
            for i in range(n):
                a1 = accel(i, x[1, i], v[1, i], 1)
                x[0, i] += dt * v[1, i]
                v[0, i] = damp * (v[0, i] + dt * a1)

        @ti.kernel
        def kick_drift_kick(n: ti.i32, dt: real, kick0: real, kick1: real, damp: real):
            """Verlet (kick0 = kick1 = dt/2) and leapfrog (kick0 = dt/2 - lead, kick1 = dt)."""
            if ti.static(fused):
                stage_drift_accel_kick(n, dt, kick0, kick1, dt / 2, damp)
            else:
                stage_drift(n, dt, kick0)
                stage_accel_kick(n, kick1, dt / 2, damp)

        @ti.kernel
        def rk4(n: ti.i32, dt: real, damp: real):
            if ti.static(fused):
                # Per-particle forces only: the four stages stay in registers.
                ti.loop_config(serialize=serial)
                for i in range(n):
                    x0, v0 = x[0, i], v[0, i]
                    a0 = accel(i, x0, v0, 0)
                    x1, v1 = x0 + dt / 2 * v0, v0 + dt / 2 * a0
                    a1 = accel(i, x1, v1, 0)
                    x2, v2 = x0 + dt / 2 * v1, v0 + dt / 2 * a1
                    a2 = accel(i, x2, v2, 0)
                    x3, v3 = x0 + dt * v2, v0 + dt * a2
                    a3 = accel(i, x3, v3, 0)
                    x[0, i] = x0 + dt / 6 * (v0 + 2 * v1 + 2 * v2 + v3)
                    v[0, i] = damp * (v0 + dt / 6 * (a0 + 2 * a1 + 2 * a2 + a3))
            else:
                stage_euler_to(n, 0, dt / 2)
                stage_euler_to(n, 1, dt / 2)
                stage_euler_to(n, 2, dt)
                ti.loop_config(serialize=serial)
                for i in range(n):
                    a3 = accel(i, x[3, i], v[3, i], 3)
                    x[0, i] += dt / 6 * (v[0, i] + 2 * v[1, i] + 2 * v[2, i] + v[3, i])
                    v[0, i] = damp * (v[0, i] + dt / 6 * (a[0, i] + 2 * a[1, i] + 2 * a[2, i] + a3))

        # -- helpers outside the tick -------------------------------------------------------------
        @ti.kernel
        def accelerations(n: ti.i32):
            """Fill the acceleration cache a[0] = A(x, v) (Verlet/leapfrog after a change)."""
            stage_accelerations(n, 0)

        @ti.kernel
        def kick(n: ti.i32, c: real):
            for i in range(n):
                v[0, i] += c * a[0, i]

        @ti.kernel
        def energy(n: ti.i32, lead: real):
            # Per-particle shares, summed on the host in a fixed order (reproducible).
            for i in range(n):
                ek = ti.cast(0.0, real)
                ep = ti.cast(0.0, real)
                if inv_mass[i] > 0:
                    vi = v[0, i] - lead * a[0, i]  # leapfrog: velocity synchronised with x
                    ek = 0.5 * vi.dot(vi) / inv_mass[i]
                    ep = -gravity[None].dot(x[0, i]) / inv_mass[i]
                for gen in ti.static(generators):
                    ep += gen.potential(i)
                state.e_kin[i] = ek
                state.e_pot[i] = ep

        # Exponent bits all ones <=> inf or NaN. Tested on the bits because fast math lets the
        # compiler assume that floats are finite (so x != x could be folded away).
        bits, exp_mask = (ti.u64, 0x7FF0000000000000) if real == ti.f64 else (ti.u32, 0x7F800000)

        @ti.func
        def non_finite(value):
            mask = bits(exp_mask)
            return (ti.bit_cast(value, bits) & mask) == mask

        @ti.kernel
        def first_non_finite(n: ti.i32) -> ti.i32:
            """Lowest index of a particle whose position or velocity is not finite, n if none."""
            first = n
            for i in range(n):
                bad = False
                for d in ti.static(range(dim)):
                    bad |= non_finite(x[0, i][d]) | non_finite(v[0, i][d])
                if bad:
                    ti.atomic_min(first, i)
            return first

        self.euler, self.semi_implicit_euler, self.midpoint = euler, semi_implicit_euler, midpoint
        self.kick_drift_kick, self.rk4 = kick_drift_kick, rk4
        self.accelerations, self.kick, self.energy, self.first_non_finite = accelerations, kick, energy, first_non_finite


class Integrator:
    """One tick of ``dt``: ``step(world, k, n, dt, damp)`` launches the tick kernel in ``k``."""

    name = ""
    order = 0
    force_evals = 0

    def step(self, world, k: StageKernels, n: int, dt: float, damp: float) -> None:
        getattr(k, self.name)(n, dt, damp)


class Euler(Integrator):
    """Explicit (forward) Euler: x += dt v; v += dt a(x, v)."""
    name, order, force_evals = "euler", 1, 1


class SemiImplicitEuler(Integrator):
    """Symplectic Euler: v += dt a(x, v) first, then the new velocity moves the particle."""
    name, order, force_evals = "semi_implicit_euler", 1, 1


class Midpoint(Integrator):
    """RK2 midpoint: evaluate at ``(x + dt/2 v, v + dt/2 a)`` and take the full step with that slope."""
    name, order, force_evals = "midpoint", 2, 2


class VelocityVerlet(Integrator):
    """v += dt/2 a; x += dt v; a = A(x, v + dt/2 a_old); v += dt/2 a. The acceleration is reused by
    the next tick; velocity-dependent forces (drag) see the half-step velocity extrapolated to the
    end of the step with the old acceleration, so the scheme stays second order under drag."""
    name, order, force_evals = "verlet", 2, 1

    def step(self, world, k, n, dt, damp):
        if not world._acc_valid:
            k.accelerations(n)
        k.kick_drift_kick(n, dt, dt / 2, dt / 2, damp)
        world._acc_valid = True


class Leapfrog(Integrator):
    """Kick-drift leapfrog with staggered velocities: the stored velocity leads the positions by
    ``world._lead`` (dt/2 after a tick). A tick first brings the lead to dt/2 (a no-op at constant dt;
    the start-up half kick after a switch), drifts, then kicks a full dt at the new positions.
    ``velocities()`` removes the lead again (``v - lead * a``)."""
    name, order, force_evals = "leapfrog", 2, 1

    def step(self, world, k, n, dt, damp):
        if not world._acc_valid:
            k.accelerations(n)
        k.kick_drift_kick(n, dt, dt / 2 - world._lead, dt, damp)
        world._acc_valid = True
        world._lead = dt / 2


class RK4(Integrator):
    """The course's RK4: accelerations at stage 0, Euler by dt/2, dt/2, dt from the base state to
    stages 1-3, then the weighted combination ``(k0 + 2 k1 + 2 k2 + k3) / 6``."""
    name, order, force_evals = "rk4", 4, 4


from .implicit import ImplicitEuler  # noqa: E402 (subclasses Integrator, defined above)

REGISTRY = {cls.name: cls for cls in (Euler, SemiImplicitEuler, Midpoint, VelocityVerlet, Leapfrog, RK4,
                                      ImplicitEuler)}
INTEGRATORS = tuple(REGISTRY)
