"""Energy: conserved by RK4 at small steps, bounded for the symplectic schemes, removed by drag
and damping; Newton's third law for springs and magnetism."""
import math

import numpy as np
import pytest

import taichi_quantum as tq

from helpers import EXPLICIT, SYMPLECTIC, oscillator


def _network(make_world, integrator, rng, damping=1.0, drag=False):
    """A small spring chain with charges, no gravity, nothing fixed."""
    n = 6
    world = make_world(capacity=n, integrator=integrator, gravity_enabled=False, damping=damping)
    x = np.stack([np.arange(n) * 0.5, rng.uniform(-0.1, 0.1, n)], axis=1)
    ids = world.add_particles(x, rng.uniform(-0.5, 0.5, (n, 2)), masses=rng.uniform(0.5, 2, n),
                              charges=rng.choice([-1.0, 1.0], n))
    world.add(tq.Spring(np.array([[i, i + 1] for i in range(n - 1)]), stiffness=20.0, rest_length=0.5))
    world.add(tq.Magnetism(ids, k=0.05, eps=1e-2))
    if drag:
        world.add(tq.Drag(ids, k1=0.2, k2=0.05))
    return world


def test_energy_formulas(make_world):
    """energy() against hand-computed kinetic, spring, gravity and softened Coulomb energies."""
    big_k, eps = 0.5, 0.04
    world = make_world(capacity=3, integrator="rk4", gravity=(0.0, -2.0))
    world.add_particles(np.array([[0.0, 1.0], [3.0, 1.0], [0.0, 5.0]]), np.array([[1.0, 0.0], [0.0, 2.0], [0, 0]]),
                        masses=[2.0, 1.0, math.inf], charges=[1.0, -2.0, 0.0])
    world.add(tq.Spring(np.array([[0, 1]]), stiffness=4.0, rest_length=1.0))
    world.add(tq.FixedSpring([1], anchors=[[3.0, 0.0]], stiffness=6.0, rest_length=0.5))
    world.add(tq.Magnetism([0, 1], k=big_k, eps=eps))
    e = world.energy()
    kinetic = 0.5 * 2.0 * 1.0 + 0.5 * 1.0 * 4.0
    springs = 0.5 * 4.0 * (3.0 - 1.0) ** 2 + 0.5 * 6.0 * (1.0 - 0.5) ** 2
    gravity = 2.0 * 2.0 * 1.0 + 1.0 * 2.0 * 1.0  # -m g.x with g = (0, -2)
    coulomb = big_k * -2.0 / math.sqrt(eps) * (math.pi / 2 - math.atan(3.0 / math.sqrt(eps)))
    assert e["kinetic"] == pytest.approx(kinetic, rel=1e-14)
    assert e["potential"] == pytest.approx(springs + gravity + coulomb, rel=1e-14)
    assert e["total"] == pytest.approx(e["kinetic"] + e["potential"], rel=1e-14)
    world.gravity_enabled = False
    assert world.energy()["potential"] == pytest.approx(springs + coulomb, rel=1e-14)


def test_softened_potential_is_consistent_with_the_force(make_world):
    """-dU/dr equals the softened force: check by a finite difference of energy()."""
    world = make_world(capacity=1, integrator="euler", gravity_enabled=False)
    world.add_particles(np.array([[0.7, 0.0]]), charges=1.0)
    pointer = world.add(tq.FixedMagnetism([0], position=(0.0, 0.0), charge=2.0, k=1.5, eps=0.1))
    h = 1e-6
    energies = []
    for r in (0.7 - h, 0.7 + h):
        world.respawn([0], np.array([[r, 0.0]]))
        energies.append(world.energy()["potential"])
    force = 1.5 * 2.0 / (0.7 ** 2 + 0.1)
    assert -(energies[1] - energies[0]) / (2 * h) == pytest.approx(force, rel=1e-7)
    assert pointer.charge == 2.0


def test_rk4_conserves_energy_at_small_steps(make_world, rng):
    world = _network(make_world, "rk4", rng)
    e0 = world.energy()["total"]
    for _ in range(1000):
        world.tick(1e-3)
    assert abs(world.energy()["total"] - e0) < 1e-9 * abs(e0)


@pytest.mark.parametrize("integrator", SYMPLECTIC)
def test_symplectic_energy_error_stays_bounded(make_world, integrator):
    """Over 20,000 steps (about 300 periods) the energy error oscillates without drifting."""
    world, _ = oscillator(make_world, integrator)
    h = 0.1
    e0 = world.energy()["total"]
    errors = []
    for _ in range(20000):
        world.tick(h)
        errors.append(world.energy()["total"] - e0) if _ % 50 == 0 else None
    errors = np.abs(np.array(errors))
    first, last = errors[: len(errors) // 10].max(), errors[-len(errors) // 10:].max()
    assert last < 1.05 * first  # no secular growth
    assert errors.max() < 0.06 * e0  # the O(h) (or O(h^2)) bounded error, with w h = 0.1


def test_explicit_euler_gains_energy(make_world):
    world, _ = oscillator(make_world, "euler")
    e0 = world.energy()["total"]
    for _ in range(1000):
        world.tick(0.01)
    # |lambda|^2 = 1 + z^2 per step: energy grows like (1 + z^2)^n
    assert world.energy()["total"] / e0 == pytest.approx((1 + 0.01 ** 2) ** 1000, rel=1e-9)


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_drag_and_damping_remove_energy(make_world, rng, integrator):
    world = _network(make_world, integrator, rng, damping=0.5, drag=True)
    energies = [world.energy()["total"]]
    for _ in range(300):
        world.tick(1e-3)
        energies.append(world.energy()["total"])
    assert np.all(np.diff(energies) <= 1e-12 * abs(energies[0]))
    assert energies[-1] < energies[0]


def test_damping_is_step_independent(make_world):
    """A free particle keeps the fraction damping**t of its velocity whatever the tick length."""
    results = []
    for dt, steps in ((0.1, 10), (0.01, 100), (1e-3, 1000)):
        world = make_world(capacity=1, integrator="semi_implicit_euler", gravity_enabled=False, damping=0.3)
        world.add_particles(np.zeros((1, 2)), np.array([[2.0, 0.0]]))
        for _ in range(steps):
            world.tick(dt)
        results.append(world.velocities()[0, 0])
    np.testing.assert_allclose(results, 2.0 * 0.3, rtol=1e-12)


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_internal_forces_conserve_momentum(make_world, rng, integrator):
    world = _network(make_world, integrator, rng)
    p0 = world.momentum()
    for _ in range(200):
        world.tick(2e-3)
    np.testing.assert_allclose(world.momentum(), p0, atol=1e-12)
    assert not np.allclose(world.velocities(), 0.0)
