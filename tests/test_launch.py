"""Prepared launches (taichi_quantum.launch): the same bits as Taichi's own launch, for every
integrator in a serial and in a parallel world, and Taichi's per-launch argument handling really
skipped after the first launch."""
import contextlib

import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum import builders, launch
from taichi_quantum.integrators import REGISTRY


def _state_after(world, ticks: int) -> bytes:
    world.run(ticks)
    return world.positions().tobytes() + world.velocities().tobytes()


@contextlib.contextmanager
def taichis_launch():
    """Inside: every kernel launches through Taichi's own ``Kernel.__call__``."""
    launch.ENABLED = False
    try:
        yield
    finally:
        launch.ENABLED = True


def _parallel_world(integrator: str) -> tq.World:
    """A world over the serial bound (stages.SERIAL_WORK): its ticks are parallel launches, with a
    spring chain so that the coupled stages run too."""
    n = 9000
    rng = np.random.default_rng(5)
    x = rng.uniform(-1.0, 1.0, (n, 2))
    world = tq.World(capacity=n, integrator=integrator, gravity=builders.GRAVITY, damping=0.9)
    ids = world.add_particles(x, masses=1.0)
    world.add(tq.Drag(ids, k1=0.1, k2=0.01))
    world.add(tq.Spring(np.stack([ids[:-1], ids[1:]], axis=1), stiffness=50.0, rest_length=0.01))
    return world


@pytest.mark.parametrize("integrator", sorted(REGISTRY))
def test_prepared_launches_give_taichis_bits_in_a_serial_world(integrator):
    assert launch.ENABLED
    prepared = _state_after(builders.every_generator_world(integrator=integrator), 12)
    with taichis_launch():
        plain = _state_after(builders.every_generator_world(integrator=integrator), 12)
    assert prepared == plain


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4", "implicit_euler"])
def test_prepared_launches_give_taichis_bits_in_a_parallel_world(integrator):
    first = _parallel_world(integrator)
    assert not first.stages.serial
    prepared = _state_after(first, 4)
    with taichis_launch():
        plain = _state_after(_parallel_world(integrator), 4)
    assert prepared == plain


def test_after_the_first_launch_taichis_argument_handling_runs_once_per_new_pack(monkeypatch):
    world = builders.every_generator_world(integrator="rk4")
    world.run(1)  # Taichi's launch, if this structure's tick has not run yet in this process
    world.run(1)  # a prepared launch with this new pack
    kernel = world._integrator.tick_kernels(world.stages.code).run_serial
    assert isinstance(kernel, launch.PreparedKernel) and kernel._plan is not None
    calls = []
    lookup = kernel._primal.mapper.lookup
    monkeypatch.setattr(kernel._primal.mapper, "lookup", lambda args: calls.append(1) or lookup(args))
    for _ in range(5):
        world.tick(1 / 240)
    assert calls == []  # the same pack: no type checks, no Taichi launch
    assert kernel._ctx is not None  # on the CPU the launch context is kept: only the scalars are set
    other = builders.every_generator_world(integrator="rk4")
    other.run(2)
    assert calls == [1]  # a new pack: checked once


def test_two_worlds_of_one_structure_ticked_in_turn_give_their_own_bits():
    """The kept arrays and launch context follow the pack: two worlds sharing one compiled tick,
    ticked alternately, end as each ticked alone."""
    def world(seed):
        return builders.every_generator_world(integrator="rk4", seed=seed)

    alone = [_state_after(world(seed), 6) for seed in (1, 2)]
    a, b = world(1), world(2)
    for _ in range(6):
        a.tick(1 / 240)
        b.tick(1 / 240)
    assert [a.positions().tobytes() + a.velocities().tobytes(),
            b.positions().tobytes() + b.velocities().tobytes()] == alone


def test_the_returned_number_is_taichis():
    world = builders.every_generator_world(integrator="euler")
    world.run(2)
    stages = world.stages
    assert stages.first_non_finite(world.count) == world.count  # all finite: none found
    x = stages.state.x.to_numpy()
    x[0, 7, 1] = np.nan
    stages.state.x.from_numpy(x)
    assert stages.first_non_finite(world.count) == 7



def _fused_world(integrator: str) -> tq.World:
    """A parallel world of per-particle forces only (drag, gravity): its tick is one fused loop,
    compiled without Taichi's CPU loop pass (``prepared(..., loop_pass=False)``)."""
    n = 20000
    rng = np.random.default_rng(6)
    world = tq.World(capacity=n, integrator=integrator, gravity=builders.GRAVITY, damping=0.9)
    ids = world.add_particles(rng.uniform(-1.0, 1.0, (n, 2)), rng.uniform(-1.0, 1.0, (n, 2)), masses=1.0)
    world.add(tq.Drag(ids, k1=0.1, k2=0.01))
    return world


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4", "forest_ruth"])
def test_a_fused_tick_without_the_loop_pass_gives_the_same_bits(integrator, monkeypatch):
    """Each build in its own runtime, so that each compiles; the fused tick compiles with the pass
    off, and the runtime's own compile options are back afterwards."""
    from taichi.lang import impl

    tq.init(arch="cpu", precision="f64")
    cfg = impl.get_runtime().prog.config()
    seen = []
    options = launch._compile_options

    @contextlib.contextmanager
    def recording(loop_pass):
        with options(loop_pass):
            seen.append((loop_pass, cfg.make_cpu_multithreading_loop, cfg.default_cpu_block_dim))
            yield

    monkeypatch.setattr(launch, "_compile_options", recording)
    world = _fused_world(integrator)
    assert world.stages.code.fused and not world.stages.serial
    without = _state_after(world, 6)
    assert seen == [(False, False, launch.NO_PASS_BLOCK)]  # only the fused tick set its options
    assert cfg.make_cpu_multithreading_loop and cfg.default_cpu_block_dim != launch.NO_PASS_BLOCK
    launch.NO_PASS_ENABLED = False
    try:
        tq.init(arch="cpu", precision="f64")
        with_pass = _state_after(_fused_world(integrator), 6)
    finally:
        launch.NO_PASS_ENABLED = True
        tq.init(arch="cpu", precision="f64")
    assert without == with_pass
