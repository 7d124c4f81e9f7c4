"""Convergence orders and per-step amplification factors against THEORY.md."""
import math

import numpy as np
import pytest

import taichi_quantum as tq

from helpers import EXPLICIT, ORDER, fit_order, oscillator


def _reset(world, x0, v0):
    world.respawn([0], np.array([x0]), np.array([v0]))


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_convergence_order_on_the_oscillator(make_world, integrator):
    k, m, t_end = 1.0, 1.0, 2.0
    x0, v0 = (1.0, 0.0), (0.0, 0.5)
    world, _ = oscillator(make_world, integrator, k=k, m=m, x0=x0, v0=v0)
    exact_x = x0[0] * math.cos(t_end)
    exact_v = -x0[0] * math.sin(t_end)
    exact_y = v0[1] * math.sin(t_end)
    steps = [2 ** p for p in range(4, 9)] if ORDER[integrator] < 4 else [2 ** p for p in range(3, 7)]
    hs, errors = [], []
    for n in steps:
        _reset(world, x0, v0)
        h = t_end / n
        for _ in range(n):
            world.tick(h)
        x, v = world.positions()[0], world.velocities()[0]
        errors.append(math.hypot(x[0] - exact_x, x[1] - exact_y, v[0] - exact_v))
        hs.append(h)
    assert fit_order(hs, errors) == pytest.approx(ORDER[integrator], abs=0.2)


@pytest.mark.parametrize("integrator", EXPLICIT)
@pytest.mark.parametrize("z", [0.5, 1.0, 2.1])
def test_amplification_factor(make_world, integrator, z):
    """|lambda| measured as exp(log(A_n / A_0) / n) with A the energy norm sqrt(x^2 + (v/w)^2)."""
    w = 2.0
    # growth is what is measured here, so the divergence check is off
    world, _ = oscillator(make_world, integrator, k=w * w, m=1.0, check_every=0)
    theory = tq.amplification(integrator, z)
    # enough steps for the bounded oscillation of the norm (symplectic schemes) to average out,
    # few enough that a growing or decaying amplitude stays far from overflow and underflow
    rate = abs(math.log(theory))
    n = 2000 if rate < 1e-12 else min(2000, int(300 / rate))
    h = z / w
    a0 = 1.0
    for _ in range(n):
        world.tick(h)
    x, v = world.positions()[0, 0], world.velocities()[0, 0]
    measured = math.exp(math.log(math.hypot(x, v / w) / a0) / n)
    assert measured == pytest.approx(theory, rel=0.01)


def test_amplification_table_values():
    """The formulas reproduce THEORY.md's worked examples."""
    expected = {("euler", 1): 1.414214, ("semi_implicit_euler", 1): 1.0, ("verlet", 1): 1.0,
                ("midpoint", 1): 1.118034, ("rk4", 1): 0.993905, ("implicit_euler", 1): 0.707107,
                ("semi_implicit_euler", 2.1): 1.877328, ("verlet", 2.1): 1.877328, ("leapfrog", 2.1): 1.877328}
    for (name, z), value in expected.items():
        assert tq.amplification(name, z) == pytest.approx(value, abs=2e-6)


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_convergence_order_with_drag_and_gravity(make_world, integrator):
    """A velocity-dependent force keeps every scheme at its order (Verlet and leapfrog evaluate
    drag at an extrapolated velocity; with the plain half-step velocity they fall to order 1)."""
    m, k1, g = 0.7, 0.9, np.array([0.0, -9.81])
    v0, x0, t_end = np.array([2.0, 4.0]), np.array([0.5, 1.0]), 1.0
    world = make_world(capacity=1, integrator=integrator, gravity=g)
    world.add_particles(x0[None], v0[None], masses=m)
    world.add(tq.Drag([0], k1=k1))
    v_inf = m * g / k1
    decay = math.exp(-k1 * t_end / m)
    exact = np.concatenate([x0 + v_inf * t_end + (v0 - v_inf) * m / k1 * (1 - decay), v_inf + (v0 - v_inf) * decay])
    steps = [2 ** p for p in range(4, 9)] if ORDER[integrator] < 4 else [2 ** p for p in range(2, 6)]
    hs, errors = [], []
    for n in steps:
        world.respawn([0], x0[None], v0[None])
        for _ in range(n):
            world.tick(t_end / n)
        state = np.concatenate([world.positions()[0], world.velocities()[0]])
        errors.append(np.linalg.norm(state - exact))
        hs.append(t_end / n)
    assert fit_order(hs, errors) == pytest.approx(ORDER[integrator], abs=0.2)
