"""A user's own force generator, written in the user's own file outside the package (the course's
exercise, and docs/generators.md's tutorial): ``Wind(ids, velocity, k)`` with ``F = -k (v - w)``.
It ticks with every explicit integrator in 2-D and 3-D against its exact solution, is compiled once
per structure, joins implicit_euler when it declares its role and is refused before any kernel
runs when it does not, and survives a snapshot once registered (an unregistered one is refused)."""
import importlib.util
import math
import sys
import textwrap

import numpy as np
import pytest

import taichi_quantum as tq

from helpers import EXPLICIT

WIND = textwrap.dedent('''
    """A user's generator, outside taichi_quantum: linear drag relative to a wind."""
    import numpy as np
    import taichi as ti

    import taichi_quantum as tq
    from taichi_quantum.forces import per_item, same_shape


    class Wind(tq.ForceGenerator):
        """F = -k (v - w) on each particle of ids: w the wind's velocity (m/s), k (N s/m) >= 0."""

        velocity_dependent = True
        implicit_role = "explicit"
        snapshot_fields = (("ids", "ids"), ("velocity", "array"), ("k", "array"))
        POOLS = {"particles": (tq.Array("k"),), "instance": (tq.Array("wind", "vector"),)}

        k = tq.Parameter(per_item(), doc="Coefficients (N s/m), one per id.", array="k")
        velocity = tq.Parameter(same_shape, doc="The wind's velocity (dim,), m/s.", array="wind")

        def __init__(self, ids, velocity, k=1.0):
            super().__init__()
            self._ids = np.asarray(ids, dtype=np.int64)
            self._velocity = np.asarray(velocity, dtype=np.float64)
            self.k = k

        def lengths(self, slots):
            return {"particles": slots, "instance": 1}

        def max_damping_rate(self, inv_mass):
            return float((self._k * inv_mass[self._ids]).max())

        @ti.func
        def force(self, d: ti.template(), i, xi, vi, s):
            p = ti.static(self.view(d))
            return -p.k[self.row(d, i)] * (vi - p.wind[self.one(d)])


    class Gust(Wind):
        """The same force with no implicit role declared."""

        implicit_role = None
''')


@pytest.fixture(scope="module")
def wind_module(tmp_path_factory):
    path = tmp_path_factory.mktemp("user") / "my_wind.py"
    path.write_text(WIND)
    spec = importlib.util.spec_from_file_location("my_wind", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["my_wind"] = module
    spec.loader.exec_module(module)
    yield module
    del sys.modules["my_wind"]


K, M = 0.5, 2.0  # the wind's coefficient (N s/m) and the particles' mass (kg)


def _world(module, dim, integrator, cls="Wind"):
    world = tq.World(capacity=4, dim=dim, integrator=integrator, gravity_enabled=False)
    ids = world.add_particles(np.zeros((3, dim)), masses=M)
    wind = np.arange(1, dim + 1, dtype=float)
    world.add(getattr(module, cls)(ids, wind, k=K))
    return world, wind


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("integrator", EXPLICIT)
def test_a_users_generator_gives_its_exact_solution(wind_module, dim, integrator):
    """From rest, v(t) = w (1 - exp(-k t / m)): every explicit integrator converges to it."""
    world, wind = _world(wind_module, dim, integrator)
    with world:
        world.run(200, 1e-2)
        exact = wind * (1 - math.exp(-K / M * 2.0))
        order = tq.integrators.REGISTRY[integrator].order
        assert np.allclose(world.velocities(), exact, atol=2.0 * 1e-2 ** order)


def test_a_subclass_needs_no_decorator(wind_module):
    """ForceGenerator makes every subclass ``ti.data_oriented``: a property a subclass overrides is
    its own, even under a base that its author decorated (Taichi's wrapper on that base alone reads
    a property through the base's ``__dict__``, so the subclass's would read the base's)."""
    import taichi as ti

    @ti.data_oriented
    class Labelled(wind_module.Wind):
        @property
        def label(self):
            return "base"

    class Child(Labelled):
        @property
        def label(self):
            return "child"

    assert Child([0], np.zeros(2)).label == "child" and Labelled([0], np.zeros(2)).label == "base"


def test_it_compiles_once_per_structure(wind_module):
    """A second world of the same structure reuses the first one's kernels."""
    first, _ = _world(wind_module, 2, "rk4")
    with first:
        first.run(2, 1e-2)
        second, _ = _world(wind_module, 2, "rk4")
        with second:
            second.run(2, 1e-2)
            assert second.stages.code is first.stages.code
            assert np.array_equal(second.positions(), first.positions())


def test_it_joins_implicit_euler_when_it_declares_its_role(wind_module):
    world, wind = _world(wind_module, 2, "implicit_euler")
    with world:
        world.run(100, 1e-2)  # taken explicitly in the implicit step: first order in the tick
        assert np.allclose(world.velocities(), wind * (1 - math.exp(-K / M * 1.0)), atol=2e-3)


def test_an_undeclared_role_is_refused_before_any_kernel(wind_module):
    world, _ = _world(wind_module, 2, "rk4", cls="Gust")
    with world:
        x = world.positions()
        with pytest.raises(ValueError, match="implicit_euler cannot run Gust"):
            world.integrator = "implicit_euler"
        assert world.integrator == "rk4" and world.ticks == 0 and np.array_equal(world.positions(), x)
    with tq.World(capacity=2, integrator="implicit_euler") as world:
        ids = world.add_particles(np.zeros((1, 2)))
        with pytest.raises(ValueError, match="declares no implicit_role"):
            world.add(wind_module.Gust(ids, [1.0, 0.0]))
        assert world.generators == ()


def test_a_claimed_jacobian_without_its_functions_is_refused_at_definition():
    with pytest.raises(TypeError, match="does not define prepare_jacobian, jacobian_apply, jacobian_diagonal"):
        type("Stiff", (tq.ForceGenerator,), {"implicit_role": "jacobian"})


def test_snapshots_need_the_class_registered(wind_module, tmp_path):
    world, _ = _world(wind_module, 2, "verlet")
    with world:
        world.run(5, 1e-2)
        with pytest.raises(TypeError, match="of type Wind"):
            world.save(tmp_path / "unregistered.npz")
        assert not (tmp_path / "unregistered.npz").exists()
        tq.GENERATORS["Wind"] = wind_module.Wind
        try:
            world.save(tmp_path / "wind.npz")
            with tq.World.load(tmp_path / "wind.npz") as copy:
                world.run(5, 1e-2)
                copy.run(5, 1e-2)
                assert np.array_equal(copy.positions(), world.positions())
                assert np.array_equal(copy.velocities(), world.velocities())
        finally:
            del tq.GENERATORS["Wind"]
