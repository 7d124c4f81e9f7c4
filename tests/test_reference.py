"""The Taichi kernels agree with the independent NumPy float64 reference on random worlds."""
import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum import reference
from taichi_quantum.reference import Reference

from helpers import EXPLICIT, random_world


def test_the_reference_implements_every_explicit_integrator():
    """The oracle's table names exactly the registry's explicit integrators, so the comparison
    below covers each of them."""
    assert sorted(reference.INTEGRATORS) == sorted(EXPLICIT)


@pytest.fixture(scope="module")
def worlds():
    """One random every-generator world per dimension, built once; a test switches its
    integrator and writes its start state back (only the tick kernel compiles again)."""
    made = {}

    def get(dim):
        if dim not in made:
            world = random_world(tq.World, np.random.default_rng(12345), "euler", dim=dim, damping=0.6)
            made[dim] = (world, world.positions(), world.velocities())
        return made[dim]

    yield get
    for world, _, _ in made.values():
        world.close()


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("integrator", EXPLICIT)
def test_random_world_matches_reference(worlds, integrator, dim):
    world, x0, v0 = worlds(dim)
    world.integrator = integrator
    world.respawn(np.arange(world.count), x0, v0)
    ref = Reference.from_world(world)
    for _ in range(40):
        world.tick(2e-3)
        ref.tick(2e-3)
    scale = 1 + np.abs(ref.x).max()
    assert np.abs(world.positions() - ref.x).max() < 1e-12 * scale
    assert np.abs(world.velocities() - ref.velocities()).max() < 1e-12 * scale
    e, e_ref = world.energy(), ref.energy()
    for key in ("kinetic", "potential", "total"):
        assert e[key] == pytest.approx(e_ref[key], rel=1e-12, abs=1e-12)


def test_single_generator_forces_match_reference(make_world, rng):
    """Each generator alone: the acceleration the engine integrates is the reference force / m."""
    n = 8
    x = rng.uniform(-1, 1, (n, 2))
    v = rng.uniform(-1, 1, (n, 2))
    q = rng.uniform(-1, 1, n)
    ids = np.arange(n)
    generators = [
        lambda: tq.Drag(ids, k1=rng.uniform(0, 1, n), k2=rng.uniform(0, 1, n)),
        lambda: tq.Spring(np.array([[0, 1], [1, 2], [2, 0], [5, 6]]), stiffness=[1.0, 2.0, 3.0, 4.0],
                          rest_length=[0.1, 0.0, 0.5, 2.0]),
        lambda: tq.FixedSpring(ids[:3], anchors=rng.uniform(-1, 1, (3, 2)), stiffness=[5.0, 6.0, 7.0]),
        lambda: tq.Magnetism(ids, k=0.3, eps=1e-3),
        lambda: tq.FixedMagnetism(ids, position=(0.2, -0.1), charge=2.0, k=0.3, eps=1e-3),
    ]
    dt = 1e-3
    for make in generators:
        world = make_world(capacity=n, integrator="euler", gravity_enabled=False)
        world.add_particles(x, v, masses=2.0, charges=q)
        gen = world.add(make())
        ref = Reference.from_world(world)
        world.tick(dt)
        # explicit Euler: v1 = v0 + dt F/m, so the force is recovered from the velocity change
        force = (world.velocities() - v) / dt * 2.0
        expected = ref.accel(x, v) * 2.0
        assert np.abs(force - expected).max() < 1e-9, type(gen).__name__
