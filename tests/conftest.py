"""Test set-up: Taichi is initialised once per session on the CPU in float64 (tests that need
another configuration re-initialise through the ``runtime`` fixture and restore it). Two options
change the conditions of the window tests (tests/windows.py's windows), so that their independence
of the machine's speed can be seen on one machine (docs/test_timing.md): ``--window-particles`` and
``--window-delta``. The scenes' off-screen runs (tests/offscreen.py) are made and closed here too."""
import numpy as np
import pytest

import taichi_quantum as tq
from offscreen import Run
from scenes import render
from windows import Display, xvfb


def pytest_addoption(parser):
    group = parser.getgroup("windows", "conditions of the window tests (docs/test_timing.md)")
    group.addoption("--window-particles", type=int, default=None, metavar="N",
                    help="windows whose particle count is not what the test is about run at N particles "
                         "(40: frames far faster than the ticks)")
    group.addoption("--window-delta", type=float, default=None, metavar="SECONDS",
                    help="windows that keep their scene's tick length run with --delta SECONDS instead")


def pytest_configure(config):
    particles, delta = config.getoption("--window-particles"), config.getoption("--window-delta")
    if particles is not None and particles < 1:
        raise pytest.UsageError(f"--window-particles must be a whole number >= 1, not {particles}")
    if delta is not None and not 0 < delta <= 0.1:
        raise pytest.UsageError(f"--window-delta must be in (0, 0.1] s (the scenes' range), not {delta}")


@pytest.fixture(scope="session")
def window_conditions(pytestconfig) -> dict:
    """The window tests' conditions: ``particles`` and ``delta`` (None: the test's own)."""
    return {"particles": pytestconfig.getoption("--window-particles"),
            "delta": pytestconfig.getoption("--window-delta")}


@pytest.fixture(scope="module")
def display(window_conditions) -> Display:
    """A private Xvfb display for the test module, with the window tests' conditions."""
    with xvfb() as name:
        yield Display(name, **window_conditions)


@pytest.fixture(scope="session")
def ggui_available() -> bool:
    """Whether GGUI starts here (probed once, inside the session's Taichi runtime)."""
    try:
        render.GGUIRenderer("probe", (64, 64), offscreen=True).close()
        return True
    except Exception:  # no Vulkan: GGUI cannot start
        return False


@pytest.fixture
def offscreen(tmp_path):
    """Factory for off-screen scene runs (tests/offscreen.py's ``Run``, by default into
    ``tmp_path``), closed after the test."""
    runs = []

    def factory(scene_cls, *argv, out=None, **kw):
        run = Run(scene_cls, out or tmp_path, *argv, **kw)
        runs.append(run)
        return run

    yield factory
    for run in runs:
        run.close()


@pytest.fixture(scope="session", autouse=True)
def _taichi():
    tq.init(arch="cpu", precision="f64")
    yield


@pytest.fixture
def make_world():
    """Factory for worlds that are closed (fields freed) after the test."""
    worlds = []

    def factory(**kwargs):
        world = tq.World(**kwargs)
        worlds.append(world)
        return world

    yield factory
    for world in worlds:
        world.close()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
