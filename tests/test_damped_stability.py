"""Linear stability with damping, from the integrator classes (docs/theory.md#damping-and-stability).

Each class gives ``tick_matrix(z)`` (one tick on ``(x, v/w)`` for ``x'' = -w^2 x``) and
``damped_stability_limit(c)``, the largest z with no growth when each tick ends with ``v *= c``. They
are checked against the documented values and against the NumPy reference's own steps: its tick
matrix, taken by stepping (1, 0) and (0, 1) through a linear spring, grows nowhere below the limit
and just above it. Pure NumPy: no Taichi world is built.
"""
import math

import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum import reference
from taichi_quantum.integrators import REGISTRY, theory
from taichi_quantum.studies.accuracy import evals_per_tick

from helpers import EXPLICIT

DAMPINGS = (0.0, 0.05, 0.1, 0.12, 0.5, 0.9, 0.99, 1.0)  # c = damping ** h; 0.1 / 0.12: both midpoint branches


def _reference_matrix(name: str, z: float, c: float) -> np.ndarray:
    """One tick of the reference (w = m = k = 1, so h = z; damping ** h = c) on ``(x, v)``, its
    columns the images of (1, 0) and (0, 1); leapfrog's velocity is the stored one, h/2 ahead."""
    spring = tq.FixedSpring([0], anchors=np.zeros((1, 2)), stiffness=1.0)
    columns = []
    for x0, v0 in ((1.0, 0.0), (0.0, 1.0)):
        ref = reference.Reference(np.array([[x0, 0.0]]), np.array([[v0, 0.0]]), np.ones(1), np.zeros(1), [spring],
                                  np.zeros(2), name, damping=c ** (1 / z))
        if name == "leapfrog":  # in step: the lead is already h/2 and the acceleration cached
            ref._a, ref._lead = ref.accel(ref.x, ref.v), z / 2
        ref.tick(z)
        columns.append((ref.x[0, 0], ref.v[0, 0]))
    return np.array(columns).T


def _radius(matrix: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


@pytest.mark.parametrize("name", tq.INTEGRATORS)
def test_tick_matrix_gives_the_amplification(name):
    cls = REGISTRY[name]
    for z in np.linspace(0.05, 4.0, 80):
        assert theory.spectral_radius(cls.tick_matrix(z)) == pytest.approx(cls.amplification(z), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("name", EXPLICIT)
def test_tick_matrix_is_the_reference_step(name):
    """The class's matrix is the step as the (independent) oracle codes it, undamped and damped."""
    cls = REGISTRY[name]
    for z in (0.1, 0.7, 1.5, 2.5):
        for c in (1.0, 0.6, 0.0):
            expected = np.diag([1.0, c]) @ cls.tick_matrix(z)
            assert np.allclose(_reference_matrix(name, z, c), expected, rtol=1e-12, atol=1e-12), (z, c)


def test_implicit_euler_matrix_is_the_documented_one():
    """docs/theory.md#implicit-euler: M = [[1, z], [-z, 1]] / (1 + z^2)."""
    for z in (0.1, 1.0, 7.0):
        expected = np.array([[1.0, z], [-z, 1.0]]) / (1 + z * z)
        assert np.allclose(REGISTRY["implicit_euler"].tick_matrix(z), expected, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("name", tq.INTEGRATORS)
def test_undamped_limit_is_the_stability_limit(name):
    cls = REGISTRY[name]
    assert cls.damped_stability_limit(1.0) == pytest.approx(cls.stability_limit, abs=1e-9)


@pytest.mark.parametrize("name", EXPLICIT)
@pytest.mark.parametrize("c", DAMPINGS)
def test_damped_limit_is_where_the_reference_starts_to_grow(name, c):
    """No growth of the reference's damped tick below the limit, growth just above it (for an
    infinite limit: none up to z = 1000; for 0: growth at once). At the limit itself a symplectic
    scheme's double eigenvalue -1 is split by rounding (|lambda| = 1 + 2e-8), so the scan stops
    1e-7 short of it."""
    limit = REGISTRY[name].damped_stability_limit(c)
    if limit == 0.0:
        assert _radius(_reference_matrix(name, 1e-3, c)) > 1
        return
    inside = limit * np.linspace(0.01, 1 - 1e-7, 120) if math.isfinite(limit) else np.logspace(-2, 3, 120)
    worst = max(_radius(_reference_matrix(name, float(z), c)) for z in inside)
    assert worst <= 1 + 1e-9, (limit, worst)
    if math.isfinite(limit):
        assert _radius(_reference_matrix(name, limit * (1 + 1e-5), c)) > 1 + 1e-12


@pytest.mark.parametrize("c", DAMPINGS)
def test_implicit_euler_never_grows(c):
    assert REGISTRY["implicit_euler"].damped_stability_limit(c) == math.inf
    matrix = REGISTRY["implicit_euler"].tick_matrix
    assert max(_radius(np.diag([1.0, c]) @ matrix(float(z))) for z in np.logspace(-3, 4, 100)) <= 1


@pytest.mark.parametrize("name", tq.INTEGRATORS)
@pytest.mark.parametrize("c", DAMPINGS)
def test_closed_forms_agree_with_the_generic_search(name, c):
    """A class's closed form is what Schur-Cohn finds on its own matrix (the base class's default;
    up to that search's 1e-12 growth tolerance where the limit is 0)."""
    cls = REGISTRY[name]
    assert cls.damped_stability_limit(c) == pytest.approx(theory.growth_onset(cls.tick_matrix, c), rel=1e-9, abs=2e-3)


def test_documented_values():
    """docs/theory.md#damping-and-stability and #damped-semi-implicit-euler, to the digits printed."""
    limit = {name: REGISTRY[name].damped_stability_limit for name in tq.INTEGRATORS}
    for c, z in zip((0, 0.1, 0.5, 0.9, 0.99, 1), (1.414213562, 1.483239697, 1.732050808, 1.949358869, 1.994993734, 2.0)):
        assert limit["semi_implicit_euler"](c) == pytest.approx(z, abs=1e-9)
    assert limit["semi_implicit_euler"](0.5 ** (1 / 240)) == pytest.approx(1.9985575, abs=1e-7)
    for c, z in ((0.99, 2.8304267), (0.9, 2.8494840), (0.5, 2.9724021)):
        assert limit["rk4"](c) == pytest.approx(z, abs=1e-7)
    assert limit["rk4"](0.0) == pytest.approx(math.sqrt(12))  # D = 0; |1 - s/2 + s^2/24| <= 1 up to s = z^2 = 12
    for c in (0.1133862, 0.3, 0.5, 0.9, 0.99):
        assert limit["euler"](c) == pytest.approx(math.sqrt((1 - c) / c))
        assert limit["leapfrog"](c) == pytest.approx(math.sqrt(2 * (1 + c) / c))
        assert limit["midpoint"](c) == pytest.approx((4 * (1 - c) / c) ** 0.25, rel=1e-6)
    assert limit["midpoint"](0.1) == pytest.approx(2.2924741, abs=1e-7)
    assert limit["midpoint"](0.0) == 2.0
    assert limit["euler"](0.0) == limit["leapfrog"](0.0) == math.inf  # no particle moves after the first tick
    for c in DAMPINGS:
        assert limit["verlet"](c) == 2.0 and limit["forest_ruth"](c) == pytest.approx(1.5734019, abs=1e-7)


def test_midpoint_branches_meet_at_the_documented_damping():
    """Below c* = 0.1133862 (2 c^3 + 7 c^2 + 8 c = 1) the trace bound is the smaller one."""
    c_star = 0.11338619006481122
    assert 2 * c_star ** 3 + 7 * c_star ** 2 + 8 * c_star == pytest.approx(1.0, abs=1e-15)
    mid = REGISTRY["midpoint"].damped_stability_limit
    for c in (c_star * 0.5, c_star * 0.9):
        assert mid(c) < (4 * (1 - c) / c) ** 0.25 * (1 - 1e-4)


@pytest.mark.parametrize("name", tq.INTEGRATORS)
def test_force_evaluations_per_tick(name):
    """docs/theory.md#forest-ruth: its kicks iterate three times under a velocity-dependent force
    (9 evaluations per tick, 3 without); every other scheme evaluates ``force_evals`` times."""
    cls = REGISTRY[name]
    expected = (9, 3) if name == "forest_ruth" else (cls.force_evals, cls.force_evals)
    assert (cls.evals_per_tick(True), cls.evals_per_tick(False)) == expected
    assert (evals_per_tick(name, True), evals_per_tick(name, False)) == expected
