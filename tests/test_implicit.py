"""implicit_euler: linearised backward Euler with matrix-free CG (taichi_quantum/implicit.py).

Checked against physics: the oscillator's order and per-step amplification ``1/sqrt(1 + z^2)``
(docs/theory.md#implicit-euler), the exact static sag of a hanging 32x32 spring grid, energy decay, the divergence of
every explicit integrator on the same stiff grid, the clamped spring Jacobian against finite
differences, and bitwise determinism across runs and thread counts.
"""
import contextlib
import math
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
import taichi as ti

import taichi_quantum as tq
from taichi_quantum import ConvergenceWarning, SolverNotConverged
from taichi_quantum.builders import sheet_positions, sheet_springs
from taichi_quantum.runtime import RUNTIME

from helpers import EXPLICIT

ROOT = Path(__file__).resolve().parents[1]
G = 9.81


def hanging_grid(side: int, spacing: float = 0.1):
    """Positions, structural spring pairs and masses (top row fixed) of a side x side sheet."""
    masses = np.where(np.arange(side * side) < side, math.inf, 1.0)
    return sheet_positions(side, side, spacing), sheet_springs(side, shear=False), masses


def exact_sag_y(side: int, spacing: float, k_per_mass: float) -> np.ndarray:
    """Static equilibrium heights of the rows of a hanging grid of unit masses (top row at y = 0).

    By symmetry every column hangs alike and the horizontal springs keep their rest length, so a
    column is a chain: the spring above row r carries the weight of rows r..side-1, (side - r) m g,
    and is stretched by that over k (exact: the law is linear in the extension along a line).
    """
    stretch = np.array([(side - r) * G / k_per_mass for r in range(1, side)])
    return -np.concatenate([[0.0], np.cumsum(spacing + stretch)])


@pytest.fixture(scope="module")
def oscillator():
    """One unit mass on a fixed spring of rest length 0 at the origin (w = 1), reused by respawn."""
    world = tq.World(capacity=1, dim=2, integrator="implicit_euler", gravity_enabled=False)
    world.add_particles([[1.0, 0.0]])
    world.add(tq.FixedSpring([0], [[0.0, 0.0]], stiffness=1.0, rest_length=0.0))
    world.solver.tolerance = 1e-12
    yield world
    world.close()


@pytest.mark.parametrize("z", [0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0])
def test_oscillator_amplification(oscillator, z):
    world = oscillator
    world.respawn([0], [[1.0, 0.0]], [[0.0, 0.5]])
    expected = tq.amplification("implicit_euler", z)
    steps = int(min(200, max(5, 100 / -math.log10(expected))))  # stay far above underflow

    def amplitude():  # energy norm sqrt(x^2 + (v/w)^2), w = 1
        return math.sqrt(np.sum(world.positions() ** 2) + np.sum(world.velocities() ** 2))

    a0 = amplitude()
    for _ in range(steps):
        world.tick(z)
        assert world.solver.converged
    measured = math.exp(math.log(amplitude() / a0) / steps)
    assert measured == pytest.approx(expected, rel=0.01)
    assert world.solver.iterations == 1  # a single particle: the block preconditioner is exact


def test_oscillator_order_one(oscillator):
    world = oscillator
    end, x0, v0 = 2.0, 1.0, 0.5
    errors = []
    for steps in (100, 200, 400, 800):
        world.respawn([0], [[x0, 0.0]], [[v0, 0.0]])
        for _ in range(steps):
            world.tick(end / steps)
        exact_x = x0 * math.cos(end) + v0 * math.sin(end)
        exact_v = -x0 * math.sin(end) + v0 * math.cos(end)
        errors.append(math.hypot(world.positions()[0, 0] - exact_x, world.velocities()[0, 0] - exact_v))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(orders - 1.0) < 0.05), orders


@pytest.fixture(scope="module")
def stiff_grid():
    """The 32x32 hanging grid, unit masses, k = 1e8 N/m, delta = 1/60 s, gravity on."""
    side, spacing = 32, 0.1
    positions, pairs, masses = hanging_grid(side, spacing)
    world = tq.World(capacity=side * side, integrator="implicit_euler", delta=1 / 60, check_every=10)
    world.add_particles(positions, masses=masses)
    springs = world.add(tq.Spring(pairs, stiffness=1e8))
    yield world, springs, positions, masses, side, spacing
    world.close()


def reset(world, positions, masses, integrator):
    world.integrator = integrator
    world.respawn(np.arange(len(positions)), positions, masses=masses)


def test_stiff_grid_comes_to_rest_at_exact_sag(stiff_grid):
    world, springs, positions, masses, side, spacing = stiff_grid
    reset(world, positions, masses, "implicit_euler")
    springs.stiffness = 1e8
    energies = [world.energy()["total"]]
    for _ in range(120):  # 2 s
        world.simulate(1 / 60)
        assert world.solver.converged
        energies.append(world.energy()["total"])
    x, v = world.positions(), world.velocities()
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(v))
    # Monotone loss (up to rounding of a total of about 1.6e4 J), and a real loss overall.
    drops = np.diff(energies)
    assert drops.max() <= 1e-9 * abs(energies[0]), drops.max()
    assert energies[-1] < energies[0] - 0.1
    # At rest at the exact static equilibrium (the sag of the bottom row is 4.9e-5 m).
    y = exact_sag_y(side, spacing, 1e8)
    sag = -(y[-1] + (side - 1) * spacing)
    assert sag == pytest.approx(4.866e-5, rel=1e-3)
    assert np.abs(x[:, 1].reshape(side, side) - y[:, None]).max() < 1e-6 * sag
    assert np.abs(x[:, 0] - positions[:, 0]).max() < 1e-12  # no sideways motion
    assert np.abs(v).max() < 1e-9
    # Fixed particles did not move at all.
    top = masses == math.inf
    assert np.array_equal(x[top], positions[top]) and np.all(v[top] == 0)


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_stiff_grid_explicit_integrators_diverge(stiff_grid, integrator):
    world, springs, positions, masses, *_ = stiff_grid
    reset(world, positions, masses, integrator)
    springs.stiffness = 1e8
    with pytest.raises(tq.SimulationDiverged) as info:
        for _ in range(1000):
            world.simulate(1 / 60)
    assert "stiffness" in info.value.cause


def test_runtime_stiffness_change_matches_fresh_world(stiff_grid, make_world):
    """Changing k between ticks acts at once (k lives in a field read by every CG product), and a
    tick depends only on (x, v): a fresh world started from the same state gives the same bits."""
    world, springs, positions, masses, *_ = stiff_grid
    reset(world, positions, masses, "implicit_euler")
    springs.stiffness = 1e5
    for _ in range(5):
        world.tick(1 / 60)
    x, v = world.positions(), world.velocities()
    springs.stiffness = 1e8
    fresh = make_world(capacity=len(positions), integrator="implicit_euler")
    fresh.add_particles(x, v, masses=masses)
    fresh.add(tq.Spring(springs.pairs, stiffness=1e8, rest_length=springs.rest_length))
    for _ in range(5):
        world.tick(1 / 60)
        fresh.tick(1 / 60)
    assert np.array_equal(world.positions(), fresh.positions())
    assert np.array_equal(world.velocities(), fresh.velocities())
    assert world.solver.iterations == fresh.solver.iterations


@contextlib.contextmanager
def capped(stiff_grid, iterations: int):
    """The stiff grid afresh under implicit Euler at k = 1e8 N/m, its solver capped at
    ``iterations`` a tick: (world, solver). The cap and the failure policy are restored after."""
    world, springs, positions, masses, *_ = stiff_grid
    reset(world, positions, masses, "implicit_euler")
    springs.stiffness = 1e8
    solver = world.solver
    kept = solver.max_iterations, solver.on_failure
    solver.max_iterations = iterations
    try:
        yield world, solver
    finally:
        solver.max_iterations, solver.on_failure = kept


def test_non_convergence_is_reported(stiff_grid):
    with capped(stiff_grid, 3) as (world, solver):
        failures = solver.failures
        with pytest.warns(ConvergenceWarning, match="after 3 iterations"):
            world.tick(1 / 60)
        assert not solver.converged and solver.iterations == 3 and solver.residual > solver.tolerance
        assert solver.failures == failures + 1
        solver.on_failure = "raise"
        x, ticks = world.positions(), world.ticks
        with pytest.raises(SolverNotConverged):
            world.tick(1 / 60)
        assert np.array_equal(world.positions(), x) and world.ticks == ticks  # not applied
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        world.tick(1 / 60)
    assert solver.converged and 0 < solver.iterations < 500 and solver.residual <= solver.tolerance


def test_a_batch_of_unconverged_ticks_warns_once_and_counts_each(stiff_grid):
    """run(k) solves its ticks on the device (one launch for a serial world) and reports back once:
    every tick that hit the cap is counted, one warning names the last and the count; with
    on_failure="raise" the batch stops at the first, the ticks before it applied."""
    with capped(stiff_grid, 2) as (world, solver):
        failures = solver.failures
        with pytest.warns(ConvergenceWarning, match=r"after 2 iterations .* at tick \d+.*\(5 ticks of this batch"):
            world.run(5, 1 / 60)
        assert solver.failures == failures + 5 and not solver.converged and solver.iterations == 2
        solver.on_failure = "raise"
        ticks = world.ticks
        with pytest.raises(SolverNotConverged):
            world.run(5, 1 / 60)
        assert world.ticks == ticks


def test_settings_survive_integrator_switch(stiff_grid):
    world = stiff_grid[0]
    solver = world.solver
    solver.tolerance, solver.max_iterations = 1e-9, 321
    world.integrator = "rk4"
    world.integrator = "implicit_euler"
    assert world.solver is solver and solver.tolerance == 1e-9 and solver.max_iterations == 321
    solver.tolerance, solver.max_iterations = 1e-6, 500


@pytest.mark.parametrize("name, value, error", [
    ("tolerance", 0.0, ValueError), ("tolerance", -1e-6, ValueError), ("tolerance", 1.0, ValueError),
    ("tolerance", math.nan, ValueError), ("tolerance", math.inf, ValueError), ("tolerance", "1e-6", TypeError),
    ("max_iterations", 0, ValueError), ("max_iterations", -5, ValueError), ("max_iterations", 2.5, TypeError),
    ("max_iterations", True, TypeError), ("on_failure", "ignore", ValueError)])
def test_bad_solver_settings_rejected(make_world, name, value, error):
    solver = make_world(capacity=1).solver
    before = getattr(solver, name)
    with pytest.raises(error, match=name):
        setattr(solver, name, value)
    assert getattr(solver, name) == before


# -- compressed springs ---------------------------------------------------------------------------
def _jacobian_probe(world, gen):
    """A kernel computing (dF/dx) dx through the generator's prepare_jacobian and jacobian_apply for
    every particle (the code twin the world's kernels are compiled from, over the world's fields)."""
    dim, real = world.dim, RUNTIME.real
    stages = world.stages
    code = stages.code
    twin = code.generators[world.generators.index(gen)]
    dx, out = ti.Vector.field(dim, real, shape=world.capacity), ti.Vector.field(dim, real, shape=world.capacity)

    @ti.kernel
    def probe(w: ti.i32, n: ti.i32):
        d = ti.static(code.frame(w))
        twin.prepare_jacobian(d, 0, False)  # the Jacobians at x, as an implicit tick's set-up takes them
        first = code.first(d)
        for i in range(n):
            out[i] = twin.jacobian_apply(d, first + i, dx, -first, 0)  # dx of particle row j at j - first

    def apply(direction):
        dx.from_numpy(direction)
        probe(stages.w, world.count)
        return out.to_numpy()
    return apply


def _spring_forces(x, pairs, k, rest):
    d = x[pairs[:, 0]] - x[pairs[:, 1]]
    length = np.linalg.norm(d, axis=1)
    f = -((length - rest) * k / length)[:, None] * d
    out = np.zeros_like(x)
    np.add.at(out, pairs[:, 0], f)
    np.add.at(out, pairs[:, 1], -f)
    return out


@pytest.mark.parametrize("scale", [1.5, 0.5])
def test_spring_jacobian_against_finite_differences(make_world, rng, scale):
    """Stretched: exactly dF/dx. Compressed: the geometric (sideways) term is clamped to zero,
    so only the axial part -k u u^T remains."""
    world = make_world(capacity=2, gravity_enabled=False)
    k = 3.0
    world.add_particles([[0.0, 0.0], [1.0, 0.0]])
    gen = world.add(tq.Spring([[0, 1]], stiffness=k, rest_length=1.0))
    x = np.array([[0.0, 0.0], [scale * 0.6, scale * 0.8]])
    world.respawn([0, 1], x)
    apply = _jacobian_probe(world, gen)
    pairs, rest = np.array([[0, 1]]), 1.0
    u = (x[0] - x[1]) / np.linalg.norm(x[0] - x[1])
    for _ in range(3):
        dx = rng.standard_normal((2, 2))
        got = apply(dx)
        eps = 1e-6
        fd = (_spring_forces(x + eps * dx, pairs, k, rest) - _spring_forces(x - eps * dx, pairs, k, rest)) / (2 * eps)
        if scale > 1:
            assert np.allclose(got, fd, rtol=1e-7, atol=1e-8)
        else:
            rel = dx[0] - dx[1]
            axial = -k * u * (u @ rel)
            assert np.allclose(got, [axial, -axial], atol=1e-12)
            assert not np.allclose(got, fd, atol=1e-3)  # the exact Jacobian differs (it is clamped)
            assert np.allclose(got @ np.outer(u, u), fd @ np.outer(u, u), rtol=1e-7, atol=1e-8)


def test_fixed_spring_jacobian_against_finite_differences(make_world, rng):
    world = make_world(capacity=1, gravity_enabled=False)
    world.add_particles([[0.3, -1.2]])
    gen = world.add(tq.FixedSpring([0], [[0.0, 0.0]], stiffness=5.0, rest_length=0.4))
    apply = _jacobian_probe(world, gen)
    x = np.array([0.3, -1.2])

    def force(p):
        d = p
        return -(np.linalg.norm(d) - 0.4) * 5.0 * d / np.linalg.norm(d)
    dx = rng.standard_normal((1, 2))
    eps = 1e-6
    fd = (force(x + eps * dx[0]) - force(x - eps * dx[0])) / (2 * eps)
    assert np.allclose(apply(dx)[0], fd, rtol=1e-7, atol=1e-8)


def test_compressed_network_stays_solvable(make_world, rng):
    """A stiff grid squeezed to 60% of its rest size: with the exact Jacobian the system
    M - h^2 dF/dx would be indefinite here (checked in NumPy), which CG cannot solve; with the clamp
    every tick converges, the state stays finite, the grid expands back and its energy decays."""
    side, spacing, k, h = 8, 0.1, 1e6, 1 / 60
    rest_pos, pairs, _ = hanging_grid(side, spacing)
    x0 = 0.6 * rest_pos + 1e-3 * rng.standard_normal(rest_pos.shape)
    world = make_world(capacity=side * side, integrator="implicit_euler", gravity_enabled=False)
    world.add_particles(x0)
    rest = np.linalg.norm(rest_pos[pairs[:, 0]] - rest_pos[pairs[:, 1]], axis=1)
    world.add(tq.Spring(pairs, stiffness=k, rest_length=rest))

    # Exact (unclamped) system matrix of the first tick.
    n = side * side
    a = np.eye(2 * n)
    for (i, j), r in zip(pairs, rest):
        d = x0[i] - x0[j]
        length = np.linalg.norm(d)
        uu = np.outer(d, d) / length ** 2
        block = -k * (uu + (1 - r / length) * (np.eye(2) - uu))
        for p, q, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            a[2 * p:2 * p + 2, 2 * q:2 * q + 2] -= h * h * sign * block
    assert np.linalg.eigvalsh(a).min() < -1.0

    energies = [world.energy()["total"]]
    for _ in range(60):
        world.tick(h)
        assert world.solver.converged
        energies.append(world.energy()["total"])
    assert np.all(np.isfinite(world.positions()))
    # One linearised step from 40% compression is far from the exact backward Euler step, so the
    # energy is not monotone in the first ticks (measured: 8.9e4, 1.9e3, 1.0e4, 1.5e2 J, ...), but it
    # never returns to the start and decays by orders of magnitude.
    assert max(energies[1:]) < 0.5 * energies[0]
    assert energies[-1] < 1e-3 * energies[0]
    lengths = np.linalg.norm(world.positions()[pairs[:, 0]] - world.positions()[pairs[:, 1]], axis=1)
    assert np.abs(lengths / rest - 1).max() < 0.05


# -- determinism ----------------------------------------------------------------------------------
DETERMINISM_SCRIPT = textwrap.dedent("""
    import hashlib, sys
    import numpy as np
    import taichi_quantum as tq
    sys.path.insert(0, sys.argv[2])
    from test_implicit import hanging_grid
    tq.init(arch="cpu", precision="f64", threads=int(sys.argv[1]))
    side = 24
    x, pairs, masses = hanging_grid(side)
    rng = np.random.default_rng(7)
    world = tq.World(capacity=side * side, integrator="implicit_euler")
    free = masses < np.inf
    v = np.where(free[:, None], rng.standard_normal(x.shape), 0.0)
    world.add_particles(x + 0.02 * rng.standard_normal(x.shape) * free[:, None], v, masses=masses)
    world.add(tq.Spring(pairs, stiffness=1e6, rest_length=0.1))
    world.add(tq.Drag(np.flatnonzero(free), k1=0.1, k2=0.01))
    iterations = []
    for _ in range(15):
        world.tick(1 / 60)
        iterations.append(world.solver.iterations)
    digest = hashlib.sha256(world.positions().tobytes() + world.velocities().tobytes()).hexdigest()
    print(digest, repr(world.solver.residual), iterations)
    world.close()
""")


def test_bitwise_determinism_across_thread_counts():
    """Two processes with 2 threads (across runs) and one with 1 thread give the same bits."""
    results = []
    for threads in (1, 2, 2):
        run = subprocess.run([sys.executable, "-c", DETERMINISM_SCRIPT, str(threads), str(ROOT / "tests")],
                             cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr
        results.append(run.stdout.strip().splitlines()[-1])
    assert results[0] == results[1] == results[2], results
    assert int(results[0].split("[")[1].split(",")[0]) > 1  # a real multi-iteration solve


def test_without_springs_it_is_semi_implicit_euler(make_world):
    """Only springs are implicit: with gravity and drag alone the step is v += h a(x, v); x += h v."""
    results = []
    for integrator in ("implicit_euler", "semi_implicit_euler"):
        world = make_world(capacity=2, integrator=integrator)
        world.add_particles([[0.0, 1.0], [1.0, 2.0]], [[3.0, 1.0], [-1.0, 0.5]], masses=[1.0, 2.5])
        world.add(tq.Drag([0, 1], k1=0.3, k2=0.05))
        for _ in range(20):
            world.tick(0.05)
        results.append((world.positions(), world.velocities()))
    assert np.allclose(results[0][0], results[1][0], rtol=1e-12, atol=1e-14)
    assert np.allclose(results[0][1], results[1][1], rtol=1e-12, atol=1e-14)


def _clamped_block(d, k, rest):
    length = np.linalg.norm(d)
    uu = np.outer(d, d) / length ** 2
    c = max(1.0 - rest / length, 0.0)
    return -k * ((1 - c) * uu + c * np.eye(len(d)))


def test_one_tick_matches_dense_numpy_solve_3d(make_world, rng):
    """One 3-D tick with springs (stretched and compressed), fixed springs, a fixed particle and
    gravity equals the linearised backward Euler step solved densely in NumPy."""
    n, h = 7, 0.05
    x0 = rng.standard_normal((n, 3))
    v0 = rng.standard_normal((n, 3))
    masses = rng.uniform(0.5, 2.0, n)
    masses[3] = math.inf
    v0[3] = 0.0
    pairs = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 0], [1, 4]])
    length = np.linalg.norm(x0[pairs[:, 0]] - x0[pairs[:, 1]], axis=1)
    rest = length * rng.choice([0.7, 1.4], len(pairs))  # half stretched, half compressed
    k = rng.uniform(50.0, 500.0, len(pairs))
    fixed_ids, anchors = np.array([0, 5]), rng.standard_normal((2, 3))
    fixed_k, fixed_rest = np.array([300.0, 80.0]), np.array([0.5, 0.0])
    gravity = np.array([0.0, -9.81, 0.0])

    world = make_world(capacity=n, dim=3, integrator="implicit_euler", gravity=gravity)
    world.add_particles(x0, v0, masses=masses)
    world.add(tq.Spring(pairs, stiffness=k, rest_length=rest))
    world.add(tq.FixedSpring(fixed_ids, anchors, stiffness=fixed_k, rest_length=fixed_rest))
    world.solver.tolerance = 1e-13
    world.tick(h)
    assert world.solver.converged

    force = _spring_forces(x0, pairs, k, rest)
    stiffness = np.zeros((3 * n, 3 * n))
    for (i, j), kk, r in zip(pairs, k, rest):
        block = _clamped_block(x0[i] - x0[j], kk, r)
        for p, q, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            stiffness[3 * p:3 * p + 3, 3 * q:3 * q + 3] += sign * block
    for i, a, kk, r in zip(fixed_ids, anchors, fixed_k, fixed_rest):
        d = x0[i] - a
        force[i] += -(np.linalg.norm(d) - r) * kk * d / np.linalg.norm(d)
        stiffness[3 * i:3 * i + 3, 3 * i:3 * i + 3] += _clamped_block(d, kk, r)
    free = np.flatnonzero(np.repeat(np.isfinite(masses), 3))
    mass = np.repeat(masses, 3)
    force = force.ravel() + np.tile(gravity, n) * np.where(np.isfinite(mass), mass, 0.0)
    a = np.diag(mass[free]) - h * h * stiffness[np.ix_(free, free)]
    b = h * (force[free] + h * stiffness[np.ix_(free, free)] @ v0.ravel()[free])
    v1 = v0.ravel().copy()
    v1[free] += np.linalg.solve(a, b)
    x1 = x0.ravel() + h * v1
    assert np.allclose(world.velocities().ravel(), v1, rtol=1e-9, atol=1e-10)
    assert np.allclose(world.positions().ravel(), x1, rtol=1e-9, atol=1e-10)
    assert np.array_equal(world.positions()[3], x0[3])


def test_solver_z_is_the_stiffness_the_auto_choice_reads():
    """``World.solver.z`` = h omega_max from the springs' bound (4 k / m for a spring between two
    masses m): None before a solve, and what "auto" compares with AUTO_Z."""
    from taichi_quantum.integrators.cg import AUTO_Z

    with tq.World(capacity=2, dim=2, integrator="implicit_euler", gravity_enabled=False) as world:
        world.add_particles([[0.0, 0.0], [1.0, 0.0]], masses=0.5)
        spring = tq.Spring([[0, 1]], stiffness=200.0, rest_length=0.5)
        world.add(spring)
        assert world.solver.z is None
        world.run(1, 0.01)
        assert world.solver.z == pytest.approx(0.01 * math.sqrt(4 * 200.0 / 0.5))
        spring.stiffness = 2e6
        assert world.solver.z == pytest.approx(0.01 * math.sqrt(4 * 2e6 / 0.5)) and world.solver.z > AUTO_Z
