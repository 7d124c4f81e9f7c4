"""The run-time settings of a world (Warp's ``Control``: what a user changes between frames).

:class:`Control` is the part of :class:`~taichi_quantum.World` that owns them: the integrator,
gravity and its switch, damping, the fixed-step clock (``delta``, the tick cap) and the divergence
monitor (``check_every``, ``energy_growth_limit``). Each value is checked before it is written
(``TypeError``/``ValueError`` naming it, nothing changed); none recompiles a kernel (gravity is a
row of the state that the kernels read, the others are kernel arguments or host-side values).

The integrators are kept one instance per scheme the world has run, made on first use: a switch
away and back finds the same one, so implicit Euler's solver (settings, statistics, scratch)
survives switches and ``World.solver`` is a view of it. A control knows nothing of the world above
it: what a change needs of the world's other parts (that it is alive, the stages that take
leapfrog's velocity lead out, the gravity row in its state) the world does around the control's
check and write (``World.integrator``, ``World.gravity``).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from . import _checks, arena
from .clock import FixedStepClock
from .diagnostics import DivergenceMonitor
from .integrators import INTEGRATORS, REGISTRY, ImplicitEuler, ImplicitSolver, Integrator


class PartSetting:
    """A setting that one of the control's parts (its clock, its monitor) holds: read there, and
    written there once ``check(value, name)`` passed (``None``: the part checks it itself)."""

    def __init__(self, part: str, check: Callable | None, doc: str):
        self.part, self.check, self.__doc__ = part, check, doc

    def __set_name__(self, owner, name: str) -> None:
        self.name = name

    def __get__(self, control, owner=None):
        return self if control is None else getattr(getattr(control, self.part), self.name)

    def __set__(self, control, value) -> None:
        setattr(getattr(control, self.part), self.name, value if self.check is None else self.check(value, self.name))


def default_gravity(dim: int) -> tuple:
    """-9.81 m/s^2 along y."""
    return (0.0, -9.81) + (0.0,) * (dim - 2)


class Control:
    """The run-time settings of one world (see the module docstring); the constructor checks every
    value and allocates nothing."""

    def __init__(self, dim: int, integrator: str = "rk4", gravity=None, gravity_enabled: bool = True,
                 damping: float = 1.0, delta: float | None = 1 / 240, max_ticks_per_frame: int = 8,
                 check_every: int = 100):
        self.dim = dim
        self._schemes: dict[str, Integrator] = {}
        self.scheme = self.scheme_named(_checks.choice(integrator, "integrator", INTEGRATORS))
        self._gravity = self.check_gravity(default_gravity(dim) if gravity is None else gravity)
        self._gravity_enabled = _checks.boolean(gravity_enabled, "gravity_enabled")
        self.damping = damping
        self.clock, self.monitor = FixedStepClock(None, 1), DivergenceMonitor(0)
        self.delta, self.max_ticks_per_frame, self.check_every = delta, max_ticks_per_frame, check_every

    # -- the integrator ----------------------------------------------------------------------------
    @property
    def integrator(self) -> str:
        return self.scheme.name

    def scheme_named(self, name: str) -> Integrator:
        """This world's instance of integrator ``name`` (made on first use)."""
        if name not in self._schemes:
            self._schemes[name] = REGISTRY[name]()
        return self._schemes[name]

    def check_switch(self, name: str, generators, state) -> None:
        """Raise unless the world of ``state`` and ``generators`` can switch to ``name``: a known
        integrator that runs those generators, whose scratch (unless it holds it already) fits in the
        memory available."""
        _checks.choice(name, "integrator", INTEGRATORS)
        cls = REGISTRY[name]
        cls.check_generators(generators)
        if not (name in self._schemes and self._schemes[name].nbytes):
            runs, arrays = cls.layout(state.slots, state.dim, state.real)
            if arrays:
                arena.require(runs, arrays, f"integrator {name!r} (its scratch for capacity {state.capacity:,})")

    def switch(self, name: str) -> None:
        """Make ``name`` (passed by :meth:`check_switch`) the integrator. What it cached when it last
        ran here is stale (the world dropped the leaving one's caches with its stages)."""
        if name != self.scheme.name:
            self.scheme = self.scheme_named(name)
            self.scheme.invalidate(None, 0)

    @property
    def solver(self) -> ImplicitSolver:
        return self.scheme_named(ImplicitEuler.name).solver

    @property
    def nbytes(self) -> int:
        """Bytes of the stores' rows the integrators hold (implicit Euler's scratch)."""
        return sum(scheme.nbytes for scheme in self._schemes.values())

    def destroy(self) -> None:
        """Give the integrators' rows back (``World.close``)."""
        for scheme in self._schemes.values():
            scheme.destroy()

    # -- gravity -----------------------------------------------------------------------------------
    @property
    def gravity(self) -> np.ndarray:
        return self._gravity.copy()

    @property
    def gravity_enabled(self) -> bool:
        return self._gravity_enabled

    def check_gravity(self, value) -> np.ndarray:
        return _checks.vector(value, "gravity", self.dim)

    def set_gravity(self, gravity: np.ndarray, enabled: bool) -> None:
        """Store gravity and its switch (both checked)."""
        self._gravity, self._gravity_enabled = gravity, enabled

    @property
    def acceleration(self) -> np.ndarray:
        """What the kernels add to every movable particle's acceleration: gravity, or zero when off."""
        return self._gravity if self._gravity_enabled else np.zeros(self.dim)

    # -- the other settings ------------------------------------------------------------------------
    @property
    def damping(self) -> float:
        """Fraction of velocity kept after one second (1 = no damping, 0 = stop at once)."""
        return self._damping

    @damping.setter
    def damping(self, value: float) -> None:
        self._damping = _checks.scalar(value, "damping", 0.0, 1.0)

    delta = PartSetting("clock", lambda value, name: None if value is None else _checks.step(value, name),
                        "The fixed tick length (s) of ``simulate`` and ``run``, or ``None`` (one tick per frame).")
    max_ticks_per_frame = PartSetting("clock", lambda value, name: _checks.count(value, name, 1),
                                      "Cap on ticks per ``simulate`` call; time beyond it is dropped (``dropped_time``).")
    check_every = PartSetting("monitor", lambda value, name: _checks.count(value, name, 0),
                              "Ticks between divergence checks (0: none).")
    energy_growth_limit = PartSetting(
        "monitor", None, "How far the energy may grow before ``check_energy`` calls it a blow-up: a particle's "
        "kinetic energy above ``energy_growth_limit * energy_reference`` raises. A real number > 1, or ``math.inf`` "
        "to switch the energy criterion off (default ``DEFAULT_ENERGY_GROWTH_LIMIT``).")

    @property
    def energy_reference(self) -> float | None:
        """The energy scale (J) the growth limit is relative to: ``sum_i (K_i + |U_i|)`` over the
        particles (kinetic energy and each particle's share of the potential energy, as in
        ``energy()``), taken at the start of the first tick after particles or generators were
        added or ``reset_energy_reference()`` was called (``respawn`` keeps it); ``None`` until then
        (or while it is zero)."""
        return self.monitor.energy_reference

    # -- snapshots ---------------------------------------------------------------------------------
    #: The constructor's arguments as a snapshot's settings name them.
    ARGUMENTS = ("integrator", "gravity", "gravity_enabled", "damping", "delta", "max_ticks_per_frame", "check_every")

    def checkpoint(self) -> dict:
        """The settings, the clock, the monitor's reference and the integrator's caches as plain values."""
        monitor = self.monitor
        return {"integrator": self.integrator, "integrator_settings": self.solver.checkpoint(),
                "gravity": [float(g) for g in self._gravity], "gravity_enabled": self._gravity_enabled,
                "damping": self._damping, "delta": self.delta, "max_ticks_per_frame": self.max_ticks_per_frame,
                "check_every": self.check_every, "energy_growth_limit": monitor.energy_growth_limit,
                "energy_reference": monitor.energy_reference, "energy_reference_due": monitor.reference_due,
                "last_dt": monitor.last_dt, **self.clock.checkpoint(), **self.scheme.checkpoint()}

    def restore(self, settings: dict) -> None:
        """Restore the rest of :meth:`checkpoint` once the world's particles and generators are back
        (adding them resets the clock-free caches and the reference restored here)."""
        self.solver.restore(settings["integrator_settings"])
        monitor = self.monitor
        monitor.energy_growth_limit = settings["energy_growth_limit"]
        self.clock.restore(settings["time"], settings["tick_time"], settings["ticks"], settings["dropped_time"])
        self.scheme.restore(settings["acc_valid"], settings["lead"])
        monitor.energy_reference, monitor.reference_due = settings["energy_reference"], settings["energy_reference_due"]
        monitor.last_dt = settings["last_dt"]
