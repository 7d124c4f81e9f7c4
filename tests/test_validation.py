"""Bad input is refused on the Python side with a clear error, and leaves the world unchanged."""
import hashlib
import math

import numpy as np
import pytest

import taichi_quantum as tq


def _populated(world):
    world.add_particles(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), np.full((4, 2), 0.1),
                        masses=[1.0, 2.0, 3.0, 4.0], charges=[1.0, -1.0, 1.0, -1.0])
    world.add(tq.Spring(np.array([[0, 1]]), stiffness=5.0))
    world.tick(1e-3)
    return world


@pytest.fixture(scope="module")
def world():
    """One world for the whole module: every test checks that a rejected call left it unchanged,
    so sharing it is itself part of the test."""
    with tq.World(capacity=6, integrator="rk4") as world:
        yield _populated(world)


def _fingerprint(world):
    data = [world.positions(), world.velocities(), world.masses(), world.charges(), world.gravity]
    meta = (world.count, world.time, world.tick_time, world.ticks, world.integrator, world.damping,
            world.gravity_enabled, world.delta, len(world.generators))
    return hashlib.sha256(b"".join(a.tobytes() for a in data) + repr(meta).encode()).hexdigest()


BAD_PARTICLES = [
    (dict(positions=np.zeros((1, 2)), masses=0.0), ValueError, "masses"),
    (dict(positions=np.zeros((1, 2)), masses=-1.0), ValueError, "masses"),
    (dict(positions=np.zeros((1, 2)), masses=math.nan), ValueError, "masses"),
    (dict(positions=np.zeros((2, 2)), masses=[1.0, 2.0, 3.0]), ValueError, "masses"),
    (dict(positions=np.array([[math.nan, 0.0]])), ValueError, "positions"),
    (dict(positions=np.array([[math.inf, 0.0]])), ValueError, "positions"),
    (dict(positions=np.zeros((1, 2)), velocities=np.array([[0.0, math.inf]])), ValueError, "velocities"),
    (dict(positions=np.zeros((1, 3))), ValueError, "positions"),
    (dict(positions=np.zeros(2)), ValueError, "positions"),
    (dict(positions=np.zeros((1, 2)), velocities=np.zeros((2, 2))), ValueError, "velocities"),
    (dict(positions=np.zeros((3, 2))), ValueError, "capacity"),
    (dict(positions=[["a", "b"]]), TypeError, "positions"),
    (dict(positions=[["0", "1"]]), TypeError, "positions"),  # NumPy would read the text as numbers
    (dict(positions=np.zeros((1, 2)), masses="1"), TypeError, "masses"),
    (dict(positions=np.zeros((1, 2)), masses=True), TypeError, "masses"),
    (dict(positions=np.zeros((1, 2)), masses=None), TypeError, "masses"),  # crashed after the check
    (dict(positions=np.zeros((1, 2)), charges=None), TypeError, "charges"),
    (dict(positions=np.zeros((1, 2)), charges=math.nan), ValueError, "charges"),
    (dict(positions=np.zeros((1, 2)), velocities=np.ones((1, 2)), masses=math.inf), ValueError, "fixed"),
]


@pytest.mark.parametrize("kwargs, error, word", BAD_PARTICLES)
def test_bad_particles_are_refused(world, kwargs, error, word):
    before = _fingerprint(world)
    with pytest.raises(error, match=word):
        world.add_particles(**kwargs)
    assert _fingerprint(world) == before


BAD_GENERATORS = [
    (lambda: tq.Drag([9], k1=0.1), ValueError, "unknown particle id 9"),
    (lambda: tq.Drag([-1], k1=0.1), ValueError, "unknown particle id -1"),
    (lambda: tq.Drag([0, 0], k1=0.1), ValueError, "repeat"),
    (lambda: tq.Drag([0.5], k1=0.1), TypeError, "integers"),
    (lambda: tq.Drag([0], k1=-0.1), ValueError, "k1"),
    (lambda: tq.Drag([0], k2=math.nan), ValueError, "k2"),
    (lambda: tq.Drag([0, 1], k1=[0.1, 0.2, 0.3]), ValueError, "k1"),
    (lambda: tq.Spring(np.array([[0, 0]])), ValueError, "itself"),
    (lambda: tq.Spring(np.array([[0, 7]])), ValueError, "unknown particle id 7"),
    (lambda: tq.Spring(np.array([0, 1])), ValueError, "pairs"),
    (lambda: tq.Spring(np.array([[0, 1]]), stiffness=-1.0), ValueError, "stiffness"),
    (lambda: tq.Spring(np.array([[0, 1]]), rest_length=-0.5), ValueError, "rest_length"),
    (lambda: tq.FixedSpring([0], anchors=np.zeros((1, 3))), ValueError, "anchors"),
    (lambda: tq.FixedSpring([0], anchors=np.zeros((2, 2))), ValueError, "anchors"),
    (lambda: tq.FixedSpring([0], anchors=np.zeros((1, 2)), rest_length=-1.0), ValueError, "rest_length"),
    (lambda: tq.Magnetism([0, 1], eps=-1e-3), ValueError, "eps"),
    (lambda: tq.Magnetism([0, 1], k=math.inf), ValueError, "k"),
    (lambda: tq.FixedMagnetism([0], position=(0.0, 0.0, 0.0)), ValueError, "position"),
    (lambda: tq.FixedMagnetism([0], position=(0.0, 0.0), charge="big"), TypeError, "charge"),
]


@pytest.mark.parametrize("make, error, word", BAD_GENERATORS)
def test_bad_generators_are_refused(world, make, error, word):
    before = _fingerprint(world)
    with pytest.raises(error, match=word):
        world.add(make())
    assert _fingerprint(world) == before


def test_a_generator_joins_one_world_only(make_world):
    world = _populated(make_world(capacity=6))
    drag = world.add(tq.Drag([0], k1=0.1))
    with pytest.raises(ValueError, match="already"):
        world.add(drag)
    with pytest.raises(TypeError, match="force generator"):
        world.add("drag")


BAD_SETTINGS = [
    ("integrator", "rk5", ValueError, "euler, semi_implicit_euler, midpoint, verlet, leapfrog, rk4"),
    ("integrator", 4, TypeError, "integrator"),
    ("damping", 1.5, ValueError, r"damping must be in \[0.0, 1.0\]"),
    ("damping", -0.1, ValueError, "damping"),
    ("damping", math.nan, ValueError, "damping"),
    ("gravity", (0.0, 1.0, 2.0), ValueError, "gravity"),
    ("gravity", (0.0, math.inf), ValueError, "gravity"),
    ("gravity_enabled", "yes", TypeError, "gravity_enabled"),
    ("delta", 0.0, ValueError, "delta"),
    ("delta", -1 / 60, ValueError, "delta"),
]


@pytest.mark.parametrize("name, value, error, word", BAD_SETTINGS)
def test_bad_settings_are_refused(world, name, value, error, word):
    before = _fingerprint(world)
    with pytest.raises(error, match=word):
        setattr(world, name, value)
    assert _fingerprint(world) == before


@pytest.mark.parametrize("value", [0.0, -1e-3, math.nan, math.inf, "0.1", None])
def test_bad_steps_are_refused(world, value):
    before = _fingerprint(world)
    for call in (world.tick, world.simulate):
        with pytest.raises((ValueError, TypeError), match="dt"):
            call(value)
    assert _fingerprint(world) == before


@pytest.mark.parametrize("kwargs, error, word", [
    (dict(capacity=0), ValueError, "capacity"),
    (dict(capacity=2.5), TypeError, "capacity"),
    (dict(dim=4), ValueError, "dim"),
    (dict(integrator="Euler"), ValueError, "unknown integrator"),
    (dict(damping=2.0), ValueError, "damping"),
    (dict(delta=-1.0), ValueError, "delta"),
    (dict(gravity=(1.0,)), ValueError, "gravity"),
    (dict(max_ticks_per_frame=0), ValueError, "max_ticks_per_frame"),
])
def test_bad_world_arguments_are_refused(kwargs, error, word):
    with pytest.raises(error, match=word):
        tq.World(**kwargs)


def test_bad_respawn_and_parameter_updates_are_refused(world):
    spring = world.generators[0]
    before = _fingerprint(world)
    with pytest.raises(ValueError, match="unknown particle id 4"):
        world.respawn([4], np.zeros((1, 2)))
    with pytest.raises(ValueError, match="positions"):
        world.respawn([0, 1], np.zeros((1, 2)))
    with pytest.raises(ValueError, match="stiffness"):
        spring.stiffness = -3.0
    with pytest.raises(ValueError, match="rest_length"):
        spring.rest_length = [math.nan]
    assert _fingerprint(world) == before
    np.testing.assert_array_equal(spring.stiffness, [5.0])


@pytest.mark.parametrize("kwargs, error", [
    (dict(arch="tpu"), ValueError), (dict(precision="f16"), ValueError),
    (dict(threads=0), ValueError), (dict(threads=1.5), TypeError),
])
def test_bad_init_arguments_are_refused(kwargs, error):
    with pytest.raises(error, match=next(iter(kwargs))):
        tq.init(**kwargs)
