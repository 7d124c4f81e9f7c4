"""Stateful property tests over the public API (hypothesis ``RuleBasedStateMachine``).

Random sequences of public calls: ``tick``, ``run`` and ``simulate`` with assorted frame lengths,
integrator switches, every generator's run-time parameters, gravity (on/off, vector), damping,
``delta``, ``max_ticks_per_frame``, ``check_every``, ``energy_growth_limit``, ``add_particles``,
``respawn``, ``save`` then ``load`` (continuing on the loaded world), the divergence checks, and
each of them with bad values. The invariants, after every step:

* a refused call raises ``ValueError``/``TypeError`` naming the parameter and changes nothing
  (state bits, clock, settings; a refused save or load also leaves no file and makes no world);
* a replay of the same rule sequence gives the same bits: every accepted call is made on two worlds
  built alike (A and its twin B), every refused one on A only, and the two must stay equal in every
  public bit (positions, velocities, render positions, masses, charges, clock, settings, generator
  parameters, energy, the solver's statistics), so a refused call that changed anything hidden
  (a cache, the leapfrog lead) shows up at the next tick;
* a loaded world's state and settings equal the saved one's, and it continues bitwise like the
  original: it takes every later call too and must stay equal to A;
* ``energy()`` and the divergence monitor (ticks, ``check_divergence``, ``check_finite``,
  ``check_energy``) never raise anything but ``SimulationDiverged`` (``energy()`` not even that),
  and give the same results on every world. These are rules, not invariants checked after every
  step: an observation that builds a world's kernels (``energy()`` does) would hide the bugs of worlds
  that have not built them yet, such as a loaded leapfrog world changed before its first tick.

Only the public API is used (``tq.World``, the generators of ``taichi_quantum``, ``save``/``load``).

Cost: a new World allocates its fields and, for a structure not seen yet, compiles its kernels, so
the examples share the pair A, B (one fixed topology with every generator kind); each example first
brings them back to the same start through the public API (respawn, parameters, clock aligned to a
multiple of every ``check_every`` used, interpolation interval zero), so an example's outcome does
not depend on the ones before it. A pair that grew (``add_particles``) cannot shrink and is
replaced; a loaded world is new. So only some examples may add particles or load (drawn at the
start of each).

CI runs ``TQ_STATEFUL_EXAMPLES`` examples (default 20) of up to ``TQ_STATEFUL_STEPS`` steps
(default 15). A long run, e.g. ``TQ_STATEFUL_EXAMPLES=2000 nice -n 10 pytest tests/test_stateful.py``,
explores far more (docs/reliability.md: the long runs, their counts, times and findings).
"""
from __future__ import annotations

import math
import os
import struct
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule, \
    run_state_machine_as_test

import taichi_quantum as tq

EXAMPLES = int(os.environ.get("TQ_STATEFUL_EXAMPLES", "20"))
STEPS = int(os.environ.get("TQ_STATEFUL_STEPS", "15"))

# -- the shared topology ----------------------------------------------------------------------------
N0 = 7  # particles at the start of every example: 0..5 movable, 6 fixed (mass inf)
CAPACITY = N0 + 3  # room for add_particles
FIXED = 6
_rng = np.random.default_rng(2024)
X0 = _rng.uniform(-1, 1, (N0, 2))
V0 = _rng.uniform(-0.5, 0.5, (N0, 2))
V0[FIXED] = 0.0
MASSES0 = np.array([1.0, 0.5, 2.0, 1.5, 0.8, 1.2, math.inf])
CHARGES0 = _rng.uniform(-1, 1, N0)
GRAVITY0 = (0.0, -9.81)

#: The generators (class, constructor arguments) and their run-time parameters' start values.
GENERATORS = (
    (tq.Drag, dict(ids=[0, 1, 2, 3], k1=0.1, k2=0.05)),
    (tq.Spring, dict(pairs=[[0, 1], [1, 2], [2, FIXED], [3, 4]], stiffness=4.0, rest_length=0.5)),
    (tq.FixedSpring, dict(ids=[4, 5], anchors=[[0.0, 0.0], [1.0, 0.0]], stiffness=3.0, rest_length=0.2)),
    (tq.Magnetism, dict(ids=[0, 2, 3, 5], k=0.05, eps=0.01, theta=0.0)),
    (tq.FixedMagnetism, dict(ids=[1, 2, 3, 4, 5], position=[0.0, 0.5], charge=-1.0, k=0.05, eps=0.01)),
)
#: Every public parameter of each generator (read back for the comparisons).
PARAMETERS = {
    "Drag": ("ids", "k1", "k2"),
    "Spring": ("ids", "stiffness", "rest_length"),
    "FixedSpring": ("ids", "anchors", "stiffness", "rest_length"),
    "Magnetism": ("ids", "k", "eps", "theta"),
    "FixedMagnetism": ("ids", "position", "charge", "k", "eps"),
}
#: The run-time parameters the rules set, by generator index: name -> how many values (0: scalar).
SETTABLE = {
    0: {"k1": 4, "k2": 4},
    1: {"stiffness": 4, "rest_length": 4},
    2: {"ids": 2, "anchors": (2, 2), "stiffness": 2, "rest_length": 2},
    3: {"k": 0, "eps": 0, "theta": 0},
    4: {"position": (2,), "charge": 0, "k": 0, "eps": 0},
}
CHECK_EVERY = (0, 1, 2, 3, 4, 6, 12)  # divisors of ALIGN: the checks fall on the same ticks in every example
ALIGN = 12
RESET_DT = 1e-3


# -- values -----------------------------------------------------------------------------------------
def reals(low, high):
    return st.floats(low, high, allow_nan=False, allow_infinity=False)


TICK_DT = st.one_of(st.sampled_from([1 / 240, 1 / 120, 1 / 60, 1e-3, 0.02, 0.05]), reals(1e-5, 0.08))
FRAME_DT = st.one_of(st.sampled_from([1 / 60, 1 / 30, 1 / 144, 1 / 240, 1e-3, 0.1, 0.25]), reals(1e-4, 0.3))
DELTA = st.one_of(st.none(), st.sampled_from([1 / 240, 1 / 120, 1 / 60, 0.01]), reals(1e-3, 0.05))
BAD_STEP = st.sampled_from([0.0, -0.01, math.nan, math.inf, -math.inf, "0.01", None, True, [0.01]])
BAD_REAL = st.sampled_from([math.nan, math.inf, -math.inf, "1.0", None, True, [1.0, 2.0, 3.0], object()])  # no
# generator has 3 entries: a list is the wrong length for every per-entry parameter
BAD_NONNEG = st.one_of(BAD_REAL, st.sampled_from([-1.0, -1e-9]))
BAD_COUNT = st.sampled_from([0, -1, 1.5, True, "3", None, 2.0])
BAD_VECTOR = st.sampled_from([[0.0], [0.0, 0.0, 0.0], [math.nan, 0.0], [0.0, math.inf], "down", None, [[0.0, 1.0]],
                              ["0.0", "-9.8"], [True, False]])


def vectors(n, low=-2.0, high=2.0):
    return st.lists(reals(low, high), min_size=2 * n, max_size=2 * n).map(lambda xs: np.reshape(xs, (n, 2)))


def value_for(shape, low, high):
    """A good value for a parameter of ``shape`` (0: scalar, int: per item, tuple: array)."""
    if shape == 0:
        return reals(low, high)
    if isinstance(shape, int):
        return st.one_of(reals(low, high), st.lists(reals(low, high), min_size=shape, max_size=shape).map(np.array))
    return st.lists(reals(low, high), min_size=int(np.prod(shape)), max_size=int(np.prod(shape))).map(
        lambda xs: np.reshape(xs, shape))


def draw_settable(data) -> tuple:
    """A run-time parameter the rules set: (its generator's index, its name, its shape: ``SETTABLE``)."""
    index = data.draw(st.sampled_from(sorted(SETTABLE)), "generator")
    name = data.draw(st.sampled_from(sorted(SETTABLE[index])), "parameter")
    return index, name, SETTABLE[index][name]

# -- reading a world's public bits ------------------------------------------------------------------
def bits(value):
    """A comparable form of ``value``: floats and arrays by their bytes (NaN equals NaN)."""
    if isinstance(value, np.ndarray):
        return (value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, float):
        return struct.pack("<d", value)
    if isinstance(value, dict):
        return tuple((k, bits(v)) for k, v in sorted(value.items()))
    return value


def fingerprint(world) -> dict:
    """Every public bit of a world: state, clock, settings, generators, solver."""
    with np.errstate(all="ignore"):
        out = {
            "positions": world.positions(), "velocities": world.velocities(),
            "render": world.render_positions(), "masses": world.masses(), "charges": world.charges(),
            "count": world.count, "capacity": world.capacity, "dim": world.dim,
            "time": world.time, "tick_time": world.tick_time, "ticks": world.ticks,
            "dropped_time": world.dropped_time, "integrator": world.integrator, "gravity": world.gravity,
            "gravity_enabled": world.gravity_enabled, "damping": world.damping, "delta": world.delta,
            "max_ticks_per_frame": world.max_ticks_per_frame, "check_every": world.check_every,
            "energy_growth_limit": world.energy_growth_limit, "energy_reference": world.energy_reference,
        }
    solver = world.solver
    for name in ("tolerance", "max_iterations", "on_failure", "iterations", "residual", "converged", "failures"):
        out[f"solver.{name}"] = getattr(solver, name)
    for index, gen in enumerate(world.generators):
        for name in PARAMETERS[type(gen).__name__]:
            out[f"gen{index}.{type(gen).__name__}.{name}"] = getattr(gen, name)
    return {k: bits(v) for k, v in out.items()}


def differences(a: dict, b: dict) -> list:
    return [k for k in a.keys() | b.keys() if a.get(k) != b.get(k)]


def outcome(call, world):
    """What ``call(world)`` did: ("ok", result bits) or ("diverged", message); the ConvergenceWarnings
    it gave are part of it. Any other exception fails the test."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", tq.ConvergenceWarning)
        try:
            result = ("ok", bits(call(world)))
        except tq.SimulationDiverged as err:
            result = ("diverged", str(err))
    return result + (tuple(str(w.message) for w in caught if issubclass(w.category, tq.ConvergenceWarning)),)


# -- the shared worlds ------------------------------------------------------------------------------
def build_world() -> tq.World:
    world = tq.World(capacity=CAPACITY, dim=2, integrator="euler", gravity=GRAVITY0, check_every=0)
    world.add_particles(X0, V0, masses=MASSES0, charges=CHARGES0)
    for cls, kwargs in GENERATORS:
        world.add(cls(**kwargs))
    return world


def reset(world) -> None:
    """Bring a pool world back to the start of an example, through the public API only: the same
    state, parameters and settings, the tick count a multiple of ``ALIGN``, the energy reference due,
    and the clock with no time left over (so the render positions are the positions)."""
    world.check_every = 0
    world.integrator = "euler"
    world.delta = None
    world.max_ticks_per_frame = 8
    world.energy_growth_limit = 1e6
    world.gravity, world.gravity_enabled, world.damping = GRAVITY0, True, 1.0
    for index, (gen, (_, kwargs)) in enumerate(zip(world.generators, GENERATORS)):
        for name in SETTABLE[index]:
            setattr(gen, name, kwargs[name])
    ids = np.arange(world.count)
    world.respawn(ids, X0, V0, masses=MASSES0, charges=CHARGES0)
    behind = -(world.ticks + 1) % ALIGN
    if behind:
        world.run(behind, RESET_DT)
        world.respawn(ids, X0, V0, masses=MASSES0, charges=CHARGES0)
    world.simulate(RESET_DT)  # all-frame mode: one tick, then time == tick_time
    world.reset_energy_reference()
    assert world.ticks % ALIGN == 0 and world.time == world.tick_time


class Pool:
    """The pair of worlds the examples share (built again only after an example added particles)."""

    def __init__(self):
        self.pair = None
        self.built = 0

    def take(self):
        if self.pair is None:
            self.pair = (build_world(), build_world())
            self.built += 2
        for world in self.pair:
            reset(world)
        return self.pair

    def retire(self):
        if self.pair is not None:
            for world in self.pair:
                world.close()
        self.pair = None


class PublicApi(RuleBasedStateMachine):
    """The rules (see the module docstring); ``self.live``: A, B and the loaded worlds."""

    pool: Pool
    folder: Path
    stats: dict

    def __init__(self):
        super().__init__()
        self.live = []
        self.copies = []
        self.saves = 0

    @property
    def a(self):
        return self.live[0]

    # -- helpers ---------------------------------------------------------------------------------
    def everywhere(self, call):
        """Make an accepted call on every live world; all must do the same."""
        results = [outcome(call, world) for world in self.live]
        for index, result in enumerate(results[1:], 1):
            assert result == results[0], f"world {index} did otherwise than A: {result!r} vs {results[0]!r}"
        self.stats["diverged"] += results[0][0] == "diverged"
        return results[0]

    def refused(self, call, names, errors=(ValueError, TypeError)):
        """A bad call on A only: it must raise ``errors`` naming one of ``names`` and change nothing."""
        before = fingerprint(self.a)
        files = sorted(os.listdir(self.folder))
        with pytest.raises(errors) as info:
            call(self.a)
        if names:
            assert any(name in str(info.value) for name in names), f"{info.value!r} names none of {names}"
        assert differences(fingerprint(self.a), before) == []
        assert sorted(os.listdir(self.folder)) == files
        self.stats["refused"] += 1

    def fixed(self):
        return np.isinf(self.a.masses())

    # -- the start ---------------------------------------------------------------------------------
    @initialize(integrator=st.sampled_from(tq.INTEGRATORS), delta=DELTA, check_every=st.sampled_from(CHECK_EVERY),
                damping=st.sampled_from([1.0, 0.5, 0.99]), loads=st.sampled_from([1, 0, 2]),
                grow=st.sampled_from([False, False, False, True]))
    def start(self, integrator, delta, check_every, damping, loads, grow):
        self.live = list(self.pool.take())
        self.loads_left, self.grow = loads, grow

        def setup(world):
            world.integrator, world.delta, world.check_every, world.damping = integrator, delta, check_every, damping
        self.everywhere(setup)
        self.stats["examples"] += 1

    def teardown(self):
        for world in self.copies:
            world.close()
        if self.live and self.a.count != N0:
            self.pool.retire()  # it cannot shrink back
        for name in os.listdir(self.folder):
            os.unlink(self.folder / name)

    # -- invariants --------------------------------------------------------------------------------
    @invariant()
    def worlds_agree(self):
        if not self.live:
            return
        self.stats["steps"] += 1
        mine = fingerprint(self.a)
        for index, world in enumerate(self.live[1:], 1):
            assert differences(fingerprint(world), mine) == [], f"world {index} differs from A"

    # energy() is a rule, not an invariant: it builds a world's stages (lazily), and calling it after
    # every step would hide bugs of worlds whose stages were never built (the loaded-leapfrog crash).

    # -- the clock ---------------------------------------------------------------------------------
    @rule(dt=TICK_DT)
    def tick(self, dt):
        self.everywhere(lambda w: w.tick(dt))

    @rule(ticks=st.integers(1, 40), dt=st.one_of(st.none(), TICK_DT))
    def run(self, ticks, dt):
        if dt is None and self.a.delta is None:
            self.refused(lambda w: w.run(ticks), ["dt"])
        else:
            result = self.everywhere(lambda w: w.run(ticks, dt))
            assert result[0] == "diverged" or result[1] == ticks

    @rule(frame_dt=FRAME_DT)
    def simulate(self, frame_dt):
        self.everywhere(lambda w: w.simulate(frame_dt))

    @rule(dt=BAD_STEP)
    def tick_bad(self, dt):
        self.refused(lambda w: w.tick(dt), ["dt"])

    @rule(ticks=BAD_COUNT, dt=st.one_of(st.none(), BAD_STEP))
    def run_bad(self, ticks, dt):
        self.refused(lambda w: w.run(ticks, 0.01 if dt is None else dt), ["ticks"])

    @rule(ticks=st.integers(1, 5), dt=BAD_STEP.filter(lambda d: d is not None))
    def run_bad_dt(self, ticks, dt):
        self.refused(lambda w: w.run(ticks, dt), ["dt"])

    @rule(frame_dt=BAD_STEP)
    def simulate_bad(self, frame_dt):
        self.refused(lambda w: w.simulate(frame_dt), ["frame_dt"])

    # -- settings ----------------------------------------------------------------------------------
    @rule(name=st.sampled_from(tq.INTEGRATORS))
    def switch_integrator(self, name):
        self.everywhere(lambda w: setattr(w, "integrator", name))

    @rule(name=st.sampled_from(["rk5", "", "RK4", None, 4, ["rk4"]]))
    def switch_integrator_bad(self, name):
        self.refused(lambda w: setattr(w, "integrator", name), ["integrator"])

    @rule(on=st.booleans())
    def gravity_switch(self, on):
        self.everywhere(lambda w: setattr(w, "gravity_enabled", on))

    @rule(g=st.one_of(st.lists(reals(-20, 20), min_size=2, max_size=2), st.just([0.0, -1e4])))
    def gravity(self, g):
        self.everywhere(lambda w: setattr(w, "gravity", g))

    @rule(on=st.sampled_from([1, 0, "yes", None, 1.0]))
    def gravity_switch_bad(self, on):
        self.refused(lambda w: setattr(w, "gravity_enabled", on), ["gravity_enabled"])

    @rule(g=BAD_VECTOR)
    def gravity_bad(self, g):
        self.refused(lambda w: setattr(w, "gravity", g), ["gravity"])

    @rule(damping=st.one_of(st.sampled_from([0.0, 1.0, 0.5]), reals(0.0, 1.0)))
    def damping(self, damping):
        self.everywhere(lambda w: setattr(w, "damping", damping))

    @rule(damping=st.one_of(BAD_REAL, st.sampled_from([-0.1, 1.5, 1 + 1e-12])))
    def damping_bad(self, damping):
        self.refused(lambda w: setattr(w, "damping", damping), ["damping"])

    @rule(delta=DELTA)
    def delta(self, delta):
        self.everywhere(lambda w: setattr(w, "delta", delta))

    @rule(delta=BAD_STEP.filter(lambda d: d is not None))
    def delta_bad(self, delta):
        self.refused(lambda w: setattr(w, "delta", delta), ["delta"])

    @rule(cap=st.integers(1, 10))
    def max_ticks(self, cap):
        self.everywhere(lambda w: setattr(w, "max_ticks_per_frame", cap))

    @rule(cap=BAD_COUNT)
    def max_ticks_bad(self, cap):
        self.refused(lambda w: setattr(w, "max_ticks_per_frame", cap), ["max_ticks_per_frame"])

    @rule(every=st.sampled_from(CHECK_EVERY))
    def check_every(self, every):
        self.everywhere(lambda w: setattr(w, "check_every", every))

    @rule(every=st.sampled_from([-1, 2.0, True, None, "4"]))
    def check_every_bad(self, every):
        self.refused(lambda w: setattr(w, "check_every", every), ["check_every"])

    @rule(limit=st.one_of(st.sampled_from([math.inf, 1e6, 10.0, 1.5]), reals(1.01, 1e9)))
    def energy_growth_limit(self, limit):
        self.everywhere(lambda w: setattr(w, "energy_growth_limit", limit))

    @rule(limit=st.sampled_from([1.0, 0.5, -math.inf, math.nan, "big", True, None]))
    def energy_growth_limit_bad(self, limit):
        self.refused(lambda w: setattr(w, "energy_growth_limit", limit), ["energy_growth_limit"])

    # -- the generators' run-time parameters -------------------------------------------------------
    @rule(data=st.data())
    def parameter(self, data):
        index, name, shape = draw_settable(data)
        if name == "ids":
            value = np.array(data.draw(st.lists(st.integers(0, self.a.count - 1), min_size=shape, max_size=shape)))
        elif name in ("anchors", "position"):
            value = data.draw(value_for(shape, -2.0, 2.0))
        elif name == "charge":
            value = data.draw(st.one_of(reals(-5.0, 5.0), st.sampled_from([0.0, -1e3, 1e3])))
        elif name == "stiffness":  # 1e4 and 1e7: unstable for the explicit integrators at these ticks
            value = data.draw(st.one_of(value_for(shape, 0.0, 50.0), st.sampled_from([0.0, 1e4, 1e7])))
        elif name == "k":
            value = data.draw(st.one_of(reals(0.0, 0.5), st.sampled_from([0.0, 50.0])))
        elif name == "eps":
            value = data.draw(st.one_of(reals(0.0, 0.5), st.sampled_from([0.0, 1e-9])))
        else:
            value = data.draw(value_for(shape, 0.0, 2.0))
        self.everywhere(lambda w: setattr(w.generators[index], name, value))

    @rule(data=st.data())
    def parameter_bad(self, data):
        index, name, shape = draw_settable(data)
        if name == "ids":
            count = self.a.count
            value = data.draw(st.sampled_from([[0], [0, 1, 2], [0, count], [-1, 0], [0.5, 1.0], "01", None]))
        elif name in ("anchors", "position"):
            full = np.zeros(shape)
            nan = full.copy()
            nan.flat[0] = math.nan
            value = data.draw(st.sampled_from([nan, np.zeros((3,) + tuple(shape)[1:]), np.zeros(3), "here", None,
                                               np.zeros(shape).astype(str)]))
        elif name == "charge":
            value = data.draw(BAD_REAL)
        else:
            low_bad = [-1.0] if shape == 0 else [-1.0, -np.ones(shape), np.ones(shape + 1), ["1"] * shape]
            value = data.draw(st.one_of(BAD_REAL, st.sampled_from(low_bad)))
        self.refused(lambda w: setattr(w.generators[index], name, value), [name])

    # -- particles ---------------------------------------------------------------------------------
    @precondition(lambda self: self.live and self.grow and self.a.count < CAPACITY)
    @rule(data=st.data())
    def add_particles(self, data):
        k = data.draw(st.integers(1, CAPACITY - self.a.count), "k")
        x = data.draw(vectors(k), "positions")
        masses = data.draw(st.one_of(st.just(1.0), st.lists(st.sampled_from([0.5, 1.0, 3.0, math.inf]),
                                                             min_size=k, max_size=k).map(np.array)), "masses")
        v = data.draw(vectors(k, -1.0, 1.0), "velocities") * ~np.isinf(np.broadcast_to(masses, (k,)))[:, None]
        charges = data.draw(st.one_of(st.just(0.0), reals(-1.0, 1.0)), "charges")
        result = self.everywhere(lambda w: w.add_particles(x, v, masses=masses, charges=charges))
        assert result[1] == bits(np.arange(self.a.count - k, self.a.count, dtype=np.int64))

    @rule(data=st.data())
    def add_particles_bad(self, data):
        room = CAPACITY - self.a.count
        x = np.zeros((1, 2))
        cases = {  # case: (positional arguments, keyword arguments, the name the error gives)
            "dim": lambda: ((np.zeros((1, 3)),), {}, "positions"),
            "flat": lambda: ((np.zeros(2),), {}, "positions"),
            "nan": lambda: ((np.full((1, 2), math.nan),), {}, "positions"),
            "text": lambda: (([["0", "0"]],), {}, "positions"),
            "v shape": lambda: ((x, np.zeros((2, 2))), {}, "velocities"),
            "mass": lambda: ((x,), {"masses": data.draw(st.sampled_from([0.0, -1.0, -math.inf, math.nan]))}, "masses"),
            "mass kind": lambda: ((x,), {"masses": data.draw(st.sampled_from(["1", True, None, [1.0, 2.0]]))}, "masses"),
            "fixed moving": lambda: ((x, np.ones((1, 2))), {"masses": math.inf}, "fixed" if room else "capacity"),
            "charges": lambda: ((x,), {"charges": data.draw(st.sampled_from([math.nan, "1", [1.0, 2.0], None]))},
                                "charges"),
            "full": lambda: ((np.zeros((room + 1, 2)),), {}, "capacity"),
        }
        args, kwargs, name = cases[data.draw(st.sampled_from(sorted(cases)), "case")]()
        self.refused(lambda w: w.add_particles(*args, **kwargs), [name])

    @rule(data=st.data())
    def respawn(self, data):
        count = self.a.count
        ids = np.array(data.draw(st.lists(st.integers(0, count - 1), unique=True, max_size=count), "ids"),
                       dtype=np.int64)
        k = len(ids)
        x = data.draw(vectors(k), "positions")
        masses = data.draw(st.one_of(st.none(), st.lists(st.sampled_from([0.5, 1.0, 2.0, math.inf]),
                                                          min_size=k, max_size=k).map(np.array)), "masses")
        fixed = self.fixed()[ids] if masses is None else np.isinf(masses)
        v = data.draw(st.one_of(st.none(), vectors(k, -1.0, 1.0)), "velocities")
        if v is not None:
            v = v * ~fixed[:, None]
        charges = data.draw(st.one_of(st.none(), st.lists(reals(-1, 1), min_size=k, max_size=k).map(np.array)))
        self.everywhere(lambda w: w.respawn(ids, x, v, masses=masses, charges=charges))

    @rule(data=st.data())
    def respawn_bad(self, data):
        count = self.a.count
        x = np.zeros((1, 2))
        case = data.draw(st.sampled_from(["unknown", "negative", "repeat", "float ids", "shape", "nan", "text",
                                          "mass", "fixed moving"]))
        movable = int(np.argmin(self.fixed()))
        call, name = {
            "unknown": (lambda w: w.respawn([count], x), "ids"),
            "negative": (lambda w: w.respawn([-1], x), "ids"),
            "repeat": (lambda w: w.respawn([0, 0], np.zeros((2, 2))), "ids"),
            "float ids": (lambda w: w.respawn([0.5], x), "ids"),
            "shape": (lambda w: w.respawn([0, 1], x), "positions"),
            "nan": (lambda w: w.respawn([0], np.full((1, 2), math.nan)), "positions"),
            "text": (lambda w: w.respawn([0], [["1", "1"]]), "positions"),
            "mass": (lambda w: w.respawn([movable], x, masses=-2.0), "masses"),
            "fixed moving": (lambda w: w.respawn([movable], x, np.ones((1, 2)), masses=math.inf), "fixed"),
        }[case]
        self.refused(call, [name])

    # -- snapshots ---------------------------------------------------------------------------------
    @precondition(lambda self: self.live and self.loads_left > 0)
    @rule(which=st.integers(0, 10))
    def save_and_load(self, which):
        """Save one of the live worlds (A, B or a loaded one), load it, and go on with the copy too."""
        world = self.live[which % len(self.live)]
        self.saves += 1
        path = self.folder / f"s{self.saves}.npz"
        before = fingerprint(world)
        world.save(path)
        assert differences(fingerprint(world), before) == []  # saving changes nothing
        copy = tq.World.load(path)
        self.copies.append(copy)
        assert differences(fingerprint(copy), before) == []  # the saved state and settings, exactly
        self.live.append(copy)
        self.loads_left -= 1
        self.stats["loads"] += 1

    @rule(case=st.sampled_from(["not a path", "none", "missing folder"]))
    def save_bad(self, case):
        if case == "missing folder":
            self.refused(lambda w: w.save(self.folder / "missing" / "s.npz"), [], FileNotFoundError)
        else:
            self.refused(lambda w: w.save(42 if case == "not a path" else None), ["path"])

    @rule(case=st.sampled_from(["truncated", "not a snapshot", "missing", "not a path"]), cut=st.floats(0, 1))
    def load_bad(self, case, cut):
        """A bad file is refused before any world exists (and A is untouched)."""
        path = self.folder / "bad.npz"
        if case == "truncated":
            self.a.save(path)
            data = path.read_bytes()
            path.write_bytes(data[:int(cut * (len(data) - 1))])
        elif case == "not a snapshot":
            path.write_bytes(b"PK\x03\x04 not a snapshot")
        errors = {"missing": FileNotFoundError, "not a path": TypeError}.get(case, ValueError)
        names = {"not a path": ["path"]}.get(case, ["snapshot"] if errors is ValueError else [])
        target = 3.5 if case == "not a path" else (self.folder / "nothing.npz" if case == "missing" else path)
        try:
            self.refused(lambda w: tq.World.load(target), names, errors)
        finally:
            if path.exists():
                path.unlink()

    # -- the divergence monitor --------------------------------------------------------------------
    @rule(which=st.sampled_from(["check_divergence", "check_finite", "check_energy"]))
    def check(self, which):
        self.everywhere(lambda w: getattr(w, which)())

    @rule()
    def energy(self):
        result = self.everywhere(lambda w: w.energy())
        assert result[0] == "ok"  # energy() never raises, not even SimulationDiverged

    @rule()
    def reset_energy_reference(self):
        self.everywhere(lambda w: w.reset_energy_reference())


@pytest.fixture(scope="module")
def pool():
    shared = Pool()
    yield shared
    shared.retire()


def machine_class(pool, folder, stats):
    class Machine(PublicApi):
        pass

    Machine.pool, Machine.folder, Machine.stats = pool, folder, stats
    return Machine


def new_stats():
    return {"examples": 0, "steps": 0, "refused": 0, "diverged": 0, "loads": 0}


def test_public_api_state_machine(pool, tmp_path):
    """The machine of the module docstring, ``TQ_STATEFUL_EXAMPLES`` examples."""
    stats = new_stats()
    began = time.perf_counter()
    try:
        run_state_machine_as_test(machine_class(pool, tmp_path, stats), settings=settings(
            max_examples=EXAMPLES, stateful_step_count=STEPS, deadline=None, database=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much]))
    finally:  # examples counts the shrinking ones too when it failed
        print(f"state machine: {stats}, {pool.built} worlds built in all, {time.perf_counter() - began:.0f} s",
              flush=True)
    assert stats["examples"] >= min(EXAMPLES, 1)
    assert stats["refused"] > 0


def run_script(machine, steps) -> None:
    try:
        for step in steps:
            step(machine)
            machine.worlds_agree()
    finally:
        machine.teardown()


def test_scripted_divergence_and_load(pool, tmp_path):
    """A fixed sequence through the machine's rules: a blow-up (SimulationDiverged alike on every
    world), a load of the diverged world, a rescue by respawn."""
    stats = new_stats()
    machine = machine_class(pool, tmp_path, stats)()
    run_script(machine, [
        lambda m: m.start("rk4", None, 1, 1.0, loads=1, grow=False),
        lambda m: m.everywhere(lambda w: setattr(w.generators[1], "stiffness", 1e7)),
        lambda m: m.run(30, 0.05),  # blows up
        lambda m: m.check("check_finite"),
        lambda m: m.energy(),
        lambda m: m.save_and_load(1),
        lambda m: m.tick(0.05),
        lambda m: m.everywhere(lambda w: w.respawn(np.arange(N0), X0, V0)),
        lambda m: m.everywhere(lambda w: setattr(w.generators[1], "stiffness", 4.0)),
        lambda m: m.reset_energy_reference(),
        lambda m: m.run(3, 0.01),
    ])
    assert stats["diverged"] >= 1 and stats["loads"] == 1


def test_scripted_leapfrog_load_then_change(pool, tmp_path):
    """The loaded-leapfrog crash's sequence and more: a loaded leapfrog world given a parameter before its first
    tick, particles added, a switch, a copy saved and loaded again. Last in the module: the pair grows
    (and is closed)."""
    stats = new_stats()
    machine = machine_class(pool, tmp_path, stats)()
    run_script(machine, [
        lambda m: m.start("leapfrog", 1 / 120, 4, 0.99, loads=2, grow=True),
        lambda m: m.run(9, None),
        lambda m: m.save_and_load(0),
        lambda m: m.everywhere(lambda w: setattr(w.generators[4], "charge", 2.5)),  # before the copy's first tick
        lambda m: m.simulate(1 / 60),
        lambda m: m.everywhere(lambda w: w.add_particles(np.array([[0.5, 0.5]]), np.array([[0.1, 0.0]]))),
        lambda m: m.switch_integrator("verlet"),
        lambda m: m.tick(1 / 200),
        lambda m: m.save_and_load(2),  # the copy saved, and loaded again
        lambda m: m.everywhere(lambda w: setattr(w.generators[2], "ids", np.array([7, 7]))),
        lambda m: m.run(5, 0.02),
        lambda m: m.damping_bad(math.nan),
        lambda m: m.check("check_divergence"),
        lambda m: m.simulate(0.25),
        lambda m: m.energy(),
        assert_four_worlds,
    ])
    assert stats["refused"] == 1 and stats["loads"] == 2
    assert pool.pair is None  # it grew, so it was closed


def assert_four_worlds(machine):
    assert len(machine.live) == 4 and machine.a.count == N0 + 1


def test_energy_of_an_overflowing_state_raises_nothing():
    """A finite state whose potential overflows: gravity's potential share -m g.x is +inf for the
    particle far up and -inf for the one far down. energy() must answer (a NaN total), and a tick
    or a check may raise SimulationDiverged, nothing else."""
    with tq.World(capacity=2, gravity=(0.0, -1e300), check_every=1) as world:
        world.add_particles(np.array([[0.0, 1e300], [0.0, -1e300]]))
        energy = world.energy()
        assert math.isnan(energy["potential"]) and energy["kinetic"] == 0.0
        for call in (world.check_divergence, lambda: world.tick(1e-3)):
            try:
                call()
            except tq.SimulationDiverged:
                pass
