"""The Taichi kernels agree with the independent NumPy float64 reference on random worlds."""
import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum import reference
from taichi_quantum.reference import Reference

from helpers import EXPLICIT, random_world, tick_with_reference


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
    tick_with_reference(world, 40)


@pytest.mark.parametrize("integrator", ["verlet", "leapfrog", "forest_ruth"])
def test_a_parameter_written_between_ticks_acts_from_the_next_tick(make_world, rng, integrator):
    """The integrators that cache an acceleration (and leapfrog its velocity lead) drop it when a
    generator's parameter is written, as the oracle does at the write: the world hears of it through
    its count of parameter writes before its next tick."""
    world = random_world(make_world, rng, integrator)
    ref = Reference.from_world(world)
    drag, springs, anchors = world.generators[:3]
    for k in range(30):
        if k == 10:
            springs.stiffness = 3 * springs.stiffness
            ref.forces_changed()
        if k == 20:
            anchors.anchors = anchors.anchors + 0.25
            drag.k1 = 2 * drag.k1
            ref.forces_changed()
        world.tick(2e-3)
        ref.tick(2e-3)
    scale = 1 + np.abs(ref.x).max()
    assert np.abs(world.positions() - ref.x).max() < 1e-12 * scale
    assert np.abs(world.velocities() - ref.velocities()).max() < 1e-12 * scale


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


class _Wind:
    """A velocity-dependent force that is not a Drag (linear drag relative to a wind,
    F = -k (v - wind)): the oracle must learn that it reads the velocity from the generator's
    ``velocity_dependent`` flag, as the engine does, not from its class."""

    velocity_dependent = True

    def __init__(self, ids, k, wind):
        self.ids, self.k, self.wind = np.asarray(ids), np.full(len(ids), float(k)), np.asarray(wind, float)


def _wind_force(gen, x, v, q, out):
    out[gen.ids] = -gen.k[:, None] * (v[gen.ids] - gen.wind)


@pytest.fixture
def wind_reference(monkeypatch):
    """A 1-particle forest_ruth reference under ``_Wind`` and gravity (the law registered for this test only)."""
    monkeypatch.setitem(reference.GENERATORS, _Wind, (_wind_force, None))

    def make(gen, x0, v0, m, g):
        return Reference(np.array([x0], float), np.array([v0], float), np.array([1 / m]), np.zeros(1), [gen],
                         np.asarray(g, float), "forest_ruth")

    return make


def test_forest_ruth_reference_reads_velocity_dependent_not_the_class(wind_reference):
    """With no wind the force is linear drag to the bit, so the oracle's forest_ruth must give the
    bits it gives under tq.Drag (it iterates its kicks for every velocity-dependent generator)."""
    m, k, g, x0, v0 = 0.7, 0.9, (0.0, -9.81), (0.5, 1.0), (2.0, 4.0)
    wind = wind_reference(_Wind([0], k, (0.0, 0.0)), x0, v0, m, g)
    drag = wind_reference(tq.Drag([0], k1=k), x0, v0, m, g)
    for _ in range(10):
        wind.tick(0.05)
        drag.tick(0.05)
    assert np.array_equal(wind.x, drag.x) and np.array_equal(wind.v, drag.v)


def test_forest_ruth_reference_is_fourth_order_under_a_new_velocity_dependent_force(wind_reference):
    """docs/theory.md#forest-ruth: without the symmetric kicks a velocity-dependent force leaves
    forest_ruth second order; with them it is fourth order (exact solution: exponential approach
    to the terminal velocity wind + m g / k)."""
    m, k, x0, v0 = 0.7, 0.9, np.array([0.5, 1.0]), np.array([2.0, 4.0])
    g, w, t_end = np.array([0.0, -9.81]), np.array([1.5, -0.5]), 1.0
    v_inf = w + m * g / k
    decay = np.exp(-k * t_end / m)
    exact_x = x0 + v_inf * t_end + (v0 - v_inf) * m / k * (1 - decay)
    exact_v = v_inf + (v0 - v_inf) * decay
    errors = []
    for n in (10, 20, 40):
        ref = wind_reference(_Wind([0], k, w), x0, v0, m, g)
        for _ in range(n):
            ref.tick(t_end / n)
        errors.append(max(np.abs(ref.x[0] - exact_x).max(), np.abs(ref.v[0] - exact_v).max()))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 3.7), orders
