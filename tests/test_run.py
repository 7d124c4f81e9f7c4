"""``World.run(ticks, dt)``: many ticks per launch, bitwise the same as a loop of ``tick(dt)``
(state, clock, divergence checks at the same tick), and refused bad arguments leave the world as it
was. Serial worlds run a batch in one launch; parallel worlds (more work than ``SERIAL_WORK``) one
launch per tick; both are checked, in f64 and f32."""
import math

import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum.integrators import SERIAL_WORK

from helpers import random_world


@pytest.fixture(scope="module", params=["f64", "f32"])
def precision(request):
    tq.init(arch="cpu", precision=request.param)
    yield request.param
    tq.init(arch="cpu", precision="f64")


@pytest.fixture(scope="module")
def shared(precision):
    """One every-generator world per precision; each test switches its integrator (only the tick
    kernel compiles again) and starts it from the same state."""
    world = random_world(tq.World, np.random.default_rng(3), "rk4", check_every=25)
    yield world
    world.close()


def _fingerprint(world) -> tuple:
    return (world.positions().tobytes(), world.velocities().tobytes(), world.time, world.tick_time,
            world.ticks, world.energy()["total"])


def _both_ways(world, ticks: int, dt=None) -> tuple:
    """The state and clock steps after ``ticks`` calls of tick(dt), and after one run(ticks, dt),
    each from the same start in the same world (one world: its kernels compile once). The start is
    written back with respawn, which also drops the integrators' caches, so both begin alike."""
    ids = np.arange(world.count)
    x0, v0 = world.positions(), world.velocities()
    out = []
    for batch in (False, True):
        world.respawn(ids, x0, v0)
        before = world.to_checkpoint()[0]
        if batch:
            assert world.run(ticks, dt) == ticks
        else:
            for _ in range(ticks):
                world.tick(world.delta if dt is None else dt)
        after = world.to_checkpoint()[0]
        out.append((world.positions().tobytes(), world.velocities().tobytes(), world.energy()["total"],
                    after["time"] - before["time"], after["tick_time"] - before["tick_time"],
                    after["ticks"] - before["ticks"]))
    return tuple(out)


def _big_world(make_world, integrator: str):
    """Enough all-pairs work that the world runs its loops in parallel (one launch per tick)."""
    n = 160
    rng = np.random.default_rng(4)
    world = make_world(capacity=n, integrator=integrator, damping=0.9, check_every=7)
    ids = world.add_particles(rng.uniform(-1, 1, (n, 2)), rng.uniform(-0.5, 0.5, (n, 2)),
                              charges=rng.choice([-1.0, 1.0], n))
    world.add(tq.Magnetism(ids, k=1e-4, eps=1e-2))
    world.add(tq.Spring(np.stack([ids[:-1], ids[1:]], 1), stiffness=50.0))
    world.add(tq.Drag(ids, k1=0.05, k2=0.01))
    assert not world.stages.serial and n * n > SERIAL_WORK
    return world


@pytest.mark.parametrize("integrator", tq.INTEGRATORS)
def test_run_equals_a_tick_loop(shared, integrator):
    world = shared
    world.integrator = integrator
    world.tick(1e-3)  # compiled, and a cache to drop
    looped, batched = _both_ways(world, 130, 2e-3)
    assert world.stages.serial
    assert looped == batched


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "leapfrog", "rk4", "forest_ruth", "implicit_euler"])
def test_run_equals_a_tick_loop_in_a_parallel_world(precision, make_world, integrator):
    world = _big_world(make_world, integrator)
    looped, batched = _both_ways(world, 20)  # dt defaults to delta
    assert looped == batched


def test_simulate_runs_its_ticks_like_tick(precision, make_world):
    world = random_world(make_world, np.random.default_rng(5), "rk4")
    ids, x0, v0 = np.arange(world.count), world.positions(), world.velocities()
    states = []
    for frames in (True, False):
        world.respawn(ids, x0, v0)
        start = world.ticks
        for _ in range(10 if frames else 40):
            assert (world.simulate(1 / 60) == 4) if frames else world.tick(1 / 240) is None
        states.append((world.positions().tobytes(), world.velocities().tobytes(), world.ticks - start))
    assert states[0] == states[1]


def _unstable(make_world):
    world = make_world(capacity=2, integrator="euler", gravity_enabled=False, check_every=10)
    ids = world.add_particles(np.array([[1.0, 0.0], [0.0, 1.0]]))
    world.add(tq.FixedSpring(ids, anchors=np.zeros((2, 2)), stiffness=1e6))
    return world


def _overflowing(make_world):
    """Quadratic drag at a huge speed: the implicit step's system overflows within a few ticks."""
    world = make_world(capacity=1, integrator="implicit_euler", gravity_enabled=False, check_every=0)
    world.add_particles(np.zeros((1, 2)), np.array([[1e4, 0.0]]))
    world.add(tq.Drag([0], k1=0.0, k2=1.0))
    world.add(tq.FixedSpring([0], anchors=np.zeros((1, 2)), stiffness=1.0))
    return world


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("build", [_unstable, _overflowing])
def test_divergence_is_found_at_the_same_tick(make_world, build):
    found = []
    for use_run in (False, True):
        world = build(make_world)
        with pytest.raises(tq.SimulationDiverged) as err:
            if use_run:
                world.run(10_000, 1e-2)
            else:
                for _ in range(10_000):
                    world.tick(1e-2)
        found.append((err.value.tick, err.value.time, world.ticks, world.time, world.positions().tobytes()))
    assert found[0] == found[1]
    assert found[0][0] % 10 == 0 or build is _overflowing


BAD = [
    ((0,), ValueError), ((-3,), ValueError), ((2.5,), TypeError), ((True,), TypeError), (("3",), TypeError),
    ((3, math.nan), ValueError), ((3, math.inf), ValueError), ((3, -1e-3), ValueError), ((3, 0.0), ValueError),
    ((3, "0.1"), TypeError),
]


@pytest.mark.parametrize("args, error", BAD)
def test_bad_arguments_are_refused_and_change_nothing(make_world, args, error):
    world = random_world(make_world, np.random.default_rng(1), "verlet")
    world.run(5, 1e-3)
    before = _fingerprint(world)
    with pytest.raises(error, match="ticks|dt"):
        world.run(*args)
    assert _fingerprint(world) == before


def test_dt_is_needed_without_delta(make_world):
    world = make_world(capacity=1, delta=None)
    world.add_particles(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="dt"):
        world.run(3)
    assert world.ticks == 0 and world.time == 0.0
    assert world.run(3, 0.5) == 3 and world.tick_time == 1.5
