"""The integrators, one class per module, and the registry built from them.

``REGISTRY`` maps each integrator's ``name`` to its class and ``INTEGRATORS`` lists the names in the
order of the course (explicit Euler first, the implicit solver last). Tests, studies, the report and
the scenes iterate over them: adding an integrator is one new module and one line here.
``amplification(name, z)`` and ``STABILITY_LIMIT`` read the classes' own theory.
"""
from .base import CachedAcceleration, Integrator, StepContext, StepFailure
from .cg import ImplicitSolver
from .euler import Euler
from .forest_ruth import ForestRuth
from .implicit_euler import ImplicitEuler
from .leapfrog import Leapfrog
from .midpoint import Midpoint
from .rk4 import RK4
from .semi_implicit_euler import SemiImplicitEuler
from .stages import SERIAL_WORK, Stages
from .verlet import VelocityVerlet

REGISTRY = {cls.name: cls for cls in (Euler, SemiImplicitEuler, Midpoint, VelocityVerlet, Leapfrog, RK4,
                                      ForestRuth, ImplicitEuler)}
INTEGRATORS = tuple(REGISTRY)

#: Largest z = w h with no growth on the oscillator, per integrator (0: grows for every z).
STABILITY_LIMIT = {name: cls.stability_limit for name, cls in REGISTRY.items()}


def amplification(name: str, z: float) -> float:
    """Per-step amplification factor |lambda| of integrator ``name`` at ``z = w h``."""
    if name not in REGISTRY:
        raise ValueError(f"unknown integrator {name!r}")
    return REGISTRY[name].amplification(z)


__all__ = ["REGISTRY", "INTEGRATORS", "STABILITY_LIMIT", "amplification", "Integrator", "CachedAcceleration",
           "StepContext", "StepFailure", "Stages", "SERIAL_WORK", "ImplicitSolver"]
