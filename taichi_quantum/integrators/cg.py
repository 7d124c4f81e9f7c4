"""Implicit (linearised backward) Euler for stiff springs, solved matrix-free by conjugate gradients.

Backward Euler ``v1 = v0 + h M^-1 F(x1)``, ``x1 = x0 + h v1``, linearised about ``x0`` as in
Baraff & Witkin ("Large steps in cloth simulation", 1998), ``F(x1) ~ F0 + K (x1 - x0)`` with
``K = dF/dx``, is one linear system per tick for the velocity change ``dv``::

    (M - h^2 K) dv = h (F0 + h K v0),    v1 = v0 + dv,    x1 = x0 + h v1,    v <- damping^h v1

* Springs and fixed springs are implicit: ``K`` is their Jacobian, with the geometric term clamped
  for compressed springs so that ``M - h^2 K`` is symmetric positive definite (see
  ``forces.springs.SpringLaw.spring_jacobian``). It is never assembled: the CG matrix-vector product gathers
  ``K p`` per particle over its springs (``jacobian_apply``), recomputing each spring's 2x2/3x3 block
  from the positions.
* Drag, magnetism and gravity are explicit (in ``F0`` only; without springs the step is
  semi-implicit Euler). Gravity is constant, so that is exact.
  Drag's Jacobian is local and cheap, but the drag of the scenes is weak (``k1 h / m`` far below
  Euler's limit 2); magnetism's Jacobian is dense (every pair) and indefinite for attracting
  charges, which CG cannot solve. So very strong drag or magnetism still limits the step here.
* Fixed particles (``inv_mass = 0``) have ``dv = 0``: their rows of the system are the identity with
  a zero right-hand side, so every CG vector stays zero on them and the springs to them act as
  springs to a wall.
* CG is preconditioned by a smoothed-aggregation multigrid V-cycle (``amg``, ``amg_kernels``)
  where the solve is serial (the CPU, up to ``CG_SERIAL_MAX`` particles), the world has springs
  between more than ``amg.COARSE_NODES`` particles and (``preconditioner="auto"``, the default)
  they are stiff for the tick, and otherwise by the inverse of each particle's own diagonal block
  ``m I - h^2 K_ii`` (block Jacobi). It starts from ``dv = 0`` every tick (no warm start: a tick depends on the state
  ``(x, v)`` alone) and stops when the recursively updated residual reaches
  ``|r| <= tolerance |b|`` or after ``max_iterations``.
* Cost: with block Jacobi the iterations grow as the square root of the condition number
  ``~ h^2 k/m`` and with the network's size (a 64x64 hanging sheet at 1/60 s: 32 at k/m = 1e4,
  464 at 1e8); with the V-cycle they barely grow (5 and 14-16, the same at 32x32 and 128x128;
  docs/theory.md#the-multigrid-preconditioner). A tick that hits ``max_iterations`` still applies
  CG's last iterate (starting from 0, CG's iterates grow towards the solution in the A-norm, never
  beyond it, so a capped tick stays finite) and is reported.

Determinism: there are no float atomics. Every per-particle quantity is gathered; each dot product
is summed per block of ``BLOCK`` consecutive particles into a field (blocks in parallel, each in
index order) and the block sums are added in index order by one thread. The summation order
depends only on the particle count, so results are bitwise equal on any thread count. (Taichi's
scalar reduction ``total[None] += a[i]`` in a parallel loop is not: on the CPU backend a sum gives
the same bits in repeated runs at one thread count but different bits with 1, 2 and 4 threads,
since each thread's partial sum covers a different range.)

The solver (settings, last-tick statistics, scratch runs, multigrid hierarchy) belongs to the
``implicit_euler`` integrator (``ImplicitEuler.solver``; ``World.solver`` is a view of it), which the
world keeps across integrator switches; the scratch is taken on the first implicit tick and given
back by ``World.close()``. The kernels are compiled once per structure (``cg_kernels``), like the
tick kernels.
"""

import math
import warnings

from .. import _checks
from ..errors import ConvergenceWarning, SolverNotConverged
from ..runtime import RUNTIME
from .amg import COARSE_NODES, MAX_COUPLED, Hierarchy
from .amg_kernels import MultigridRuns
from .cg_kernels import (CONV, DONE, FAIL_ITERS, FAIL_RES, FAIL_TICK, FAILS, ITERS, RESID, STOP, STOP_NON_FINITE,
                         STOP_RAISE, TICKS_DONE, ScratchRuns, cg_kernels)

ON_FAILURE = ("warn", "raise")
PRECONDITIONERS = ("auto", "multigrid", "jacobi")
#: ``preconditioner="auto"`` uses the multigrid V-cycle where the stiffest spring's frequency times
#: the tick, z = h sqrt(max 4 k / m) (the bound the stability checks use), exceeds this: below it
#: block Jacobi's extra iterations cost less than the V-cycle's set-up and sweeps
#: (``python -m taichi_quantum.bench --workload implicit``, both forced:
#: docs/architecture.md#the-figures-behind-the-codes-choices).
AUTO_Z = 8.0
#: On the CPU, a world of at most this many particles solves in one serial launch per batch (the
#: multigrid V-cycle runs there): a parallel iteration costs a kernel launch, whose Python and
#: runtime overhead is more than the whole iteration's arithmetic at these sizes.
CG_SERIAL_MAX = 65536


class ImplicitSolver:
    """Settings, statistics and scratch of one world's implicit solve (``ImplicitEuler.solver``,
    seen as ``World.solver``).

    tolerance: relative residual ``|b - A dv| / |b|`` at which CG stops, in (0, 1).
    max_iterations: cap on CG iterations per tick, >= 1. on_failure: what a tick that hits the cap
    (or meets a non-finite residual) does: ``"warn"`` applies the last iterate and warns
    :class:`ConvergenceWarning`, ``"raise"`` raises :class:`SolverNotConverged` without applying it.
    Statistics of the last implicit tick: ``iterations``, ``residual`` (relative, the recursively
    updated CG residual), ``converged``; ``failures`` counts the ticks that did not converge.
    """

    def __init__(self, tolerance: float = 1e-6, max_iterations: int = 500, on_failure: str = "warn",
                 preconditioner: str = "auto"):
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.on_failure = on_failure
        self.preconditioner = preconditioner
        # the multigrid topology of the last solve: for which (stages, particle count), its Hierarchy
        # (None where the V-cycle cannot apply), the host's inv_mass, and its store runs once used
        self._topology = self._hierarchy = self._inv_mass = self._levels = self._last = None
        self._multigrid_on = False  # whether the last solve used the V-cycle
        self._last = None  # (stages, particles, h) of the last solve, for ``z``
        self.iterations = 0  #: CG iterations of the last implicit tick
        self.residual = 0.0  #: relative residual reached by the last implicit tick
        self.converged = True  #: whether the last implicit tick reached the tolerance
        self.failures = 0  #: implicit ticks that did not converge, in total
        self._scratch = None  # the scratch store's runs, taken on the first implicit tick

    # -- settings ----------------------------------------------------------------------------------
    @property
    def tolerance(self) -> float:
        return self._tolerance

    @tolerance.setter
    def tolerance(self, value: float) -> None:
        self._tolerance = _checks.scalar(value, "tolerance", 0.0, 1.0, low_open=True, high_open=True)

    @property
    def max_iterations(self) -> int:
        return self._max_iterations

    @max_iterations.setter
    def max_iterations(self, value: int) -> None:
        self._max_iterations = _checks.count(value, "max_iterations", 1)

    @property
    def on_failure(self) -> str:
        return self._on_failure

    @on_failure.setter
    def on_failure(self, value: str) -> None:
        self._on_failure = _checks.choice(value, "on_failure", ON_FAILURE)

    @property
    def preconditioner(self) -> str:
        """``"multigrid"``: an aggregation multigrid V-cycle (``integrators.amg``), whose iterations
        barely grow with stiffness or size, where the world has springs between more than
        ``amg.COARSE_NODES`` particles and solves serially (the CPU, up to ``CG_SERIAL_MAX``
        particles); block Jacobi elsewhere. ``"jacobi"``: each particle's own block everywhere.
        ``"auto"`` (the default): the V-cycle where it applies and the springs are stiff for the
        tick (z = h omega_max > ``AUTO_Z``), block Jacobi otherwise, the cheaper of the two."""
        return self._preconditioner

    @preconditioner.setter
    def preconditioner(self, value: str) -> None:
        self._preconditioner = _checks.choice(value, "preconditioner", PRECONDITIONERS)

    @property
    def levels(self) -> tuple[int, ...]:
        """Node counts of the multigrid levels the last solve used, finest first (() for block Jacobi)."""
        return tuple(self._hierarchy.sizes) if self._multigrid_on else ()

    @property
    def z(self) -> float | None:
        """How stiff the last solve's system is: ``z = h omega_max``, with ``omega_max^2`` the springs'
        bound on the largest eigenvalue of ``M^-1 K`` (``max_frequency_squared``, at the springs'
        current parameters); ``"auto"`` takes the V-cycle above ``AUTO_Z``. None before a solve."""
        return None if self._last is None else self._stiffness(*self._last)

    @staticmethod
    def _stiffness(stages, n: int, h: float, inv_mass=None) -> float:
        inv_mass = stages.state.read("inv_mass", n) if inv_mass is None else inv_mass
        return h * math.sqrt(sum(g.max_frequency_squared(inv_mass) for g in stages.generators
                                 if g.implicit_role == "jacobian"))

    # -- snapshots ---------------------------------------------------------------------------------
    #: The settings, then the last-tick statistics (restored too, so a restored world reads the
    #: same numbers before its next tick).
    SETTINGS = ("tolerance", "max_iterations", "on_failure", "preconditioner")
    STATISTICS = ("iterations", "residual", "converged", "failures")

    def checkpoint(self) -> dict:
        return {name: getattr(self, name) for name in self.SETTINGS + self.STATISTICS}

    @classmethod
    def check_checkpoint(cls, saved: dict) -> None:
        """Raise ValueError/TypeError unless ``saved`` could have come from :meth:`checkpoint` (the
        settings are checked by a throw-away solver's own setters, which allocate nothing)."""
        unknown = sorted(set(saved) - set(cls.SETTINGS + cls.STATISTICS))
        if unknown:
            raise ValueError(f"unknown integrator settings {unknown} (this version has "
                             f"{sorted(cls.SETTINGS + cls.STATISTICS)})")
        cls(**{k: v for k, v in saved.items() if k in cls.SETTINGS})
        kinds = {"iterations": (int,), "residual": (int, float), "converged": (bool,), "failures": (int,)}
        for name, allowed in kinds.items():
            value = saved.get(name, allowed[0]())
            if isinstance(value, bool) != (allowed == (bool,)) or not isinstance(value, allowed):
                raise TypeError(f"solver statistic {name!r} must be a {allowed[-1].__name__}, got {value!r}")

    def restore(self, saved: dict) -> None:
        """Restore what :meth:`checkpoint` gave (checked by :meth:`check_checkpoint`)."""
        for name, value in saved.items():
            setattr(self, name, float(value) if name == "residual" else value)

    # -- lifetime ----------------------------------------------------------------------------------
    @property
    def nbytes(self) -> int:
        """Bytes of the stores' rows the solver holds: the CG scratch from the first implicit tick
        on (``cg_kernels.scratch_layout``), the V-cycle's once it ran; 0 after ``destroy``."""
        return sum(runs.nbytes for runs in (self._scratch, self._levels) if runs is not None)

    def destroy(self) -> None:
        """Give the scratch and multigrid runs back (``World.close`` calls this)."""
        if self._scratch is not None:
            self._scratch.release()
        if self._levels is not None:
            self._levels.release()
        self._scratch = self._levels = None
        self._topology = self._hierarchy = self._inv_mass = None
        self._multigrid_on = False

    # -- a batch of ticks --------------------------------------------------------------------------
    def solve(self, stages, ctx, ticks: int) -> tuple[int, SolverNotConverged | None]:
        """Run ``ticks`` implicit ticks (see the module docstring and ``cg_kernels``), from tick
        number ``ctx.tick + 1``; returns how many were applied and the error to raise, if any. Fewer
        than ``ticks`` and no error: the next one's system was not finite (the state had already
        blown up: the caller reports the divergence). A tick that did not converge warns
        (:class:`ConvergenceWarning`, once per batch with the last such tick) or, with
        ``on_failure="raise"``, stops the batch there with a :class:`SolverNotConverged` for the
        caller to raise (the ticks before it stay applied)."""
        if self._scratch is None or self._scratch.state is not stages.state:
            self._scratch = ScratchRuns(stages.state)
        serial = stages.serial or (RUNTIME.arch == "cpu" and stages.state.capacity <= CG_SERIAL_MAX)
        n, h = ctx.n, ctx.dt
        self._last = (stages, n, h)
        levels, multigrid = self._multigrid(stages, n, serial, h)
        kern = cg_kernels(stages.code, serial, multigrid)
        raising = int(self._on_failure == "raise")
        world = (stages.w,) + self._scratch.args()
        kern.start_batch(world[-1])
        if serial:
            runs = world + levels.args() if multigrid else world
            kern.run_serial(*runs, n, h, h * h, ctx.damp, ticks, self._tolerance, self._max_iterations, raising)
            stats = self._scratch.stats()
        else:
            stats = self._parallel_batch(kern, world, ctx, ticks, raising)
        return self._report(stats, ctx.tick)

    def _multigrid(self, stages, n: int, serial: bool, h: float):
        """The V-cycle's pack for this world and whether it applies to this batch of ``h`` ticks.
        It can apply to a serial solve of more than ``amg.COARSE_NODES`` particles with springs
        between them (up to ``amg.MAX_COUPLED`` spring generators); ``"auto"`` then also asks for
        z > ``AUTO_Z``. The hierarchy is built once per stages and particle count; elsewhere there
        is no pack (None) and CG uses block Jacobi."""
        topology = (stages, n)
        if self._topology is None or self._topology[0] is not stages or self._topology[1] != n:
            coupled = [g.coupling() for g in stages.generators if g.implicit_role == "jacobian" and g.coupled]
            hierarchy = None
            if serial and n > COARSE_NODES and 0 < len(coupled) <= MAX_COUPLED:
                hierarchy = Hierarchy(n, coupled)
                hierarchy = hierarchy if hierarchy.usable else None
            if self._levels is not None:
                self._levels.release()
            self._topology, self._hierarchy, self._levels = topology, hierarchy, None
            self._inv_mass = stages.state.read("inv_mass", n) if hierarchy is not None else None
        on = self._hierarchy is not None and self._preconditioner != "jacobi"
        if on and self._preconditioner == "auto":
            on = self._stiffness(stages, n, h, self._inv_mass) > AUTO_Z
        if on and self._levels is None:
            self._levels = MultigridRuns(self._hierarchy, stages.state.dim, stages.state.real)
        self._multigrid_on = on
        return (self._levels if on else None), on

    def _parallel_batch(self, kern, world: tuple, ctx, ticks: int, raising: int):
        """One launch per stage; the convergence flag is read back after a chunk of iterations (the
        last tick's count, doubling while more are due; iterations past convergence are no-ops)."""
        n, h, tol, cap = ctx.n, ctx.dt, self._tolerance, self._max_iterations
        for tick in range(ticks):
            kern.setup_kernel(*world, n, h, tol)
            stats, launched, chunk = self._scratch.stats(), 0, max(1, self.iterations)
            while not stats[DONE] and launched < cap:
                for _ in range(min(chunk, cap - launched)):
                    kern.iterate_kernel(*world, n, h * h, tol, cap)
                launched += min(chunk, cap - launched)
                chunk *= 2
                stats = self._scratch.stats()
            kern.finish_kernel(*world, n, h, ctx.damp, tol, raising, tick)
            stats = self._scratch.stats()
            self.iterations = int(stats[ITERS])
            if stats[STOP]:
                break
        return stats

    def _report(self, stats, first_tick: int) -> tuple[int, SolverNotConverged | None]:
        """Take the batch's statistics back; warn for the ticks that did not converge (or return
        the error that stopped the batch)."""
        stop = int(stats[STOP])
        self.iterations, self.converged = int(stats[ITERS]), bool(stats[CONV])
        self.residual = math.nan if stop == STOP_NON_FINITE else float(stats[RESID])
        self.failures += int(stats[FAILS])
        done = int(stats[TICKS_DONE])
        iterations, residual = int(stats[FAIL_ITERS]), float(stats[FAIL_RES])
        tick = first_tick + 1 + int(stats[FAIL_TICK])
        if stop == STOP_RAISE:
            return done, SolverNotConverged(iterations, residual, self._tolerance)
        failed = int(stats[FAILS]) - (stop == STOP_NON_FINITE)
        if failed > 0:
            more = f" ({failed} ticks of this batch did not converge)" if failed > 1 else ""
            warnings.warn(f"implicit_euler: CG stopped at relative residual {residual:.3g} after {iterations} "
                          f"iterations (tolerance {self._tolerance:.3g}) at tick {tick}; the tick used the last "
                          f"iterate{more}", ConvergenceWarning, stacklevel=5)
        return done, None


