"""The shared stages every integrator's tick is built from, for one structure of world.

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
A parallel tick costs a launch and a wake-up of the thread pool per loop; a serial tick pays
only its work, so it wins until the work itself is tens of microseconds (the springs scene's
grid, about 8,400 entries, still ticks faster serially:
docs/architecture.md#the-figures-behind-the-codes-choices).

Compiled once per structure. The code (:class:`StageCode`: the stage ``ti.func``s and helper
kernels) depends only on the world's *structure*: the runtime, precision and dimension, serial or
parallel, whether it is fused, each generator's ``structure()`` in order, and the versions of the
field stores it reads (``arena``: a store that grew has new fields). It is built once per structure
and process, from the generators' code twins, and every world of that structure (any size, any
parameters) reuses its compiled kernels. A world's data are rows of the stores' fields, which the
kernels read as globals; a kernel takes the world's row ``w`` (and scalars) only, and every stage
and generator ``ti.func`` takes the *frame* ``d`` (:class:`Frame`: the state's fields and ``w``).
Particle loops run over the world's particle rows, ``first(d) .. first(d) + n - 1``.
:class:`Stages` is one world's pair of code and world row.

``split`` (a parallel world with a generator whose ``prepare`` is big, ``prepare_in_own_kernel``:
the Coulomb tree's build and walk). Inlined, each force evaluation of a tick would compile its own
copy of it (RK4: four). A split tick is a few launches instead: ``prepare_kernel(d, s)`` runs every
generator's ``prepare`` at row ``s`` (``s`` a run-time argument: one compile per structure, shared by
every integrator), and the integrator's body is compiled into segments, the stages between two
prepares each (see ``integrators.base.TickKernels``). Tracing a segment (``begin_segment``) makes
``prepare`` a boundary that only records its row, and the stages' loops are emitted in the segment
they belong to (``emitting``); the arithmetic and its order are those of the inlined tick, so are the
bits.
"""

import functools
from collections import namedtuple
from types import SimpleNamespace

import taichi as ti

from .. import limits
from ..runtime import RUNTIME, RuntimeCache
from ..state import ParticleState

#: What every stage and generator function of a kernel reads: the state store's fields and the
#: world's row ``w`` (the kernel's first argument). A tuple, so that ``ti.static`` takes it.
Frame = namedtuple("Frame", "w x v a inv_mass charge e_kin e_pot gravity first_row header_at header")

#: Worlds whose tick touches at most this many particle and force entries run serially on the CPU
#: (see the module docstring and ``ForceGenerator.entries``).
SERIAL_WORK = 16384


def structure_key(state: ParticleState, generators: tuple, serial: bool) -> tuple:
    """What the compiled code of a world depends on (and nothing else)."""
    return (RUNTIME.generation, RUNTIME.arch, str(state.real), state.dim, serial, state.store.version,
            tuple(gen.structure() for gen in generators))


#: structure key -> its :class:`StageCode`.
_CODE = RuntimeCache()


def stage_code(key: tuple, state: ParticleState, generators: tuple, serial: bool) -> "StageCode":
    """The structure's :class:`StageCode`, built on first use in this process (and runtime)."""
    return _CODE.get(key, lambda: StageCode(key, state, generators, serial))


class Stages:
    """One world's stages: the structure's shared :class:`StageCode` and the world's row. Built
    again when a generator is added or a store the code reads has grown (:meth:`stale`); every
    run-time parameter lives in a field."""

    def __init__(self, state: ParticleState, generators: tuple):
        work = state.capacity + sum(g.entries() for g in generators)
        serial = RUNTIME.arch == "cpu" and work <= SERIAL_WORK
        limits.check_generators(generators)  # before any kernel of the structure runs
        # the header first: taking its run may grow the state store, whose fields the code reads
        state.set_header([v for gen in generators for v in gen.header()])
        self.key = structure_key(state, generators, serial)
        self.code = stage_code(self.key, state, generators, serial)
        self.state = state
        self.generators = generators  # the world's own (the implicit solver reads their topology)
        self.w = state.world
        self.serial, self.fused = self.code.serial, self.code.fused
        self.velocity_dependent = self.code.velocity_dependent
        # what stale() compares: the stores the code reads and their versions now
        self._stores = (state.store,) + tuple(gen.store for gen in generators)
        self._versions = tuple(store.version for store in self._stores)

    def stale(self) -> bool:
        """Whether a store this code reads has grown since (its kernels read the old fields): the
        one part of the structure key that changes while the world lives (asked at every tick, so
        it compares the versions, not the key)."""
        return any(store.version != version for store, version in zip(self._stores, self._versions))

    # -- helper kernels outside the tick ----------------------------------------------------------
    def fill_accelerations(self, n: int) -> None:
        """Fill the acceleration cache a[0] = A(x, v) (Verlet, leapfrog, Forest-Ruth after a change)."""
        if self.code.split:
            self.code.prepare_kernel(self.w, 0)
        self.code.fill_accelerations(self.w, n)

    def kick(self, n: int, c: float) -> None:
        """v += c a (leapfrog's velocity lead put in or taken out)."""
        self.code.kick(self.w, n, c)

    def energy(self, n: int, lead: float) -> None:
        """Per-particle energy shares into ``e_kin``/``e_pot`` (summed on the host in a fixed order)."""
        self.code.energy(self.w, n, lead)

    def first_non_finite(self, n: int) -> int:
        """Lowest index of a particle whose position or velocity is not finite, n if none (an
        integer ``atomic_min``: the same answer on every thread count)."""
        return self.code.first_non_finite(self.w, n)


@ti.data_oriented
class SegmentTrace:
    """What tracing the segments of one split tick found: the row of each of the body's prepares, in
    order, and which segments hold a stage (``filled``; an empty one need not be launched)."""

    def __init__(self):
        self.boundaries: list[int] = []
        self.filled: dict[int, bool] = {}


class HelperKernel:
    """A helper kernel of :class:`StageCode`, read by its name from the structure's ``_kernels``
    (which makes them all on the first read)."""

    def __set_name__(self, owner, name: str):
        self.name = name

    def __get__(self, code, owner=None):
        return self if code is None else getattr(code._kernels, self.name)


class StageCode:
    """The stage functions and the helper kernels of one structure, specialised for its generator
    kinds (from their code twins); every kernel takes the world's row ``w`` first."""

    def __init__(self, key: tuple, state: ParticleState, generators: tuple, serial: bool):
        self.key = key
        self.real, self.dim, self.serial = state.real, state.dim, serial
        self.fields = dict(state.store.fields)
        twins, column = [], 0
        for j, gen in enumerate(generators):
            twins.append(gen.code_twin(f"g{j}", column, serial))
            column += 2 * len(gen.POOLS)
        self.generators = tuple(twins)
        self.fused = not any(g.coupled for g in generators)
        self.split = not serial and any(g.prepare_in_own_kernel for g in self.generators)
        self._segment, self._cursor, self._trace = None, 0, None  # the segment being traced (split only)
        self.velocity_dependent = any(g.velocity_dependent for g in generators)
        # Exponent bits all ones <=> inf or NaN. Tested on the bits because fast math lets the
        # compiler assume that floats are finite (so x != x could be folded away).
        self._bits, self._exp_mask = (ti.u64, 0x7FF0000000000000) if self.real == ti.f64 else (ti.u32, 0x7F800000)

    def frame(self, w) -> Frame:
        """The frame of the world at row ``w`` (a kernel's argument): call in Taichi scope as
        ``d = ti.static(code.frame(w))``."""
        f = self.fields
        return Frame(w, f["x"], f["v"], f["a"], f["inv_mass"], f["charge"], f["e_kin"], f["e_pot"], f["gravity"],
                     f["first"], f["header_at"], f["header"])

    @ti.func
    def first(self, d: ti.template()):
        """The world's first particle row (its particles are rows first .. first + n - 1)."""
        return d.first_row[d.w]

    # -- the acceleration ----------------------------------------------------------------------
    @ti.func
    def accel(self, d: ti.template(), i, xi, vi, s):
        """a_i = g + (sum of the generators' forces) / m_i at stage row s; zero for a fixed particle."""
        f = ti.Vector.zero(self.real, self.dim)
        for gen in ti.static(self.generators):
            f += gen.prepared_force(d, i, xi, vi, s)
        acc = ti.Vector.zero(self.real, self.dim)
        if d.inv_mass[i] > 0:
            acc = d.gravity[d.w] + d.inv_mass[i] * f
        return acc

    @ti.func
    def prepare(self, d: ti.template(), s: ti.template()):
        """Every generator's ``prepare(s)`` (springs: each spring's force once, in a parallel loop
        over the springs): called before each coupled loop that evaluates ``accel`` at row s. In a
        segment's trace, a boundary: the tick launches ``prepare_kernel(d, s)`` here."""
        if ti.static(self.in_segment()):
            ti.static(self._boundary(s))
        else:
            for gen in ti.static(self.generators):
                gen.prepare(d, s, self.serial)

    # -- the segments of a split tick (Python, evaluated while a kernel is traced) ------------------
    def begin_segment(self, k: int, trace: "SegmentTrace") -> None:
        """Trace segment ``k`` of a split tick into ``trace``."""
        trace.boundaries.clear()
        trace.filled[k] = False
        self._segment, self._cursor, self._trace = k, 0, trace

    def begin_fill(self) -> None:
        """Trace ``fill_accelerations``: in a split structure the segment after ``prepare_kernel(d, 0)``."""
        if self.split:
            self.begin_segment(1, SegmentTrace())

    def end_segment(self) -> None:
        self._segment, self._cursor, self._trace = None, 0, None

    def _boundary(self, s: int) -> None:
        self._cursor += 1
        self._trace.boundaries.append(s)

    def in_segment(self) -> bool:
        """Whether a segment of a split tick is being traced."""
        return self._segment is not None

    def emitting(self) -> bool:
        """Whether the stage being traced belongs to this kernel: always, except in a segment's
        trace, where only the stages after the segment's boundary and before the next one do."""
        if self._segment is None:
            return True
        if self._segment == self._cursor:
            self._trace.filled[self._segment] = True
            return True
        return False

    # -- stages (each a parallel loop over the particles) ---------------------------------------
    @ti.func
    def accelerations(self, d: ti.template(), n, s: ti.template()):
        """a[s] = A(x[s], v[s])."""
        self.prepare(d, s)
        if ti.static(self.emitting()):
            ti.loop_config(serialize=self.serial)
            for i in range(self.first(d), self.first(d) + n):
                d.a[s, i] = self.accel(d, i, d.x[s, i], d.v[s, i], s)

    @ti.func
    def euler_to(self, d: ti.template(), n, s: ti.template(), h):
        """a[s] at stage s, then Euler from the base state by h to stage s + 1. The positions
        written (row s + 1) are not the ones read (row s), so this is race-free in one loop."""
        self.prepare(d, s)
        if ti.static(self.emitting()):
            ti.loop_config(serialize=self.serial)
            for i in range(self.first(d), self.first(d) + n):
                ai = self.accel(d, i, d.x[s, i], d.v[s, i], s)
                d.a[s, i] = ai
                d.x[s + 1, i] = d.x[0, i] + h * d.v[s, i]
                d.v[s + 1, i] = d.v[0, i] + h * ai

    @ti.func
    def euler_update(self, d: ti.template(), n, dt, damp, semi: ti.template()):
        """Explicit (``semi`` False: x with the old v) or semi-implicit (x with the new v) Euler
        from a[0] (computed in the same loop when ``fused``), then v *= damp."""
        if ti.static(self.emitting()):
            ti.loop_config(serialize=self.serial)
            for i in range(self.first(d), self.first(d) + n):
                xi, vi = d.x[0, i], d.v[0, i]
                ai = self.accel(d, i, xi, vi, 0) if ti.static(self.fused) else d.a[0, i]
                if ti.static(semi):
                    vi += dt * ai
                    xi += dt * vi
                else:
                    xi += dt * vi
                    vi += dt * ai
                d.x[0, i] = xi
                d.v[0, i] = damp * vi

    @ti.func
    def drift(self, d: ti.template(), n, h, kick):
        """v += kick * a (the cached acceleration), then x += h v."""
        if ti.static(self.emitting()):
            ti.loop_config(serialize=self.serial)
            for i in range(self.first(d), self.first(d) + n):
                vi = d.v[0, i] + kick * d.a[0, i]
                d.v[0, i] = vi
                d.x[0, i] += h * vi

    @ti.func
    def accel_kick(self, d: ti.template(), n, kick, predict, damp):
        """a = A(x, v + predict * a_old), then v = damp (v + kick * a). The stored velocity lags x
        here; velocity-dependent forces (drag) see it extrapolated to x's time with the cached
        acceleration: O(h^2) instead of O(h). Position-only forces ignore the velocity."""
        self.prepare(d, 0)
        if ti.static(self.emitting()):
            ti.loop_config(serialize=self.serial)
            for i in range(self.first(d), self.first(d) + n):
                ai = self.accel(d, i, d.x[0, i], d.v[0, i] + predict * d.a[0, i], 0)
                d.a[0, i] = ai
                d.v[0, i] = damp * (d.v[0, i] + kick * ai)

    @ti.func
    def drift_accel_kick(self, d: ti.template(), n, h, kick0, kick1, predict, damp):
        """drift and accel_kick in one loop, for per-particle forces only (``fused``)."""
        if ti.static(self.emitting()):
            ti.loop_config(serialize=self.serial)
            for i in range(self.first(d), self.first(d) + n):
                a_old = d.a[0, i]
                vi = d.v[0, i] + kick0 * a_old
                xi = d.x[0, i] + h * vi
                ai = self.accel(d, i, xi, vi + predict * a_old, 0)
                d.x[0, i] = xi
                d.a[0, i] = ai
                d.v[0, i] = damp * (vi + kick1 * ai)

    @ti.func
    def position_drift(self, d: ti.template(), n, h, damp, last: ti.template()):
        """x += h v; in the ``last`` drift of a tick also v *= damp."""
        if ti.static(self.emitting()):
            ti.loop_config(serialize=self.serial)
            for i in range(self.first(d), self.first(d) + n):
                d.x[0, i] += h * d.v[0, i]
                if ti.static(last):
                    d.v[0, i] = damp * d.v[0, i]

    @ti.func
    def non_finite(self, value):
        mask = self._bits(self._exp_mask)
        return (ti.bit_cast(value, self._bits) & mask) == mask

    # -- helper kernels outside the tick (see the wrappers on Stages) -------------------------------
    # The helper kernels, made on first use: Taichi keeps every kernel object a process makes (with
    # the fields it reads), so a structure that never runs one makes none.
    fill_accelerations = HelperKernel()
    kick = HelperKernel()
    energy = HelperKernel()
    first_non_finite = HelperKernel()
    prepare_kernel = HelperKernel()

    @functools.cached_property
    def _kernels(self) -> SimpleNamespace:
        # Kernels are closures over this object: the fields they read are this structure's.
        code = self

        @ti.kernel
        def fill_accelerations(w: ti.i32, n: ti.i32):
            d = ti.static(code.frame(w))
            ti.static(code.begin_fill())
            code.accelerations(d, n, 0)
            ti.static(code.end_segment())

        @ti.kernel
        def kick(w: ti.i32, n: ti.i32, c: float):
            d = ti.static(code.frame(w))
            ti.loop_config(serialize=code.serial)
            for i in range(code.first(d), code.first(d) + n):
                d.v[0, i] += c * d.a[0, i]

        @ti.kernel
        def energy(w: ti.i32, n: ti.i32, lead: float):
            d = ti.static(code.frame(w))
            for gen in ti.static(code.generators):
                gen.prepare_potential(d, code.serial)
            ti.loop_config(serialize=code.serial)
            for i in range(code.first(d), code.first(d) + n):
                ek = ti.cast(0.0, code.real)
                ep = ti.cast(0.0, code.real)
                if d.inv_mass[i] > 0:
                    vi = d.v[0, i] - lead * d.a[0, i]  # leapfrog: velocity synchronised with x
                    ek = 0.5 * vi.dot(vi) / d.inv_mass[i]
                    ep = -d.gravity[d.w].dot(d.x[0, i]) / d.inv_mass[i]
                for gen in ti.static(code.generators):
                    ep += gen.potential(d, i)
                d.e_kin[i] = ek
                d.e_pot[i] = ep

        @ti.kernel
        def first_non_finite(w: ti.i32, n: ti.i32) -> ti.i32:
            d = ti.static(code.frame(w))
            found = n
            ti.loop_config(serialize=code.serial)
            for i in range(n):
                bad = False
                j = code.first(d) + i
                for k in ti.static(range(code.dim)):
                    bad |= code.non_finite(d.x[0, j][k]) | code.non_finite(d.v[0, j][k])
                if bad:
                    ti.atomic_min(found, i)
            return found

        prepare_kernel = None
        if self.split:
            @ti.kernel
            def prepare_kernel(w: ti.i32, s: ti.i32):
                d = ti.static(code.frame(w))
                for gen in ti.static(code.generators):
                    gen.prepare(d, s, code.serial)

        return SimpleNamespace(fill_accelerations=fill_accelerations, kick=kick, energy=energy,
                               first_non_finite=first_non_finite, prepare_kernel=prepare_kernel)
