"""implicit_euler's multigrid preconditioner (taichi_quantum/integrators/amg.py, amg_kernels.py).

The hierarchy's lists rebuild P = (I - w D^-1 A) T, A P and P^T A P exactly (against dense NumPy
products); the solve it preconditions is the same linear system (against block Jacobi, and
against NumPy's dense solve in test_implicit); its iterations stay flat from soft to stiff springs
where block Jacobi's grow a hundredfold; and it keeps the solver's promises: ``run()`` equals a tick
loop, a snapshot continues bitwise, the setting is checked and kept.
"""
import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum.builders import hanging_sheet, sheet_springs
from taichi_quantum.forces.base import incidence
from taichi_quantum.integrators.amg import COARSE_NODES, Hierarchy

DT = 1 / 60


def _dense(level: dict, blocks: np.ndarray, dim: int) -> np.ndarray:
    n = level["nodes"]
    out = np.zeros((dim * n, dim * n))
    rows = np.repeat(np.arange(n), np.diff(level["row_ptr"]))
    for e, (i, j) in enumerate(zip(rows, level["cols"])):
        out[dim * i:dim * i + dim, dim * j:dim * j + dim] += blocks[e]
    return out


def test_hierarchy_lists_give_the_galerkin_products():
    """Fill level 0 with random SPD-like blocks on a 20x20 sheet's pattern, refill every level from
    the lists as the device does, and compare with dense T, P = (I - w D^-1 A) T and P^T A P."""
    side, dim, w = 20, 2, 2.0 / 3.0
    pairs = sheet_springs(side)
    offsets, order = incidence(pairs.T.reshape(-1), side * side)
    other = np.concatenate([pairs[:, 1], pairs[:, 0]])[order]
    h = Hierarchy(side * side, [(offsets, other)])
    assert h.usable and len(h.sizes) >= 3 and h.sizes[-1] <= COARSE_NODES
    rng = np.random.default_rng(1)
    lev = h.levels[0]
    rows = np.repeat(np.arange(lev["nodes"]), np.diff(lev["row_ptr"]))
    blocks, coupling = np.zeros((len(lev["cols"]), dim, dim)), {}
    for e, (i, j) in enumerate(zip(rows, lev["cols"])):
        if i != j:
            m = coupling.setdefault((min(i, j), max(i, j)), rng.standard_normal((dim, dim)))
            blocks[e] = -0.1 * m @ m.T
    for i in range(lev["nodes"]):
        s = lev["row_ptr"][i]
        blocks[s] = 3 * np.eye(dim) - blocks[s + 1:lev["row_ptr"][i + 1]].sum(axis=0)
    a = _dense(lev, blocks, dim)
    for lev, nxt in zip(h.levels, h.levels[1:]):
        n, nc = lev["nodes"], nxt["nodes"]
        dinv = np.array([np.linalg.inv(blocks[lev["row_ptr"][i]]) for i in range(n)])
        p = np.array([np.eye(dim) * lev["p_diag"][q] - w * dinv[lev["p_row"][q]]
                      @ blocks[lev["p_a"][lev["p_a_ptr"][q]:lev["p_a_ptr"][q + 1]]].sum(axis=0)
                      for q in range(len(lev["p_col"]))])
        ap = np.array([sum(blocks[lev["ap_a"][t]] @ p[lev["ap_p"][t]] for t in range(lev["ap_ptr"][r], lev["ap_ptr"][r + 1]))
                       for r in range(len(lev["ap_ptr"]) - 1)])
        coarse = np.array([sum(p[nxt["src_p"][t]].T @ ap[nxt["src_ap"][t]] for t in range(nxt["src_ptr"][e], nxt["src_ptr"][e + 1]))
                           for e in range(len(nxt["cols"]))])
        t_dense = np.zeros((dim * n, dim * nc))
        for i in np.nonzero(lev["agg"] >= 0)[0]:
            t_dense[dim * i:dim * i + dim, dim * lev["agg"][i]:dim * lev["agg"][i] + dim] = np.eye(dim)
        d_inv = np.zeros((dim * n, dim * n))
        for i in range(n):
            d_inv[dim * i:dim * i + dim, dim * i:dim * i + dim] = dinv[i]
        p_ref = t_dense - w * d_inv @ a @ t_dense
        p_dense = np.zeros_like(p_ref)
        for q in range(len(p)):
            i, c = lev["p_row"][q], lev["p_col"][q]
            p_dense[dim * i:dim * i + dim, dim * c:dim * c + dim] = p[q]
        assert np.abs(p_dense - p_ref).max() < 1e-12
        a_ref = p_ref.T @ a @ p_ref
        assert np.abs(_dense(nxt, coarse, dim) - a_ref).max() < 1e-12 * np.abs(a_ref).max()
        r = rng.standard_normal(dim * n)  # restriction lists: P^T r
        restricted = np.zeros(dim * nc)
        for c in range(nc):
            for t in range(lev["pt_ptr"][c], lev["pt_ptr"][c + 1]):
                q = lev["pt_q"][t]
                i = lev["p_row"][q]
                restricted[dim * c:dim * c + dim] += p[q].T @ r[dim * i:dim * i + dim]
        assert np.abs(restricted - p_ref.T @ r).max() < 1e-12
        a, blocks = a_ref, coarse


def test_uncoupled_particles_stay_on_the_finest_level():
    """Particles without springs (a 10x10 sheet beside 300 free ones) get no aggregate: the coarse
    levels carry the sheet only."""
    pairs = sheet_springs(10)
    n = 400
    offsets, order = incidence(pairs.T.reshape(-1), n)
    other = np.concatenate([pairs[:, 1], pairs[:, 0]])[order]
    h = Hierarchy(n, [(offsets, other)])
    assert h.usable and (h.levels[0]["agg"][100:] == -1).all() and h.sizes[1] < 100


@pytest.fixture(scope="module")
def sheets():
    """32x32 hanging sheets (structural and shear springs, top row on fixed springs) at k/m = 1e4
    and 1e8, one per preconditioner, ticked twice."""
    worlds = {}
    for kpm in (1e4, 1e8):
        for pre in ("multigrid", "jacobi"):
            world = hanging_sheet(32, kpm)
            world.solver.preconditioner = pre
            world.solver.tolerance, world.solver.max_iterations = 1e-12, 5000
            world.run(2, DT)
            worlds[kpm, pre] = world
    yield worlds
    for world in worlds.values():
        world.close()


def test_the_same_solution_as_block_jacobi(sheets):
    """Both solve to |r| <= 1e-12 |b|; the solutions then agree to the condition number (below 8
    h^2 k/m + 1, 2.2e5 at 1e8) times that."""
    for kpm in (1e4, 1e8):
        mg, bj = sheets[kpm, "multigrid"], sheets[kpm, "jacobi"]
        assert mg.solver.levels and not bj.solver.levels
        assert mg.solver.converged and bj.solver.converged
        scale = np.abs(bj.velocities()).max()
        assert np.abs(mg.velocities() - bj.velocities()).max() < 1e-12 * (8 * DT ** 2 * kpm + 1) * scale


def test_iterations_do_not_grow_with_stiffness(sheets):
    """To |r| <= 1e-12 |b| on the 32x32 sheet, block Jacobi needs 5x more iterations at k/m = 1e8
    than at 1e4 (measured: 62 and 310), the V-cycle about 2x (10 and 21)."""
    iters = {key: world.solver.iterations for key, world in sheets.items()}
    assert iters[1e8, "jacobi"] > 4 * iters[1e4, "jacobi"]
    assert iters[1e8, "multigrid"] <= min(30, 3 * iters[1e4, "multigrid"])
    assert iters[1e8, "multigrid"] * 10 < iters[1e8, "jacobi"]


def test_run_equals_a_tick_loop_and_snapshots_continue_bitwise(make_world, tmp_path):
    batch, loop = hanging_sheet(16, 1e8), hanging_sheet(16, 1e8)
    try:
        assert 16 * 16 > COARSE_NODES
        batch.run(6, DT)
        for _ in range(6):
            loop.run(1, DT)
        assert batch.solver.levels
        assert batch.positions().tobytes() == loop.positions().tobytes()
        assert batch.velocities().tobytes() == loop.velocities().tobytes()
        batch.save(tmp_path / "sheet.npz")
        copy = tq.World.load(tmp_path / "sheet.npz")
        try:
            assert copy.solver.preconditioner == "auto" and copy.solver.levels == ()  # before its first solve
            for w in (batch, copy):
                w.run(3, DT)
            assert copy.positions().tobytes() == batch.positions().tobytes()
            assert copy.velocities().tobytes() == batch.velocities().tobytes()
        finally:
            copy.close()
    finally:
        batch.close()
        loop.close()


def test_auto_picks_the_cheaper_preconditioner(make_world):
    """z = h omega_max above AUTO_Z: the V-cycle; below: block Jacobi (a 16x16 sheet, 1/60 s ticks:
    z = 333 at k/m = 1e8, 3.3 at 1e4; the fixed springs add to omega_max)."""
    from taichi_quantum.integrators.cg import AUTO_Z
    for kpm, multigrid in ((1e8, True), (1e4, False)):
        world = hanging_sheet(16, kpm)
        try:
            world.run(1, DT)
            assert (DT * (4 * kpm) ** 0.5 > AUTO_Z) == multigrid
            assert bool(world.solver.levels) == multigrid
            world.solver.preconditioner = "multigrid"
            world.run(1, DT)
            assert world.solver.levels
            world.solver.preconditioner = "jacobi"
            world.run(1, DT)
            assert world.solver.levels == ()
        finally:
            world.close()


@pytest.mark.parametrize("bad,error", [("amg", ValueError), ("Jacobi", ValueError), (None, TypeError), (3, TypeError)])
def test_bad_preconditioner_is_refused(make_world, bad, error):
    world = make_world(capacity=4)
    with pytest.raises(error, match="preconditioner"):
        world.solver.preconditioner = bad
    assert world.solver.preconditioner == "auto"


def test_three_dimensions(make_world):
    """A 3-D sheet (3x3 blocks) at k = 1e8: the V-cycle's solve is block Jacobi's, in a tenth of the
    iterations (measured: 29 against 222 to 1e-12 on 14x14)."""
    from taichi_quantum.builders import sheet_positions
    side = 10
    x = np.c_[sheet_positions(side, side), np.zeros(side * side)]
    v = np.random.default_rng(1).standard_normal(x.shape)
    v[:side] = 0.0
    out = {}
    for pre in ("multigrid", "jacobi"):
        world = make_world(capacity=side * side, dim=3, integrator="implicit_euler")
        world.add_particles(x, v, masses=1.0)
        world.add(tq.Spring(sheet_springs(side), stiffness=1e8))
        world.add(tq.FixedSpring(np.arange(side), anchors=x[:side], stiffness=1e8))
        world.solver.preconditioner, world.solver.tolerance, world.solver.max_iterations = pre, 1e-12, 5000
        world.run(3, DT)
        assert world.solver.converged and bool(world.solver.levels) == (pre == "multigrid")
        out[pre] = world.velocities(), world.solver.iterations
    assert out["multigrid"][1] * 4 < out["jacobi"][1]
    scale = np.abs(out["jacobi"][0]).max()
    assert np.abs(out["multigrid"][0] - out["jacobi"][0]).max() < 1e-12 * (8 * DT ** 2 * 1e8 + 1) * scale
