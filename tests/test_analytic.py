"""Analytic solutions (docs/theory.md#force-laws and #energies), per integrator where meaningful (float64)."""
import math

import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum.integrators import REGISTRY

from helpers import EXPLICIT, oscillator

# error bound at the step used below, per order: loose enough for the method, tight enough to fail
# for a wrong formula (a sign or factor error gives O(1) errors)
TOL = {1: 2e-2, 2: 2e-4, 4: 1e-9}
#: The explicit integrators of order 2 and more.
SECOND_ORDER = tuple(name for name in EXPLICIT if REGISTRY[name].order >= 2)


def tolerance(integrator: str) -> float:
    return TOL[REGISTRY[integrator].order]


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_harmonic_oscillator(make_world, integrator):
    k, m, x0, v0 = 4.0, 0.5, 0.3, -0.2
    w = math.sqrt(k / m)
    world, _ = oscillator(make_world, integrator, k=k, m=m, x0=(x0, 0.0), v0=(v0, 0.0))
    dt, steps = 1e-3, 1000
    for _ in range(steps):
        world.tick(dt)
    t = dt * steps
    x = x0 * math.cos(w * t) + v0 / w * math.sin(w * t)
    v = -x0 * w * math.sin(w * t) + v0 * math.cos(w * t)
    tol = tolerance(integrator)
    assert world.positions()[0, 0] == pytest.approx(x, abs=tol)
    assert world.velocities()[0, 0] == pytest.approx(v, abs=tol * w)
    assert world.positions()[0, 1] == 0.0


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_linear_drag(make_world, integrator):
    m, k1, v0 = 2.0, 0.8, np.array([3.0, -1.0])
    world = make_world(capacity=1, integrator=integrator, gravity_enabled=False)
    ids = world.add_particles(np.zeros((1, 2)), v0[None], masses=m)
    world.add(tq.Drag(ids, k1=k1, k2=0.0))
    dt, steps = 1e-3, 2000
    for _ in range(steps):
        world.tick(dt)
    t = dt * steps
    decay = math.exp(-k1 * t / m)
    tol = tolerance(integrator)
    np.testing.assert_allclose(world.velocities()[0], v0 * decay, atol=tol)
    np.testing.assert_allclose(world.positions()[0], v0 * m / k1 * (1 - decay), atol=tol)


def test_quadratic_drag_along_a_line(make_world):
    m, k2, s0 = 1.5, 0.4, 5.0
    direction = np.array([0.6, 0.8])
    world = make_world(capacity=1, integrator="rk4", gravity_enabled=False)
    ids = world.add_particles(np.zeros((1, 2)), (s0 * direction)[None], masses=m)
    world.add(tq.Drag(ids, k1=0.0, k2=k2))
    dt, steps = 1e-3, 3000
    for _ in range(steps):
        world.tick(dt)
    t = dt * steps
    speed = s0 / (1 + k2 * s0 * t / m)
    distance = m / k2 * math.log(1 + k2 * s0 * t / m)
    np.testing.assert_allclose(world.velocities()[0], speed * direction, atol=1e-10)
    np.testing.assert_allclose(world.positions()[0], distance * direction, atol=1e-10)


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_linear_drag_with_gravity(make_world, integrator):
    m, k1, g = 0.7, 0.9, np.array([0.0, -9.81])
    v0, x0 = np.array([2.0, 4.0]), np.array([0.5, 1.0])
    world = make_world(capacity=1, integrator=integrator, gravity=g)
    ids = world.add_particles(x0[None], v0[None], masses=m)
    world.add(tq.Drag(ids, k1=k1))
    dt, steps = 1e-3, 2000
    for _ in range(steps):
        world.tick(dt)
    t = dt * steps
    v_inf = m * g / k1
    decay = math.exp(-k1 * t / m)
    tol = tolerance(integrator)
    np.testing.assert_allclose(world.velocities()[0], v_inf + (v0 - v_inf) * decay, atol=tol)
    np.testing.assert_allclose(world.positions()[0], x0 + v_inf * t + (v0 - v_inf) * m / k1 * (1 - decay), atol=tol)


@pytest.mark.parametrize("integrator", SECOND_ORDER)
def test_circular_orbit_around_fixed_charge(make_world, integrator):
    big_k, q, big_q, m, r, eps = 2.0, -1.0, 1.5, 0.8, 1.2, 1e-2
    speed = math.sqrt(big_k * abs(q * big_q) * r / (m * (r * r + eps)))
    omega = speed / r
    world = make_world(capacity=1, integrator=integrator, gravity_enabled=False)
    ids = world.add_particles(np.array([[r, 0.0]]), np.array([[0.0, speed]]), masses=m, charges=q)
    world.add(tq.FixedMagnetism(ids, position=(0.0, 0.0), charge=big_q, k=big_k, eps=eps))
    dt = 1e-3
    steps = int(round(2 * math.pi / omega / 4 / dt))  # a quarter turn
    radii = []
    for _ in range(steps):
        world.tick(dt)
        radii.append(np.linalg.norm(world.positions()[0]))
    t = dt * steps
    expected = r * np.array([math.cos(omega * t), math.sin(omega * t)])
    tol = tolerance(integrator)
    np.testing.assert_allclose(world.positions()[0], expected, atol=tol * 5)
    assert max(abs(np.array(radii) - r)) < tol * 5


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_free_fall(make_world, integrator):
    g = np.array([0.0, -9.81])
    x0, v0 = np.array([0.0, 10.0]), np.array([1.0, 2.0])
    world = make_world(capacity=1, integrator=integrator, gravity=g)
    world.add_particles(x0[None], v0[None])
    h, steps = 1e-2, 100
    for _ in range(steps):
        world.tick(h)
    t = h * steps
    exact = x0 + v0 * t + g * t * t / 2
    x = world.positions()[0]
    scheme = REGISTRY[integrator]
    if scheme.order >= 2:  # every method of order >= 2 integrates a constant acceleration exactly
        np.testing.assert_allclose(x, exact, atol=1e-12)
    elif scheme.symplectic:  # semi-implicit Euler kicks first: one step's velocity ahead
        np.testing.assert_allclose(x - exact, g * h * t / 2, atol=1e-12)
    else:  # explicit Euler drifts first: one step's velocity behind
        np.testing.assert_allclose(x - exact, -g * h * t / 2, atol=1e-12)
    np.testing.assert_allclose(world.velocities()[0], v0 + g * t, atol=1e-12)


def test_fixed_particles_feel_nothing(make_world):
    world = make_world(capacity=3, integrator="rk4")
    ids = world.add_particles(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), masses=[math.inf, 1.0, math.inf],
                              charges=[1.0, 1.0, 1.0])
    world.add(tq.Spring(np.array([[0, 1], [0, 2]]), stiffness=10.0, rest_length=0.5))
    world.add(tq.Magnetism(ids, k=1.0))
    world.add(tq.Drag(ids, k1=0.1))
    for _ in range(100):
        world.tick(1e-3)
    x, v = world.positions(), world.velocities()
    assert np.array_equal(x[[0, 2]], np.array([[0.0, 0.0], [0.0, 1.0]]))
    assert np.array_equal(v[[0, 2]], np.zeros((2, 2)))
    assert not np.allclose(x[1], [1.0, 0.0])
