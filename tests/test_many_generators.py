"""Any number of generators: a kernel takes the world's row and a few scalars, whatever the world
holds, so four instances of every registered generator (twenty generators) tick with every
integrator, and give the NumPy oracle's physics."""
import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum.integrators import cg, stages

from helpers import EXPLICIT, tick_with_reference

N = 64
INSTANCES = 4


def many_generators_world(dim: int, integrator: str, seed: int = 7) -> tq.World:
    """``N`` particles (the last fixed), ``INSTANCES`` of every registered generator, each on its
    own overlapping stretch of the particles (the springs' chains couple the whole network)."""
    rng = np.random.default_rng(seed)
    world = tq.World(capacity=N + 1, dim=dim, integrator=integrator, damping=0.8, gravity=rng.uniform(-2, 2, dim))
    x = rng.uniform(-1, 1, (N, dim))
    masses = rng.uniform(0.5, 2.0, N)
    masses[-1] = np.inf
    v = rng.uniform(-0.5, 0.5, (N, dim))
    v[-1] = 0.0
    ids = world.add_particles(x, v, masses=masses, charges=np.where(np.arange(N) % 2 == 0, 1.0, -1.0))
    span = N // 2
    for k in range(INSTANCES):
        part = ids[k * (N - span) // (INSTANCES - 1):][:span]
        for cls in tq.GENERATORS.values():
            world.add(cls.example(part, x[part]))
    assert len(world.generators) == INSTANCES * len(tq.GENERATORS)
    return world


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("integrator", EXPLICIT)
def test_twenty_generators_match_the_oracle(dim, integrator):
    with many_generators_world(dim, integrator) as world:
        tick_with_reference(world, 20)


def _implicit_run(dim: int, preconditioner: str) -> tuple:
    with many_generators_world(dim, "implicit_euler") as world:
        world.solver.preconditioner = preconditioner
        world.run(3, 1 / 60)
        solver = world.solver
        return world.positions(), world.velocities(), solver.converged, solver.levels, world.stages.serial


@pytest.mark.parametrize("dim", [2, 3])
def test_twenty_generators_implicit_serial_and_parallel(dim, monkeypatch):
    """implicit_euler with the multigrid V-cycle (a serial solve) and block Jacobi in a serial and in
    a parallel world: each converges, and the three solve the same system to its tolerance."""
    x_mg, v_mg, converged, levels, _ = _implicit_run(dim, "multigrid")
    assert converged and len(levels) >= 2, "the V-cycle ran"
    x_j, v_j, converged, levels, serial = _implicit_run(dim, "jacobi")
    assert converged and levels == () and serial
    monkeypatch.setattr(stages, "SERIAL_WORK", 0)
    monkeypatch.setattr(cg, "CG_SERIAL_MAX", 0)
    x_p, v_p, converged, _, serial = _implicit_run(dim, "jacobi")
    assert converged and not serial
    assert np.array_equal(x_p, x_j) and np.array_equal(v_p, v_j)  # the same arithmetic, other launches
    assert np.abs(x_mg - x_j).max() < 1e-6 and np.abs(v_mg - v_j).max() < 1e-4
