"""Integrators: each one is a short list of stage kernels.

All of them advance the state ``(x, v)`` in row 0 of the particle fields by one tick ``dt``; the
acceleration of particle i is ``A_i(x, v) = g + F_i(x, v) / m_i`` (zero for a fixed particle), with the
force gathered from every registered generator inside the kernel that needs it. Damping is applied
once per tick after the step as ``v *= damping ** dt`` (see ``World.damping``).

Kernel launches per tick (coupled = some generator reads other particles, i.e. springs/magnetism):

=====================  ======================================  =========  ===========
integrator             scheme                                  launches   force evals
=====================  ======================================  =========  ===========
euler                  x += dt v;  v += dt a(x, v)             2 (1)      1
semi_implicit_euler    v += dt a(x, v);  x += dt v             2 (1)      1
midpoint               stage at x + dt/2 v, then full step     2          2
verlet                 kick dt/2, drift, a(x'), kick dt/2      2 (1)      1 (cached)
leapfrog               drift, a(x'), kick dt (v half a step     2 (1)      1 (cached)
                       ahead of x)
rk4                    the course's stage scheme               4 (1)      4
=====================  ======================================  =========  ===========

(in brackets: when no generator is coupled, the stages are fused into one launch and the
intermediate stages never go through memory).
"""

import taichi as ti

from .state import ParticleState


class StageKernels:
    """The Taichi kernels of one world, specialised for its set of force generators.

    Built again (and so recompiled on first use) only when a generator is added; every run-time
    parameter is a kernel argument or a field, so nothing else triggers a compile.
    """

    def __init__(self, state: ParticleState, generators: tuple):
        self.fused = not any(g.coupled for g in generators)
        real, dim = state.real, state.dim
        vec = ti.types.vector(dim, real)
        x, v, a, inv_mass = state.x, state.v, state.a, state.inv_mass

        @ti.func
        def accel(i, xi, vi, s, g):
            """a_i = g + (sum of the generators' forces) / m_i; zero for a fixed particle."""
            f = ti.Vector.zero(real, dim)
            for gen in ti.static(generators):
                f += gen.force(i, xi, vi, s)
            acc = ti.Vector.zero(real, dim)
            if inv_mass[i] > 0:
                acc = g + inv_mass[i] * f
            return acc

        @ti.kernel
        def accelerations(n: ti.i32, s: ti.i32, g: vec):
            for i in range(n):
                a[s, i] = accel(i, x[s, i], v[s, i], s, g)

        @ti.kernel
        def euler(n: ti.i32, dt: real, g: vec, damp: real, semi: ti.template()):
            for i in range(n):
                xi, vi = x[0, i], v[0, i]
                ai = accel(i, xi, vi, 0, g) if ti.static(self.fused) else a[0, i]
                if ti.static(semi):
                    vi += dt * ai
                    xi += dt * vi
                else:
                    xi += dt * vi
                    vi += dt * ai
                x[0, i] = xi
                v[0, i] = damp * vi

        @ti.kernel
        def rk_stage(n: ti.i32, s: ti.i32, h: real, g: vec):
            # a[s] at stage s, then Euler from the base state by h to stage s + 1. The positions
            # written (row s + 1) are not the ones read (row s), so one launch is race-free.
            for i in range(n):
                ai = accel(i, x[s, i], v[s, i], s, g)
                a[s, i] = ai
                x[s + 1, i] = x[0, i] + h * v[s, i]
                v[s + 1, i] = v[0, i] + h * ai

        @ti.kernel
        def rk4_finish(n: ti.i32, dt: real, g: vec, damp: real):
            for i in range(n):
                a3 = accel(i, x[3, i], v[3, i], 3, g)
                x[0, i] += dt / 6 * (v[0, i] + 2 * v[1, i] + 2 * v[2, i] + v[3, i])
                v[0, i] = damp * (v[0, i] + dt / 6 * (a[0, i] + 2 * a[1, i] + 2 * a[2, i] + a3))

        @ti.kernel
        def rk4_fused(n: ti.i32, dt: real, g: vec, damp: real):
            # Per-particle forces only: the four stages stay in registers.
            for i in range(n):
                x0, v0 = x[0, i], v[0, i]
                a0 = accel(i, x0, v0, 0, g)
                x1, v1 = x0 + dt / 2 * v0, v0 + dt / 2 * a0
                a1 = accel(i, x1, v1, 0, g)
                x2, v2 = x0 + dt / 2 * v1, v0 + dt / 2 * a1
                a2 = accel(i, x2, v2, 0, g)
                x3, v3 = x0 + dt * v2, v0 + dt * a2
                a3 = accel(i, x3, v3, 0, g)
                x[0, i] = x0 + dt / 6 * (v0 + 2 * v1 + 2 * v2 + v3)
                v[0, i] = damp * (v0 + dt / 6 * (a0 + 2 * a1 + 2 * a2 + a3))

        @ti.kernel
        def midpoint_finish(n: ti.i32, dt: real, g: vec, damp: real):
            for i in range(n):
                a1 = accel(i, x[1, i], v[1, i], 1, g)
                x[0, i] += dt * v[1, i]
                v[0, i] = damp * (v[0, i] + dt * a1)

        @ti.kernel
        def drift(n: ti.i32, dt: real, kick: real):
            # v += kick * a (the cached acceleration at x), then x += dt v.
            for i in range(n):
                vi = v[0, i] + kick * a[0, i]
                v[0, i] = vi
                x[0, i] += dt * vi

        @ti.kernel
        def accel_kick(n: ti.i32, kick: real, g: vec, damp: real):
            for i in range(n):
                ai = accel(i, x[0, i], v[0, i], 0, g)
                a[0, i] = ai
                v[0, i] = damp * (v[0, i] + kick * ai)

        @ti.kernel
        def drift_accel_kick(n: ti.i32, dt: real, kick0: real, kick1: real, g: vec, damp: real):
            # drift + accel_kick in one launch for per-particle forces.
            for i in range(n):
                vi = v[0, i] + kick0 * a[0, i]
                xi = x[0, i] + dt * vi
                ai = accel(i, xi, vi, 0, g)
                x[0, i] = xi
                a[0, i] = ai
                v[0, i] = damp * (vi + kick1 * ai)

        @ti.kernel
        def kick(n: ti.i32, c: real):
            for i in range(n):
                v[0, i] += c * a[0, i]

        @ti.kernel
        def energy(n: ti.i32, g: vec, lead: real):
            # Per-particle shares, summed on the host in a fixed order (reproducible).
            for i in range(n):
                ek = ti.cast(0.0, real)
                ep = ti.cast(0.0, real)
                if inv_mass[i] > 0:
                    vi = v[0, i] - lead * a[0, i]  # leapfrog: velocity synchronised with x
                    ek = 0.5 * vi.dot(vi) / inv_mass[i]
                    ep = -g.dot(x[0, i]) / inv_mass[i]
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

        self.accelerations, self.euler, self.rk_stage = accelerations, euler, rk_stage
        self.rk4_finish, self.rk4_fused, self.midpoint_finish = rk4_finish, rk4_fused, midpoint_finish
        self.drift, self.accel_kick, self.drift_accel_kick = drift, accel_kick, drift_accel_kick
        self.kick, self.energy, self.first_non_finite = kick, energy, first_non_finite


class Integrator:
    """One tick of ``dt``: ``step(world, k, n, dt, g, damp)`` launches the stage kernels ``k``."""

    name = ""
    order = 0
    force_evals = 0
    #: True for the schemes that keep an acceleration in ``a[0]`` from one tick to the next.
    caches_acceleration = False

    def step(self, world, k: StageKernels, n: int, dt: float, g, damp: float) -> None:
        raise NotImplementedError


class Euler(Integrator):
    name, order, force_evals = "euler", 1, 1
    semi = False

    def step(self, world, k, n, dt, g, damp):
        if not k.fused:
            k.accelerations(n, 0, g)
        k.euler(n, dt, g, damp, self.semi)


class SemiImplicitEuler(Euler):
    """Symplectic Euler: the velocity is updated first and the new velocity moves the particle."""
    name = "semi_implicit_euler"
    semi = True


class Midpoint(Integrator):
    """RK2 midpoint: evaluate at ``(x + dt/2 v, v + dt/2 a)`` and take the full step with that slope."""
    name, order, force_evals = "midpoint", 2, 2

    def step(self, world, k, n, dt, g, damp):
        k.rk_stage(n, 0, dt / 2, g)
        k.midpoint_finish(n, dt, g, damp)


class VelocityVerlet(Integrator):
    """v += dt/2 a; x += dt v; a = A(x, v); v += dt/2 a. The acceleration is reused by the next
    tick (velocity-dependent forces such as drag see the half-step velocity)."""
    name, order, force_evals = "verlet", 2, 1
    caches_acceleration = True

    def step(self, world, k, n, dt, g, damp):
        if not world._acc_valid:
            k.accelerations(n, 0, g)
        if k.fused:
            k.drift_accel_kick(n, dt, dt / 2, dt / 2, g, damp)
        else:
            k.drift(n, dt, dt / 2)
            k.accel_kick(n, dt / 2, g, damp)
        world._acc_valid = True


class Leapfrog(Integrator):
    """Kick-drift leapfrog with staggered velocities: the stored velocity leads the positions by
    ``world._lead`` (dt/2 after a tick). A tick first brings the lead to dt/2 (a no-op at constant dt;
    the start-up half kick after a switch), drifts, then kicks a full dt at the new positions.
    ``velocities()`` removes the lead again (``v - lead * a``)."""
    name, order, force_evals = "leapfrog", 2, 1
    caches_acceleration = True

    def step(self, world, k, n, dt, g, damp):
        if not world._acc_valid:
            k.accelerations(n, 0, g)
        if k.fused:
            k.drift_accel_kick(n, dt, dt / 2 - world._lead, dt, g, damp)
        else:
            k.drift(n, dt, dt / 2 - world._lead)
            k.accel_kick(n, dt, g, damp)
        world._acc_valid = True
        world._lead = dt / 2


class RK4(Integrator):
    """The course's RK4: accelerations at stage 0, Euler by dt/2, dt/2, dt from the base state to
    stages 1-3, then the weighted combination ``(k0 + 2 k1 + 2 k2 + k3) / 6``."""
    name, order, force_evals = "rk4", 4, 4

    def step(self, world, k, n, dt, g, damp):
        if k.fused:
            k.rk4_fused(n, dt, g, damp)
            return
        k.rk_stage(n, 0, dt / 2, g)
        k.rk_stage(n, 1, dt / 2, g)
        k.rk_stage(n, 2, dt, g)
        k.rk4_finish(n, dt, g, damp)


REGISTRY = {cls.name: cls for cls in (Euler, SemiImplicitEuler, Midpoint, VelocityVerlet, Leapfrog, RK4)}
INTEGRATORS = tuple(REGISTRY)
