"""The world: particles, force registries, gravity, damping and the clock.

One tick is the course's cycle, written as stages (Box2D-style)::

    tick(dt):  the integrator's stage kernels (each gathers gravity + every generator's force for
               its stage), then damping v *= damping ** dt   ->   tick_time += dt

``simulate(frame_dt)`` is the course's frame-rate independence: the frame's time is added to
``time``, whole ticks of exactly ``delta`` are run while at least ``delta`` of it remains, and the
render positions are interpolated over the rest (``x + remaining * v``). With ``delta=None`` it is the
old all-frame mode: one tick of ``frame_dt`` and no interpolation.
"""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import taichi as ti

from . import _checks
from .forces import ForceGenerator
from .implicit import ImplicitSolver
from .integrators import INTEGRATORS, REGISTRY, StageKernels
from .runtime import RUNTIME, require_init
from .state import ParticleState

#: Relative slack when comparing the clock with ``delta``, so frame times that add up to a whole
#: number of ticks (60 x 1/60 s against 240 x 1/240 s) give the same number of ticks despite rounding.
_CLOCK_SLACK = 1e-9

#: Default ``World.energy_growth_limit``: a particle with a million times the world's whole energy
#: scale is a blow-up, not physics (stable runs stay within a few times it; see ``check_energy``).
DEFAULT_ENERGY_GROWTH_LIMIT = 1e6


class SimulationDiverged(RuntimeError):
    """Raised by ``tick``/``simulate`` when the state stops being finite or its energy explodes
    (see ``check_every`` and ``energy_growth_limit``).

    Attributes: ``tick`` (index of the tick after which it was found), ``time`` (s), ``particle``
    (lowest offending id), ``cause`` (the likely reason, in words) and ``reason`` (what was found:
    ``"non_finite"`` or ``"energy"``).
    """

    def __init__(self, tick: int, time: float, particle: int, cause: str, reason: str = "non_finite",
                 detail: str = "has a non-finite position or velocity"):
        self.tick, self.time, self.particle, self.cause, self.reason = tick, time, particle, cause, reason
        super().__init__(f"simulation diverged at tick {tick} (t = {time:.6g} s): particle {particle} "
                         f"{detail}; likely cause: {cause}")


def _default_gravity(dim: int) -> tuple:
    return (0.0, -9.81) + (0.0,) * (dim - 2)


class World:
    """A fixed-capacity particle world.

    capacity: most particles it can hold (fields are allocated once). dim: 2 or 3.
    integrator: one of ``INTEGRATORS``. gravity: acceleration vector (m/s^2), default -9.81 along y;
    gravity_enabled: the on/off switch. damping: fraction of velocity kept after one second, in
    [0, 1], applied per tick as ``v *= damping ** dt`` so it does not depend on the tick length.
    delta: fixed tick length (s) for ``simulate``, or ``None`` for the all-frame mode.
    max_ticks_per_frame: cap on ticks per ``simulate`` call; time beyond it is dropped and counted
    in ``dropped_time``. check_every: every this many ticks, check (on the device, one number back
    per check) that the state is finite and that no particle's kinetic energy passed
    ``energy_growth_limit`` times the world's energy scale, and raise :class:`SimulationDiverged` if
    not (:meth:`check_divergence`); 0 disables the checks.

    Use ``close()`` (or ``with World(...) as world:``) to free the fields.
    """

    def __init__(self, capacity: int = 1000, dim: int = 2, integrator: str = "rk4", gravity=None,
                 gravity_enabled: bool = True, damping: float = 1.0, delta: float | None = 1 / 240,
                 max_ticks_per_frame: int = 8, check_every: int = 100):
        generation = require_init()
        capacity = self._check_count(capacity, "capacity", 1)
        if isinstance(dim, bool) or not isinstance(dim, int):
            raise TypeError(f"dim must be an int, got {type(dim).__name__}")
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        self._check_integrator(integrator)
        gravity = _checks.vector(_default_gravity(dim) if gravity is None else gravity, "gravity", dim)
        self._check_bool(gravity_enabled, "gravity_enabled")
        damping = _checks.scalar(damping, "damping", 0.0, 1.0)
        delta = self._check_delta(delta)
        max_ticks = self._check_count(max_ticks_per_frame, "max_ticks_per_frame", 1)
        check_every = self._check_count(check_every, "check_every", 0)

        self._generation = generation
        self._closed = False
        self._state = ParticleState(capacity, dim, RUNTIME.real)
        self._np_real = np.dtype(RUNTIME.np_real)
        self._generators: list[ForceGenerator] = []
        self._kernels: StageKernels | None = None
        self._count = 0
        self._inv_mass = np.zeros(capacity)  # host copies of the cold data
        self._charge = np.zeros(capacity)
        self._integrator = REGISTRY[integrator]()
        self._gravity = gravity
        self._gravity_enabled = bool(gravity_enabled)
        self._damping = damping
        self._delta = delta
        self.max_ticks_per_frame = max_ticks
        self.check_every = check_every
        self._time = Fraction(0)  # exact sums of the float frame and tick times
        self._tick_time = Fraction(0)
        self.ticks = 0  #: ticks run since creation
        self.dropped_time = 0.0  #: seconds of frame time dropped by the tick cap, in total
        self._acc_valid = False  # a[0] holds A(x, v) for the current state (Verlet/leapfrog)
        self._lead = 0.0  # leapfrog: how far (s) the stored velocity leads the positions
        self._last_dt = delta  # length of the last tick (for divergence messages)
        self._energy_growth_limit = DEFAULT_ENERGY_GROWTH_LIMIT
        self._energy_reference = None  # J (see check_energy)
        self._energy_reference_due = True  # take it at the start of the next tick
        self._solver = ImplicitSolver()  # implicit_euler's settings and fields: kept across switches
        self._write_gravity()

    # -- argument checks ---------------------------------------------------------------------------
    @staticmethod
    def _check_count(value, name: str, low: int) -> int:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise TypeError(f"{name} must be an int, got {type(value).__name__}")
        if value < low:
            raise ValueError(f"{name} must be >= {low}, got {value}")
        return int(value)

    @staticmethod
    def _check_bool(value, name: str) -> None:
        if not isinstance(value, (bool, np.bool_)):
            raise TypeError(f"{name} must be a bool, got {type(value).__name__}")

    @staticmethod
    def _check_integrator(name) -> None:
        if not isinstance(name, str):
            raise TypeError(f"integrator must be a str, got {type(name).__name__}")
        if name not in REGISTRY:
            raise ValueError(f"unknown integrator {name!r}: choose one of {', '.join(INTEGRATORS)}")

    @staticmethod
    def _check_delta(delta):
        if delta is None:
            return None
        return _checks.scalar(delta, "delta", 0.0, low_open=True)

    @staticmethod
    def _check_step(dt, name: str) -> float:
        return _checks.scalar(dt, name, 0.0, low_open=True)

    def _check_alive(self) -> None:
        if self._closed:
            raise RuntimeError("this World is closed")
        if self._generation != RUNTIME.generation:
            raise RuntimeError("tq.init() was called again after this World was created; create a new World")

    # -- lifetime ----------------------------------------------------------------------------------
    def close(self) -> None:
        """Free the world's fields. The world cannot be used afterwards."""
        if self._closed:
            return
        self._closed = True
        if self._generation == RUNTIME.generation:  # after a re-init Taichi has freed them already
            for gen in self._generators:
                gen._destroy()
            self._solver.destroy()
            self._state.destroy()
        self._kernels = None

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- snapshots ---------------------------------------------------------------------------------
    def save(self, path) -> None:
        """Write the full state (particles, generators, settings, clock) to the ``.npz`` file
        ``path``; :meth:`load` restores it and the copy continues bitwise identically (same arch and
        precision). See :mod:`taichi_quantum.snapshot`."""
        from . import snapshot
        snapshot.save(self, path)

    @classmethod
    def load(cls, path) -> "World":
        """A new world restored from a snapshot written by :meth:`save`. Raises ``ValueError`` for a
        corrupt, truncated or mismatched file (e.g. another precision than ``tq.init``'s), having
        created nothing."""
        from . import snapshot
        return snapshot.load(cls, path)

    # -- read-only properties ----------------------------------------------------------------------
    @property
    def count(self) -> int:
        """Number of particles (ids 0..count-1)."""
        return self._count

    @property
    def capacity(self) -> int:
        return self._state.capacity

    @property
    def dim(self) -> int:
        return self._state.dim

    @property
    def time(self) -> float:
        """Simulated clock (s): the sum of the frame times given to ``simulate`` (and ``tick``)."""
        return float(self._time)

    @property
    def tick_time(self) -> float:
        """Timestamp (s) of the state: the sum of the tick lengths run so far."""
        return float(self._tick_time)

    @property
    def generators(self) -> tuple:
        return tuple(self._generators)

    @property
    def stage_kernels(self) -> StageKernels:
        """The compiled stage kernels for the current set of generators."""
        if self._kernels is None:
            self._kernels = StageKernels(self._state, tuple(self._generators))
        return self._kernels

    @property
    def solver(self) -> ImplicitSolver:
        """The ``implicit_euler`` solver: settings (``tolerance``, ``max_iterations``, ``on_failure``)
        and the last implicit tick's ``iterations``/``residual``/``converged``; it belongs to the world,
        so its settings survive integrator switches."""
        return self._solver

    # -- run-time parameters (none of them recompiles a kernel) ------------------------------------
    @property
    def integrator(self) -> str:
        return self._integrator.name

    @integrator.setter
    def integrator(self, name: str) -> None:
        self._check_alive()
        self._check_integrator(name)
        if name != self._integrator.name:
            self._before_change()  # leapfrog's velocity is synchronised with x before switching
            self._integrator = REGISTRY[name]()

    @property
    def gravity(self) -> np.ndarray:
        return self._gravity.copy()

    @gravity.setter
    def gravity(self, value) -> None:
        self._check_alive()
        g = _checks.vector(value, "gravity", self.dim)
        self._before_change()
        self._gravity = g
        self._write_gravity()

    @property
    def gravity_enabled(self) -> bool:
        return self._gravity_enabled

    @gravity_enabled.setter
    def gravity_enabled(self, value: bool) -> None:
        self._check_alive()
        self._check_bool(value, "gravity_enabled")
        self._before_change()
        self._gravity_enabled = bool(value)
        self._write_gravity()

    @property
    def damping(self) -> float:
        """Fraction of velocity kept after one second (1 = no damping, 0 = stop at once)."""
        return self._damping

    @damping.setter
    def damping(self, value: float) -> None:
        self._check_alive()
        self._damping = _checks.scalar(value, "damping", 0.0, 1.0)

    @property
    def delta(self) -> float | None:
        return self._delta

    @delta.setter
    def delta(self, value) -> None:
        self._check_alive()
        self._delta = self._check_delta(value)

    def _write_gravity(self) -> None:
        self._state.gravity[None] = self._gravity.tolist() if self._gravity_enabled else [0.0] * self.dim

    def _before_change(self) -> None:
        """Called before anything that changes the forces or the state outside a tick: synchronise
        leapfrog's leading velocity with the positions and drop the acceleration cache."""
        if self._lead != 0.0 and self._count:
            self.stage_kernels.kick(self._count, -self._lead)
        self._lead = 0.0
        self._acc_valid = False

    # -- particles ---------------------------------------------------------------------------------
    def _particle_arrays(self, k: int, positions, velocities, masses, charges, name_prefix: str = ""):
        """Checked (positions, velocities, inv_masses, charges) for k particles; None keeps current."""
        dim = self.dim
        x = _checks.real_array(positions, "positions", (k, dim))
        v = None if velocities is None else _checks.real_array(velocities, "velocities", (k, dim))
        inv_m = None
        if masses is not None:
            try:
                m = np.broadcast_to(np.asarray(masses, dtype=np.float64), (k,))
            except (TypeError, ValueError):
                raise ValueError(f"masses must be a number or an array of shape ({k},)") from None
            if np.any(np.isnan(m)) or np.any(m <= 0):
                raise ValueError("masses must be > 0 (math.inf for a fixed particle), got "
                                 f"{m[np.isnan(m) | (m <= 0)][0]}")
            inv_m = np.where(np.isinf(m), 0.0, 1.0 / m)
        q = None
        if charges is not None:
            if np.isscalar(charges):
                q = np.full(k, _checks.scalar(charges, "charges"))
            else:
                q = _checks.real_array(charges, "charges", (k,))
        return x, v, inv_m, q

    def add_particles(self, positions, velocities=None, masses=1.0, charges=0.0) -> np.ndarray:
        """Add particles; returns their ids (consecutive, from ``count``).

        positions, velocities: arrays (k, dim) (velocities default to zero). masses: scalar or (k,),
        > 0 kg, ``math.inf`` for a fixed particle (which must have zero velocity). charges: scalar or (k,).
        """
        self._check_alive()
        pos = np.asarray(positions) if not isinstance(positions, np.ndarray) else positions
        k = pos.shape[0] if pos.ndim == 2 else -1
        if k < 0:
            raise ValueError(f"positions must have shape (k, {self.dim}), got {pos.shape}")
        x, v, inv_m, q = self._particle_arrays(k, positions, velocities, masses, charges)
        if v is None:
            v = np.zeros_like(x)
        if self._count + k > self.capacity:
            raise ValueError(f"cannot add {k} particles: {self._count} of capacity {self.capacity} are used")
        self._check_fixed_at_rest(inv_m, v)
        ids = np.arange(self._count, self._count + k, dtype=np.int64)
        self._write(ids, x, v, inv_m, q)
        self._count += k
        self._energy_reference = None
        self._energy_reference_due = True
        return ids

    def respawn(self, ids, positions, velocities=None, masses=None, charges=None) -> None:
        """Give existing particles a new state (the fountain recycles particles this way).

        velocities default to zero; masses/charges ``None`` keep the particles' current ones.
        """
        self._check_alive()
        ids = _checks.ids(ids)
        _checks.ids_in_world(ids, "ids", self._count)
        x, v, inv_m, q = self._particle_arrays(len(ids), positions, velocities, masses, charges)
        v = np.zeros_like(x) if v is None else v
        inv_m = self._inv_mass[ids] if inv_m is None else inv_m
        q = self._charge[ids] if q is None else q
        self._check_fixed_at_rest(inv_m, v)
        self._write(ids, x, v, inv_m, q)

    @staticmethod
    def _check_fixed_at_rest(inv_m, v) -> None:
        moving = np.any(v != 0, axis=1) & (inv_m == 0)
        if np.any(moving):
            raise ValueError(f"velocities of fixed particles (mass inf) must be zero; row {np.argmax(moving)} is not")

    def _write(self, ids, x, v, inv_m, q) -> None:
        if len(ids) == 0:
            return
        self._before_change()
        dt = self._np_real
        self._state.write(ids.astype(np.int32), x.astype(dt), v.astype(dt), inv_m.astype(dt), q.astype(dt))
        self._inv_mass[ids] = inv_m
        self._charge[ids] = q

    def masses(self) -> np.ndarray:
        """Masses (count,) in kg, ``inf`` for fixed particles."""
        w = self._inv_mass[:self._count]
        with np.errstate(divide="ignore"):
            return np.where(w > 0, 1.0 / w, np.inf)

    def charges(self) -> np.ndarray:
        return self._charge[:self._count].copy()

    # -- force generators --------------------------------------------------------------------------
    def add(self, generator: ForceGenerator) -> ForceGenerator:
        """Register a force generator (its ids must exist); returns it. The stage kernels are
        specialised again for the new set of generators (compiled at the next tick)."""
        self._check_alive()
        if not isinstance(generator, ForceGenerator):
            raise TypeError(f"add() takes a force generator (Drag, Spring, ...), got {type(generator).__name__}")
        generator._check_world(self)
        self._before_change()
        generator._allocate(self)
        self._generators.append(generator)
        self._kernels = None
        self._energy_reference = None
        self._energy_reference_due = True
        return generator

    # -- the clock ---------------------------------------------------------------------------------
    def tick(self, dt: float) -> None:
        """Advance the state by one step of ``dt`` seconds (> 0) with the current integrator."""
        self._check_alive()
        dt = self._check_step(dt, "dt")
        self._time += Fraction(dt)
        self._tick(dt)

    def _tick(self, dt: float) -> None:
        n = self._count
        if self._energy_reference_due and self.check_every:
            self._take_energy_reference()  # before the tick: a blow-up in the first ticks counts
        if n:
            damp = self._damping ** dt  # v(t + dt) = v(t) * damping^dt: exact for v' = ln(damping) v
            self._integrator.step(self, self.stage_kernels, n, dt, damp)
        self._tick_time += Fraction(dt)
        self.ticks += 1
        self._last_dt = dt
        if self.check_every and self.ticks % self.check_every == 0:
            self.check_divergence()

    def simulate(self, frame_dt: float) -> int:
        """Advance the clock by one frame of ``frame_dt`` s; returns the number of ticks run.

        Fixed-``delta`` mode: ticks of exactly ``delta`` while at least ``delta`` of unsimulated time
        remains (at most ``max_ticks_per_frame``; whole ticks beyond that are dropped and added to
        ``dropped_time``), then render positions are interpolated by the remainder. ``delta=None``:
        one tick of ``frame_dt``.
        """
        self._check_alive()
        frame_dt = self._check_step(frame_dt, "frame_dt")
        self._time += Fraction(frame_dt)
        if self._delta is None:
            self._tick(frame_dt)
            self._tick_time = self._time
            self._interpolate(0.0)
            return 1
        delta = self._delta
        threshold = delta * (1.0 - _CLOCK_SLACK)
        ticks = 0
        while float(self._time - self._tick_time) >= threshold and ticks < self.max_ticks_per_frame:
            self._tick(delta)
            ticks += 1
        behind = float(self._time - self._tick_time)
        if behind >= threshold:  # the cap was hit: drop whole ticks rather than spiral
            dropped = math.floor(behind / delta + _CLOCK_SLACK)
            self._time -= dropped * Fraction(delta)
            self.dropped_time += dropped * delta
            behind = float(self._time - self._tick_time)
        self._interpolate(min(max(behind, 0.0), delta))
        return ticks

    def _interpolate(self, remaining: float) -> None:
        if self._count:
            self._state.interpolate(self._count, remaining)

    # -- diagnostics -------------------------------------------------------------------------------
    def check_divergence(self) -> None:
        """The check run every ``check_every`` ticks: :meth:`check_finite`, then :meth:`check_energy`."""
        self.check_finite()
        self.check_energy()

    def check_finite(self) -> None:
        """Raise :class:`SimulationDiverged` if a position or velocity is not finite (one reduction
        on the device; only its result comes back)."""
        if not self._count:
            return
        first = self.stage_kernels.first_non_finite(self._count)
        if first < self._count:
            raise SimulationDiverged(self.ticks, self.tick_time, int(first), self._likely_cause())

    @property
    def energy_growth_limit(self) -> float:
        """How far the energy may grow before :meth:`check_energy` calls it a blow-up: a particle's
        kinetic energy above ``energy_growth_limit * energy_reference`` raises. A real number > 1, or
        ``math.inf`` to switch the energy criterion off (default ``DEFAULT_ENERGY_GROWTH_LIMIT``)."""
        return self._energy_growth_limit

    @energy_growth_limit.setter
    def energy_growth_limit(self, value: float) -> None:
        self._energy_growth_limit = self._check_growth_limit(value)

    @staticmethod
    def _check_growth_limit(value) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise TypeError(f"energy_growth_limit must be a real number, got {type(value).__name__}")
        if math.isnan(value) or value <= 1:
            raise ValueError(f"energy_growth_limit must be > 1 (math.inf disables it), got {value}")
        return float(value)

    @property
    def energy_reference(self) -> float | None:
        """The energy scale (J) the growth limit is relative to: ``sum_i (K_i + |U_i|)`` over the
        particles (kinetic energy and each particle's share of the potential energy, as in
        :meth:`energy`), taken at the start of the first tick after particles or generators were
        added or :meth:`reset_energy_reference` was called (``respawn`` keeps it); ``None`` until then
        (or while it is zero)."""
        return self._energy_reference

    def reset_energy_reference(self) -> None:
        """Take the energy reference again at the start of the next tick (e.g. after a scene's reset
        or after putting much energy in on purpose)."""
        self._energy_reference = None
        self._energy_reference_due = True

    def check_energy(self) -> None:
        """Raise :class:`SimulationDiverged` if a particle's kinetic energy ``m |v|^2 / 2`` exceeds
        ``energy_growth_limit * energy_reference``.

        Cheap: one reduction kernel returns the lowest offending id (the state stays on the device);
        the reference itself is taken once, with :meth:`energy`, after a change of particles or
        generators. One particle's kinetic energy is compared with the whole world's energy scale, so
        energy moving between particles, potential turning into kinetic, drag and damping never
        trigger it; an unstable step (energy growing by a constant factor every tick) does, long
        before the state overflows to inf. The fixed-order (``atomic_min``) result is deterministic.
        Energy put in from outside on purpose can pass the bound: a particle in free fall without
        drag gains ``(t / t_ref)^2`` times its energy at the reference time, so after about 1000
        times that time it trips the default limit; call :meth:`reset_energy_reference` after such
        input, or raise the limit.
        """
        n = self._count
        if not n or math.isinf(self._energy_growth_limit):
            return
        if self._energy_reference is None:
            self._take_energy_reference()
            return
        bound = self._energy_growth_limit * self._energy_reference
        first = self._state.first_above_kinetic(n, bound)
        if first < n:
            w = float(self._inv_mass[first])
            v = self._state.read_rows(n, self._state.v)[first]
            detail = (f"has kinetic energy {0.5 * float(v @ v) / w:.3g} J, above energy_growth_limit "
                      f"{self._energy_growth_limit:.3g} x the reference energy {self._energy_reference:.3g} J")
            raise SimulationDiverged(self.ticks, self.tick_time, int(first), self._likely_cause(), "energy", detail)

    def _take_energy_reference(self) -> None:
        """Set ``energy_reference`` to the current energy scale (None while it is zero)."""
        self._energy_reference_due = False
        n = self._count
        if not n or math.isinf(self._energy_growth_limit):
            return
        self.energy()
        scale = math.fsum(self._state.e_kin.to_numpy()[:n].tolist() +
                          np.abs(self._state.e_pot.to_numpy()[:n]).tolist())
        self._energy_reference = scale if math.isfinite(scale) and scale > 0 else None

    def _likely_cause(self) -> str:
        """Compare the stiffest spring's k dt^2 / m with the integrator's linear-stability bound."""
        from .forces import FixedSpring, Spring
        from .stability import STABILITY_LIMIT

        dt = self._last_dt
        worst = 0.0
        for gen in self._generators:
            if isinstance(gen, (Spring, FixedSpring)) and len(gen.stiffness):
                ids = gen.pairs.reshape(-1) if isinstance(gen, Spring) else gen.ids
                w = self._inv_mass[ids].max()
                # a particle between springs feels up to twice the stiffness (chain bound w <= 2 sqrt(k/m))
                worst = max(worst, 4.0 * gen.stiffness.max() * w)
        limit = STABILITY_LIMIT[self.integrator]
        if worst and dt:
            z = math.sqrt(worst) * dt
            return (f"stiffness: highest spring frequency times dt is z = {z:.3g}, the {self.integrator} "
                    f"integrator is stable for z <= {limit:.3g}" + ("" if z > limit else " (so look elsewhere: "
                    "large velocities, very large dt or coincident charges)"))
        from .forces import Drag
        for gen in self._generators:
            if isinstance(gen, Drag) and len(gen.ids) and dt:
                # linear drag v' = -(k1/m) v: explicit steps overshoot (and grow) once k1 dt / m > 2
                c = float((gen.k1 * self._inv_mass[gen.ids]).max()) * dt
                if c > 2 and self.integrator != "implicit_euler":
                    return (f"drag: k1 dt / m = {c:.3g}, explicit integrators need it below about 2 "
                            "(smaller delta, weaker drag or heavier particles)")
        return "a step too large for the forces (try a smaller delta, more damping or a stabler integrator)"

    def positions(self) -> np.ndarray:
        """Positions (count, dim), m."""
        self._check_alive()
        return self._state.read_rows(self._count, self._state.x)

    def velocities(self) -> np.ndarray:
        """Velocities (count, dim), m/s, at the same time as ``positions()`` (leapfrog's staggered
        velocity is synchronised: ``v - lead * a``)."""
        self._check_alive()
        v = self._state.read_rows(self._count, self._state.v)
        if self._lead:
            v -= self._lead * self._state.read_rows(self._count, self._state.a)
        return v

    def render_positions(self) -> np.ndarray:
        """Interpolated positions (count, dim) written by the last ``simulate`` (float32 field
        ``render_field`` holds them for drawing without a copy)."""
        self._check_alive()
        out = np.empty((self._count, self.dim), dtype=np.float32)
        if self._count:
            self._state.read_render(self._count, out)
        return out

    @property
    def render_field(self):
        """The f32 Taichi vector field of render positions (capacity long; first ``count`` valid)."""
        return self._state.render

    def energy(self) -> dict:
        """Energies (J): ``kinetic``, ``potential`` (springs, softened magnetism, gravity when
        enabled, relative to the origin) and ``total``; summed on the host in a fixed order."""
        self._check_alive()
        n = self._count
        if not n:
            return {"kinetic": 0.0, "potential": 0.0, "total": 0.0}
        self.stage_kernels.energy(n, self._lead)
        kinetic = math.fsum(self._state.e_kin.to_numpy()[:n].tolist())
        potential = math.fsum(self._state.e_pot.to_numpy()[:n].tolist())
        return {"kinetic": kinetic, "potential": potential, "total": kinetic + potential}

    def momentum(self) -> np.ndarray:
        """Total momentum (dim,) of the movable particles, kg m/s."""
        movable = self._inv_mass[:self._count] > 0
        return (self.velocities()[movable] * self.masses()[movable, None]).sum(axis=0)
