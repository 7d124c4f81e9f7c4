"""Divergence monitoring: when to check, the energy reference, and the likely cause in words.

Every ``check_every`` ticks the world asks two questions of the state, each one reduction on the
device that returns one number: is every position and velocity finite, and does some particle's
kinetic energy exceed ``energy_growth_limit`` times the world's energy scale (``energy_reference``,
taken at the start of the first tick after particles or generators changed)? One particle's
kinetic energy is compared with the whole world's energy scale, so energy moving between
particles, potential turning into kinetic, drag and damping never trigger it; an unstable step
(energy growing by a constant factor every tick) does, long before the state overflows to inf.
Energy put in from outside on purpose can pass the bound: a particle in free fall without drag
gains ``(t / t_ref)^2`` times its energy at the reference time, so after about 1000 times that
time it trips the default limit (reset the reference after such input, or raise the limit).
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from . import _checks
from .errors import SimulationDiverged

#: Default ``World.energy_growth_limit``: a particle with a million times the world's whole energy
#: scale is a blow-up, not physics (stable runs stay within a few times it).
DEFAULT_ENERGY_GROWTH_LIMIT = 1e6



def exact_sum(values) -> float:
    """The sum of ``values`` by ``math.fsum`` (exactly rounded, so it does not depend on the order),
    or, when an inf or NaN is among them or the sum leaves the float range (where ``fsum`` raises),
    the IEEE answer: inf, -inf or NaN, never an exception."""
    values = list(values)
    try:
        return math.fsum(values)
    except (ValueError, OverflowError):
        with np.errstate(over="ignore", invalid="ignore"):
            return float(np.sum(np.asarray(values, dtype=np.float64)))

class DivergenceMonitor:
    """The divergence checks' settings and energy reference of one world.

    check_every: ticks between checks (0: never). energy_growth_limit: see the module docstring.
    energy_reference: the energy scale (J), ``None`` until taken (or while it is zero).
    reference_due: take the reference at the start of the next tick. last_dt: the length of the
    last tick (for the message).
    """

    def __init__(self, check_every: int):
        self.check_every = check_every
        self._energy_growth_limit = DEFAULT_ENERGY_GROWTH_LIMIT
        self.energy_reference: float | None = None
        self.reference_due = True
        self.last_dt: float | None = None

    @property
    def energy_growth_limit(self) -> float:
        return self._energy_growth_limit

    @energy_growth_limit.setter
    def energy_growth_limit(self, value: float) -> None:
        self._energy_growth_limit = _checks.above(value, "energy_growth_limit", 1.0, allow_inf=True)

    @property
    def energy_check_on(self) -> bool:
        return not math.isinf(self._energy_growth_limit)

    def forget_reference(self) -> None:
        """Take the reference again at the start of the next tick."""
        self.energy_reference = None
        self.reference_due = True

    def wants_reference(self) -> bool:
        """True when the next tick must first take the energy reference."""
        return self.reference_due and self.check_every > 0

    def set_reference(self, scale: float | None) -> None:
        """Record the energy scale (J); a zero or non-finite one is no reference."""
        self.reference_due = False
        self.energy_reference = scale if scale is not None and math.isfinite(scale) and scale > 0 else None

    def take_reference(self, state, n: int) -> None:
        """Take the reference from the energy shares the last energy kernel wrote into ``state``:
        ``sum_i (K_i + |U_i|)`` in a fixed order (none while there is no particle or check)."""
        if not n or not self.energy_check_on:
            self.set_reference(None)
            return
        e_kin, e_pot = state.energy_shares(n)
        self.set_reference(exact_sum(e_kin.tolist() + np.abs(e_pot).tolist()))

    @staticmethod
    def check_finite(stages, n: int, where: tuple, cause: Callable[[], str]) -> None:
        """Raise :class:`SimulationDiverged` at ``where`` (ticks, tick time) if one of the ``n``
        particles' positions or velocities is not finite: one reduction on the device, its result
        back. ``cause()`` words the likely cause (asked only then)."""
        first = stages.first_non_finite(n)
        if first < n:
            raise SimulationDiverged(*where, int(first), cause())

    def check_energy(self, state, inv_mass: np.ndarray, n: int, serial: bool, where: tuple,
                     cause: Callable[[], str]) -> None:
        """Raise :class:`SimulationDiverged` at ``where`` if a particle's kinetic energy is above the
        bound (:meth:`energy_violation`)."""
        found = self.energy_violation(state, inv_mass, n, serial)
        if found is not None:
            raise SimulationDiverged(*where, found[0], cause(), "energy", found[1])

    def energy_violation(self, state, inv_mass: np.ndarray, n: int, serial: bool) -> tuple[int, str] | None:
        """(lowest particle, what was found) if a particle's kinetic energy is above the bound:
        one reduction kernel on the device (the state stays there), deterministic (integer min)."""
        bound = self.energy_bound()
        if not n or bound is None:
            return None
        first = state.first_above_kinetic(n, bound, serial)
        if first >= n:
            return None
        v = state.read_rows(n, "v")[first]
        return int(first), (f"has kinetic energy {0.5 * float(v @ v) / float(inv_mass[first]):.3g} J, above "
                            f"energy_growth_limit {self._energy_growth_limit:.3g} x the reference energy "
                            f"{self.energy_reference:.3g} J")

    def ticks_until_check(self, ticks: int) -> int | None:
        """Ticks from tick count ``ticks`` to the next check (``None``: checks are off)."""
        if not self.check_every:
            return None
        return self.check_every - ticks % self.check_every

    def energy_bound(self) -> float | None:
        """The kinetic energy (J) above which a particle is a blow-up; ``None`` when there is none."""
        if not self.energy_check_on or self.energy_reference is None:
            return None
        return self._energy_growth_limit * self.energy_reference


def likely_cause(generators, inv_mass, integrator, dt: float | None) -> str:
    """The likely reason of a divergence, in words: the stiffest generator's highest frequency
    times ``dt`` against the integrator's stability limit, else a drag rate an explicit step
    overshoots, else a generic hint. ``integrator`` is the integrator's class."""
    worst = max((gen.max_frequency_squared(inv_mass) for gen in generators), default=0.0)
    limit = integrator.stability_limit
    if worst and dt:
        z = math.sqrt(worst) * dt
        return (f"stiffness: highest spring frequency times dt is z = {z:.3g}, the {integrator.name} "
                f"integrator is stable for z <= {limit:.3g}" + ("" if z > limit else " (so look elsewhere: "
                "large velocities, very large dt or coincident charges)"))
    rate = max((gen.max_damping_rate(inv_mass) for gen in generators), default=0.0)
    if rate and dt and rate * dt > 2 and not integrator.implicit:
        # linear drag v' = -(k1/m) v: explicit steps overshoot (and grow) once k1 dt / m > 2
        return (f"drag: k1 dt / m = {rate * dt:.3g}, explicit integrators need it below about 2 "
                "(smaller delta, weaker drag or heavier particles)")
    return "a step too large for the forces (try a smaller delta, more damping or a stabler integrator)"


def implicit_blow_up(where: tuple, v: np.ndarray) -> SimulationDiverged:
    """What an implicit tick that met a non-finite system at ``where`` (ticks, tick time) reports:
    the fastest particle of the velocities ``v`` (the tick was not applied)."""
    speed = np.nan_to_num(np.linalg.norm(v, axis=1), nan=np.inf)
    return SimulationDiverged(*where, int(np.argmax(speed)),
                              "the state had already blown up (its forces overflow); the tick was not applied",
                              "non_finite", "makes the implicit step's linear system non-finite")
