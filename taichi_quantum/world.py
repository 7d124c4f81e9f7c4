"""The world: a facade over the particle state, the generators, the integrator, the clock and the
divergence monitor.

One tick is the course's cycle, written as stages (Box2D-style)::

    tick(dt):  the integrator's stages (each gathers gravity + every generator's force for its
               stage), then damping v *= damping ** dt   ->   tick_time += dt

``simulate(frame_dt)`` is the course's frame-rate independence (``clock``): the frame's time is
added to ``time``, whole ticks of exactly ``delta`` are run while at least ``delta`` of it remains,
and the render positions are interpolated over the rest (``x + remaining * v``). With
``delta=None`` it is the old all-frame mode: one tick of ``frame_dt`` and no interpolation.
``run(ticks)`` runs many ticks at once; a batch of ticks is one kernel launch where the world
allows (see ``integrators.base``) and ends at every divergence check, so ``run``, ``simulate``
and ``tick`` find a blow-up at the same tick.
"""
from __future__ import annotations

import numpy as np

from . import _checks, arena
from .control import Control
from .diagnostics import exact_sum, implicit_blow_up, likely_cause
from .forces import ForceGenerator
from .integrators import INTEGRATORS, REGISTRY, ImplicitSolver, StepContext, Stages
from .particles import Particles
from .registry import Registry
from .runtime import RUNTIME, require_init
from .snapshot import load_checkpoint, save_checkpoint
from .state import ParticleState, padded_length, state_store


def _setting(name: str) -> property:
    """A World property that is its :class:`Control`'s ``name``, written there once the world is alive."""
    held = getattr(Control, name)

    def write(world, value) -> None:
        world._check_alive()
        setattr(world._control, name, value)

    read_only = isinstance(held, property) and held.fset is None
    return property(lambda world: getattr(world._control, name), None if read_only else write, doc=held.__doc__)


def _clock_reading(name: str, doc: str) -> property:
    """A read-only World property that is its clock's ``name``."""
    return property(lambda world: getattr(world._control.clock, name), doc=doc)


class World:
    """A fixed-capacity particle world (its run-time settings: :class:`~taichi_quantum.control.Control`).

    capacity: most particles it can hold (fields are allocated once). dim: 2 or 3.
    integrator: one of ``INTEGRATORS``. gravity: acceleration vector (m/s^2), default -9.81 along y;
    gravity_enabled: the on/off switch. damping: fraction of velocity kept after one second, in
    [0, 1], applied per tick as ``v *= damping ** dt`` so it does not depend on the tick length.
    delta: fixed tick length (s) for ``simulate`` and ``run``, or ``None`` for the all-frame mode.
    max_ticks_per_frame: cap on ticks per ``simulate`` call; time beyond it is dropped and counted
    in ``dropped_time``. check_every: every this many ticks, check (on the device, one number back
    per check) that the state is finite and that no particle's kinetic energy passed
    ``energy_growth_limit`` times the world's energy scale, and raise :class:`SimulationDiverged` if
    not (:meth:`check_divergence`); 0 disables the checks.

    Use ``close()`` (or ``with World(...) as world:``) to free the fields. A world that would need
    more memory than this process may have (``tq.init(memory_limit=...)``, else the operating
    system's) raises ``ValueError`` naming ``capacity`` before it allocates anything
    (:mod:`taichi_quantum.memory`; ``nbytes``: what a world holds).
    """

    def __init__(self, capacity: int = 1000, dim: int = 2, integrator: str = "rk4", gravity=None,
                 gravity_enabled: bool = True, damping: float = 1.0, delta: float | None = 1 / 240,
                 max_ticks_per_frame: int = 8, check_every: int = 100):
        generation = require_init()
        capacity, dim = self._check_size(capacity, dim, integrator)
        control = Control(dim, integrator, gravity, gravity_enabled, damping, delta, max_ticks_per_frame, check_every)

        self._generation = generation
        self._closed = False
        self._control = control
        self._state = ParticleState(capacity, dim, RUNTIME.real)
        self._particles = Particles(self._state)
        self._registry = Registry(self._state)
        self._state.write_gravity(control.acceleration)

    @staticmethod
    def _check_size(capacity, dim, integrator: str, generators: tuple = ()) -> tuple[int, int]:
        """``capacity`` and ``dim`` checked, then every array a world of them with ``integrator``
        (its solver's scratch) and the unbound ``generators`` would allocate, as its parts declare
        them, against Taichi's index bound and the memory available (``memory.require``)."""
        capacity = _checks.count(capacity, "capacity", 1)
        dim = _checks.count(dim, "dim", 0)
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        _checks.choice(integrator, "integrator", INTEGRATORS)
        real, slots = RUNTIME.real, padded_length(capacity + 1)
        runs, arrays = [(state_store(dim, real), {"particles": slots, "worlds": 1})], ParticleState.layout(capacity, dim, real)
        for part_runs, part_arrays in [REGISTRY[integrator].layout(slots, dim, real)] + [
                gen.layout(slots, dim, real) for gen in generators if isinstance(gen, ForceGenerator)]:
            runs, arrays = runs + part_runs, arrays + part_arrays
        arena.require(runs, arrays, f"capacity {capacity:,} (dim {dim}, {RUNTIME.precision}, {integrator}"
                                    f"{f', {len(generators)} generators' if generators else ''})")
        return capacity, dim

    def _check_alive(self) -> None:
        if self._closed:
            raise RuntimeError("this World is closed")
        if self._generation != RUNTIME.generation:
            raise RuntimeError("tq.init() was called again after this World was created; create a new World")

    # -- lifetime ----------------------------------------------------------------------------------
    def close(self) -> None:
        """Give the world's rows back to the stores (the next world reuses them). The world cannot
        be used afterwards."""
        self._release(True)

    def _release(self, render: bool) -> None:
        if self._closed:
            return
        self._closed = True
        if self._generation == RUNTIME.generation:  # after a re-init Taichi has freed them already
            self._registry.destroy()
            self._control.destroy()
            self._state.destroy(render)

    def __del__(self) -> None:
        # A world dropped without close() gives its rows back to the stores, so a process that
        # forgets to close worlds does not grow them: bookkeeping only, no Taichi call (the garbage
        # collector may run while Taichi compiles), so a GGUI render field it made is left; and not
        # at interpreter exit, when Taichi is gone.
        if not getattr(self, "_closed", True) and RUNTIME.initialised:
            self._release(False)

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- checkpoints (the snapshot file format is ``snapshot``'s) -----------------------------------
    def save(self, path) -> None:
        """Write the full state (particles, generators, settings, clock) to the ``.npz`` file
        ``path``; :meth:`load` restores it and the copy continues bitwise identically (same arch and
        precision). See :mod:`taichi_quantum.snapshot`."""
        self._check_alive()
        save_checkpoint(path, *self.to_checkpoint())

    @classmethod
    def load(cls, path) -> "World":
        """A new world restored from a snapshot written by :meth:`save`. Raises ``ValueError`` for a
        corrupt, truncated or mismatched file (e.g. another precision than ``tq.init``'s), having
        created nothing."""
        parts = load_checkpoint(path)
        try:
            return cls.from_checkpoint(*parts)
        except (TypeError, ValueError) as err:
            raise ValueError(f"snapshot {path}: its settings are invalid: {err}") from None

    def to_checkpoint(self) -> tuple[dict, dict, list]:
        """What the world is made of: (settings and clock as plain values, particle arrays,
        generators as ``(class name, constructor arguments)`` in registration order)."""
        self._check_alive()
        self._sync_forces()
        settings = {"capacity": self.capacity, "dim": self.dim, "count": self.count, **self._control.checkpoint()}
        generators = [(type(gen).__name__, gen.checkpoint()) for gen in self.generators]
        return settings, self._particles.checkpoint(), generators

    @classmethod
    def from_checkpoint(cls, settings: dict, particles: dict, generators: list) -> "World":
        """A new world from :meth:`to_checkpoint`'s parts (``generators`` as unbound generator
        objects). The memory of the whole world, its generators' registries included, is checked
        before it is made; the constructor and setters check every value; on any failure the
        half-built world is closed, so nothing leaks."""
        keys = ("capacity", "dim") + Control.ARGUMENTS
        cls._check_size(settings["capacity"], settings["dim"], settings["integrator"], tuple(generators))
        world = cls(**{key: settings[key] for key in keys})
        try:
            world._particles.restore(**particles)
            for gen in generators:
                world.add(gen)
            world._control.restore(settings)  # last: add() resets the caches it describes
        except BaseException:
            world.close()
            raise
        return world

    # -- read-only properties ----------------------------------------------------------------------
    @property
    def count(self) -> int:
        """Number of particles (ids 0..count-1)."""
        return self._particles.count

    @property
    def capacity(self) -> int:
        return self._state.capacity

    @property
    def dim(self) -> int:
        return self._state.dim

    @property
    def nbytes(self) -> int:
        """Bytes the world's arrays hold: its particle state, every generator's registry and the
        implicit solver's scratch once allocated (per particle and per entry: docs/reliability.md);
        0 once closed or after a new ``tq.init``."""
        if self._closed or self._generation != RUNTIME.generation:
            return 0
        return self._state.nbytes + self._registry.nbytes + self._control.nbytes

    time = _clock_reading("time", "Simulated clock (s): the sum of the frame times given to ``simulate`` "
                                  "(and ``tick``/``run``).")
    tick_time = _clock_reading("tick_time", "Timestamp (s) of the state: the sum of the tick lengths run so far.")
    ticks = _clock_reading("ticks", "Ticks run since creation.")
    dropped_time = _clock_reading("dropped_time", "Seconds of frame time dropped by the tick cap, in total (slow motion).")

    @property
    def generators(self) -> tuple:
        return tuple(self._registry.generators)

    @property
    def stages(self) -> Stages:
        """The stage functions and helper kernels for the current generators (``Registry.stages``)."""
        return self._registry.stages

    @property
    def solver(self) -> ImplicitSolver:
        """A view of the ``implicit_euler`` integrator's solver: settings (``tolerance``, ``max_iterations``,
        ``on_failure``, ``preconditioner``) and the last implicit tick's ``iterations``/``residual``/
        ``converged``; the world keeps that integrator while another runs, so they survive switches."""
        return self._control.solver

    # -- run-time settings (owned by the control; see ``control``) ---------------------------------
    damping = _setting("damping")
    delta = _setting("delta")
    max_ticks_per_frame = _setting("max_ticks_per_frame")
    check_every = _setting("check_every")
    energy_growth_limit = _setting("energy_growth_limit")
    energy_reference = _setting("energy_reference")

    def reset_energy_reference(self) -> None:
        """Take the energy reference again at the start of the next tick (e.g. after a scene's reset
        or after putting much energy in on purpose)."""
        self._control.monitor.forget_reference()

    @property
    def integrator(self) -> str:
        """The integrator's name (one of ``INTEGRATORS``); a switch is checked first (the generators,
        the memory of its scratch), then leapfrog's velocity lead is taken out, never recompiling."""
        return self._control.integrator

    @integrator.setter
    def integrator(self, name: str) -> None:
        self._check_alive()
        self._control.check_switch(name, self.generators, self._state)
        if name != self.integrator:
            self._before_change()
            self._control.switch(name)

    @property
    def gravity(self) -> np.ndarray:
        """Gravity (dim,), m/s^2: the acceleration of every movable particle while enabled."""
        return self._control.gravity

    @gravity.setter
    def gravity(self, value) -> None:
        self._check_alive()
        self._set_gravity(self._control.check_gravity(value), self._control.gravity_enabled)

    @property
    def gravity_enabled(self) -> bool:
        return self._control.gravity_enabled

    @gravity_enabled.setter
    def gravity_enabled(self, value: bool) -> None:
        self._check_alive()
        self._set_gravity(self._control.gravity, _checks.boolean(value, "gravity_enabled"))

    def _set_gravity(self, gravity: np.ndarray, enabled: bool) -> None:
        """Checked gravity and switch: the caches (accelerations under the old gravity), then the row."""
        self._before_change()
        self._control.set_gravity(gravity, enabled)
        self._state.write_gravity(self._control.acceleration)

    def _before_change(self) -> None:
        """Called before anything that changes the forces or the state outside a tick: the
        integrator drops its caches (leapfrog synchronises its leading velocity with x first)."""
        self._check_alive()
        # The stages only where a velocity lead is to be taken out (leapfrog): building them at every
        # change would make a structure's code at each add() of a world under construction.
        scheme = self._control.scheme
        scheme.invalidate(self.stages if scheme.lead else None, self.count)
        self._registry.seen()

    def _sync_forces(self) -> None:
        """Drop the integrator's caches if a generator's parameters were written since they were made
        (the one way a parameter change reaches the world; the caches hang on the state it leaves)."""
        if self._registry.behind():
            self._before_change()

    # -- particles ---------------------------------------------------------------------------------
    def add_particles(self, positions, velocities=None, masses=1.0, charges=0.0) -> np.ndarray:
        """Add particles; returns their ids (consecutive, from ``count``).

        positions, velocities: arrays (k, dim) (velocities default to zero). masses: scalar or (k,),
        > 0 kg, ``math.inf`` for a fixed particle (which must have zero velocity). charges: scalar or (k,).
        """
        self._check_alive()
        rows = self._particles.check_new(positions, velocities, masses, charges)
        self._before_change()
        ids = self._particles.append(*rows)
        self._control.monitor.forget_reference()
        return ids

    def respawn(self, ids, positions, velocities=None, masses=None, charges=None) -> None:
        """Give existing particles a new state (the fountain recycles particles this way).

        velocities default to zero; masses/charges ``None`` keep the particles' current ones.
        """
        self._check_alive()
        ids, *rows = self._particles.check_respawn(ids, positions, velocities, masses, charges)
        if len(ids):
            self._before_change()
            self._particles.write(ids, *rows)

    def masses(self) -> np.ndarray:
        """Masses (count,) in kg, ``inf`` for fixed particles."""
        return self._particles.masses()

    def charges(self) -> np.ndarray:
        return self._particles.charges()

    # -- force generators --------------------------------------------------------------------------
    def add(self, generator: ForceGenerator) -> ForceGenerator:
        """Register a force generator (its ids must exist); returns it. The stages are specialised
        again for the new set of generators (compiled at the next tick). A registry that would not
        fit in the memory available raises ``ValueError`` before anything changes."""
        self._check_alive()
        self._registry.check(generator, self.count, self._control.scheme)
        self._before_change()
        self._registry.add(generator, lambda: self.count, self.positions)
        self._control.monitor.forget_reference()
        return generator

    # -- the clock ---------------------------------------------------------------------------------
    def tick(self, dt: float) -> None:
        """Advance the state by one step of ``dt`` seconds (> 0) with the current integrator."""
        self._check_alive()
        self._advance(1, _checks.step(dt, "dt"), add_time=True)

    def run(self, ticks: int, dt: float | None = None) -> int:
        """Advance ``ticks`` ticks of ``dt`` s (default ``delta``); returns the ticks run.

        Bitwise identical to ``ticks`` calls of ``tick(dt)`` (state, ``time``, ``tick_time``,
        ``ticks``, divergence checks at the same tick indices), in as few kernel launches as the
        world allows. The render positions are left as they are (``simulate`` interpolates them).
        """
        self._check_alive()
        ticks = _checks.count(ticks, "ticks", 1)
        if dt is None and self.delta is None:
            raise ValueError("dt must be given when the world has no delta (delta=None)")
        self._advance(ticks, _checks.step(self.delta if dt is None else dt, "dt"), add_time=True)
        return ticks

    def simulate(self, frame_dt: float) -> int:
        """Advance the clock by one frame of ``frame_dt`` s; returns the number of ticks run.

        Fixed-``delta`` mode: ticks of exactly ``delta`` while at least ``delta`` of unsimulated time
        remains (at most ``max_ticks_per_frame``; whole ticks beyond that are dropped and added to
        ``dropped_time``), then render positions are interpolated by the remainder. ``delta=None``:
        one tick of ``frame_dt``.
        """
        self._check_alive()
        frame_dt = _checks.step(frame_dt, "frame_dt")
        clock = self._control.clock
        if clock.delta is None:
            clock.add_time(frame_dt)
            self._advance(1, frame_dt)
            clock.catch_up()
            self._interpolate(0.0)
            return 1
        ticks = clock.ticks_due(frame_dt)
        if ticks:
            self._advance(ticks, clock.delta)
        self._interpolate(clock.settle())
        return ticks

    def _advance(self, ticks: int, dt: float, add_time: bool = False) -> None:
        """Run ``ticks`` ticks of ``dt`` in batches that end at each divergence check (with
        ``add_time``, each batch also adds its ticks to ``time``, as ``tick`` does)."""
        self._sync_forces()
        control, n = self._control, self.count
        monitor, clock = control.monitor, control.clock
        damp = control.damping ** dt  # v(t + dt) = v(t) * damping^dt: exact for v' = ln(damping) v
        while ticks:
            if monitor.wants_reference():
                self._take_energy_reference()  # before the tick: a blow-up in the first ticks counts
            until = monitor.ticks_until_check(clock.ticks)
            batch = ticks if until is None else min(ticks, until)
            if add_time:
                clock.add_time(dt, batch)
            failure = None
            if n:
                failure = control.scheme.advance(self.stages, StepContext(n, dt, damp, clock.ticks), batch)
            clock.ticked(dt, batch if failure is None else failure.ticks_done)
            monitor.last_dt = dt
            if failure is not None:
                if add_time:  # time includes the failed tick, as a loop of tick() would have it
                    clock.add_time(dt, failure.ticks_done + 1 - batch)
                raise failure.error or implicit_blow_up(self._where(), self._state.read_rows(n, "v"))
            ticks -= batch
            if batch == until:
                self.check_divergence()

    def _interpolate(self, remaining: float) -> None:
        if self.count:
            self._state.interpolate(self.count, remaining, self.stages.serial)

    # -- diagnostics -------------------------------------------------------------------------------
    def check_divergence(self) -> None:
        """The check run every ``check_every`` ticks: :meth:`check_finite`, then :meth:`check_energy`."""
        self.check_finite()
        self.check_energy()

    def check_finite(self) -> None:
        """Raise :class:`SimulationDiverged` if a position or velocity is not finite (one reduction
        on the device; only its result comes back)."""
        if self.count:
            self._control.monitor.check_finite(self.stages, self.count, self._where(), self._likely_cause)

    def check_energy(self) -> None:
        """Raise :class:`SimulationDiverged` if a particle's kinetic energy ``m |v|^2 / 2`` exceeds
        ``energy_growth_limit * energy_reference`` (see :mod:`taichi_quantum.diagnostics`).

        One deterministic reduction kernel (``atomic_min`` of ids) returns the lowest offending id; the
        reference itself is taken once, with :meth:`energy`, after a change of particles or generators."""
        if self._control.monitor.energy_reference is None:
            self._take_energy_reference()
        elif self.count:
            self._control.monitor.check_energy(self._state, self._particles.inv_mass, self.count, self.stages.serial,
                                               self._where(), self._likely_cause)

    def _take_energy_reference(self) -> None:
        """Set ``energy_reference`` to the current energy scale (None while it is zero)."""
        monitor = self._control.monitor
        if self.count and monitor.energy_check_on:
            self.energy()
        monitor.take_reference(self._state, self.count)

    def _where(self) -> tuple[int, float]:  # what a divergence report names
        return self.ticks, self.tick_time

    def _likely_cause(self) -> str:
        control = self._control
        return likely_cause(self.generators, self._particles.inv_mass, type(control.scheme), control.monitor.last_dt)

    # -- reading the state -------------------------------------------------------------------------
    def positions(self) -> np.ndarray:
        """Positions (count, dim), m."""
        self._check_alive()
        return self._state.read_rows(self.count, "x")

    def velocities(self) -> np.ndarray:
        """Velocities (count, dim), m/s, at the same time as ``positions()`` (leapfrog's staggered
        velocity is synchronised: ``v - lead * a``)."""
        self._check_alive()
        v = self._state.read_rows(self.count, "v")
        lead = self._control.scheme.lead
        if lead:
            v -= lead * self._state.read_rows(self.count, "a")
        return v

    def render_positions(self) -> np.ndarray:
        """Interpolated positions (count, dim) written by the last ``simulate`` (float32 field
        ``render_field`` holds them for drawing without a copy)."""
        self._check_alive()
        return self._state.read_render_rows(self.count)

    @property
    def render_field(self):
        """A f32 Taichi vector field of the render positions, for drawing with GGUI (which draws
        fields only): refreshed from the world's render array on each access (first ``count`` valid)."""
        self._check_alive()
        return self._state.render_field(self.count)

    def energy(self) -> dict:
        """Energies (J): ``kinetic``, ``potential`` (springs, softened magnetism, gravity when
        enabled, relative to the origin) and ``total``; summed on the host in a fixed order."""
        self._check_alive()
        n = self.count
        if not n:
            return {"kinetic": 0.0, "potential": 0.0, "total": 0.0}
        self.stages.energy(n, self._control.scheme.lead)
        e_kin, e_pot = self._state.energy_shares(n)
        kinetic, potential = exact_sum(e_kin.tolist()), exact_sum(e_pot.tolist())
        return {"kinetic": kinetic, "potential": potential, "total": kinetic + potential}

    def momentum(self) -> np.ndarray:
        """Total momentum (dim,) of the movable particles, kg m/s."""
        movable = self._particles.inv_mass[:self.count] > 0
        return (self.velocities()[movable] * self.masses()[movable, None]).sum(axis=0)
