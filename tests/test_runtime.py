"""tq.init: the backend a world reports is the one Taichi really started."""
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import taichi as ti

import taichi_quantum as tq
from taichi_quantum.runtime import RUNTIME, started_arch

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def restore_runtime():
    """Re-initialise the session's runtime (CPU, f64; see conftest) after the test."""
    yield
    tq.init(arch="cpu", precision="f64")


def test_cpu_reports_cpu(restore_runtime):
    tq.init(arch="cpu", precision="f64")
    assert RUNTIME.arch == "cpu" == started_arch()


@pytest.mark.skipif(ti.lang.misc.is_arch_supported(ti.cuda), reason="this machine has CUDA")
def test_cuda_without_cuda_refuses(restore_runtime):
    """No silent fall-back: tq.init(arch="cuda") on a machine without CUDA raises and says what
    Taichi started instead, and no world can be made until init is called again."""
    with pytest.raises(RuntimeError, match=r"arch='cuda'.*fell back to cpu"):
        tq.init(arch="cuda", precision="f32")
    assert not RUNTIME.initialised
    with pytest.raises(RuntimeError, match="not initialised"):
        tq.World(capacity=1)
    tq.init(arch="cpu", precision="f64")
    with tq.World(capacity=1) as world:
        world.add_particles([[0.0, 0.0]])
        world.tick(1e-3)


REINIT = textwrap.dedent("""
    import gc
    import numpy as np
    import taichi as ti
    import taichi_quantum as tq
    from taichi_quantum import runtime
    from taichi_quantum.builders import every_generator_world

    N = 1000
    tq.init(arch="cpu", precision="f32")
    held = [runtime.ndarray(ti.f32, 4) for _ in range(N)]  # still referenced at the re-init
    old_world = every_generator_world(24, integrator="implicit_euler")
    old_world.run(2, 1 / 240)
    cycle = [[runtime.ndarray(ti.f32, 4) for _ in range(N)]]
    cycle.append(cycle)  # garbage only the cyclic collector frees
    del cycle
    gc.disable()
    tq.init(arch="cpu", precision="f64")
    new = [runtime.ndarray(ti.f64, 4) for _ in range(2 * N)]
    for i, arr in enumerate(new):
        arr.from_numpy(np.full(4, float(i)))
    world = every_generator_world(24, integrator="rk4")
    del held, old_world
    gc.enable()
    gc.collect()
    broken = sum(1 for i, arr in enumerate(new)
                 if tuple(arr.arr.shape) != (4,) or not np.all(arr.to_numpy() == i))
    world.run(10, 1 / 240)
    print(broken, bool(np.all(np.isfinite(world.positions()))))
""")


def test_arrays_of_an_earlier_runtime_never_free_the_new_ones():
    """A Taichi ndarray's ``__del__`` frees through whichever runtime is current: wrappers of the
    f32 runtime dying after the re-init to f64 freed new arrays at the same addresses (a few in a
    thousand, at random: "argument not found" in the fingerprint). ``init`` collects the old
    runtime's garbage first and keeps what is still referenced, so no new array breaks."""
    proc = subprocess.run([sys.executable, "-c", REINIT], capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split()[-2:] == ["0", "True"], proc.stdout
