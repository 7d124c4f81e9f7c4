"""The world clock (fixed delta, interpolation, all-frame mode, tick cap), integrator switching,
respawn, run-time parameters without recompiling, and the lifetime of a world."""
import math
import subprocess
import sys

import numpy as np
import pytest

import taichi_quantum as tq

from helpers import oscillator


def test_simulate_runs_whole_ticks_and_interpolates(make_world):
    world = make_world(capacity=1, integrator="semi_implicit_euler", gravity_enabled=False, delta=1 / 240)
    world.add_particles(np.zeros((1, 2)), np.array([[1.0, 2.0]]))
    assert world.simulate(1 / 100) == 2  # 0.01 s holds two ticks of 1/240 s
    assert world.tick_time == pytest.approx(2 / 240)
    assert world.time == pytest.approx(0.01)
    remaining = 0.01 - 2 / 240
    np.testing.assert_allclose(world.positions()[0], np.array([1.0, 2.0]) * 2 / 240)
    np.testing.assert_allclose(world.render_positions()[0], np.array([1.0, 2.0]) * 0.01, rtol=1e-6)
    assert world.simulate(1 / 100) == 2  # 0.02 s: four ticks in all (and 1/300 s left over)
    assert world.ticks == 4


def test_all_frame_mode_runs_one_tick_per_frame(make_world):
    world = make_world(capacity=1, integrator="euler", gravity_enabled=False, delta=None)
    world.add_particles(np.zeros((1, 2)), np.array([[1.0, 0.0]]))
    assert world.simulate(0.05) == 1
    assert world.tick_time == world.time == pytest.approx(0.05)
    np.testing.assert_array_equal(world.render_positions(), world.positions().astype(np.float32))


def test_tick_cap_drops_time_and_reports_it(make_world):
    world = make_world(capacity=1, integrator="euler", delta=0.01, max_ticks_per_frame=8)
    world.add_particles(np.zeros((1, 2)))
    assert world.simulate(0.5) == 8
    assert world.dropped_time == pytest.approx(0.42)
    assert world.time - world.tick_time < 0.01
    assert world.simulate(0.02) == 2  # the next frame is not held back by the dropped time


def test_simulated_time_matches_the_frames(make_world):
    world = make_world(capacity=1, integrator="rk4", delta=1 / 240)
    world.add_particles(np.zeros((1, 2)))
    ticks = sum(world.simulate(1 / 60) for _ in range(600))
    assert ticks == 2400
    assert world.tick_time == pytest.approx(10.0, abs=1e-12)


@pytest.mark.parametrize("first", ["verlet", "rk4", "midpoint"])
def test_switching_to_and_from_leapfrog_keeps_velocities_synchronised(make_world, first):
    """Leapfrog's staggered velocity is set up on the switch and removed again: the run follows
    the oscillator's exact solution across the switches (second-order error only)."""
    w = 3.0
    world, _ = oscillator(make_world, first, k=w * w)
    dt = 1e-3
    for name in (first, "leapfrog", first, "leapfrog"):
        world.integrator = name
        for _ in range(250):
            world.tick(dt)
        t = world.tick_time
        np.testing.assert_allclose(world.positions()[0, 0], math.cos(w * t), atol=1e-5)
        np.testing.assert_allclose(world.velocities()[0, 0], -w * math.sin(w * t), atol=1e-5)


def test_leapfrog_and_verlet_trajectories_coincide(make_world, rng):
    """Synchronised leapfrog is velocity Verlet in another form: the same positions up to rounding."""
    worlds = []
    for name in ("verlet", "leapfrog"):
        world, _ = oscillator(make_world, name, k=5.0, x0=(0.4, 0.1), v0=(0.3, -0.2))
        for _ in range(500):
            world.tick(0.01)
        worlds.append(world)
    np.testing.assert_allclose(worlds[0].positions(), worlds[1].positions(), atol=1e-12)
    np.testing.assert_allclose(worlds[0].velocities(), worlds[1].velocities(), atol=1e-12)


def test_leapfrog_handles_a_change_of_step(make_world):
    w = 2.0
    world, _ = oscillator(make_world, "leapfrog", k=w * w)
    for dt in [1e-3] * 300 + [4e-4] * 500 + [2e-3] * 200:
        world.tick(dt)
    t = world.tick_time
    np.testing.assert_allclose(world.positions()[0, 0], math.cos(w * t), atol=1e-5)
    np.testing.assert_allclose(world.velocities()[0, 0], -w * math.sin(w * t), atol=1e-5)


def _compiled(kernel) -> int:
    return len(kernel._primal.compiled_kernels)


def test_run_time_parameters_do_not_recompile(make_world):
    world = make_world(capacity=4, integrator="rk4")
    ids = world.add_particles(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), charges=[1, -1, 1, -1])
    spring = world.add(tq.Spring(np.array([[0, 1], [2, 3]]), stiffness=10.0))
    anchor = world.add(tq.FixedSpring([0], anchors=[[0.0, 0.0]], stiffness=5.0))
    magnets = world.add(tq.Magnetism(ids, k=0.1, eps=1e-3))
    pointer = world.add(tq.FixedMagnetism(ids, position=(0.5, 0.5), charge=1.0))
    drag = world.add(tq.Drag(ids, k1=0.1, k2=0.0))
    world.tick(1e-3)
    stages = world.stages
    tick_kernel = type(world._control.scheme).tick_kernels(stages.code).run_serial
    before = world.positions()
    spring.stiffness = 1000.0
    anchor.anchors = [[0.3, 0.2]]
    anchor.stiffness = [50.0]
    magnets.k, magnets.eps = 0.5, 1e-2
    pointer.position, pointer.charge = (0.1, 0.9), -3.0
    drag.k1 = 0.5
    world.gravity = (0.0, -1.0)
    world.gravity_enabled = False
    world.damping = 0.5
    world.tick(1e-3)
    assert world.stages is stages
    assert _compiled(tick_kernel) == 1
    assert not np.allclose(world.positions(), before)


def test_parameter_changes_take_effect(make_world):
    """The spring constant slider case: stiffness set at run time changes the motion as it should."""
    periods = []
    world, spring = oscillator(make_world, "rk4", k=1.0)
    for k in (1.0, 4.0):
        world.respawn([0], np.array([[1.0, 0.0]]))
        spring.stiffness = k
        steps = 0
        while world.velocities()[0, 0] <= 0 or steps == 0:  # until the first return
            world.tick(1e-3)
            steps += 1
        periods.append(steps * 1e-3)
    assert periods[0] / periods[1] == pytest.approx(2.0, rel=1e-2)


def test_respawn_resets_particles_and_keeps_mass_and_charge(make_world):
    world = make_world(capacity=3, integrator="euler")
    world.add_particles(np.zeros((3, 2)), masses=[1.0, 2.0, 3.0], charges=[0.5, -0.5, 1.0])
    for _ in range(10):
        world.tick(0.01)
    world.respawn([1, 2], np.array([[5.0, 5.0], [6.0, 6.0]]), np.array([[1.0, 0.0], [0.0, 1.0]]))
    np.testing.assert_array_equal(world.positions()[1:], [[5.0, 5.0], [6.0, 6.0]])
    np.testing.assert_array_equal(world.velocities()[1:], [[1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(world.masses(), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(world.charges(), [0.5, -0.5, 1.0])
    assert world.positions()[0, 1] < 0  # the untouched particle kept falling


def test_three_dimensional_world(make_world):
    world = make_world(capacity=2, dim=3, integrator="rk4")
    world.add_particles(np.array([[0.0, 1.0, 2.0], [0.0, 0.0, 0.0]]))
    np.testing.assert_array_equal(world.gravity, [0.0, -9.81, 0.0])
    world.tick(0.1)
    assert world.positions().shape == (2, 3)
    np.testing.assert_allclose(world.positions()[0], [0.0, 1.0 - 9.81 * 0.005, 2.0])


def test_closed_and_stale_worlds_refuse_to_work():
    world = tq.World(capacity=1)
    world.close()
    with pytest.raises(RuntimeError, match="closed"):
        world.tick(0.1)
    with tq.World(capacity=1) as other:
        other.add_particles(np.zeros((1, 2)))
    with pytest.raises(RuntimeError, match="closed"):
        other.positions()


def test_the_generators_of_a_closed_world_refuse_parameter_writes(make_world):
    world = make_world(capacity=2)
    world.add_particles(np.array([[0.0, 0.0], [1.0, 0.0]]))
    spring = world.add(tq.Spring([[0, 1]], stiffness=1.0))
    spring.stiffness = 2.0
    with pytest.raises(AttributeError, match="pairs"):
        spring.pairs = [[1, 0]]  # what a registry is made of is read-only
    world.close()
    with pytest.raises(RuntimeError, match="closed"):
        spring.stiffness = 3.0
    assert spring.stiffness == 2.0


def test_a_parameter_fills_one_array_or_runs_one_write():
    with pytest.raises(TypeError, match="write or array"):
        tq.Parameter(lambda gen, value, name: value, lambda gen: None, array="k")


def test_world_before_init_is_refused():
    code = ("import taichi_quantum as tq\n"
            "try:\n    tq.World()\nexcept RuntimeError as e:\n    print('refused:', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "refused:" in out.stdout and "tq.init" in out.stdout


def test_reinit_invalidates_old_worlds():
    code = ("import numpy as np, taichi_quantum as tq\n"
            "tq.init(arch='cpu', precision='f32')\nw = tq.World(capacity=1)\n"
            "w.add_particles(np.zeros((1, 2)))\nw.tick(0.01)\n"
            "tq.init(arch='cpu', precision='f64')\n"
            "try:\n    w.tick(0.01)\nexcept RuntimeError as e:\n    print('refused:', e)\n"
            "w2 = tq.World(capacity=1)\nw2.add_particles(np.ones((1, 2)))\nw2.tick(0.01)\n"
            "print('f64 positions', w2.positions().dtype, w2.positions()[0, 1])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "refused:" in out.stdout and "tq.init() was called again" in out.stdout, out.stderr
    assert "f64 positions float64" in out.stdout


def test_f32_precision_runs_close_to_f64():
    code = ("import numpy as np, taichi_quantum as tq\n"
            "res = []\n"
            "for p in ('f32', 'f64'):\n"
            "    tq.init(arch='cpu', precision=p)\n"
            "    w = tq.World(capacity=1, integrator='rk4', gravity_enabled=False)\n"
            "    ids = w.add_particles(np.array([[1.0, 0.0]]))\n"
            "    w.add(tq.FixedSpring(ids, anchors=np.zeros((1, 2)), stiffness=1.0))\n"
            "    for _ in range(1000): w.tick(1e-3)\n"
            "    res.append(w.positions()[0, 0])\n"
            "print(res[0], res[1])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    f32, f64 = map(float, out.stdout.split()[-2:])
    assert f64 == pytest.approx(math.cos(1.0), abs=1e-12)
    assert f32 == pytest.approx(f64, abs=1e-4) and f32 != f64
