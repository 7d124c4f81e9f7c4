"""Bitwise determinism: two runs, two frame rates, one or two CPU threads."""
import hashlib
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum.builders import sheet_positions, sheet_springs

from helpers import EXPLICIT

ROOT = Path(__file__).resolve().parents[1]


def _grid_world(make_world, integrator, delta=1 / 240):
    """A 12x12 spring grid with charges and drag: every generator, coupled forces, 144 particles."""
    side = 12
    world = make_world(capacity=side * side, integrator=integrator, delta=delta, damping=0.8)
    x = sheet_positions(side, side, spacing=0.1, down=False)
    rng = np.random.default_rng(7)
    ids = world.add_particles(x + rng.uniform(-0.02, 0.02, x.shape), charges=rng.choice([-1.0, 1.0], len(x)))
    top = ids[-side:]  # the last row
    world.add(tq.Spring(sheet_springs(side, shear=False), stiffness=300.0, rest_length=0.1))
    world.add(tq.FixedSpring(top, anchors=x[top], stiffness=500.0))
    world.add(tq.Magnetism(ids, k=1e-4, eps=1e-3))
    world.add(tq.Drag(ids, k1=0.01, k2=0.001))
    return world


def _digest(world) -> str:
    return hashlib.sha256(world.positions().tobytes() + world.velocities().tobytes()).hexdigest()


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_two_runs_are_identical(make_world, integrator):
    digests = []
    for _ in range(2):
        world = _grid_world(make_world, integrator)
        assert not world.stages.serial  # parallel loops: the thread-count test below means something
        for _ in range(30):
            world.simulate(1 / 60)
        digests.append(_digest(world))
    assert digests[0] == digests[1]


def test_frame_rate_independence(make_world):
    """The same total time in frames of 1/60 s, 1/144 s or random lengths gives the same bits."""
    digests, ticks = [], []
    rng = np.random.default_rng(3)
    random_frames = rng.uniform(0.002, 0.03, 40)
    random_frames *= 0.5 / random_frames.sum()
    for frames in ([1 / 60] * 30, [1 / 144] * 72, list(random_frames)):
        world = _grid_world(make_world, "rk4")
        world.max_ticks_per_frame = 64
        for frame in frames:
            world.simulate(frame)
        digests.append(_digest(world))
        ticks.append(world.ticks)
    assert ticks == [120, 120, 120]
    assert len(set(digests)) == 1


SCRIPT = textwrap.dedent("""
    import hashlib, sys
    sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
    import taichi_quantum as tq
    from test_determinism import _grid_world
    tq.init(arch="cpu", precision="f64", threads=int(sys.argv[1]))
    worlds = []
    world = _grid_world(lambda **kw: tq.World(**kw), sys.argv[2])
    for _ in range(20):
        world.simulate(1 / 60)
    print(hashlib.sha256(world.positions().tobytes() + world.velocities().tobytes()).hexdigest())
""")


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_thread_count_does_not_change_bits(integrator):
    script = SCRIPT.format(root=str(ROOT), tests=str(ROOT / "tests"))
    out = [subprocess.run([sys.executable, "-c", script, str(threads), integrator], capture_output=True,
                          text=True, timeout=300, check=True).stdout.split()[-1] for threads in (1, 2)]
    assert out[0] == out[1]
    assert len(out[0]) == 64
