"""What every integrator is: its theory (order, cost, linear stability) and its tick kernels.

An integrator is one class in one file. It declares

* ``name`` (the key in ``tq.INTEGRATORS``), ``order`` (global convergence order), ``force_evals``
  (force evaluations per tick), ``implicit``, ``symplectic`` and ``stability_limit`` (the largest
  ``z = w h`` with no growth on ``x'' = -w^2 x``; 0 = grows for every z, inf = never grows);
* ``steps`` (a partitioned scheme's drifts and kicks) or ``stability_function(w)`` (Runge-Kutta-like
  schemes: their scalar ``R(lambda h)`` on ``y' = lambda y``), from which the base class gives
  ``amplification(z)``, the spectral radius of one tick's 2x2 matrix on ``(x, v/w)`` for the
  oscillator (see ``theory``);
* ``body(st, d, n, dt, damp)``: one tick as a short list of the shared stages of ``st``
  (:class:`~taichi_quantum.integrators.stages.StageCode`) over the world's frame ``d``, ending with
  ``v *= damp``.

The base class turns the body into kernels, compiled once per structure and integrator (cached in
``TICK_KERNELS``, whichever world asks first): in a serial world one kernel runs any number of ticks
in an in-kernel loop (one launch for a whole ``run``); otherwise each launch runs one tick, its stages
consecutive top-level parallel loops (a tick loop inside a kernel would run them serially), or in a
split structure (the Coulomb tree: ``stages`` module docstring) a few launches, the body's segments
and the structure's prepare kernel between them. The same compiled body runs whether a tick comes
alone or in a batch, so ``run(k)`` and ``k`` calls of ``tick`` give the same bits. Integrators that
keep a cache (Verlet's acceleration, leapfrog's velocity lead) own it: they fill it before a batch
of ticks (``begin_batch``), and the world only tells them when the forces or the state change
(``invalidate``). (A generator's ``prepare`` is another thing: a loop at one stage of a tick.)
"""

import functools
from dataclasses import dataclass

import taichi as ti

from ..runtime import RuntimeCache
from . import theory
from .stages import SegmentTrace, StageCode, Stages


@dataclass(frozen=True)
class StepContext:
    """What a batch of ticks needs, built once per batch: the particle count ``n``, the tick ``dt``
    (s), the damping factor ``damp = damping ** dt`` applied to v after each tick and the ticks run
    before the batch."""

    n: int
    dt: float
    damp: float
    tick: int = 0  #: ticks run before this batch


@dataclass(frozen=True)
class StepFailure:
    """Returned by ``advance`` when a tick could not be applied: ``ticks_done`` ticks of the batch
    ran before it. Its system was not finite, or (``error``) the solver refused it: the world counts
    the ticks that ran, then raises ``error``."""

    ticks_done: int
    error: Exception | None = None


class Integrator:
    """Base of the integrators (see the module docstring)."""

    def __init_subclass__(cls, **kwargs):
        """Every subclass is made ``ti.data_oriented`` here, not by its own decorator: Taichi's
        wrapper resolves a property through the ``__dict__`` of the class it was applied to, so an
        undecorated subclass's own property (``ImplicitEuler.nbytes``) would read its base's. This
        base is not wrapped itself: it is never instantiated, and each wrapped class in the chain
        adds a Python call to every attribute read of a tick."""
        super().__init_subclass__(**kwargs)
        ti.data_oriented(cls)

    name = ""
    order = 0
    force_evals = 0
    implicit = False
    symplectic = False
    stability_limit = 0.0

    @property
    def lead(self) -> float:
        """How far (s) the stored velocity leads the positions (leapfrog; 0 for the others)."""
        return 0.0

    #: A partitioned scheme's tick as its drifts and kicks in order, ``("drift" | "kick", c)`` with
    #: ``c`` the fraction of h (``theory.sequence``); () for a scheme with a stability function.
    steps: tuple = ()

    @classmethod
    def amplification(cls, z: float) -> float:
        """Per-step amplification factor |lambda| on ``x'' = -w^2 x`` at ``z = w h``: the spectral
        radius of the drifts' and kicks' matrix, or ``|R(iz)|``."""
        if cls.steps:
            return theory.spectral_radius(cls.tick_matrix(z))
        return abs(cls.stability_function(1j * z))

    @classmethod
    def stability_function(cls, w: complex) -> complex:
        """R(w): one step multiplies y by R(lambda h) on ``y' = lambda y`` (Runge-Kutta-like schemes)."""
        raise NotImplementedError(f"{cls.name} has no scalar stability function")

    @classmethod
    def has_stability_function(cls) -> bool:
        return cls.stability_function.__func__ is not Integrator.stability_function.__func__

    @classmethod
    def tick_matrix(cls, z: float):
        """One undamped tick's 2x2 matrix on ``(x, v/w)`` for ``x'' = -w^2 x`` at ``z = w h``
        (docs/theory.md#linear-stability), whose spectral radius is ``amplification(z)``: the
        product of ``steps``, or ``R(iz)`` as a scaled rotation."""
        if cls.steps:
            return theory.sequence(cls.steps, z)
        return theory.rotation(cls.stability_function(1j * z))

    @classmethod
    def damped_stability_limit(cls, c: float) -> float:
        """The largest ``z = w h`` with no growth on the oscillator when each tick ends with
        ``v *= c``, ``c = damping ** h`` in [0, 1] (``c = 1``: ``stability_limit``;
        docs/theory.md#damping-and-stability). Here found from ``diag(1, c) tick_matrix(z)`` by
        Schur-Cohn (``theory.growth_onset``, cached); integrators with a closed form override it."""
        return theory.growth_onset(cls.tick_matrix, float(c))

    @classmethod
    def evals_per_tick(cls, velocity_dependent: bool) -> int:
        """Force evaluations per tick when some generator is ``velocity_dependent`` (or none is):
        ``force_evals``, unless the scheme iterates for the velocity (Forest-Ruth)."""
        return cls.force_evals

    @classmethod
    def check_generators(cls, generators) -> None:
        """Raise ValueError if this integrator cannot run a world of ``generators`` (checked before
        any kernel runs: at a switch, at ``World.add``); every explicit integrator runs any."""

    @classmethod
    def layout(cls, slots: int, dim: int, real) -> tuple[list, list]:
        """The store runs and arrays (``arena.require``'s arguments) this integrator takes in a world
        of ``slots`` particle rows, declared without taking them: its scratch (none here)."""
        return [], []

    @property
    def nbytes(self) -> int:
        """Bytes of the stores' rows this integrator holds (its scratch, once taken)."""
        return 0

    def destroy(self) -> None:
        """Give the scratch rows back (the world is closed)."""

    # -- ticks ---------------------------------------------------------------------------------
    @ti.func
    def body(self, st: ti.template(), d: ti.template(), n, dt, damp):
        """One tick (subclasses)."""
        pass

    @classmethod
    def tick_kernels(cls, code: StageCode) -> "TickKernels":
        """The tick kernels of this integrator for the structure of ``code`` (built once)."""
        return TICK_KERNELS.get((code.key, cls.name), lambda: TickKernels(cls(), code))

    def begin_batch(self, st: Stages, ctx: StepContext) -> None:
        """Called before a batch of ticks (fill a cache, put a velocity lead in)."""

    def advance(self, st: Stages, ctx: StepContext, ticks: int) -> StepFailure | None:
        """Run ``ticks`` ticks of ``ctx.dt``; ``None`` when all ran."""
        self.begin_batch(st, ctx)
        kernels = self.tick_kernels(st.code)
        if st.serial:
            kernels.run_serial(st.w, ctx.n, ctx.dt, ctx.damp, ticks)
        else:
            for _ in range(ticks):
                kernels.run_parallel(st.w, ctx.n, ctx.dt, ctx.damp)
        return None

    def invalidate(self, st: Stages | None, n: int) -> None:
        """The forces or the state are about to change outside a tick: drop what depends on them."""

    def checkpoint(self) -> dict:
        """The caches, as the snapshot stores them."""
        return {"acc_valid": False, "lead": 0.0}

    def restore(self, acc_valid: bool, lead: float) -> None:
        """Restore what :meth:`checkpoint` gave."""


class CachedAcceleration(Integrator):
    """An integrator that reuses the last tick's acceleration ``a[0] = A(x, v)`` (one force
    evaluation saved per tick); it is filled before the first tick after a change."""

    def __init__(self):
        self.acc_valid = False

    def begin_batch(self, st, ctx):
        if not self.acc_valid:
            st.fill_accelerations(ctx.n)
            self.acc_valid = True

    def invalidate(self, st, n):
        self.acc_valid = False

    def checkpoint(self):
        return {"acc_valid": self.acc_valid, "lead": 0.0}

    def restore(self, acc_valid, lead):
        self.acc_valid = acc_valid



#: (structure key, integrator name) -> its :class:`TickKernels`.
TICK_KERNELS = RuntimeCache()


class TickKernels:
    """The two tick kernels of one integrator for one structure, compiled from ``owner.body`` (a
    fresh instance of the integrator: the body reads no per-world state)."""

    def __init__(self, owner: Integrator, code: StageCode):
        self._code, self._owner = code, owner
        if code.split:
            self._segments: list = []  # segment k's kernel, made on first use
            self.trace = SegmentTrace()  # the body's prepares, recorded by a segment's trace

    # Each kernel is made on first use: Taichi keeps every kernel object a process makes (with the
    # fields it reads), and a world runs either the serial or the parallel one.
    @functools.cached_property
    def run_serial(self):
        code, owner = self._code, self._owner

        @ti.kernel
        def run_serial(w: ti.i32, n: ti.i32, dt: float, damp: float, ticks: ti.i32):
            d = ti.static(code.frame(w))
            ti.loop_config(serialize=True)
            for _ in range(ticks):
                owner.body(code, d, n, dt, damp)

        return run_serial

    @functools.cached_property
    def run_parallel(self):
        code, owner = self._code, self._owner
        if code.split:
            return self._run_split

        @ti.kernel
        def run_parallel(w: ti.i32, n: ti.i32, dt: float, damp: float):
            d = ti.static(code.frame(w))
            owner.body(code, d, n, dt, damp)

        return run_parallel

    def _segment(self, k: int):
        """Segment ``k`` of a split tick: the body's stages after its k-th prepare and before the next."""
        while len(self._segments) <= k:
            self._segments.append(self._make_segment(len(self._segments)))
        return self._segments[k]

    def _make_segment(self, k: int):
        code, owner, trace = self._code, self._owner, self.trace

        @ti.kernel
        def segment(w: ti.i32, n: ti.i32, dt: float, damp: float):
            d = ti.static(code.frame(w))
            ti.static(code.begin_segment(k, trace))
            owner.body(code, d, n, dt, damp)
            ti.static(code.end_segment())

        return segment

    def _run_split(self, w: int, n: int, dt: float, damp: float) -> None:
        """One split tick (``stages`` module docstring): segment 0, then for each prepare of the
        body the prepare kernel at its row and the next segment. Segment 0's first launch traces
        the body and so records the boundaries; a segment found empty (a body that starts with a
        prepare) is not launched again (each launch has a fixed cost, whatever its work)."""
        self._launch(0, w, n, dt, damp)
        for k, s in enumerate(tuple(self.trace.boundaries)):
            self._code.prepare_kernel(w, s)
            self._launch(k + 1, w, n, dt, damp)

    def _launch(self, k: int, *args) -> None:
        if self.trace.filled.get(k, True):  # not traced yet: its first launch traces it
            self._segment(k)(*args)
