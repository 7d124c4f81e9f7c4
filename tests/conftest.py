"""Test set-up: Taichi is initialised once per session on the CPU in float64 (tests that need
another configuration re-initialise through the ``runtime`` fixture and restore it)."""
import numpy as np
import pytest

import taichi_quantum as tq

#: The files whose tests take longest on the 2-core VM (docs/test_timing.md), longest first. They
#: are collected first so that under ``make test`` (two pytest-xdist workers, a file each at a
#: time, in collection order: ``--no-loadscope-reorder``) none of them starts last and becomes the
#: tail of the run (test_vulkan.py alone is over five minutes of it).
LONGEST_FIRST = ("test_vulkan.py", "test_tree.py", "test_scenes.py", "test_determinism.py", "test_implicit.py",
                 "test_run.py", "test_gui.py", "test_report.py", "test_multigrid.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file keeps its order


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
