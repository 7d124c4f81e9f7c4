"""Divergence detection: non-finite states and exploding energy raise tq.SimulationDiverged naming
the tick, the time, the first offending particle and the likely cause; stable runs never do."""
import math

import numpy as np
import pytest

import taichi_quantum as tq


def oscillators(make_world, integrator, stiffness, n=5, spare=0, **kwargs):
    """n independent particles at x = 1, each on its own fixed spring to the origin (mass 1)."""
    world = make_world(capacity=n + spare, integrator=integrator, gravity_enabled=False, **kwargs)
    ids = world.add_particles(np.tile([1.0, 0.0], (n, 1)))
    springs = world.add(tq.FixedSpring(ids, anchors=np.zeros((n, 2)), stiffness=stiffness))
    return world, springs


def run_until_diverged(world, dt, ticks):
    with pytest.raises(tq.SimulationDiverged) as info:
        for _ in range(ticks):
            world.tick(dt)
    return info.value


def test_energy_growth_is_caught_long_before_overflow(make_world):
    # semi-implicit Euler at z = w dt = 2.1 grows by |lambda| = 1.877 per tick (docs/theory.md#semi-implicit-euler): the
    # energy passes 1e6 x its start within ~15 ticks, inf only after ~1100.
    world, _ = oscillators(make_world, "semi_implicit_euler", stiffness=[1.0, 1.0, 4.41, 1.0, 1.0],
                           check_every=1)
    err = run_until_diverged(world, 1.0, 60)
    assert err.reason == "energy" and err.particle == 2
    assert 5 <= err.tick <= 30 and err.time == pytest.approx(err.tick * 1.0)
    assert np.all(np.isfinite(world.positions()))
    text = str(err)
    assert f"tick {err.tick}" in text and "particle 2" in text and "kinetic energy" in text
    assert "z = 4.2" in text and "stable for z <= 2" in text  # the chain bound 2 w dt, vs the limit


def test_non_finite_state_is_reported_with_first_particle(make_world):
    world, _ = oscillators(make_world, "euler", stiffness=[1.0, 1.0, 1.0, 1e300, 1e300], check_every=4)
    world.energy_growth_limit = math.inf  # only the finiteness check
    err = run_until_diverged(world, 1.0, 40)
    assert err.reason == "non_finite" and err.particle == 3 and err.tick % 4 == 0
    assert "non-finite position or velocity" in str(err) and f"tick {err.tick}" in str(err)
    assert not np.all(np.isfinite(world.positions()[3]))


def test_drag_overshoot_is_named_as_the_cause(make_world):
    world = make_world(capacity=3, integrator="euler", gravity_enabled=False, check_every=1)
    ids = world.add_particles(np.zeros((3, 2)), np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
    world.add(tq.Drag(ids, k1=[0.1, 30.0, 0.1]))  # k1 dt / m = 3 for particle 1 at dt = 0.1
    err = run_until_diverged(world, 0.1, 100)
    assert err.particle == 1 and "drag: k1 dt / m = 3" in err.cause


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
def test_stable_runs_never_trigger(make_world, integrator):
    """Energy moving around (falling, charges collapsing from rest, respawned particles) stays far
    below the bound: checked every tick."""
    rng = np.random.default_rng(3)
    world = make_world(capacity=80, integrator=integrator, damping=0.5, check_every=1, delta=1 / 240)
    ids = world.add_particles(rng.uniform(-0.5, 0.5, (80, 2)), masses=rng.uniform(0.5, 1.5, 80),
                              charges=np.where(np.arange(80) % 2, 1.0, -1.0))
    world.add(tq.Drag(ids[:40], k1=rng.uniform(0.01, 0.05, 40), k2=0.01))
    world.add(tq.Magnetism(ids[40:], k=1e-3, eps=1e-4))
    pointer = world.add(tq.FixedMagnetism(ids[40:], position=(0.0, 0.0), charge=0.0, k=1e-3, eps=1e-4))
    world.add(tq.Spring(np.array([[0, 1], [2, 3]]), stiffness=50.0))
    for frame in range(60):
        world.simulate(1 / 60)
        world.respawn(ids[:4], rng.uniform(-0.1, 0.1, (4, 2)), rng.uniform(-3, 3, (4, 2)))
        pointer.charge = 1.0 if frame % 20 < 10 else -1.0
    assert world.energy_reference is not None and world.ticks == 240


def test_reference_is_retaken_after_particles_or_generators_change(make_world):
    world, _ = oscillators(make_world, "rk4", stiffness=1.0, n=2, spare=1, check_every=1)
    assert world.energy_reference is None
    world.tick(0.01)
    assert world.energy_reference == pytest.approx(1.0, rel=1e-3)  # two springs of energy 1/2
    world.add_particles(np.array([[0.0, 0.0]]), np.array([[100.0, 0.0]]))  # 5000 J of motion
    assert world.energy_reference is None
    world.tick(0.01)
    assert world.energy_reference == pytest.approx(5001.0, rel=1e-3)
    world.reset_energy_reference()
    assert world.energy_reference is None
    world.add(tq.Drag([0], k1=0.1))
    assert world.energy_reference is None


def test_energy_growth_limit_is_checked(make_world):
    world = make_world(capacity=2)
    assert world.energy_growth_limit == 1e6
    for bad, err in ((1.0, ValueError), (0.5, ValueError), (float("nan"), ValueError), ("big", TypeError),
                     (True, TypeError), (None, TypeError)):
        with pytest.raises(err, match="energy_growth_limit"):
            world.energy_growth_limit = bad
    assert world.energy_growth_limit == 1e6
    world.energy_growth_limit = math.inf
    assert world.energy_growth_limit == math.inf


def test_check_every_zero_disables_every_check(make_world):
    world, _ = oscillators(make_world, "euler", stiffness=1e300, n=1, check_every=0)
    for _ in range(20):
        world.tick(1.0)
    assert not np.all(np.isfinite(world.positions()))
    with pytest.raises(tq.SimulationDiverged):
        world.check_divergence()  # an explicit call still checks


def test_a_blow_up_in_the_first_ticks_is_caught(make_world):
    """The energy reference is taken before the first tick, so a blow-up that starts at once is
    measured against the initial energy (like charges 1e-6 m apart without softening)."""
    world = make_world(capacity=2, integrator="semi_implicit_euler", gravity_enabled=False, check_every=10)
    ids = world.add_particles(np.array([[0.0, 0.0], [1e-6, 0.0]]), charges=1.0)
    world.add(tq.Magnetism(ids, k=1.0, eps=0.0))
    with pytest.raises(tq.SimulationDiverged) as info:
        for _ in range(10):
            world.tick(1 / 240)
    assert info.value.reason == "energy" and info.value.tick == 10


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_implicit_euler_reports_an_overflowing_state(make_world):
    """A state whose forces overflow is a divergence for the implicit step too (it used to keep the
    last CG iterate and freeze an absurd state)."""
    world = make_world(capacity=1, integrator="implicit_euler", gravity_enabled=False, check_every=0)
    world.add_particles(np.zeros((1, 2)), np.array([[1e4, 0.0]]))
    world.add(tq.Drag([0], k1=0.0, k2=1.0))
    world.add(tq.FixedSpring([0], anchors=np.zeros((1, 2)), stiffness=1.0))
    with pytest.raises(tq.SimulationDiverged, match="implicit") as info:
        for _ in range(200):
            world.tick(1 / 240)
    assert info.value.particle == 0
