"""Test set-up: Taichi is initialised once per session on the CPU in float64 (tests that need
another configuration re-initialise through the ``runtime`` fixture and restore it)."""
import numpy as np
import pytest

import taichi_quantum as tq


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
