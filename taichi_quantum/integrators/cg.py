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
* CG is preconditioned by the inverse of each particle's own diagonal block ``m I - h^2 K_ii``
  (block Jacobi), starts from ``dv = 0`` every tick (no warm start: a tick depends on the state
  ``(x, v)`` alone) and stops when the recursively updated residual reaches
  ``|r| <= tolerance |b|`` or after ``max_iterations``.
* Cost: an iteration is one matrix-free product plus three deterministic reductions, one kernel
  launch. Block Jacobi leaves the condition number of a stiff network growing with its size, so
  the iterations do too (measured on hanging grids at 1/60 s, tolerance 1e-6: about 8 per tick at
  k/m = 1e3; at k/m = 1e8 about 1,000 for 64x64 and 1,800 for 256x256 particles in 2-D motion, but
  only one per row, 31, for a 32x32 grid moving straight down). A tick that hits ``max_iterations``
  still applies CG's last iterate (starting from 0, CG's iterates grow towards the solution in the
  A-norm, never beyond it; capped runs measured stayed finite) and is reported.

Determinism: there are no float atomics. Every per-particle quantity is gathered; each dot product
is summed per block of ``BLOCK`` consecutive particles into a field (blocks in parallel, each in
index order) and the block sums are added in index order by one thread. The summation order
depends only on the particle count, so results are bitwise equal on any thread count. (Taichi's
scalar reduction ``total[None] += a[i]`` in a parallel loop is not: measured on the CPU backend, a
sum of 2^20 numbers gave the same bits in repeated runs at one thread count but different bits
with 1, 2 and 4 threads, since each thread's partial sum covers a different range.)

The solver's settings, last-tick statistics and scratch arrays live on the world
(``World.solver``, an :class:`ImplicitSolver`), so they survive switching integrators; the arrays
are allocated on the first implicit tick and dropped by ``World.close()``. The kernels are compiled
once per structure (``cg_kernels``), like the tick kernels.
"""

import functools
import math
import warnings

import taichi as ti

from .. import _checks
from ..errors import ConvergenceWarning, SolverNotConverged

#: Particles per block of the deterministic dot-product reduction.
BLOCK = 64

ON_FAILURE = ("warn", "raise")


class ImplicitSolver:
    """Settings, statistics and scratch arrays of one world's implicit solve (``World.solver``).

    tolerance: relative residual ``|b - A dv| / |b|`` at which CG stops, in (0, 1).
    max_iterations: cap on CG iterations per tick, >= 1. on_failure: what a tick that hits the cap
    (or meets a non-finite residual) does: ``"warn"`` applies the last iterate and warns
    :class:`ConvergenceWarning`, ``"raise"`` raises :class:`SolverNotConverged` without applying it.
    Statistics of the last implicit tick: ``iterations``, ``residual`` (relative, the recursively
    updated CG residual), ``converged``; ``failures`` counts the ticks that did not converge.
    """

    def __init__(self, tolerance: float = 1e-6, max_iterations: int = 500, on_failure: str = "warn"):
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.on_failure = on_failure
        self.iterations = 0  #: CG iterations of the last implicit tick
        self.residual = 0.0  #: relative residual reached by the last implicit tick
        self.converged = True  #: whether the last implicit tick reached the tolerance
        self.failures = 0  #: implicit ticks that did not converge, in total
        self._arrays = None  # the scratch arrays' pack, allocated on the first implicit tick

    # -- settings ----------------------------------------------------------------------------------
    @property
    def tolerance(self) -> float:
        return self._tolerance

    @tolerance.setter
    def tolerance(self, value: float) -> None:
        tol = _checks.scalar(value, "tolerance")
        if not 0.0 < tol < 1.0:
            raise ValueError(f"tolerance must be in (0, 1), got {tol}")
        self._tolerance = tol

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
        if value not in ON_FAILURE:
            raise ValueError(f"on_failure must be one of {ON_FAILURE}, got {value!r}")
        self._on_failure = value

    # -- snapshots ---------------------------------------------------------------------------------
    #: The settings, then the last-tick statistics (restored too, so a restored world reads the
    #: same numbers before its next tick).
    SETTINGS = ("tolerance", "max_iterations", "on_failure")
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
    def destroy(self) -> None:
        """Drop the scratch arrays (``World.close`` calls this)."""
        self._arrays = None

    def _allocate(self, state) -> None:
        real, dim, cap = state.real, state.dim, state.capacity
        vec, mat = ti.types.vector(dim, real), ti.types.matrix(dim, dim, real)
        arrays = {f"cg_{name}": ti.ndarray(vec, cap) for name in ("dv", "r", "z", "p", "q")}
        arrays["cg_precond"] = ti.ndarray(mat, cap)
        arrays.update({f"cg_{name}": ti.ndarray(real, cap) for name in ("w_a", "w_b")})
        arrays.update({f"cg_{name}": ti.ndarray(real, (cap + BLOCK - 1) // BLOCK) for name in ("part_a", "part_b")})
        arrays["cg_scalars"] = ti.ndarray(real, len(SCALARS))
        self._arrays = _solver_pack_type(dim, real)(**arrays)

    def _kernels_of(self, stages):
        if self._arrays is None:
            self._allocate(stages.state)
        return cg_kernels(stages.code)

    # -- one tick ----------------------------------------------------------------------------------
    def solve(self, stages, ctx, tick: int) -> bool:
        """Solve tick number ``tick``'s system by CG and apply it (see the module docstring).
        Returns False, without applying anything, when the system is not finite (the state had
        already blown up: the caller reports the divergence)."""
        kern = self._kernels_of(stages)
        d, c = stages.data, self._arrays
        n, dt = ctx.n, ctx.dt
        b_norm = kern.setup(d, c, n, dt)
        iterations, residual = 0, 0.0
        if not math.isfinite(b_norm):
            residual = math.nan
        elif b_norm > 0:
            residual = 1.0
            while iterations < self._max_iterations and residual > self._tolerance:
                residual = kern.iterate(d, c, n, dt * dt)
                iterations += 1
                if not math.isfinite(residual):
                    break
        converged = residual <= self._tolerance
        self.iterations, self.residual, self.converged = iterations, residual, converged
        if not converged:
            self.failures += 1
        if not math.isfinite(residual):
            # The system itself is not finite (the forces overflowed): applying the last iterate
            # would freeze an absurd state, so this is a divergence, not a slow solve.
            return False
        if not converged and self._on_failure == "raise":
            raise SolverNotConverged(iterations, residual, self._tolerance)
        kern.apply(d, c, n, dt, ctx.damp)
        if not converged:
            warnings.warn(f"implicit_euler: CG stopped at relative residual {residual:.3g} after {iterations} "
                          f"iterations (tolerance {self._tolerance:.3g}) at tick {tick}; the tick "
                          "used the last iterate", ConvergenceWarning, stacklevel=5)
        return True


#: The 0-d values of the solve, in the solver's ``scalars`` array: rz = r.z, rr = r.r, bb = b.b,
#: alpha, beta.
SCALARS = ("rz", "rr", "bb", "alpha", "beta")
RZ, RR, BB, ALPHA, BETA = range(len(SCALARS))


@functools.lru_cache(maxsize=None)
def _solver_pack_type(dim: int, real):
    """The scratch arrays of the CG solve: dv (solution), r (residual), z (preconditioned
    residual), p (search direction), q (A p; the velocity copy during set-up), precond (inverse
    diagonal blocks), w_a/w_b (per-particle dot-product terms), part_a/part_b (block sums) and
    ``scalars`` (``SCALARS``), each named ``cg_<name>`` (an argument pack's member names are kernel
    argument names: a local variable of the same name in a kernel would clash)."""
    vec, mat = ti.types.vector(dim, real), ti.types.matrix(dim, dim, real)
    types = {f"cg_{name}": ti.types.ndarray(vec, 1) for name in ("dv", "r", "z", "p", "q")}
    types["cg_precond"] = ti.types.ndarray(mat, 1)
    types.update({f"cg_{name}": ti.types.ndarray(real, 1) for name in ("w_a", "w_b", "part_a", "part_b", "scalars")})
    return ti.types.argpack(**types)


#: structure key -> its :class:`_CGKernels`.
_CG_KERNELS: dict = {}


def cg_kernels(code) -> "_CGKernels":
    """The CG kernels of the structure of ``code`` (a ``StageCode``), built once per structure."""
    kernels = _CG_KERNELS.get(code.key)
    if kernels is None:
        if any(k[0] != code.key[0] for k in _CG_KERNELS):
            _CG_KERNELS.clear()  # compiled for an earlier tq.init: Taichi has dropped them
        kernels = _CG_KERNELS[code.key] = _CGKernels(code)
    return kernels


@ti.data_oriented
class _CGKernels:
    """The three kernels of an implicit tick, specialised for one structure's generators: ``setup``
    (right-hand side, preconditioner, first direction), ``iterate`` (one CG iteration; returns the
    relative residual) and ``apply`` (the velocity and position update). Each takes the world's
    pack ``d`` and the solver's scratch pack ``c``."""

    def __init__(self, code):
        self.real, self.dim = code.real, code.dim
        self.generators = code.generators
        self.implicit = tuple(g for g in code.generators if hasattr(g, "jacobian_apply"))
        self._build(code.pack_type, _solver_pack_type(code.dim, code.real))

    @ti.func
    def stiffness_apply(self, d: ti.template(), i, dx: ti.template()):
        """(K dx)_i over the implicit generators, at the positions of row 0."""
        kp = ti.Vector.zero(self.real, self.dim)
        for gen in ti.static(self.implicit):
            kp += gen.jacobian_apply(d, i, dx, 0)
        return kp

    @ti.func
    def block_sums(self, c: ti.template(), n):
        """Deterministic sums of w_a and w_b: per block in index order, into part_a/part_b."""
        for b in range((n + BLOCK - 1) // BLOCK):
            sa = ti.cast(0.0, self.real)
            sb = ti.cast(0.0, self.real)
            for i in range(b * BLOCK, ti.min(n, (b + 1) * BLOCK)):
                sa += c.cg_w_a[i]
                sb += c.cg_w_b[i]
            c.cg_part_a[b] = sa
            c.cg_part_b[b] = sb

    @ti.func
    def total(self, n, part: ti.template()):
        """Sum of the block sums in index order (call from a one-iteration loop: one thread)."""
        s = ti.cast(0.0, self.real)
        for b in range((n + BLOCK - 1) // BLOCK):
            s += part[b]
        return s

    def _build(self, Pack, Scratch) -> None:
        # closures, so that the annotations are this structure's pack types
        cg = self

        @ti.kernel
        def setup(d: Pack, c: Scratch, n: ti.i32, h: float) -> float:
            """b = h (F0 + h K v0) (zero on fixed particles), dv = 0, r = b, z = p = P^-1 r; returns |b|."""
            for i in range(n):
                c.cg_q[i] = d.v[0, i]
                c.cg_dv[i] = ti.Vector.zero(cg.real, cg.dim)
            for i in range(n):
                b = ti.Vector.zero(cg.real, cg.dim)
                pinv = ti.Matrix.identity(cg.real, cg.dim)
                if d.inv_mass[i] > 0:
                    m = 1.0 / d.inv_mass[i]
                    force = m * d.gravity[0]
                    for gen in ti.static(cg.generators):
                        force += gen.force(d, i, d.x[0, i], d.v[0, i], 0)
                    b = h * (force + h * cg.stiffness_apply(d, i, c.cg_q))
                    diag = m * ti.Matrix.identity(cg.real, cg.dim)
                    for gen in ti.static(cg.implicit):
                        diag -= h * h * gen.jacobian_diagonal(d, i, 0)
                    pinv = diag.inverse()
                z = pinv @ b
                c.cg_precond[i] = pinv
                c.cg_r[i] = b
                c.cg_z[i] = z
                c.cg_p[i] = z
                c.cg_w_a[i] = b.dot(z)
                c.cg_w_b[i] = b.dot(b)
            cg.block_sums(c, n)
            for _ in range(1):
                c.cg_scalars[RZ] = cg.total(n, c.cg_part_a)
                c.cg_scalars[BB] = cg.total(n, c.cg_part_b)
                c.cg_scalars[RR] = c.cg_scalars[BB]
            return ti.sqrt(c.cg_scalars[BB])

        @ti.kernel
        def iterate(d: Pack, c: Scratch, n: ti.i32, h2: float) -> float:
            """One preconditioned CG iteration; returns |r| / |b| after it."""
            for i in range(n):
                ap = c.cg_p[i]  # identity rows of fixed particles (p is zero there)
                if d.inv_mass[i] > 0:
                    ap = c.cg_p[i] / d.inv_mass[i] - h2 * cg.stiffness_apply(d, i, c.cg_p)
                c.cg_q[i] = ap
                c.cg_w_a[i] = c.cg_p[i].dot(ap)
                c.cg_w_b[i] = 0.0
            cg.block_sums(c, n)
            for _ in range(1):
                pq = cg.total(n, c.cg_part_a)
                # p.Ap > 0 for p != 0 (A is SPD); otherwise stop moving and let the residual report it
                c.cg_scalars[ALPHA] = c.cg_scalars[RZ] / pq if pq > 0 else 0.0
            for i in range(n):
                alpha = c.cg_scalars[ALPHA]
                c.cg_dv[i] += alpha * c.cg_p[i]
                r = c.cg_r[i] - alpha * c.cg_q[i]
                z = c.cg_precond[i] @ r
                c.cg_r[i] = r
                c.cg_z[i] = z
                c.cg_w_a[i] = r.dot(z)
                c.cg_w_b[i] = r.dot(r)
            cg.block_sums(c, n)
            for _ in range(1):
                rz = cg.total(n, c.cg_part_a)
                c.cg_scalars[BETA] = rz / c.cg_scalars[RZ] if c.cg_scalars[RZ] > 0 else 0.0
                c.cg_scalars[RZ] = rz
                c.cg_scalars[RR] = cg.total(n, c.cg_part_b)
            for i in range(n):
                c.cg_p[i] = c.cg_z[i] + c.cg_scalars[BETA] * c.cg_p[i]
            return ti.sqrt(c.cg_scalars[RR] / c.cg_scalars[BB])

        @ti.kernel
        def apply(d: Pack, c: Scratch, n: ti.i32, h: float, damp: float):
            """v1 = v0 + dv, x += h v1, v = damp v1 (fixed particles stay)."""
            for i in range(n):
                if d.inv_mass[i] > 0:
                    v1 = d.v[0, i] + c.cg_dv[i]
                    d.x[0, i] += h * v1
                    d.v[0, i] = damp * v1

        self.setup, self.iterate, self.apply = setup, iterate, apply
