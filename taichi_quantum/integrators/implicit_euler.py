"""Implicit (linearised backward) Euler, springs implicit: the scheme and the solver it owns."""
import math

from .base import Integrator, StepFailure
from .cg import ImplicitSolver
from .cg_kernels import scratch_layout, scratch_lengths, scratch_store


class ImplicitEuler(Integrator):
    """Linearised backward Euler (Baraff-Witkin) with springs implicit, solved matrix-free by CG.

    The scheme owns its solve: :attr:`solver` (:class:`~taichi_quantum.integrators.cg.ImplicitSolver`)
    holds the settings, the last tick's statistics, the CG scratch and the multigrid hierarchy;
    ``World.solver`` is a view of it, and the world keeps this instance across switches.

    R(w) = 1 / (1 - w): |lambda| = 1/sqrt(1 + z^2) < 1, stable (and damping) for every step.
    The CG iterations and their convergence test run on the device: a serial world runs a whole
    ``run()`` of implicit ticks in one launch (see :mod:`~taichi_quantum.integrators.cg_kernels`)."""

    name, order, force_evals, implicit, stability_limit = "implicit_euler", 1, 1, True, float("inf")

    def __init__(self):
        self.solver = ImplicitSolver()

    @classmethod
    def stability_function(cls, w):
        return 1 / (1 - w)

    @classmethod
    def damped_stability_limit(cls, c):
        """``D_c = c/(1 + z^2) <= 1`` and ``|T_c| = (1 + c)/(1 + z^2) <= 1 + D_c``: every z, every c."""
        return math.inf

    @classmethod
    def check_generators(cls, generators) -> None:
        """Every generator must say what the implicit step does with it (``implicit_role``)."""
        for gen in generators:
            if gen.implicit_role is None:
                raise ValueError(f"implicit_euler cannot run {type(gen).__name__}: it declares no implicit_role "
                                 "('jacobian' with its Jacobian functions, or 'explicit' for a force the step may "
                                 "take explicitly); choose an explicit integrator or declare it")

    @classmethod
    def layout(cls, slots, dim, real):
        """The CG scratch (``cg_kernels.POOLS``), taken at the first implicit tick."""
        return [(scratch_store(dim, real), scratch_lengths(slots))], scratch_layout(slots, dim, real)

    @property
    def nbytes(self):
        return self.solver.nbytes

    def destroy(self):
        self.solver.destroy()

    def advance(self, st, ctx, ticks):
        done, error = self.solver.solve(st, ctx, ticks)
        return None if done == ticks and error is None else StepFailure(done, error)
