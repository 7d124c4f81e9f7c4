"""Every registered generator (``tq.GENERATORS``), alone, through the same checks: a new generator
is covered by adding it to the registry (with its ``example`` and its reference in reference.py)."""
import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum.integrators import REGISTRY
from taichi_quantum.reference import Reference

NAMES = list(tq.GENERATORS)


def _world(cls, make_world, integrator="rk4", dim=2, n=6):
    rng = np.random.default_rng(4)
    world = make_world(capacity=n, dim=dim, integrator=integrator, damping=0.8)
    x = rng.uniform(-1.0, 1.0, (n, dim))
    ids = world.add_particles(x, rng.normal(size=(n, dim)) * 0.1, charges=np.where(np.arange(n) % 2, -1.0, 1.0))
    gen = world.add(cls.example(ids, x))
    return world, gen


def test_the_registry_is_exported_and_complete():
    assert set(tq.GENERATORS.values()) >= {tq.Drag, tq.Spring, tq.FixedSpring, tq.Magnetism, tq.FixedMagnetism}
    for name, cls in tq.GENERATORS.items():
        assert cls.__name__ == name and issubclass(cls, tq.ForceGenerator)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("name", NAMES)
def test_each_generator_alone_matches_the_reference(make_world, name, dim):
    world, _ = _world(tq.GENERATORS[name], make_world, dim=dim)
    ref = Reference.from_world(world)
    for _ in range(20):
        world.tick(1e-2)
        ref.tick(1e-2)
    scale = np.abs(ref.x).max() + np.abs(ref.v).max()
    assert np.abs(world.positions() - ref.x).max() <= 1e-12 * scale
    assert np.abs(world.velocities() - ref.v).max() <= 1e-12 * scale


@pytest.mark.parametrize("name", NAMES)
def test_every_run_time_parameter_writes_exactly_and_compiles_nothing(make_world, name):
    """Setting each parameter to its own value rewrites its arrays bit for bit (the run continues as
    if nothing was set) and compiles no kernel."""
    cls = tq.GENERATORS[name]
    assert cls.parameters(), f"{name} declares no run-time parameter"
    runs = []
    for touch in (False, True):
        world, gen = _world(cls, make_world)
        world.run(5, 1e-2)
        kernel = REGISTRY["rk4"].tick_kernels(world.stages.code).run_serial
        compiled = len(kernel._primal.compiled_kernels)
        if touch:
            for param in cls.parameters():
                setattr(gen, param, getattr(gen, param))
        world.run(5, 1e-2)
        assert len(kernel._primal.compiled_kernels) == compiled
        runs.append((world.positions(), world.velocities()))
    assert all(np.array_equal(a, b) for a, b in zip(*runs))


@pytest.mark.parametrize("name", NAMES)
def test_a_snapshot_keeps_every_parameter(make_world, tmp_path, name):
    world, gen = _world(tq.GENERATORS[name], make_world)
    world.run(3, 1e-2)
    world.save(tmp_path / "w.npz")
    with tq.World.load(tmp_path / "w.npz") as loaded:
        (copy,) = loaded.generators
        assert type(copy) is type(gen)
        for param in type(gen).parameters():
            assert np.array_equal(getattr(copy, param), getattr(gen, param)), param
        loaded.run(3, 1e-2)
        world.run(3, 1e-2)
        assert np.array_equal(loaded.positions(), world.positions())
