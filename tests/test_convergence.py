"""Convergence orders and per-step amplification factors against docs/theory.md#convergence-order and
docs/theory.md#linear-stability, for every integrator
of the registry (its class gives the order, the amplification factor and the stability limit)."""
import math

import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum.integrators import REGISTRY
from taichi_quantum.studies.accuracy import convergence_order

from helpers import EXPLICIT, oscillator


def order_tolerance(order: int) -> float:
    """How close the fitted order must lie to the theory: 0.1 for the fourth-order methods, 0.2 below."""
    return 0.1 if order >= 4 else 0.2


def _step_counts(order: int, coarsest: int) -> list[int]:
    """Step counts of a convergence fit, the step halved each time: a fourth-order method four
    levels from ``coarsest`` (its error falls 16x per halving and stays far above the rounding floor
    of about n * 1e-16, also for Forest-Ruth, whose error constant is about 8x RK4's); the lower
    orders five levels from 16 steps."""
    if order >= 4:
        return [coarsest * 2 ** j for j in range(4)]
    return [16 * 2 ** j for j in range(5)]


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
    order = REGISTRY[integrator].order
    hs, errors = [], []
    for n in _step_counts(order, coarsest=8):
        _reset(world, x0, v0)
        h = t_end / n
        for _ in range(n):
            world.tick(h)
        x, v = world.positions()[0], world.velocities()[0]
        errors.append(math.hypot(x[0] - exact_x, x[1] - exact_y, v[0] - exact_v))
        hs.append(h)
    assert min(errors) > 1e-11  # far above rounding: the fit sees the truncation error only
    assert convergence_order(hs, errors) == pytest.approx(order, abs=order_tolerance(order))


@pytest.mark.parametrize("integrator", EXPLICIT)
@pytest.mark.parametrize("z", [0.5, 1.0, 2.1])
def test_amplification_factor(make_world, integrator, z):
    """|lambda| measured as exp(log(A_n / A_0) / n) with A the energy norm sqrt(x^2 + (v/w)^2),
    against the class's amplification(z)."""
    w = 2.0
    # growth is what is measured here, so the divergence check is off
    world, _ = oscillator(make_world, integrator, k=w * w, m=1.0, check_every=0)
    theory = REGISTRY[integrator].amplification(z)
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
    """The formulas reproduce the worked examples of docs/theory.md#at-a-glance."""
    expected = {("euler", 1): 1.414214, ("semi_implicit_euler", 1): 1.0, ("verlet", 1): 1.0,
                ("midpoint", 1): 1.118034, ("rk4", 1): 0.993905, ("implicit_euler", 1): 0.707107,
                ("semi_implicit_euler", 2.1): 1.877328, ("verlet", 2.1): 1.877328, ("leapfrog", 2.1): 1.877328,
                ("forest_ruth", 0.5): 1.0, ("forest_ruth", 1): 1.0, ("forest_ruth", 1.5): 1.0,
                ("forest_ruth", 1.58): 1.214158, ("forest_ruth", 2): 7.488330}
    for (name, z), value in expected.items():
        assert REGISTRY[name].amplification(z) == pytest.approx(value, abs=2e-6), (name, z)
        assert tq.amplification(name, z) == REGISTRY[name].amplification(z)


@pytest.mark.parametrize("integrator", tq.INTEGRATORS)
def test_stability_limit_is_where_growth_starts(integrator):
    """stability_limit is the largest z with |lambda| <= 1: no growth on (0, limit], growth just
    beyond it (0: growth for every z; inf: none up to z = 1e6). tq.STABILITY_LIMIT and
    tq.amplification are the registry's."""
    cls = REGISTRY[integrator]
    limit = cls.stability_limit
    assert tq.STABILITY_LIMIT[integrator] == limit
    if limit == 0.0:
        assert all(cls.amplification(z) > 1 for z in (1e-3, 0.1, 1.0, 3.0))
        return
    inside = [limit * f for f in np.linspace(0.01, 1.0, 200)] if math.isfinite(limit) else np.logspace(-3, 6, 200)
    assert max(cls.amplification(float(z)) for z in inside) <= 1 + 1e-9
    if math.isfinite(limit):
        assert cls.amplification(limit * (1 + 1e-4)) > 1


def test_registry_describes_every_integrator():
    for name in tq.INTEGRATORS:
        cls = REGISTRY[name]
        assert cls.name == name
        assert cls.order >= 1 and cls.force_evals >= 1
        assert isinstance(cls.implicit, bool) and isinstance(cls.symplectic, bool)
    assert [n for n in tq.INTEGRATORS if REGISTRY[n].implicit] == ["implicit_euler"]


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
    order = REGISTRY[integrator].order
    hs, errors = [], []
    for n in _step_counts(order, coarsest=16):
        world.respawn([0], x0[None], v0[None])
        for _ in range(n):
            world.tick(t_end / n)
        state = np.concatenate([world.positions()[0], world.velocities()[0]])
        errors.append(np.linalg.norm(state - exact))
        hs.append(t_end / n)
    assert convergence_order(hs, errors) == pytest.approx(order, abs=order_tolerance(order))
