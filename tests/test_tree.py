"""Magnetism's Barnes-Hut tree (``theta > 0``, taichi_quantum/forces/tree.py): theta = 0 keeps the
exact sum's bits, the tree's error stays within the bound docs/theory.md documents, its bits do not
depend on the thread count, theta is a checked run-time parameter kept in snapshots, and it runs on
the Vulkan subset."""
import hashlib
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import taichi as ti

import taichi_quantum as tq
from taichi_quantum.bench.charges_tree import charges, exact_sample, relative_errors
from taichi_quantum.forces.tree import EXACT_MAX, SCENE_THETA
from taichi_quantum.integrators.stages import SERIAL_WORK

ROOT = Path(__file__).resolve().parents[1]
DT = 1e-3
#: The documented bound (docs/theory.md#the-coulomb-tree) on the RMS and the largest relative
#: acceleration error at theta = SCENE_THETA (0.3) and at 0.5, for every distribution tested (the
#: table there, at 16,384 charges, has at most 9.3e-4 and 6.2e-2 at 0.3, 8.9e-3 and 0.68 at 0.5).
BOUND = {SCENE_THETA: (1e-3, 0.1), 0.5: (1e-2, 1.0)}
#: sha256[:16] of (x, v) after 10 ticks of _bits_world, recorded at ff2aab1 (before the tree).
EXACT_BITS = {(2, "f64"): "af81503f47ad1db4", (3, "f64"): "a0a8284bf79756b5",
              (2, "f32"): "fcf2048d4163b834", (3, "f32"): "452c162985b485e4"}


def _digest(world) -> str:
    return hashlib.sha256(world.positions().tobytes() + world.velocities().tobytes()).hexdigest()[:16]


def _bits_world(make_world, dim, **magnetism):
    """300 charges, random start, semi-implicit Euler (parallel: 300^2 pair entries)."""
    rng = np.random.default_rng(20)
    n = 300
    x = rng.uniform(-1, 1, (n, dim))
    v = 0.1 * rng.normal(size=(n, dim))
    world = make_world(capacity=n, dim=dim, integrator="semi_implicit_euler", gravity_enabled=False, check_every=0)
    ids = world.add_particles(x, v, charges=np.where(np.arange(n) % 2 == 0, 1.0, -1.0))
    gen = world.add(tq.Magnetism(ids, k=1e-3, eps=1e-3, **magnetism))
    return world, gen


def _charge_world(make_world, x, q, theta, k=2e-4, eps=4e-4, ids=None):
    world = make_world(capacity=len(x), dim=x.shape[1], integrator="semi_implicit_euler", gravity_enabled=False,
                       check_every=0)
    all_ids = world.add_particles(x, charges=q)
    gen = world.add(tq.Magnetism(all_ids if ids is None else ids, k=k, eps=eps, theta=theta))
    return world, gen


def _accelerations(world, x):
    """One semi-implicit Euler tick from rest: a = v / dt; the start restored after."""
    ids = np.arange(world.count)
    world.respawn(ids, x, np.zeros_like(x))
    world.tick(DT)
    a = world.velocities() / DT
    world.respawn(ids, x, np.zeros_like(x))
    return a


# -- theta = 0 is the exact sum, with its bits --------------------------------------------------------
@pytest.mark.parametrize("dim", [2, 3])
def test_theta_zero_keeps_the_exact_sums_bits(make_world, dim):
    world, _ = _bits_world(make_world, dim)
    world.run(10, DT)
    assert _digest(world) == EXACT_BITS[(dim, "f64")]
    world, gen = _bits_world(make_world, dim, theta=0.4)
    gen.theta = 0.0  # the tree's code is there, switched off
    world.run(10, DT)
    assert _digest(world) == EXACT_BITS[(dim, "f64")]


def test_tree_ticks_leave_no_trace_on_the_exact_sum(make_world):
    """Members 30..329 of 330 (contiguous, not from 0): ticks with the tree, then back to the start
    at theta = 0 give the bits of a world that never used the tree."""
    rng = np.random.default_rng(21)
    x = rng.uniform(-1, 1, (330, 2))
    q = rng.choice([-1.0, 1.0], 330)
    worlds = []
    for theta in (0.0, 0.5):
        world, gen = _charge_world(make_world, x, q, theta, ids=np.arange(30, 330))
        world.run(3, DT)
        world.respawn(np.arange(330), x, np.zeros_like(x))
        gen.theta = 0.0
        world.run(5, DT)
        worlds.append(_digest(world))
    assert worlds[0] == worlds[1]


# -- the error ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kind,sign", [("uniform", "mixed"), ("uniform", "same"), ("clustered", "mixed"),
                                       ("clustered", "same")])
def test_tree_error_within_the_documented_bound(make_world, dim, kind, sign):
    x, q = charges(3000, dim, kind, seed=5, sign=sign)
    world, gen = _charge_world(make_world, x, q, 0.0)
    exact = _accelerations(world, x)
    for theta, (rms_bound, max_bound) in BOUND.items():
        gen.theta = theta
        rms, worst = relative_errors(_accelerations(world, x), exact)
        assert 0 < rms <= rms_bound and worst <= max_bound, (theta, rms, worst)
    # and theta = 0 is the NumPy float64 sum over all pairs
    sample = np.arange(0, len(x), 97)
    ref = exact_sample(x, q, sample)
    assert np.abs(exact[sample] - ref).max() <= 1e-10 * np.abs(ref).max()


@pytest.mark.parametrize("integrator", ["rk4", "forest_ruth"])
def test_multi_stage_ticks_follow_the_oracle_with_the_tree_compiled_once(make_world, integrator):
    """A tree world's tick is split (integrators/stages.py): the tree's prepare is one kernel, run
    between segments of the body, instead of a copy inlined per force evaluation. RK4's four
    evaluations and Forest-Ruth's three are the body's boundaries, and three ticks follow the
    float64 oracle (exact sums) to well within the tree's error at theta = 0.3: a segment missing,
    repeated or run at the wrong row would be off by the whole step."""
    from taichi_quantum.integrators import REGISTRY
    from taichi_quantum.reference import Reference

    rng = np.random.default_rng(3)
    n = EXACT_MAX + 76
    x, v = rng.uniform(-1, 1, (n, 2)), 0.3 * rng.normal(size=(n, 2))
    world, gen = _charge_world(make_world, x, np.where(np.arange(n) % 2 == 0, 1.0, -1.0), SCENE_THETA)
    world.respawn(np.arange(n), x, v)
    world.integrator = integrator
    ref = Reference.from_world(world)
    for _ in range(3):
        world.tick(0.01)
        ref.tick(0.01)
    moved, ref_moved = world.positions() - x, ref.x - x
    assert np.sqrt(np.mean((moved - ref_moved) ** 2) / np.mean(ref_moved ** 2)) < 1e-3
    dv, ref_dv = world.velocities() - v, ref.velocities() - v
    assert np.sqrt(np.mean((dv - ref_dv) ** 2) / np.mean(ref_dv ** 2)) < 1e-2  # the tree's RMS force error
    kernels = REGISTRY[integrator].tick_kernels(world.stages.code)
    assert world.stages.code.split and kernels.trace.boundaries == {"rk4": [0, 1, 2, 3], "forest_ruth": [0, 0, 0]}[integrator]
    # RK4's body starts with a prepare: its first segment is empty and not launched; Forest-Ruth's drifts first
    assert kernels.trace.filled == {"rk4": {0: False, 1: True, 2: True, 3: True, 4: True},
                                    "forest_ruth": {0: True, 1: True, 2: True, 3: True}}[integrator]


def test_more_accurate_with_smaller_theta(make_world):
    x, q = charges(3000, 2, "uniform", seed=6)
    world, gen = _charge_world(make_world, x, q, 0.0)
    exact = _accelerations(world, x)
    errors = []
    for theta in (0.7, 0.5, 0.3, 0.15):
        gen.theta = theta
        errors.append(relative_errors(_accelerations(world, x), exact)[0])
    assert errors == sorted(errors, reverse=True) and errors[-1] < 1e-4


def test_subset_of_members_and_degenerate_positions(make_world):
    """Members that are not the first particles nor contiguous, and coincident members (one Morton
    code, a zero-size node): the tree agrees with the exact sum."""
    rng = np.random.default_rng(8)
    n = 700
    x = rng.uniform(-1.0, 1.0, (n, 2))
    x[100:160] = x[100]  # 60 coincident charges
    q = rng.choice([-1.0, 1.0], n)
    ids = np.sort(rng.choice(n, 500, replace=False))[::-1].copy()  # descending: not contiguous
    world, gen = _charge_world(make_world, x, q, 0.0, ids=ids)
    exact = _accelerations(world, x)
    gen.theta = SCENE_THETA
    tree = _accelerations(world, x)
    others = np.setdiff1d(np.arange(n), ids)
    assert np.all(tree[others] == 0)
    rms, _ = relative_errors(tree[ids], exact[ids])
    assert rms <= BOUND[SCENE_THETA][0]


def test_small_worlds_sum_exactly():
    """Up to EXACT_MAX members the exact sum is used whatever theta: in a serial world (whose kernels
    are compiled without the tree) and in a parallel one, the same bits as theta = 0."""
    assert EXACT_MAX ** 2 >= SERIAL_WORK  # a serial world has fewer than EXACT_MAX members
    rng = np.random.default_rng(9)
    for m in (100, EXACT_MAX):  # serial (m + m^2 <= SERIAL_WORK), then parallel
        x = rng.uniform(-1, 1, (m, 2))
        q = np.where(np.arange(m) % 2, 1.0, -1.0)
        digests = []
        for theta in (0.0, 0.5):
            world = tq.World(capacity=m, dim=2, integrator="semi_implicit_euler", gravity_enabled=False)
            with world:
                ids = world.add_particles(x, charges=q)
                world.add(tq.Magnetism(ids, k=2e-4, eps=4e-4, theta=theta))
                world.run(5, DT)
                assert world.stages.serial == (m + m * m <= SERIAL_WORK)
                digests.append((_digest(world), world.energy()["potential"]))
        assert digests[0] == digests[1], m


def test_energy_from_the_tree(make_world):
    """theta > 0: energy() sums the tree's potential (the same walk), close to the exact pair sum;
    theta = 0: the exact sum again, bit for bit."""
    x, q = charges(3000, 2, "clustered", seed=10)
    world, gen = _charge_world(make_world, x, q, 0.0)
    exact = world.energy()["potential"]
    gen.theta = SCENE_THETA
    tree = world.energy()["potential"]
    scale = 0.5 * 2e-4 * math.pi / math.sqrt(4e-4) * len(x)  # the pair energy's scale: N k |q|^2 / sqrt(eps)
    assert tree != exact and abs(tree - exact) <= 1e-5 * scale
    gen.theta = 0.0
    assert world.energy()["potential"] == exact


def test_potential_share_spreads_the_energy_with_the_same_bits(make_world):
    """energy() with the potential walk in 3 shares (any order, one state) is the one-call tree
    energy, bit for bit; a share alone is not; bad shares are refused before anything is written."""
    x, q = charges(3000, 2, "clustered", seed=14)
    world, gen = _charge_world(make_world, x, q, SCENE_THETA)
    whole = world.energy()["potential"]
    gen.potential_share(1, 3)
    world.respawn(np.arange(len(x)), 1.01 * x, np.zeros_like(x))  # another state: every potential changes
    assert world.energy()["potential"] != whole
    world.respawn(np.arange(len(x)), x, np.zeros_like(x))
    shares = []
    for part in (2, 0, 1):
        gen.potential_share(part, 3)
        shares.append(world.energy()["potential"])
    assert shares[-1] == whole and shares[0] != whole
    for bad, error in (((3, 3), ValueError), ((-1, 2), ValueError), ((0, 0), ValueError), ((0.5, 2), TypeError),
                       ((0, True), TypeError)):
        with pytest.raises(error, match="part"):
            gen.potential_share(*bad)
    assert world.energy()["potential"] == whole  # the last good share (1 of 3) still set: the same state's bits
    gen.potential_share(0, 1)
    assert world.energy()["potential"] == whole


# -- determinism ------------------------------------------------------------------------------------
THREADS_SCRIPT = textwrap.dedent("""
    import hashlib, sys
    sys.path.insert(0, {root!r})
    import numpy as np
    import taichi_quantum as tq
    from taichi_quantum.bench.charges_tree import charges
    tq.init(arch="cpu", precision="f64", threads=int(sys.argv[1]))
    x, q = charges(5000, 2, "clustered", seed=11)
    world = tq.World(capacity=len(x), dim=2, integrator="semi_implicit_euler", gravity_enabled=False)
    ids = world.add_particles(x, charges=q)
    world.add(tq.Magnetism(ids, k=2e-4, eps=4e-4, theta=0.4))
    world.run(5, 1e-3)
    energy = world.energy()["potential"]
    print(hashlib.sha256(world.positions().tobytes() + world.velocities().tobytes()).hexdigest(), energy.hex())
""")


def test_one_and_two_threads_give_the_same_bits():
    script = THREADS_SCRIPT.format(root=str(ROOT))
    out = [subprocess.run([sys.executable, "-c", script, str(threads)], capture_output=True, text=True,
                          timeout=600, check=True).stdout.split()[-2:] for threads in (1, 2)]
    assert out[0] == out[1]
    assert len(out[0][0]) == 64


def test_two_runs_give_the_same_bits(make_world):
    digests = []
    for _ in range(2):
        x, q = charges(3000, 3, "uniform", seed=12)
        world, _ = _charge_world(make_world, x, q, SCENE_THETA)
        world.run(5, DT)
        digests.append(_digest(world))
    assert digests[0] == digests[1]


# -- theta, the parameter ----------------------------------------------------------------------------
@pytest.mark.parametrize("bad,error", [(-0.1, ValueError), (math.nan, ValueError), (math.inf, ValueError),
                                       ("0.3", TypeError), (None, TypeError), (True, TypeError),
                                       ([0.3], TypeError)])
def test_bad_theta_is_refused_and_changes_nothing(make_world, bad, error):
    with pytest.raises(error, match="theta"):
        tq.Magnetism([0, 1], theta=bad)
    world, gen = _bits_world(make_world, 2, theta=0.4)
    world.run(2, DT)
    before = _digest(world)
    with pytest.raises(error, match="theta"):
        gen.theta = bad
    assert gen.theta == 0.4 and _digest(world) == before


def test_theta_is_a_run_time_parameter(make_world):
    """Changing theta compiles nothing (an array write); theta > 0 changes the forces."""
    world, gen = _bits_world(make_world, 2)
    world.run(2, DT)
    kernel = tq.integrators.REGISTRY["semi_implicit_euler"].tick_kernels(world.stages.code).run_parallel
    compiled = len(kernel._primal.compiled_kernels)
    for theta in (0.3, 0.7, 0.0, 0.5):
        gen.theta = theta
        world.run(2, DT)
    assert len(kernel._primal.compiled_kernels) == compiled
    assert "theta" in tq.Magnetism.parameters()


def test_snapshot_keeps_theta_and_continues_bitwise(make_world, tmp_path):
    world, gen = _bits_world(make_world, 3, theta=0.45)
    world.run(3, DT)
    world.save(tmp_path / "tree.npz")
    copy = tq.World.load(tmp_path / "tree.npz")
    try:
        assert copy.generators[0].theta == 0.45
        world.run(5, DT)
        copy.run(5, DT)
        assert _digest(copy) == _digest(world)
    finally:
        copy.close()


# -- the Vulkan subset --------------------------------------------------------------------------------
@pytest.mark.vulkan
@pytest.mark.parametrize("precision", ["f32", "f64"])
def test_tree_on_vulkan(precision):
    """Taichi's vulkan arch (software Vulkan without a GPU) does not get the tree (forces/tree_walk.py,
    SPIRV_ARCHS: Taichi 1.7.4 cannot compile the walk in a multi-stage tick there): theta > 0 is
    kept and gives the exact sum's bits, with every integrator's kernels compiling, and the same bits
    on a second run."""
    try:
        tq.init(arch="vulkan", precision=precision)
    except RuntimeError as err:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"Vulkan is required in CI: {err}")
        pytest.skip(f"no Vulkan: {err}")
    try:
        assert ti.lang.impl.current_cfg().arch == ti.vulkan
        x, q = charges(EXACT_MAX + 100, 2, "clustered", seed=13)  # the tree would be compiled on the CPU
        runs = []
        for integrator in ("semi_implicit_euler", "rk4", "rk4"):
            world = tq.World(capacity=len(x), dim=2, integrator=integrator, gravity_enabled=False, check_every=0)
            ids = world.add_particles(x, charges=q)
            gen = world.add(tq.Magnetism(ids, k=2e-4, eps=4e-4))
            exact = _accelerations(world, x)
            gen.theta = SCENE_THETA
            assert not gen.tree_compiled and gen.theta == SCENE_THETA
            assert np.array_equal(_accelerations(world, x), exact)
            world.run(3, DT)
            runs.append((_digest(world), world.energy()["potential"]))
            world.close()
        assert runs[1] == runs[2]
    finally:
        tq.init(arch="cpu", precision="f64")
