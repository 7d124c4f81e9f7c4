"""The engine's exceptions and warnings (the bottom floor: every module may raise them)."""


class SimulationDiverged(RuntimeError):
    """Raised by ``tick``/``simulate``/``run`` when the state stops being finite or its energy
    explodes (see ``World.check_every`` and ``World.energy_growth_limit``).

    Attributes: ``tick`` (index of the tick after which it was found), ``time`` (s), ``particle``
    (lowest offending id), ``cause`` (the likely reason, in words) and ``reason`` (what was found:
    ``"non_finite"`` or ``"energy"``).
    """

    def __init__(self, tick: int, time: float, particle: int, cause: str, reason: str = "non_finite",
                 detail: str = "has a non-finite position or velocity"):
        self.tick, self.time, self.particle, self.cause, self.reason = tick, time, particle, cause, reason
        super().__init__(f"simulation diverged at tick {tick} (t = {time:.6g} s): particle {particle} "
                         f"{detail}; likely cause: {cause}")


class SolverNotConverged(RuntimeError):
    """Raised (``on_failure="raise"``) when an implicit tick's CG solve did not reach the tolerance;
    the tick is not applied (state and tick clock unchanged). Attributes: ``iterations``,
    ``residual`` (relative, may be NaN for a non-finite state)."""

    def __init__(self, iterations: int, residual: float, tolerance: float):
        self.iterations, self.residual = iterations, residual
        super().__init__(f"implicit_euler: CG did not converge: relative residual {residual:.3g} after "
                         f"{iterations} iterations (tolerance {tolerance:.3g}); raise max_iterations, "
                         "loosen tolerance or shorten the tick")


class ConvergenceWarning(RuntimeWarning):
    """Warned after an implicit tick whose CG solve did not reach the tolerance (the tick used the
    last iterate)."""
