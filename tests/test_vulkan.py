"""A representative subset of the engine tests on Taichi's ``vulkan`` arch, in f32 and f64.

Without a GPU this runs on Mesa's software Vulkan (lavapipe), which supports 64-bit floats and
integers, so both precisions run. It catches code that works only on the CPU backend. Where Vulkan
is genuinely missing the tests skip, except under CI (``CI=true``), where ``.ci/run`` installs it and
a skip would hide a broken backend: there they fail. The session's cpu/f64 set-up is restored after.
"""
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum import fingerprint, limits
from taichi_quantum.builders import every_generator_world
from taichi_quantum.reference import Reference

from helpers import EXPLICIT, random_world
from test_fingerprint import mismatches

pytestmark = pytest.mark.vulkan

#: Agreement with the float64 reference after 40 ticks, relative to the state's scale.
TOLERANCE = {"f32": 2e-4, "f64": 1e-11}


def _vulkan_missing(precision: str) -> str | None:
    """Initialise on Vulkan; the reason it is unusable, or None (``tq.init`` raises where Taichi
    would fall back to the CPU)."""
    try:
        tq.init(arch="vulkan", precision=precision)
    except Exception as err:  # noqa: BLE001 (any failure to start the backend means "missing")
        return f"tq.init(arch='vulkan') failed: {err}; install mesa-vulkan-drivers for software Vulkan"
    return None


@pytest.fixture(scope="module", params=["f32", "f64"])
def vulkan(request):
    """Taichi on Vulkan in the given precision for the module's tests; cpu/f64 again afterwards."""
    missing = _vulkan_missing(request.param)
    try:
        if missing:
            if os.environ.get("CI", "").lower() == "true":
                pytest.fail(f"Vulkan is required in CI: {missing}")
            pytest.skip(missing)
        yield request.param
    finally:
        tq.init(arch="cpu", precision="f64")


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_random_world_matches_reference(vulkan, make_world, rng, integrator):
    """Every generator against the NumPy oracle (FixedSpring's layout and the Coulomb energy's atan
    were once broken in f64 on Vulkan: see SLOT_ALIGN in state.py and atan_positive in forces.py)."""
    check_against_reference(random_world(make_world, rng, integrator, damping=0.6), vulkan)


def check_against_reference(world, precision: str) -> None:
    ref = Reference.from_world(world)
    x0 = world.positions()
    for _ in range(40):
        world.tick(2e-3)
        ref.tick(2e-3)
    scale = 1 + np.abs(ref.x).max()
    assert np.abs(world.positions() - ref.x).max() < TOLERANCE[precision] * scale
    assert np.abs(world.velocities() - ref.velocities()).max() < TOLERANCE[precision] * scale
    assert np.abs(world.positions() - x0).max() > 1e-3  # it did move


def test_energy_and_divergence_check_with_magnetism(vulkan, make_world, rng):
    """energy() (and so the divergence check's energy reference) compiles and agrees on Vulkan."""
    world = random_world(make_world, rng, "rk4", damping=0.6)
    world.energy_growth_limit = 1e6
    ref = Reference.from_world(world)
    for key, value in world.energy().items():
        assert value == pytest.approx(ref.energy()[key], rel=10 * TOLERANCE[vulkan], abs=TOLERANCE[vulkan])
    world.check_divergence()  # takes the energy reference
    assert world.energy_reference > 0


def test_bitwise_determinism(vulkan, make_world):
    def run():
        world = random_world(make_world, np.random.default_rng(5), "rk4", damping=0.6)
        for _ in range(30):
            world.simulate(1 / 60)
        return world.positions().tobytes() + world.velocities().tobytes() + world.render_positions().tobytes()

    assert run() == run()


@pytest.mark.parametrize("integrator", tq.INTEGRATORS)
def test_run_equals_a_tick_loop(vulkan, make_world, integrator):
    """run() on Vulkan (parallel worlds: one launch per tick) gives the bits of a tick loop."""
    world = random_world(make_world, np.random.default_rng(3), integrator, damping=0.6, check_every=25)
    world.tick(1e-3)
    ids, x0, v0 = np.arange(world.count), world.positions(), world.velocities()
    states = []
    for batch in (False, True):
        world.respawn(ids, x0, v0)
        if batch:
            world.run(60, 2e-3)
        else:
            for _ in range(60):
                world.tick(2e-3)
        states.append(world.positions().tobytes() + world.velocities().tobytes())
    assert not world.stages.serial and states[0] == states[1]


@pytest.mark.parametrize("integrator", ["rk4", "implicit_euler"])
def test_oscillator_matches_the_exact_solution(vulkan, make_world, integrator):
    world = make_world(capacity=2, integrator=integrator, gravity_enabled=False)
    # a spring of rest length 0 to a fixed particle at the origin: w = 2
    world.add_particles(np.array([[1.0, 0.0], [0.0, 0.0]]), np.array([[0.0, 0.5], [0.0, 0.0]]),
                        masses=[1.0, math.inf])
    world.add(tq.Spring([[0, 1]], stiffness=4.0, rest_length=0.0))
    dt, steps = 0.01, 300
    for _ in range(steps):
        world.tick(dt)
    t = dt * steps
    exact = np.array([math.cos(2 * t), 0.25 * math.sin(2 * t)])
    # RK4's global error ~ (w dt)^4 t / 120; backward Euler's amplitude decays by (1 + (w dt)^2)^(-n/2)
    if integrator == "rk4":
        assert np.abs(world.positions()[0] - exact).max() < (2e-8 if vulkan == "f64" else 1e-4)
    else:
        amplitude = np.hypot(world.positions()[0, 0], world.velocities()[0, 0] / 2)
        assert amplitude == pytest.approx((1 + (2 * dt) ** 2) ** (-steps / 2), rel=1e-3)


def test_free_fall_is_exact_for_verlet(vulkan, make_world):
    world = make_world(capacity=2, integrator="verlet", gravity=(0.0, -9.81))
    world.add_particles(np.array([[0.0, 10.0], [1.0, 0.0]]), np.array([[1.0, 2.0], [0.0, 0.0]]))
    for _ in range(100):
        world.tick(0.01)
    expected = np.array([[1.0, 10.0 + 2.0 - 9.81 / 2], [1.0, -9.81 / 2]])
    assert np.abs(world.positions() - expected).max() < (1e-12 if vulkan == "f64" else 2e-5) * 20


def test_divergence_is_detected(vulkan, make_world):
    world = make_world(capacity=6, integrator="semi_implicit_euler", gravity_enabled=False, check_every=1)
    world.add_particles(np.tile([1.0, 0.0], (3, 1)))
    world.add_particles(np.zeros((3, 2)), masses=math.inf)
    # springs of rest length 0 to fixed particles; z = w dt = 2.1 for particle 1
    world.add(tq.Spring([[0, 3], [1, 4], [2, 5]], stiffness=[1.0, 4.41, 1.0], rest_length=0.0))
    with pytest.raises(tq.SimulationDiverged) as info:
        for _ in range(100):
            world.tick(1.0)
    assert info.value.reason == "energy" and info.value.particle == 1
    world.energy_growth_limit = math.inf
    with pytest.raises(tq.SimulationDiverged) as info:
        for _ in range(3000):
            world.tick(1.0)
    assert info.value.reason == "non_finite" and info.value.particle == 1


def test_snapshot_continues_bitwise(vulkan, make_world, rng, tmp_path):
    world = random_world(make_world, rng, "leapfrog", damping=0.6)
    for _ in range(5):
        world.simulate(1 / 60)
    world.save(tmp_path / "s.npz")
    copy = tq.World.load(tmp_path / "s.npz")
    try:
        for w in (world, copy):
            for _ in range(5):
                w.simulate(1 / 60)
        assert copy.positions().tobytes() == world.positions().tobytes()
        assert copy.velocities().tobytes() == world.velocities().tobytes()
    finally:
        copy.close()


def test_fingerprint_gives_the_cpu_bits(vulkan):
    """Every integrator, 2-D and 3-D, in this precision, exact math: Vulkan gives the bits of
    docs/fingerprint.txt, which tests/test_fingerprint.py checks against the CPU. A mismatch names
    the cases (docs/theory.md#floating-point-determinism)."""
    bad = mismatches(fingerprint.fingerprint(vulkan) + fingerprint.alone(vulkan), (vulkan,))
    assert not bad, "Vulkan bits differ from docs/fingerprint.txt (the CPU's) for:\n" + "\n".join(bad)


# -- the backends' limits (docs/architecture.md, "The backends' limits") ------------------------------

#: One loop summing the arrays of a pack into an output array: as many storage buffers as arrays
#: (the loop's bound is a constant, so it reads none of Taichi's temporaries). Prints "right" or
#: "wrong"; run in a child process, since past the limit lavapipe may also crash.
ONE_LOOP = textwrap.dedent("""
    import sys
    import numpy as np
    import taichi as ti
    ti.init(arch=ti.vulkan, log_level=ti.ERROR, offline_cache=False, unrolling_limit=0)
    buffers, m = int(sys.argv[1]), 64
    names = [f"a{k}" for k in range(buffers - 1)]
    Pack = ti.types.argpack(**{name: ti.types.ndarray(ti.f32, 1) for name in names})
    arrays = [ti.ndarray(ti.f32, m) for _ in names]
    for a in arrays:
        a.from_numpy(np.ones(m, np.float32))
    out = ti.ndarray(ti.f32, m)

    @ti.kernel
    def total(d: Pack, o: ti.types.ndarray(ti.f32, 1)):
        for i in range(m):
            s = 0.0
            for k in ti.static(range(len(names))):
                s += (k + 1) * ti.static(getattr(d, names[k]))[i]
            o[i] = s

    total(Pack(**dict(zip(names, arrays))), out)
    n = len(names)
    print("right" if np.all(out.to_numpy() == n * (n + 1) / 2) else "wrong")
""")


def one_loop(script, buffers: int) -> str:
    """"right", "wrong" or how the child died, for ``ONE_LOOP`` (in the file ``script``: Taichi
    reads a kernel's source) over ``buffers`` storage buffers."""
    done = subprocess.run([sys.executable, str(script), str(buffers)], capture_output=True, text=True,
                          timeout=300)
    lines = done.stdout.split()
    return lines[-1] if done.returncode == 0 and lines else f"exit {done.returncode}: {done.stderr[-300:]}"


def test_one_loop_is_right_at_the_storage_buffer_limit_and_wrong_past_it(vulkan, tmp_path):
    """The cause of the limit, measured: Taichi binds one storage buffer per ndarray a loop touches,
    and Mesa's software Vulkan, which allows 32 a shader, computes silently wrong past it (or
    crashes). If this device allows more, ``limits.STORAGE_BUFFERS`` is not its limit."""
    script = tmp_path / "one_loop.py"
    script.write_text(ONE_LOOP)
    limit = limits.STORAGE_BUFFERS["vulkan"]
    assert one_loop(script, limit) == "right"
    assert one_loop(script, limit + 1) != "right"


def issue_world(n: int, dim: int, integrator: str) -> tq.World:
    """The six generators that once gave wrong physics on Vulkan: ``n`` charged unit masses and a
    fixed charge; drag, a chain of springs, springs from 8 particles to the fixed one, a
    FixedSpring on 4, all-pairs Magnetism (the fixed charge included), a FixedMagnetism."""
    rng = np.random.default_rng(1)
    world = tq.World(capacity=n + 1, dim=dim, integrator=integrator, damping=0.9)
    x = rng.uniform(-1, 1, (n, dim))
    ids = world.add_particles(x, masses=1.0, charges=np.where(np.arange(n) % 2 == 0, 1.0, -1.0))
    fixed = world.add_particles(np.zeros((1, dim)), masses=math.inf, charges=[1.0])
    world.add(tq.Drag(ids, k1=0.01, k2=0.001))
    world.add(tq.Spring(np.stack([ids[:-1], ids[1:]], axis=1), stiffness=10.0))
    world.add(tq.Spring(np.stack([ids[:8], np.full(8, fixed[0])], axis=1), stiffness=5.0))
    world.add(tq.FixedSpring(ids[:4], anchors=x[:4], stiffness=10.0))
    world.add(tq.Magnetism(np.arange(n + 1), k=1e-3, eps=1e-3))
    world.add(tq.FixedMagnetism(ids, position=np.zeros(dim), charge=-1.0, k=1e-3, eps=1e-3))
    return world


def twenty_world(n: int, dim: int, integrator: str) -> tq.World:
    """Four of every registered generator (each its ``example`` over all particles): 20 generators."""
    world = every_generator_world(n, integrator, dim=dim)
    ids, x = np.arange(n), world.positions()
    for _ in range(3):
        for cls in tq.GENERATORS.values():
            world.add(cls.example(ids, x))
    return world


#: The wide worlds the field storage is checked on, each with the integrators it runs: the six
#: generators that failed on the ndarray storage with every integrator (each compiles shaders of its
#: own); twenty generators of the same five classes with the widest explicit tick (rk4: four
#: gathers) and the implicit solve (its force, Jacobian and CG loops). Twenty bind the same stores
#: as six (a shader binds one buffer per store, whatever the instances), and each integrator costs
#: software Vulkan a compile per world and dimension; tests/test_many_generators.py checks twenty
#: generators with every integrator against the oracle on the CPU.
WIDE_WORLDS = {"issue's six": (issue_world, tq.INTEGRATORS), "twenty": (twenty_world, ("rk4", "implicit_euler"))}


def outcome(build, n: int, dim: int, integrator: str):
    """A few ticks of a world: its final positions and velocities (bits) and the solver's statistics,
    or the ValueError that refused it, while its generators were added (``World.add`` builds the
    stages of the generators before) or at its first tick (checked to leave the state as it was)."""
    try:
        world = build(n, dim, integrator)
    except ValueError as err:
        return str(err)
    with world:
        x0, v0 = world.positions(), world.velocities()
        try:
            world.run(2 if integrator == "implicit_euler" else 4, 1e-3)
        except ValueError as err:
            assert world.positions().tobytes() == x0.tobytes() and world.velocities().tobytes() == v0.tobytes()
            return str(err)
        solver = world.solver
        stats = (solver.iterations, solver.residual, solver.converged) if integrator == "implicit_euler" else None
        return world.positions().tobytes() + world.velocities().tobytes(), stats


def test_wide_worlds_give_the_cpu_bits_or_are_refused(vulkan):
    """The wide worlds' integrators (``WIDE_WORLDS``), 2-D and 3-D, 10 and 64 particles: Vulkan gives
    the CPU's positions and velocities (and the implicit solver's iterations, residual and
    converged). On the field storage none of these worlds is refused: a shader binds one buffer per
    store, not per array."""
    cases = [(name, n, dim, integrator) for name, (_, integrators) in WIDE_WORLDS.items() for n in (10, 64)
             for dim in (2, 3) for integrator in integrators]
    gpu = {case: outcome(WIDE_WORLDS[case[0]][0], *case[1:]) for case in cases}
    ran = [case for case in cases if not isinstance(gpu[case], str)]
    tq.init(arch="cpu", precision=vulkan)
    cpu = {case: outcome(WIDE_WORLDS[case[0]][0], *case[1:]) for case in ran}
    tq.init(arch="vulkan", precision=vulkan)  # the module's other tests run on Vulkan
    bad = []
    for case in cases:
        label = "{} n={} {}-D {}".format(*case)
        if case not in ran:
            bad.append(f"{label}: refused on Vulkan: {gpu[case]}")
        elif isinstance(cpu[case], str):
            bad.append(f"{label}: ran on Vulkan, refused on the CPU: {cpu[case]}")
        elif gpu[case] != cpu[case]:
            bad.append(f"{label}: Vulkan's state or statistics differ from the CPU's (statistics "
                       f"{gpu[case][1]} vs {cpu[case][1]})")
    assert not bad, "\n".join(bad)
