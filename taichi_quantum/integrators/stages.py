"""The shared stages every integrator's tick is built from, for one world's set of generators.

A stage is a ``@ti.func`` holding one parallel loop over the particles; an integrator's tick body
(``Integrator.body``) is a short list of stages, and a tick kernel runs that body once or many
times (see ``integrators.base``). The acceleration of particle i is ``A_i(x, v) = g + F_i(x, v) / m_i``
(zero for a fixed particle), with the force gathered from every registered generator inside the
stage that needs it: one launch evaluates every generator, in a fixed order. A coupled stage first
runs the generators' ``prepare`` at the row it reads (its own parallel loop, e.g. over the springs:
each spring's force evaluated once), then gathers per particle (``prepared_force``).

``fused`` (no generator is coupled, i.e. every force depends on the particle's own state only):
an integrator may then run its whole tick in one loop and keep intermediate stages in registers.
``serial`` (on the CPU, a world whose tick touches at most ``SERIAL_WORK`` particle and force
entries): the loops run on the launching thread, and a whole ``run`` of ticks is one launch.
A parallel tick costs a launch and a wake-up of the thread pool per loop (measured on the 2-core
machine: 45-51 us per tick for 256 oscillators, against 1-6 us serially); a serial tick pays
only its work, so it wins until the work itself is tens of microseconds (the springs scene's
972 particles on 3,701 springs, about 8,400 entries, ran 4 RK4 ticks in 431 us serially and
650 us in parallel).
"""

import taichi as ti

from ..runtime import RUNTIME
from ..state import ParticleState

#: Worlds whose tick touches at most this many particle and force entries run serially on the CPU
#: (see the module docstring and ``ForceGenerator.entries``).
SERIAL_WORK = 16384


@ti.data_oriented
class Stages:
    """The stage functions and the helper kernels (acceleration cache, kick, energy, finiteness) of
    one world, specialised for its generators. Built again (recompiled on first use) only when a
    generator is added; every run-time parameter is a kernel argument or a field."""

    def __init__(self, state: ParticleState, generators: tuple):
        self.state = state
        self.generators = generators
        self.real, self.dim = state.real, state.dim
        self.x, self.v, self.a = state.x, state.v, state.a
        self.inv_mass, self.gravity = state.inv_mass, state.gravity
        self.fused = not any(g.coupled for g in generators)
        self.velocity_dependent = any(g.velocity_dependent for g in generators)
        work = state.capacity + sum(g.entries() for g in generators)
        self.serial = RUNTIME.arch == "cpu" and work <= SERIAL_WORK
        # Exponent bits all ones <=> inf or NaN. Tested on the bits because fast math lets the
        # compiler assume that floats are finite (so x != x could be folded away).
        self._bits, self._exp_mask = (ti.u64, 0x7FF0000000000000) if self.real == ti.f64 else (ti.u32, 0x7F800000)

    # -- the acceleration ----------------------------------------------------------------------
    @ti.func
    def accel(self, i, xi, vi, s):
        """a_i = g + (sum of the generators' forces) / m_i at stage row s; zero for a fixed particle."""
        f = ti.Vector.zero(self.real, self.dim)
        for gen in ti.static(self.generators):
            f += gen.prepared_force(i, xi, vi, s)
        acc = ti.Vector.zero(self.real, self.dim)
        if self.inv_mass[i] > 0:
            acc = self.gravity[None] + self.inv_mass[i] * f
        return acc

    @ti.func
    def prepare(self, s):
        """Every generator's ``prepare(s)`` (springs: each spring's force once, in a parallel loop
        over the springs): called before each coupled loop that evaluates ``accel`` at row s."""
        for gen in ti.static(self.generators):
            gen.prepare(s, self.serial)

    # -- stages (each a parallel loop over the particles) ---------------------------------------
    @ti.func
    def accelerations(self, n, s):
        """a[s] = A(x[s], v[s])."""
        self.prepare(s)
        ti.loop_config(serialize=self.serial)
        for i in range(n):
            self.a[s, i] = self.accel(i, self.x[s, i], self.v[s, i], s)

    @ti.func
    def euler_to(self, n, s, h):
        """a[s] at stage s, then Euler from the base state by h to stage s + 1. The positions
        written (row s + 1) are not the ones read (row s), so this is race-free in one loop."""
        self.prepare(s)
        ti.loop_config(serialize=self.serial)
        for i in range(n):
            ai = self.accel(i, self.x[s, i], self.v[s, i], s)
            self.a[s, i] = ai
            self.x[s + 1, i] = self.x[0, i] + h * self.v[s, i]
            self.v[s + 1, i] = self.v[0, i] + h * ai

    @ti.func
    def euler_update(self, n, dt, damp, semi: ti.template()):
        """Explicit (``semi`` False: x with the old v) or semi-implicit (x with the new v) Euler
        from a[0] (computed in the same loop when ``fused``), then v *= damp."""
        ti.loop_config(serialize=self.serial)
        for i in range(n):
            xi, vi = self.x[0, i], self.v[0, i]
            ai = self.accel(i, xi, vi, 0) if ti.static(self.fused) else self.a[0, i]
            if ti.static(semi):
                vi += dt * ai
                xi += dt * vi
            else:
                xi += dt * vi
                vi += dt * ai
            self.x[0, i] = xi
            self.v[0, i] = damp * vi

    @ti.func
    def drift(self, n, h, kick):
        """v += kick * a (the cached acceleration), then x += h v."""
        ti.loop_config(serialize=self.serial)
        for i in range(n):
            vi = self.v[0, i] + kick * self.a[0, i]
            self.v[0, i] = vi
            self.x[0, i] += h * vi

    @ti.func
    def accel_kick(self, n, kick, predict, damp):
        """a = A(x, v + predict * a_old), then v = damp (v + kick * a). The stored velocity lags x
        here; velocity-dependent forces (drag) see it extrapolated to x's time with the cached
        acceleration: O(h^2) instead of O(h). Position-only forces ignore the velocity."""
        self.prepare(0)
        ti.loop_config(serialize=self.serial)
        for i in range(n):
            ai = self.accel(i, self.x[0, i], self.v[0, i] + predict * self.a[0, i], 0)
            self.a[0, i] = ai
            self.v[0, i] = damp * (self.v[0, i] + kick * ai)

    @ti.func
    def drift_accel_kick(self, n, h, kick0, kick1, predict, damp):
        """drift and accel_kick in one loop, for per-particle forces only (``fused``)."""
        ti.loop_config(serialize=self.serial)
        for i in range(n):
            a_old = self.a[0, i]
            vi = self.v[0, i] + kick0 * a_old
            xi = self.x[0, i] + h * vi
            ai = self.accel(i, xi, vi + predict * a_old, 0)
            self.x[0, i] = xi
            self.a[0, i] = ai
            self.v[0, i] = damp * (vi + kick1 * ai)

    @ti.func
    def position_drift(self, n, h, damp, last: ti.template()):
        """x += h v; in the ``last`` drift of a tick also v *= damp."""
        ti.loop_config(serialize=self.serial)
        for i in range(n):
            self.x[0, i] += h * self.v[0, i]
            if ti.static(last):
                self.v[0, i] = damp * self.v[0, i]

    # -- helper kernels outside the tick ----------------------------------------------------------
    @ti.kernel
    def fill_accelerations(self, n: ti.i32):
        """Fill the acceleration cache a[0] = A(x, v) (Verlet, leapfrog, Forest-Ruth after a change)."""
        self.accelerations(n, 0)

    @ti.kernel
    def kick(self, n: ti.i32, c: float):
        """v += c a (leapfrog's velocity lead put in or taken out)."""
        ti.loop_config(serialize=self.serial)
        for i in range(n):
            self.v[0, i] += c * self.a[0, i]

    @ti.kernel
    def energy(self, n: ti.i32, lead: float):
        """Per-particle energy shares into ``e_kin``/``e_pot`` (summed on the host in a fixed order)."""
        ti.loop_config(serialize=self.serial)
        for i in range(n):
            ek = ti.cast(0.0, self.real)
            ep = ti.cast(0.0, self.real)
            if self.inv_mass[i] > 0:
                vi = self.v[0, i] - lead * self.a[0, i]  # leapfrog: velocity synchronised with x
                ek = 0.5 * vi.dot(vi) / self.inv_mass[i]
                ep = -self.gravity[None].dot(self.x[0, i]) / self.inv_mass[i]
            for gen in ti.static(self.generators):
                ep += gen.potential(i)
            self.state.e_kin[i] = ek
            self.state.e_pot[i] = ep

    @ti.func
    def non_finite(self, value):
        mask = self._bits(self._exp_mask)
        return (ti.bit_cast(value, self._bits) & mask) == mask

    @ti.kernel
    def first_non_finite(self, n: ti.i32) -> ti.i32:
        """Lowest index of a particle whose position or velocity is not finite, n if none (an
        integer ``atomic_min``: the same answer on every thread count)."""
        first = n
        ti.loop_config(serialize=self.serial)
        for i in range(n):
            bad = False
            for d in ti.static(range(self.dim)):
                bad |= self.non_finite(self.x[0, i][d]) | self.non_finite(self.v[0, i][d])
            if bad:
                ti.atomic_min(first, i)
        return first
