"""The engine workloads: the worlds the benchmark builds (fountain, spring grid, charges, small),
their NumPy forms, the runs that time them, and the kernel profile over a few ticks of each."""

import contextlib
import io
import time

import numpy as np
import taichi as ti

import taichi_quantum as tq
from taichi_quantum.builders import GRAVITY, TICK, every_generator_world, oscillator_bank, sheet_positions, sheet_springs
from taichi_quantum.integrators import REGISTRY
from taichi_quantum.reference import Reference

from .baselines import charges_accel, fountain_accel, pairs_accel, springs_accel
from .harness import CHECK_TICKS, CHECK_TOL, DT, BareLaunch, PairWorkload, Result, Timer, compile_world, \
    run_pair, state_error, summary
from .peers import peers

f32 = np.float32
SMALL_PARTICLES = 10
SMALL_TICKS = 200  # ticks per timed repeat (and under the kernel profiler)


def setup_fountain(n: int, integrator: str):
    """The fountain world and its NumPy form: gravity, per-particle drag and mass, damping 0.99."""
    rng = np.random.default_rng(1)
    x = rng.uniform(0.0, 1.0, (n, 2))
    v = np.stack([rng.uniform(-1.0, 1.0, n), rng.uniform(2.0, 8.0, n)], axis=1)
    mass = rng.uniform(0.5, 1.5, n)
    k1, k2 = rng.uniform(0.01, 0.05, n), rng.uniform(0.001, 0.01, n)
    world = tq.World(capacity=n, dim=2, integrator=integrator, damping=FOUNTAIN.damping, delta=DT)
    ids = world.add_particles(x, v, masses=mass)
    world.add(tq.Drag(ids, k1=k1, k2=k2))
    params = {"gravity": GRAVITY, "inv_mass": 1.0 / mass, "k1": k1, "k2": k2}
    return world, [("numpy", fountain_accel(k1.astype(f32), k2.astype(f32), (1.0 / mass).astype(f32)))], params


def setup_springs(side: int, integrator: str):
    """The side x side grid (right and down springs, rest = spacing), top row on fixed springs, sagged
    for 20 ticks so that every spring is stretched; NumPy as grid slices and as a pair list."""
    spacing, stiffness, mass = 0.01, 1000.0, 5e-3
    x = sheet_positions(side, side, spacing)  # row 0 on top
    pairs = sheet_springs(side, shear=False)
    top = np.arange(side)
    world = tq.World(capacity=side * side, dim=2, integrator=integrator, damping=SPRINGS.damping, delta=DT)
    world.add_particles(x, masses=mass)
    world.add(tq.Spring(pairs, stiffness=stiffness, rest_length=spacing))
    world.add(tq.FixedSpring(top, anchors=x[top], stiffness=stiffness, rest_length=0.0))
    for _ in range(20):
        world.tick(DT)
    anchors, inv_m = x[top].astype(f32), f32(1.0 / mass)
    params = {"gravity": GRAVITY, "pairs": pairs, "stiffness": stiffness, "rest": spacing, "fixed": top,
              "anchors": x[top], "inv_mass": 1.0 / mass}
    return world, [("numpy", springs_accel(side, f32(stiffness), f32(spacing), anchors, inv_m)),
                   ("numpy-pairs", pairs_accel(pairs, side * side, f32(stiffness), f32(spacing), top, anchors,
                                               inv_m))], params


def setup_charges(n: int, integrator: str):
    """n unit masses uniform in the unit square, charges +1/-1 alternately, all-pairs magnetism."""
    rng = np.random.default_rng(2)
    x = rng.uniform(0.0, 1.0, (n, 2))
    q = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    k, eps = 1e-3, 1e-4
    world = tq.World(capacity=n, dim=2, integrator=integrator, gravity_enabled=False, delta=DT)
    ids = world.add_particles(x, masses=1.0, charges=q)
    world.add(tq.Magnetism(ids, k=k, eps=eps))
    return world, [("numpy", charges_accel(q.astype(f32), k, eps))], {"charges": q, "k": k, "eps": eps}


FOUNTAIN = PairWorkload("fountain", setup_fountain, "ns/particle-step", ticks=10, np_ticks=3, damping=0.99)
SPRINGS = PairWorkload("springs", setup_springs, "ns/particle-step", ticks=10, np_ticks=3, damping=0.9, grid=True)
CHARGES = PairWorkload("charges", setup_charges, "ns/pair", ticks=2, np_ticks=1, damping=1.0, check_ticks=2,
                       profile_ticks=3, pairs=True)
#: The engine-vs-NumPy workloads by name, in the order they run.
PAIR_WORKLOADS = {w.name: w for w in (FOUNTAIN, SPRINGS, CHARGES)}


def bench_pair(work: PairWorkload, n: int, integrators, timer: Timer, np_timer: Timer) -> list:
    """One world of ``work`` (size ``n``), timed against NumPy with each integrator in turn."""
    out = []
    world, forms, params = work.setup(n, integrators[0])
    with world:
        for integrator in integrators:
            out += run_pair(work, n, world, integrator, forms, timer, np_timer, params, peers(work.name, integrator))
    return out


def bench_fast_math(work: PairWorkload, n: int, integrators, timer: Timer) -> list:
    """The engine alone on the same world as :func:`bench_pair`, for a runtime made with
    ``tq.init(fast_math=True)`` (the caller's): rows ``engine-fast-math``, which the exact-math
    targets set beside the exact-math ``engine`` rows of the same run."""
    out = []
    world, _, _ = work.setup(n, integrators[0])
    with world:
        x0, v0 = world.positions(), world.velocities()
        for integrator in integrators:
            world.integrator = integrator
            compile_s = compile_world(world)
            world.respawn(np.arange(world.count), x0, v0)
            times = timer(lambda: [world.tick(DT) for _ in range(work.ticks)]) / work.ticks
            out.append(Result(work.name, "engine-fast-math", integrator, work.size(n), work.unit,
                              *summary(times, work.per_tick(n, integrator)), timer.repeats, compile_s,
                              extra={"note": "tq.init(fast_math=True): machine-local bits"}))
    return out


def bench_small(timer: Timer, np_timer: Timer) -> list:
    """10 particles with every generator, RK4: the per-tick cost of Python and the kernel launch;
    NumPy is the project's float64 reference, which handles every generator."""
    size = f"{SMALL_PARTICLES}, all generators"
    with every_generator_world(SMALL_PARTICLES, "rk4", delta=DT) as world:
        compile_s = compile_world(world)
        ref = Reference.from_world(world)
        for _ in range(CHECK_TICKS):
            world.tick(DT)
            ref.tick(DT)
        err = state_error(world, ref.x, ref.velocities())
        times = timer(lambda: [world.tick(DT) for _ in range(SMALL_TICKS)]) / SMALL_TICKS
        engine = Result("small", "engine", "rk4", size, "µs/tick", *summary(times, 1e6), timer.repeats, compile_s)
        np_times = np_timer(lambda: [ref.tick(DT) for _ in range(SMALL_TICKS)], warmup=0) / SMALL_TICKS
    numpy = Result("small", "numpy", "rk4", size, "µs/tick", *summary(np_times, 1e6),
                   np_timer.repeats, extra={"max_rel_diff": err, "agrees": bool(err <= CHECK_TOL),
                                            "note": "taichi_quantum.reference (float64)"})
    engine.extra.update(vs_numpy=numpy.value / engine.value, max_rel_diff=err)
    return [engine, numpy]


# -- the launch overhead ---------------------------------------------------------------------------
OVERHEAD_TICKS = 1000  # ticks per run() call
OVERHEAD_TICK_LOOP = 200  # tick() calls per timed repeat of the "before" rows
OVERHEAD_LAUNCHES = 1000  # bare launches per timed repeat
BANK = 256  # the studies' oscillator bank
FRAME = 1 / 60  # the springs scene's frame; its default delta is TICK = 1/240 (4 ticks a frame)
#: Targets: per tick (small, bank) or per frame (springs scene), in bare launches.
OVERHEAD_TARGETS = {"small": 0.1, "bank": 0.3, "springs frame": 2.0}


def springs_scene_world():
    """The springs scene's default world (scenes/springs.py with 1,000 particles, its defaults):
    a 36 x 27 sheet with shear springs (k = 300 N/m, 0.02 kg each) over 3 m, 7 pins (1,000 N/m), the
    mouse spring (k = 0), RK4, delta 1/240, damping 0.5, a divergence check every 4 ticks."""
    cols, rows, width, top = 36, 27, 3.0, 1.2
    x0 = sheet_positions(cols, rows, spacing=width / (cols - 1)) + (-width / 2, top)
    world = tq.World(capacity=rows * cols, dim=2, integrator="rk4", delta=TICK, damping=0.5, check_every=4)
    world.add_particles(x0, masses=0.02)
    world.add(tq.Spring(sheet_springs(cols, rows), stiffness=300.0))
    pins = np.unique(np.r_[np.arange(0, cols, max(1, (cols - 1) // 6)), cols - 1])
    world.add(tq.FixedSpring(pins, anchors=x0[pins], stiffness=1000.0))
    world.add(tq.FixedSpring([0], anchors=x0[:1], stiffness=0.0))
    return world


def _before_after(name, integrator, size, world, launch, timer, ticks_per, after, before, unit, target):
    """The "before" row (``before()``: tick() calls, ``ticks_per[0]`` ticks or frames per call of it)
    and the "after" row (``after()``: one run()/simulate() call, ``ticks_per[1]``), per tick or
    frame, from the same start state (reset untimed before every repeat). ``launch()`` times the bare
    launches (parallel, serialized) just before, so each ratio compares numbers taken under the same
    load."""
    x0, v0 = world.positions(), world.velocities()
    compile_s = compile_world(world)

    def reset():
        world.respawn(np.arange(world.count), x0, v0)
    launch_us, serial_us = launch()
    rows = []
    for kind, fn, per in (("before", before, ticks_per[0]), ("after", after, ticks_per[1])):
        times = timer(fn, setup=reset) / per
        r = Result("overhead", "tick()" if kind == "before" else name, integrator, size, unit,
                   *summary(times, 1e6), timer.repeats, compile_s if kind == "before" else None)
        r.extra.update(kind=kind, vs_launch=r.value / launch_us, launch_us=launch_us, target=target,
                       vs_serial_launch=r.value / serial_us, serial_launch_us=serial_us)
        rows.append(r)
    return rows


def bench_overhead(timer: Timer) -> list:
    """The launch-overhead workload: a bare kernel launch, then per tick (per frame for the springs scene)
    the cost of tick() calls ("before") and of one run()/simulate() ("after"), as ratios to it. The
    launch is timed again before each world (the machine's load drifts); its row gives the median of
    all those timings and each row's ratio uses the one taken next to it. The serialized launch
    (``BareLaunch.launch_serial``, the serial worlds' kind) is timed beside it, in a row of its own."""
    bare = BareLaunch()
    kernels = {"launch": (bare.launch, "1 scalar, 16-element loop"),
               "launch-serialized": (bare.launch_serial, "1 scalar, 16-element serialized loop")}
    launch_times = {impl: [] for impl in kernels}

    def launch():  # the timer's warm-up call compiles each kernel
        medians = []
        for impl, (kernel, _) in kernels.items():
            times = timer(lambda: [kernel(1.0) for _ in range(OVERHEAD_LAUNCHES)]) / OVERHEAD_LAUNCHES
            launch_times[impl].extend(times)
            medians.append(float(np.median(times)) * 1e6)
        return tuple(medians)
    out = []
    loop = (OVERHEAD_TICK_LOOP, OVERHEAD_TICKS)
    with every_generator_world(SMALL_PARTICLES, "rk4") as world:
        out += _before_after("run()", "rk4", f"{SMALL_PARTICLES}, all generators", world, launch, timer, loop,
                             lambda: world.run(OVERHEAD_TICKS, DT),
                             lambda: [world.tick(DT) for _ in range(OVERHEAD_TICK_LOOP)],
                             "µs/tick", OVERHEAD_TARGETS["small"])
    explicit = [name for name in tq.INTEGRATORS if not REGISTRY[name].implicit]
    for integrator in explicit:  # w in [1, 10] rad/s: w * TICK <= 0.042, stable for every explicit scheme
        world, _ = oscillator_bank(np.linspace(1.0, 10.0, BANK), integrator)
        with world:
            out += _before_after("run()", integrator, f"{BANK} oscillators", world, launch, timer, loop,
                                 lambda: world.run(OVERHEAD_TICKS),
                                 lambda: [world.tick(TICK) for _ in range(OVERHEAD_TICK_LOOP)],
                                 "µs/tick", OVERHEAD_TARGETS["bank"])
    with springs_scene_world() as world:
        ticks, frames = round(FRAME / TICK), 25
        rows = _before_after("simulate()", "rk4", f"{world.count} springs scene, {ticks} ticks/frame", world,
                             launch, timer, (frames, frames),
                             lambda: [world.simulate(FRAME) for _ in range(frames)],
                             lambda: [world.tick(TICK) for _ in range(ticks * frames)],
                             "µs/frame", OVERHEAD_TARGETS["springs frame"])
        # A frame's physics alone: the same ticks with the divergence checks off, 100 frames' worth
        # in one run() (one launch over 400 ticks); the fastest repeat (the least disturbed).
        world.check_every = 0
        x0, v0 = world.positions(), world.velocities()
        physics = timer(lambda: world.run(100 * ticks), setup=lambda: world.respawn(np.arange(world.count), x0, v0))
        rows[1].extra.update(physics_us=float(physics.min()) / 100 * 1e6, ticks_per_frame=ticks)
        out += rows
    bare.close()
    launch_rows = [Result("overhead", impl, "-", kernels[impl][1], "µs/launch", *summary(np.array(times), 1e6),
                          len(times), extra={"kind": "launch"}) for impl, times in launch_times.items()]
    return launch_rows + out


# -- kernel profile ----------------------------------------------------------------------------------
def profile_worlds(workloads, sizes: dict, integrators):
    """(label, size, build, ticks) for the kernel profile: the table's engine workloads, rebuilt;
    ``sizes``: workload name -> n."""
    for work in PAIR_WORKLOADS.values():
        if work.name in workloads:
            for integrator in integrators:
                yield (f"{work.name}, {integrator}", work.size(sizes[work.name]),
                       lambda w=work, i=integrator: w.setup(sizes[w.name], i)[0], work.profile_ticks)
    if "small" in workloads:
        yield ("small, rk4", f"{SMALL_PARTICLES}", lambda: every_generator_world(SMALL_PARTICLES, "rk4", delta=DT),
               SMALL_TICKS)


def kernel_profile(workloads, sizes: dict, integrators, arch: str, threads, fast_math: bool = False) -> tuple:
    """Taichi's kernel profiler (``ti.init(kernel_profiler=True)``) over a few ticks of each engine
    workload, in a re-initialised runtime (the profiler synchronises every launch, so its timings
    are not the table's): device time per tick next to the wall time per tick, and the per-kernel
    table that ``ti.profiler.print_kernel_profiler_info`` prints. Returns (Markdown, {label: (wall s,
    kernel s) per tick})."""
    tq.init(arch=arch, precision="f32", threads=threads, fast_math=fast_math, kernel_profiler=True)
    text, stats = io.StringIO(), {}
    for label, size, build, ticks in profile_worlds(workloads, sizes, integrators):
        with build() as world:
            compile_world(world)
            ti.profiler.clear_kernel_profiler_info()
            start = time.perf_counter()
            for _ in range(ticks):
                world.tick(DT)
            ti.sync()
            wall = (time.perf_counter() - start) / ticks
            device = ti.profiler.get_kernel_profiler_total_time() / ticks
            stats[label] = (wall, device)
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                ti.profiler.print_kernel_profiler_info("count")
        text.write(f"\n#### {label} ({size}; {ticks} ticks)\n\n"
                   f"wall {wall * 1e3:.3f} ms/tick, kernels {device * 1e3:.3f} ms/tick "
                   f"({device / wall:.0%} of the tick is kernel time)\n\n```\n{buf.getvalue().strip()}\n```\n")
    return text.getvalue(), stats
