"""The course's known traps in force generators (docs/theory.md#traps-of-older-engines), each for both spring
kinds where it applies, checked through the world and against the NumPy oracle
(``taichi_quantum.reference.forces``):

* a compressed spring pushes: the force uses the signed extension ``|d| - rest_length`` (not its
  absolute value), so it points away from the other end (or the anchor) with magnitude
  ``k (rest_length - |d|)``;
* a zero-length spring (coincident ends) gives a zero, finite force, with rest length 0 and with
  rest length > 0 (no direction to push along: normalising the zero vector would give NaN);
* drag at zero velocity is exactly zero (not NaN), for k1 and for k2 (``|v| v`` with |v| = 0).

The engine's force is read from one explicit Euler tick of a power-of-two step, unit masses, no
gravity: from rest ``v1 = dt F`` exactly, so ``F = v1 / dt`` carries no rounding of its own.
"""
import math

import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum.reference import forces as reference_forces

DT = 2.0 ** -10  # s: F = v1 / DT is exact


def engine_forces(world) -> np.ndarray:
    """Force (N) on every particle of ``world`` (unit masses, no damping): one explicit Euler tick,
    ``F = (v1 - v0) / dt`` (exact from rest)."""
    assert np.all(world.masses() == 1.0) and world.damping == 1.0
    v0 = world.velocities()
    world.integrator = "euler"
    world.tick(DT)
    return (world.velocities() - v0) / DT


def spring_world(make_world, kind: str, x, other, stiffness: float, rest_length: float):
    """A particle at ``x`` on a spring to ``other``: a second particle (``kind="Spring"``) or a fixed
    anchor (``kind="FixedSpring"``). Returns (world, generator)."""
    x, other = np.asarray(x, dtype=float), np.asarray(other, dtype=float)
    if kind == "Spring":
        world = make_world(capacity=2, dim=len(x), gravity_enabled=False)
        world.add_particles(np.stack([x, other]))
        gen = world.add(tq.Spring([[0, 1]], stiffness=stiffness, rest_length=rest_length))
    else:
        world = make_world(capacity=1, dim=len(x), gravity_enabled=False)
        world.add_particles(x[None])
        gen = world.add(tq.FixedSpring([0], anchors=other[None], stiffness=stiffness, rest_length=rest_length))
    return world, gen


def oracle(world, gen) -> np.ndarray:
    return reference_forces(gen, world.positions(), world.velocities(), world.charges())


SPRING_KINDS = ["Spring", "FixedSpring"]


@pytest.mark.parametrize("kind", SPRING_KINDS)
@pytest.mark.parametrize("dim", [2, 3])
def test_compressed_spring_pushes(make_world, kind, dim):
    """|d| = 0.5, rest length 2: the spring pushes the particle away from the other end, k (2 - 0.5)."""
    k, rest = 10.0, 2.0
    other = np.zeros(dim)
    x = np.zeros(dim)
    x[:2] = (0.3, 0.4)
    world, gen = spring_world(make_world, kind, x, other, k, rest)
    expected = oracle(world, gen)
    force = engine_forces(world)
    away = (x - other) / np.linalg.norm(x - other)
    np.testing.assert_allclose(force[0], k * (rest - 0.5) * away, rtol=1e-14)
    np.testing.assert_allclose(expected[0], k * (rest - 0.5) * away, rtol=1e-14)
    assert force[0] @ away > 0  # pushes: away from the other end
    np.testing.assert_allclose(force, expected, rtol=1e-14)
    if kind == "Spring":  # the other end is pushed the other way (Newton's third law)
        np.testing.assert_allclose(force[1], -force[0], rtol=1e-14)


@pytest.mark.parametrize("kind", SPRING_KINDS)
def test_stretched_spring_pulls(make_world, kind):
    """The same spring stretched (|d| = 0.5, rest length 0.2) pulls with k (0.5 - 0.2): the sign of the
    force follows the signed extension both ways."""
    k, rest = 10.0, 0.2
    x, other = np.array([0.3, 0.4]), np.zeros(2)
    world, gen = spring_world(make_world, kind, x, other, k, rest)
    expected = oracle(world, gen)
    force = engine_forces(world)
    toward = (other - x) / 0.5
    np.testing.assert_allclose(force[0], k * (0.5 - rest) * toward, rtol=1e-14)
    np.testing.assert_allclose(force, expected, rtol=1e-14)


@pytest.mark.parametrize("kind", SPRING_KINDS)
@pytest.mark.parametrize("rest_length", [0.0, 1.0])
def test_zero_length_spring_gives_zero_finite_force(make_world, kind, rest_length):
    """Both ends at the same point: no force (exactly 0, not NaN) whatever the rest length."""
    x = np.array([0.5, -0.25])
    world, gen = spring_world(make_world, kind, x, x, stiffness=10.0, rest_length=rest_length)
    expected = oracle(world, gen)
    assert np.array_equal(expected, np.zeros_like(expected))
    force = engine_forces(world)
    assert np.array_equal(force, np.zeros_like(force))
    assert np.array_equal(world.positions()[0], x)
    assert math.isfinite(world.energy()["total"])


@pytest.mark.parametrize("kind", SPRING_KINDS)
def test_zero_length_spring_stays_put_under_every_integrator(make_world, kind):
    """Coincident ends with rest length 1 (no direction: an unstable equilibrium): every integrator,
    the implicit one with the spring's Jacobian included, keeps the particle where it is, finite."""
    x = np.array([0.5, -0.25])
    world, _ = spring_world(make_world, kind, x, x, stiffness=10.0, rest_length=1.0)
    ids = np.arange(world.count)
    start = world.positions()
    for name in tq.INTEGRATORS:
        world.integrator = name
        world.respawn(ids, start)
        for _ in range(5):
            world.tick(1 / 240)
        assert np.array_equal(world.positions(), start), name
        assert np.array_equal(world.velocities(), np.zeros_like(start)), name


@pytest.mark.parametrize("k1, k2", [(0.7, 0.0), (0.0, 0.7), (0.7, 0.3)], ids=["k1", "k2", "k1+k2"])
def test_drag_at_zero_velocity_is_zero(make_world, k1, k2):
    """-(k1 + k2 |v|) v at v = 0 is exactly zero (the quadratic term has no direction at rest)."""
    world = make_world(capacity=2, gravity_enabled=False)
    ids = world.add_particles(np.array([[0.0, 0.0], [1.0, 2.0]]))
    gen = world.add(tq.Drag(ids, k1=k1, k2=k2))
    expected = oracle(world, gen)
    assert np.array_equal(expected, np.zeros_like(expected))
    force = engine_forces(world)
    assert np.array_equal(force, np.zeros_like(force))


@pytest.mark.parametrize("k1, k2", [(0.7, 0.0), (0.0, 0.7), (0.7, 0.3)], ids=["k1", "k2", "k1+k2"])
def test_drag_opposes_the_velocity(make_world, k1, k2):
    """Away from rest drag is -(k1 + k2 |v|) v, opposite to v (engine and oracle), also at a speed
    whose square underflows (|v| = 5e-300): no normalised velocity, so nothing to divide by zero."""
    v0 = np.array([[3.0, -4.0], [3e-300, 4e-300]])
    world = make_world(capacity=2, gravity_enabled=False)
    ids = world.add_particles(np.zeros((2, 2)), v0)
    gen = world.add(tq.Drag(ids, k1=k1, k2=k2))
    expected = oracle(world, gen)
    speed = np.linalg.norm(v0, axis=1, keepdims=True)
    np.testing.assert_allclose(expected, -(k1 + k2 * speed) * v0, rtol=1e-14)
    force = engine_forces(world)
    assert np.all(np.isfinite(force))
    np.testing.assert_allclose(force, expected, rtol=1e-10)


def test_coincident_charges_feel_no_force(make_world):
    """The softened Coulomb force along d/|d| at d = 0, even with eps = 0: zero, not NaN."""
    world = make_world(capacity=2, gravity_enabled=False)
    ids = world.add_particles(np.array([[0.2, 0.2], [0.2, 0.2]]), charges=[1.0, -1.0])
    gen = world.add(tq.Magnetism(ids, k=1.0, eps=0.0))
    expected = oracle(world, gen)
    assert np.array_equal(expected, np.zeros_like(expected))
    force = engine_forces(world)
    assert np.array_equal(force, np.zeros_like(force))


def test_fast_math_all_pairs_sum_agrees_with_the_oracle():
    """``init(fast_math=True)`` compiles Magnetism's parallel all-pairs gather as one plain chain
    (the compiler picks the vector lanes, machine-local bits): it sums the same law, so it matches
    the float64 oracle to rounding. The capacity makes the world parallel, where that gather runs."""
    rng = np.random.default_rng(7)
    n = 300
    x = rng.uniform(-1.0, 1.0, (n, 2))
    q = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    tq.init(arch="cpu", precision="f64", fast_math=True)
    try:
        world = tq.World(capacity=20000, gravity_enabled=False)
        assert not world.stages.serial
        world.add_particles(x, charges=q)
        gen = world.add(tq.Magnetism(np.arange(n), k=1e-3, eps=1e-3))
        expected = oracle(world, gen)
        force = engine_forces(world)
        world.close()
    finally:
        tq.init(arch="cpu", precision="f64")
    assert np.abs(force - expected).max() <= 1e-9 * np.abs(expected).max()
