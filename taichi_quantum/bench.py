"""Benchmarks: ``python -m taichi_quantum.bench [--workload NAME] [--integrator NAME] [--json]``.

In one run it measures, side by side on the same machine:

* the memory-bandwidth bound (a STREAM-like triad ``a = b + s c`` as a Taichi kernel),
* the engine through its public API (``tq.World``, ``tick``/``simulate``), f32, dt = 1e-3,
* a plain vectorised NumPy implementation of the same physics (float32), checked against the
  engine's state after a few ticks from the same start (so the speed-up compares equal work),
* the scenes (``scenes/``) simulating off screen without drawing, and their start-up time.

Kernels are compiled (a warm-up tick and the divergence check, see ``compile_world``) before timing;
every timing is the median of repeats with the min-max range, and compile/start-up time is reported
separately. The Markdown table goes to
stdout (``--json``: one JSON object per line instead) and, for a full run, into
``docs/benchmarks.md`` together with the targets of issue 6 and whether this run met them.
"""

import argparse
import contextlib
import cProfile
import io
import json
import math
import os
import platform
import pstats
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import taichi as ti

import taichi_quantum as tq
from taichi_quantum.cli import OneLineParser, check_output_file, positive_int
from taichi_quantum.reference import Reference

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "benchmarks.md"
DT = 1e-3
GRAVITY = np.array([0.0, -9.81], dtype=np.float32)
WORKLOADS = ("triad", "fountain", "springs", "charges", "small", "scenes", "startup")
#: The integrators the workloads are defined for (the scenes use their own defaults).
BENCH_INTEGRATORS = ("semi_implicit_euler", "rk4")
CHECK_TICKS = 5  # ticks after which the NumPy state is compared with the engine's
CHECK_TOL = 2e-4  # float32 tolerance of that comparison, relative to the state's scale


@dataclass
class Result:
    """One measured line: ``value`` (median) and ``low``..``high`` (min-max) in ``unit``."""
    workload: str
    impl: str  # "engine", "numpy", "triad", "scene"
    integrator: str
    size: str
    unit: str
    value: float
    low: float
    high: float
    repeats: int
    compile_s: float | None = None
    extra: dict = field(default_factory=dict)


class Timer:
    """Median and min-max of a function's run time over repeats (after a warm-up call)."""

    def __init__(self, repeats: int):
        self.repeats = repeats

    def __call__(self, fn, warmup: int = 1) -> np.ndarray:
        for _ in range(warmup):
            fn()
        ti.sync()
        times = []
        for _ in range(self.repeats):
            start = time.perf_counter()
            fn()
            ti.sync()
            times.append(time.perf_counter() - start)
        return np.array(times)


def summary(times: np.ndarray, scale: float) -> tuple:
    """(median, min, max) of ``times * scale``."""
    t = times * scale
    return float(np.median(t)), float(t.min()), float(t.max())


def compile_world(world) -> None:
    """Compile everything a timed tick can launch: the tick kernel and the divergence check run every
    ``check_every`` ticks (its first call takes the energy reference, the second compares with it)."""
    world.tick(DT)
    world.check_divergence()
    world.check_divergence()
    ti.sync()


def state_error(world, x, v) -> float:
    """Largest difference between the engine's state and (x, v), relative to the state's scale."""
    ex = np.abs(world.positions() - x).max() / max(np.abs(x).max(), 1e-30)
    ev = np.abs(world.velocities() - v).max() / max(np.abs(v).max(), 1e-30)
    return float(max(ex, ev))


# -- the bandwidth bound ---------------------------------------------------------------------------
def bench_triad(timer: Timer, n: int) -> Result:
    """STREAM triad ``a = b + s c`` in f32 as a Taichi kernel on ndarrays (they ran faster here than
    fields, so they give the stricter bound): 12 bytes per element in STREAM's count (two reads, one
    write); ``gbs_moved`` adds the write-allocate read of ``a``."""
    a, b, c = (ti.ndarray(ti.f32, n) for _ in range(3))

    @ti.kernel
    def fill(a: ti.types.ndarray(), b: ti.types.ndarray(), c: ti.types.ndarray()):
        for i in range(a.shape[0]):
            a[i] = 0.0
            b[i] = 1.0
            c[i] = 2.0

    @ti.kernel
    def triad(a: ti.types.ndarray(), b: ti.types.ndarray(), c: ti.types.ndarray(), s: ti.f32):
        for i in range(a.shape[0]):
            a[i] = b[i] + s * c[i]

    fill(a, b, c)
    start = time.perf_counter()
    triad(a, b, c, 3.0)
    ti.sync()
    compile_s = time.perf_counter() - start
    times = timer(lambda: [triad(a, b, c, 3.0) for _ in range(5)]) / 5
    assert float(a[n - 1]) == 7.0
    gbs = [12.0 * n / t / 1e9 for t in times]
    res = Result("triad", "triad", "-", f"{n:,} f32", "GB/s", float(np.median(gbs)), min(gbs), max(gbs),
                 timer.repeats, compile_s)
    # The write of `a` first reads its cache line (write-allocate): 16 B really move per element.
    # The ticks update x, v in place (no extra read), so the bound uses this traffic figure.
    res.extra["gbs_moved"] = res.value * 16 / 12
    return res


# -- NumPy versions of the physics ----------------------------------------------------------------
def np_step(accel, x, v, integrator: str, damp: float):
    """One tick of ``integrator`` (semi-implicit Euler or RK4) with ``accel(x, v)``, in place."""
    if integrator == "semi_implicit_euler":
        v += DT * accel(x, v)
        x += DT * v
    else:
        a0 = accel(x, v)
        x1, v1 = x + DT / 2 * v, v + DT / 2 * a0
        a1 = accel(x1, v1)
        x2, v2 = x + DT / 2 * v1, v + DT / 2 * a1
        a2 = accel(x2, v2)
        x3, v3 = x + DT * v2, v + DT * a2
        a3 = accel(x3, v3)
        x += DT / 6 * (v + 2 * v1 + 2 * v2 + v3)
        v += DT / 6 * (a0 + 2 * a1 + 2 * a2 + a3)
    if damp != 1.0:
        v *= np.float32(damp)


def fountain_accel(k1, k2, inv_m):
    def accel(x, v):
        speed = np.sqrt(np.einsum("ij,ij->i", v, v))
        return GRAVITY - (inv_m * (k1 + k2 * speed))[:, None] * v
    return accel


def springs_accel(side: int, stiffness: float, rest: float, anchors, inv_m: float):
    """Structural grid springs through array slices (the fastest NumPy form), top row pinned."""
    def accel(x, v):
        g = x.reshape(side, side, 2)
        f = np.zeros_like(g)
        for d in (g[:, 1:] - g[:, :-1], g[1:, :] - g[:-1, :]):
            length = np.sqrt(np.einsum("...k,...k->...", d, d))
            pull = ((length - rest) * (stiffness / length))[..., None] * d  # force on the first end
            if d.shape[0] == side:
                f[:, 1:] -= pull
                f[:, :-1] += pull
            else:
                f[1:, :] -= pull
                f[:-1, :] += pull
        f[0] -= stiffness * (g[0] - anchors)  # fixed springs of rest length 0
        return (GRAVITY + inv_m * f).reshape(-1, 2)
    return accel


def pairs_accel(pairs, n: int, stiffness: float, rest: float, fixed, anchors, inv_m: float):
    """Springs from a pair list, summed per particle with ``np.bincount`` (the general form, as in
    ``taichi_quantum.reference``); fixed springs of rest length 0 at ``anchors``."""
    a, b = pairs[:, 0], pairs[:, 1]

    def accel(x, v):
        d = x[a] - x[b]
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        f = ((rest - length) * (stiffness / length))[:, None] * d  # on a; -f on b
        out = np.empty_like(x)
        for k in range(2):
            out[:, k] = np.bincount(a, f[:, k], n) - np.bincount(b, f[:, k], n)
        out[fixed] -= stiffness * (x[fixed] - anchors)
        return (GRAVITY + inv_m * out).astype(np.float32)
    return accel


def charges_accel(q, k: float, eps: float, block: int = 256):
    """All-pairs softened Coulomb force in row blocks (bounded temporaries); unit mass."""
    kq = (k * q).astype(np.float32)

    def accel(x, v):
        out = np.empty_like(x)
        for lo in range(0, len(x), block):
            d = x[lo:lo + block, None, :] - x[None, :, :]
            r2 = np.einsum("ijk,ijk->ij", d, d)
            with np.errstate(divide="ignore", invalid="ignore"):
                c = np.where(r2 > 0, 1.0 / ((r2 + np.float32(eps)) * np.sqrt(r2)), np.float32(0.0))
            c *= kq[lo:lo + block, None] * q[None, :]
            out[lo:lo + block] = np.einsum("ij,ijk->ik", c, d)
        return out
    return accel


# -- engine workloads ------------------------------------------------------------------------------
def run_pair(name: str, size: str, unit: str, per_tick: float, timer: Timer, np_timer: Timer,
             world, integrator: str, accel, ticks: int, np_ticks: int, damp: float, variants=(),
             check_ticks: int = CHECK_TICKS) -> list:
    """Time the engine (``ticks`` per repeat) and NumPy (``np_ticks``) on the same start state, check
    them against each other after CHECK_TICKS ticks; per_tick converts s/tick into ``unit``.
    ``variants``: further (label, accel) NumPy forms, timed and checked the same way; the engine's
    ``vs_numpy`` is against the fastest NumPy form."""
    world.integrator = integrator
    x0 = world.positions().astype(np.float32)
    v0 = world.velocities().astype(np.float32)
    start = time.perf_counter()
    compile_world(world)
    compile_s = time.perf_counter() - start
    world.respawn(np.arange(world.count), x0, v0)
    for _ in range(check_ticks):
        world.tick(DT)
    errors = []
    for _, fn in (("numpy", accel),) + tuple(variants):
        x, v = x0.copy(), v0.copy()
        for _ in range(check_ticks):
            np_step(fn, x, v, integrator, damp)
        errors.append(state_error(world, x, v))
    world.respawn(np.arange(world.count), x0, v0)

    times = timer(lambda: [world.tick(DT) for _ in range(ticks)]) / ticks
    engine = Result(name, "engine", integrator, size, unit, *summary(times, per_tick), timer.repeats, compile_s)
    out = [engine]
    for (label, fn), err in zip((("numpy", accel),) + tuple(variants), errors):
        x, v = x0.copy(), v0.copy()
        np_times = np_timer(lambda: [np_step(fn, x, v, integrator, damp) for _ in range(np_ticks)],
                            warmup=0) / np_ticks
        out.append(Result(name, label, integrator, size, unit, *summary(np_times, per_tick), np_timer.repeats,
                          extra={"max_rel_diff": err, "agrees": bool(err <= CHECK_TOL)}))
        if err > CHECK_TOL:
            print(f"bench: {name}/{integrator}: {label} and the engine differ by {err:.3g} (> {CHECK_TOL})",
                  file=sys.stderr)
    engine.extra["vs_numpy"] = min(r.value for r in out[1:]) / engine.value
    engine.extra["max_rel_diff"] = max(errors)
    return out


def setup_fountain(n: int, integrator: str):
    """The fountain world and its NumPy form: gravity, per-particle drag and mass, damping 0.99."""
    rng = np.random.default_rng(1)
    x = rng.uniform(0.0, 1.0, (n, 2))
    v = np.stack([rng.uniform(-1.0, 1.0, n), rng.uniform(2.0, 8.0, n)], axis=1)
    mass = rng.uniform(0.5, 1.5, n)
    k1, k2 = rng.uniform(0.01, 0.05, n), rng.uniform(0.001, 0.01, n)
    world = tq.World(capacity=n, dim=2, integrator=integrator, damping=0.99, delta=DT)
    ids = world.add_particles(x, v, masses=mass)
    world.add(tq.Drag(ids, k1=k1, k2=k2))
    f32 = np.float32
    return world, [("numpy", fountain_accel(k1.astype(f32), k2.astype(f32), (1.0 / mass).astype(f32)))]


def setup_springs(side: int, integrator: str):
    """The side x side grid (right and down springs, rest = spacing), top row on fixed springs, sagged
    for 20 ticks so that every spring is stretched; NumPy as grid slices and as a pair list."""
    spacing, stiffness, mass = 0.01, 1000.0, 5e-3
    index = np.arange(side * side).reshape(side, side)
    gx, gy = np.meshgrid(np.arange(side), np.arange(side))
    x = np.stack([gx.ravel() * spacing, -gy.ravel() * spacing], axis=1)  # row 0 on top
    pairs = np.concatenate([np.stack([index[:, :-1].ravel(), index[:, 1:].ravel()], 1),
                            np.stack([index[:-1].ravel(), index[1:].ravel()], 1)])
    world = tq.World(capacity=side * side, dim=2, integrator=integrator, damping=0.9, delta=DT)
    world.add_particles(x, masses=mass)
    world.add(tq.Spring(pairs, stiffness=stiffness, rest_length=spacing))
    world.add(tq.FixedSpring(index[0], anchors=x[index[0]], stiffness=stiffness, rest_length=0.0))
    for _ in range(20):
        world.tick(DT)
    f32 = np.float32
    top = x[index[0]].astype(f32)
    return world, [("numpy", springs_accel(side, f32(stiffness), f32(spacing), top, f32(1.0 / mass))),
                   ("numpy-pairs", pairs_accel(pairs, side * side, f32(stiffness), f32(spacing), index[0], top,
                                               f32(1.0 / mass)))]


def setup_charges(n: int, integrator: str):
    """n unit masses uniform in the unit square, charges +1/-1 alternately, all-pairs magnetism."""
    rng = np.random.default_rng(2)
    x = rng.uniform(0.0, 1.0, (n, 2))
    q = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    k, eps = 1e-3, 1e-4
    world = tq.World(capacity=n, dim=2, integrator=integrator, gravity_enabled=False, delta=DT)
    ids = world.add_particles(x, masses=1.0, charges=q)
    world.add(tq.Magnetism(ids, k=k, eps=eps))
    return world, [("numpy", charges_accel(q.astype(np.float32), k, eps))]


def setup_small(n: int, integrator: str):
    """n = 10 particles with every generator registered."""
    rng = np.random.default_rng(3)
    x = rng.uniform(-1.0, 1.0, (n, 2))
    q = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    world = tq.World(capacity=n, dim=2, integrator=integrator, damping=0.9, delta=DT)
    ids = world.add_particles(x, masses=1.0, charges=q)
    world.add(tq.Drag(ids, k1=0.01, k2=0.001))
    world.add(tq.Spring(np.stack([ids[:-1], ids[1:]], axis=1), stiffness=10.0))
    world.add(tq.FixedSpring(ids[:1], anchors=x[:1], stiffness=10.0))
    world.add(tq.Magnetism(ids, k=1e-3, eps=1e-3))
    world.add(tq.FixedMagnetism(ids, position=(0.0, 0.0), charge=-1.0, k=1e-3, eps=1e-3))
    return world, []


def build_world(name: str, n: int, integrator: str):
    return globals()[f"setup_{name}"](n, integrator)[0]


def bench_fountain(n: int, integrators, timer: Timer, np_timer: Timer) -> list:
    out = []
    world, forms = setup_fountain(n, integrators[0])
    with world:
        for integrator in integrators:
            out += run_pair("fountain", f"{n:,}", "ns/particle-step", 1e9 / n, timer, np_timer, world,
                            integrator, forms[0][1], 10, 3, 0.99 ** DT, variants=forms[1:])
    return out


def bench_springs(side: int, integrators, timer: Timer, np_timer: Timer) -> list:
    out = []
    world, forms = setup_springs(side, integrators[0])
    with world:
        for integrator in integrators:
            out += run_pair("springs", f"{side}x{side}", "ns/particle-step", 1e9 / side ** 2, timer, np_timer,
                            world, integrator, forms[0][1], 10, 3, 0.9 ** DT, variants=forms[1:])
    return out


def bench_charges(n: int, integrators, timer: Timer, np_timer: Timer) -> list:
    out = []
    world, forms = setup_charges(n, integrators[0])
    with world:
        for integrator in integrators:
            evals = 4 if integrator == "rk4" else 1
            out += run_pair("charges", f"{n:,}", "ns/pair", 1e9 / (evals * n * (n - 1)), timer, np_timer,
                            world, integrator, forms[0][1], 2, 1, 1.0, check_ticks=2)
    return out


def bench_small(timer: Timer, np_timer: Timer) -> list:
    """10 particles with every generator, RK4: the per-tick cost of Python and the kernel launch;
    NumPy is the project's float64 reference, which handles every generator."""
    world, _ = setup_small(10, "rk4")
    with world:
        start = time.perf_counter()
        compile_world(world)
        compile_s = time.perf_counter() - start
        ref = Reference.from_world(world)
        for _ in range(CHECK_TICKS):
            world.tick(DT)
            ref.tick(DT)
        err = state_error(world, ref.x, ref.velocities())
        ticks = 200
        times = timer(lambda: [world.tick(DT) for _ in range(ticks)]) / ticks
        engine = Result("small", "engine", "rk4", "10, all generators", "µs/tick", *summary(times, 1e6),
                        timer.repeats, compile_s)
        np_times = np_timer(lambda: [ref.tick(DT) for _ in range(ticks)], warmup=0) / ticks
    numpy = Result("small", "numpy", "rk4", "10, all generators", "µs/tick", *summary(np_times, 1e6),
                   np_timer.repeats, extra={"max_rel_diff": err, "agrees": bool(err <= CHECK_TOL),
                                            "note": "taichi_quantum.reference (float64)"})
    engine.extra.update(vs_numpy=numpy.value / engine.value, max_rel_diff=err)
    return [engine, numpy]


# -- scenes ----------------------------------------------------------------------------------------
SCENE_RUNS = (  # (module, particles, delta): the scene's defaults, then the 240 Hz targets
    ("fountain", None, None), ("charges", None, None), ("springs", None, None),
    ("fountain", 100_000, 1 / 240), ("charges", 4096, 1 / 240), ("springs", 16384, 1 / 240),
)


#: Untimed frames first: they compile the tick and the scene's divergence checks (every 4-8 ticks).
SCENE_WARMUP = 12
SCENE_PROFILE_FRAMES = 20


def load_scenes():
    """The scene classes, or None when scenes/ is not importable."""
    try:
        from scenes import app, charges, fountain, springs
    except ImportError:
        return None
    return app, {"fountain": fountain.Fountain, "charges": charges.Charges, "springs": springs.Springs}


def bench_scenes(frames: int) -> list:
    """Each scene off screen without drawing: its per-frame work (input, emission, simulate, walls)
    with 60 Hz frames, as the app's ``sim_ms`` measures it."""
    loaded = load_scenes()
    if loaded is None:
        print("bench: scenes/ not importable, scene workloads skipped", file=sys.stderr)
        return []
    app, classes = loaded
    out = []
    for name, particles, delta in SCENE_RUNS:
        cls = classes[name]
        opts = app.Options(particles=particles or cls.default_particles, integrator=cls.default_integrator,
                           delta=delta or cls.default_delta, size=cls.default_size)
        start = time.perf_counter()
        scene = cls(opts)
        try:
            script = app.ScriptedInput(cls.script)
            world = scene.world
            frame_dt = app.OFFSCREEN_FRAME_DT
            times, ticks = [], []
            compile_s = None
            for frame in range(SCENE_WARMUP + frames):
                inp = script.poll(frame)
                scene.handle(inp, scene.view.to_world(inp.pointer), False)
                t0 = time.perf_counter()
                scene.before_simulate(frame_dt)
                ticks.append(world.simulate(frame_dt))
                scene.after_simulate()
                ti.sync()
                if frame == SCENE_WARMUP - 1:
                    compile_s = time.perf_counter() - start  # build + warm-up frames (compiles)
                elif frame >= SCENE_WARMUP:
                    times.append(time.perf_counter() - t0)
            times = np.array(times)
            ticks = ticks[SCENE_WARMUP:]
            fps = 1.0 / times
            tick_rate = np.array(ticks) / times
            label = "default" if particles is None else "target"
            res = Result(f"scene:{name}", "scene", world.integrator,
                         f"{world.count:,} ({label}, {1 / world.delta:.0f} Hz ticks)", "frames/s",
                         float(np.median(fps)), float(fps.min()), float(fps.max()), frames, compile_s,
                         extra={"ticks_per_s": float(np.median(tick_rate)), "ticks_per_frame": int(np.median(ticks)),
                                "frame_ms": float(np.median(times) * 1e3), "delta": world.delta,
                                "particles": world.count, "kind": label})
            if name == "springs":
                res.extra["grid"] = f"{scene.cols}x{scene.rows}"
            if particles is not None:  # the 240 Hz targets: where a frame's time goes (cProfile)
                profiler = cProfile.Profile()
                profiler.enable()
                for frame in range(SCENE_WARMUP + frames, SCENE_WARMUP + frames + SCENE_PROFILE_FRAMES):
                    inp = script.poll(frame)
                    scene.handle(inp, scene.view.to_world(inp.pointer), False)
                    scene.before_simulate(frame_dt)
                    world.simulate(frame_dt)
                    scene.after_simulate()
                profiler.disable()
                res.extra["profile"] = top_functions(profiler, SCENE_PROFILE_FRAMES)
            out.append(res)
        finally:
            scene.close()
    return out


def top_functions(profiler, frames: int, count: int = 10) -> str:
    """The functions with the most own time in a cProfile run, in ms per frame."""
    stats = pstats.Stats(profiler)
    rows = sorted(stats.stats.items(), key=lambda item: -item[1][2])[:count]
    lines = [f"{'own ms/frame':>12} {'total ms/frame':>14} {'calls/frame':>11}  function"]
    for (path, line, func), (_, calls, own, total, _) in rows:
        where = f"{Path(path).name}:{line}" if line else path
        lines.append(f"{own / frames * 1e3:12.3f} {total / frames * 1e3:14.3f} {calls / frames:11.1f}  {func} ({where})")
    return "\n".join(lines)


def bench_startup() -> list:
    """Start-up to the first frame of each scene off screen (its own ``first_frame_s``, measured from
    the scene module's import), cold (empty offline cache) and warm (cache filled by the cold run)."""
    if load_scenes() is None:
        return []
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("fountain", "charges", "springs"):
            cache = os.path.join(tmp, f"cache_{name}")
            for kind in ("cold", "warm"):
                frames = os.path.join(tmp, f"{name}_{kind}")
                env = dict(os.environ, TI_OFFLINE_CACHE="1", TI_OFFLINE_CACHE_FILE_PATH=cache)
                start = time.perf_counter()
                proc = subprocess.run([sys.executable, "-m", f"scenes.{name}", "--offscreen", "--frames", "1",
                                       "--out", frames], cwd=ROOT, env=env, capture_output=True, text=True)
                wall = time.perf_counter() - start
                if proc.returncode != 0:
                    print(f"bench: scenes.{name} failed: {proc.stderr.strip()[-300:]}", file=sys.stderr)
                    continue
                with open(os.path.join(frames, f"{name}_summary.json")) as fh:
                    info = json.load(fh)
                first = info["first_frame_s"]
                out.append(Result(f"startup:{name}", "scene", info["integrator"], f"{info['particles']:,} ({kind})",
                                  "s to first frame", first, first, first, 1,
                                  extra={"process_s": wall, "renderer": info["renderer"], "kind": kind}))
    return out


# -- profile ---------------------------------------------------------------------------------------
def profile_worlds(args):
    """(label, world, integrator) for the kernel profile: the table's engine workloads, rebuilt."""
    for name, n in (("fountain", args.fountain), ("springs", args.springs), ("charges", args.charges)):
        if name not in args.workloads:
            continue
        for integrator in args.integrators:
            yield f"{name}, {integrator}", n, integrator
    if "small" in args.workloads:
        yield "small, rk4", 10, "rk4"


def kernel_profile(args) -> tuple:
    """Taichi's kernel profiler (``ti.init(kernel_profiler=True)``) over a few ticks of each engine
    workload, in a re-initialised runtime (the profiler synchronises every launch, so its timings
    are not the table's): device time per tick next to the wall time per tick, and the per-kernel
    table that ``ti.profiler.print_kernel_profiler_info`` prints. Returns (Markdown, {label: (wall s,
    kernel s) per tick})."""
    tq.init(arch=args.arch, precision="f32", threads=args.threads, kernel_profiler=True)
    text, stats = io.StringIO(), {}
    for label, n, integrator in profile_worlds(args):
        with build_world(label.split(",")[0], n, integrator) as world:
            ticks = {"fountain": 20, "springs": 20, "charges": 3}.get(label.split(",")[0], 200)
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
        text.write(f"\n#### {label} ({n:,}{'x' + str(n) if label.startswith('springs') else ''}; {ticks} ticks)\n\n"
                   f"wall {wall * 1e3:.3f} ms/tick, kernels {device * 1e3:.3f} ms/tick "
                   f"({device / wall:.0%} of the tick is kernel time)\n\n```\n{buf.getvalue().strip()}\n```\n")
    return text.getvalue(), stats


# -- targets and output ----------------------------------------------------------------------------
def find(results, workload, impl="engine", integrator=None, kind=None):
    for r in results:
        if r.workload == workload and r.impl == impl and (integrator is None or r.integrator == integrator) \
                and (kind is None or r.extra.get("kind") == kind):
            return r
    return None


def targets(results) -> list:
    """(target, measured, met) rows of issue 6's targets that this run measured."""
    rows = []
    triad = find(results, "triad", "triad")
    fe = find(results, "fountain", integrator="semi_implicit_euler")
    fr = find(results, "fountain", integrator="rk4")
    if fe and triad:
        moved = triad.extra["gbs_moved"]
        bound = FOUNTAIN_BYTES / moved  # ns (bytes / GB/s)
        ratio = fe.value / bound
        rows.append(("fountain, semi-implicit Euler: <= 1.3x the bandwidth bound",
                     f"{fe.value:.2f} ns vs bound {bound:.2f} ns ({FOUNTAIN_BYTES} B / {moved:.2f} GB/s, the triad's "
                     f"bytes moved incl. write-allocate; STREAM's 12 B count: {triad.value:.2f} GB/s, bound "
                     f"{FOUNTAIN_BYTES / triad.value:.2f} ns): {ratio:.2f}x", ratio <= 1.3))
    if fe:
        rows.append(("fountain, semi-implicit Euler: >= 4x faster than NumPy",
                     f"{fe.extra['vs_numpy']:.1f}x", fe.extra["vs_numpy"] >= 4))
    if fe and fr:
        ratio = fr.value / fe.value
        rows.append(("fountain, RK4: <= 2.5x semi-implicit Euler", f"{fr.value:.2f} / {fe.value:.2f} ns = {ratio:.2f}x",
                     ratio <= 2.5))
    se = find(results, "springs", integrator="semi_implicit_euler")
    sr = find(results, "springs", integrator="rk4")
    if se:
        rows.append(("springs, semi-implicit Euler: >= 8x faster than NumPy", f"{se.extra['vs_numpy']:.1f}x",
                     se.extra["vs_numpy"] >= 8))
    if se and sr:
        ratio = sr.value / se.value
        rows.append(("springs, RK4: <= 5x semi-implicit Euler", f"{sr.value:.1f} / {se.value:.1f} ns = {ratio:.2f}x",
                     ratio <= 5))
    for integrator in BENCH_INTEGRATORS:
        c = find(results, "charges", integrator=integrator)
        if c:
            rows.append((f"charges, {integrator}: <= 0.5 ns per pair", f"{c.value:.3f} ns", c.value <= 0.5))
            rows.append((f"charges, {integrator}: >= 20x faster than NumPy", f"{c.extra['vs_numpy']:.1f}x",
                         c.extra["vs_numpy"] >= 20))
    sm = find(results, "small")
    if sm:
        rows.append(("small, RK4: <= 150 µs per tick", f"{sm.value:.1f} µs", sm.value <= 150))
    for name in ("fountain", "charges", "springs"):
        s = find(results, f"scene:{name}", "scene", kind="target")
        if s:
            rows.append((f"scene {name} at {s.extra['particles']:,}, 240 Hz ticks: >= 60 frames/s (simulation)",
                         f"{s.value:.1f} frames/s ({s.extra['frame_ms']:.2f} ms/frame)", s.value >= 60))
    for kind, limit in (("cold", 5.0), ("warm", 2.0)):
        for name in ("fountain", "charges", "springs"):
            s = find(results, f"startup:{name}", "scene", kind=kind)
            if s:
                rows.append((f"scene {name} {kind} start to first frame: < {limit:g} s", f"{s.value:.2f} s",
                             s.value < limit))
    for r in results:
        if r.impl.startswith("numpy") and not r.extra.get("agrees", True):
            rows.append((f"{r.workload}/{r.integrator}: NumPy agrees with the engine (rel. {CHECK_TOL:g})",
                         f"{r.extra['max_rel_diff']:.2g}", False))
    return rows


#: Bytes one fused semi-implicit Euler tick of the fountain must move per particle: read x, v
#: (2 x 8 B), inv_mass (4 B), the drag's k1, k2 (8 B); write x, v (16 B).
FOUNTAIN_BYTES = 44


def fmt(value: float) -> str:
    if value == 0 or not math.isfinite(value):
        return f"{value}"
    digits = max(0, 2 - int(math.floor(math.log10(abs(value)))))
    return f"{value:,.{min(digits, 3)}f}"


def markdown(results) -> str:
    lines = ["| workload | implementation | integrator | size | median | min-max | unit | compile/start (s) | notes |",
             "|---|---|---|---|---:|---:|---|---:|---|"]
    for r in results:
        notes = []
        if "vs_numpy" in r.extra:
            notes.append(f"{r.extra['vs_numpy']:.1f}x NumPy")
        if "max_rel_diff" in r.extra and r.impl.startswith("numpy"):
            notes.append(f"state vs engine after {CHECK_TICKS} ticks: {r.extra['max_rel_diff']:.1e} rel")
        if "ticks_per_s" in r.extra:
            notes.append(f"{r.extra['ticks_per_s']:,.0f} ticks/s, {r.extra['ticks_per_frame']} ticks/frame, "
                         f"{r.extra['frame_ms']:.2f} ms/frame")
        if "grid" in r.extra:
            notes.append(f"grid {r.extra['grid']}")
        if "process_s" in r.extra:
            notes.append(f"whole process {r.extra['process_s']:.2f} s, renderer {r.extra['renderer']}")
        if "gbs_moved" in r.extra:
            notes.append(f"STREAM count (12 B/element); {r.extra['gbs_moved']:.2f} GB/s moved incl. write-allocate")
        if "note" in r.extra:
            notes.append(r.extra["note"])
        comp = "" if r.compile_s is None else f"{r.compile_s:.2f}"
        lines.append(f"| {r.workload} | {r.impl} | {r.integrator} | {r.size} | {fmt(r.value)} | "
                     f"{fmt(r.low)}-{fmt(r.high)} | {r.unit} | {comp} | {'; '.join(notes)} |")
    return "\n".join(lines) + "\n"


def targets_markdown(rows) -> str:
    lines = ["| target (issue 6) | measured | met |", "|---|---|---|"]
    lines += [f"| {t} | {m} | {'yes' if ok else '**no**'} |" for t, m, ok in rows]
    return "\n".join(lines) + "\n"


def load_average() -> tuple:
    """The 1/5/15-minute load averages (other work on the machine skews every timing)."""
    return os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3


def machine(load_start: tuple) -> str:
    cpu = "unknown CPU"
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), cpu)
    end = load_average()
    return (f"{cpu} ({platform.machine()}), {os.cpu_count()} CPUs, Python {platform.python_version()}, "
            f"Taichi {'.'.join(map(str, ti.__version__))}, NumPy {np.__version__}; load average (1/5/15 min) "
            f"{load_start[0]:.2f} / {load_start[1]:.2f} / {load_start[2]:.2f} at the start, "
            f"{end[0]:.2f} / {end[1]:.2f} / {end[2]:.2f} at the end")


def write_doc(path: Path, results, rows, profile: str, stats: dict, command: str, started: float,
              load_start: tuple) -> None:
    notes = limits(results, rows, stats)
    text = (f"# Benchmarks\n\nGenerated by `{command}` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime(started))} "
            f"({time.time() - started:.0f} s). Machine: {machine(load_start)}.\n\n"
            "All engine numbers go through the public API (`tq.World`, `world.tick(1e-3)`), f32, CPU backend; "
            "kernels are compiled before timing by a warm-up tick and one divergence check (their time is the compile "
            "column; for the scenes: building the scene and 12 warm-up frames); the value is "
            "the median of the repeats, with their min-max. NumPy runs the same physics in float32 (small: the "
            "float64 `taichi_quantum.reference`), from the same start state, and its state after "
            f"{CHECK_TICKS} ticks is compared with the engine's in the same run (notes column).\n\n"
            f"## Results\n\n{markdown(results)}\n## Targets\n\n{targets_markdown(rows)}\n{notes}\n"
            f"{OPTIMISATIONS}")
    scene_profiles = [r for r in results if "profile" in r.extra]
    if scene_profiles:
        text += ("\n## Scene profiles (same command, cProfile over "
                 f"{SCENE_PROFILE_FRAMES} frames of each 240 Hz target, after the timed frames)\n\n"
                 "Own time of the busiest functions: the engine's kernels appear as Taichi's `launch_kernel`, the "
                 "scene's NumPy work under its own name.\n")
        for r in scene_profiles:
            text += f"\n#### {r.workload}, {r.size}\n\n```\n{r.extra['profile']}\n```\n"
    if profile:
        text += ("\n## Kernel profile (same command, `ti.init(kernel_profiler=True)`, a few ticks per "
                 "workload)\n\nPer-kernel device time; compare it with the table's time per tick to see how much "
                 f"is launch and Python overhead.\n{profile}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


#: Before/after of each engine optimisation, recorded once (not re-measured by this command): the
#: same bench command run on the engine of each commit, in one session, 2026-12-13 20:53 UTC, load
#: average about 2 (a test suite of another session held one core throughout).
OPTIMISATIONS = """## Optimisations (before/after, recorded once)

Command, run on the engine of each commit in turn (this `bench.py`):
`python -m taichi_quantum.bench --no-write --workload fountain --workload charges --workload small
--integrator semi_implicit_euler --repeats 5`, 2026-12-13 20:53 UTC, load average about 2 (another
session's test suite held one core the whole time, so all four rows saw the same conditions).

| commit | change | fountain Euler (ns/particle-step) | charges Euler (ns/pair) | small RK4 (µs/tick) |
|---|---|---:|---:|---:|
| 3d6a51b | before (engine as found) | 7.11 | 3.39 | 121 |
| 91ce289 | Magnetism: unit-stride gather for contiguous ids, branch-free Coulomb law (the all-pairs loop vectorises) | 6.94 | 1.71 | 147 |
| 291d6ed | ParticleState: inv_mass and charge in arrays of their own (no 16-byte struct per particle) | 6.96 | 1.30 | 150 |
| 4411ead | StageKernels: worlds of at most 128 particles run their tick loops serially (no thread-pool wake-up per loop) | 7.12 | 1.27 | 98.0 |

Kept: all four. The layout change did not move the fountain measurably (its tick is within the
bandwidth bound either way) but cut the charges' pair loop by a quarter. Tried and dropped (no gain
measured): a per-entry copy of the spring law in CSR order, and 4- or 8-particle blocking or a
branch-free acceleration in the fused RK4 loop.
"""


def limits(results, rows, stats: dict) -> str:
    """What limits each target this run did not meet, from this run's numbers and kernel profile."""
    failed = [t for t, _, ok in rows if not ok]
    if not failed:
        return "Every target measured in this run is met.\n"
    out = ["## What limits the targets not met\n"]

    def share(label):
        wall, device = stats.get(label, (math.nan, math.nan))
        return (f"the kernel profile below shows {device * 1e3:.3f} ms of kernel time in a {wall * 1e3:.3f} ms "
                f"tick ({device / wall:.0%})") if label in stats else "(no kernel profile in this run)"

    fe, fr = find(results, "fountain", integrator="semi_implicit_euler"), find(results, "fountain", integrator="rk4")
    if any(t.startswith("fountain, RK4") for t in failed) and fe and fr:
        out.append(
            f"- **fountain, RK4 ({fr.value:.2f} ns vs {fe.value:.2f} ns for Euler).** RK4 is already one fused "
            "loop: the four stages stay in registers and the tick moves exactly the bytes of an Euler tick "
            f"(one `rk4` range-for task in the profile; {share('fountain, rk4')}). What it pays is arithmetic: "
            "four drag evaluations, each a `sqrt` for |v| whose result the next stage needs, so every "
            "particle is a chain of four dependent square roots plus ~60 flops. Taichi's CPU backend "
            "compiles the loop body per particle without vectorising across particles (the optimised LLVM "
            "IR of the loop has only `<2 x float>` operations, the (x, y) pair); interleaving 4 or 8 "
            "particles per iteration by hand, or a branch-free acceleration, gave no gain (measured with a "
            "stand-alone copy of the loop). Euler is bound by memory, RK4 by the core, so their ratio is "
            "the ratio of compute to bandwidth on this CPU, not a memory effect; this VM's low bandwidth "
            "(see the triad) makes the ratio larger than on a machine with more bandwidth per core.\n")
    if any(t.startswith("fountain, semi-implicit Euler: <=") for t in failed) and fe:
        out.append(f"- **fountain, Euler vs the bandwidth bound.** {share('fountain, semi_implicit_euler')}; "
                   "the tick is one loop that reads and writes each particle once.\n")
    se = find(results, "springs", integrator="semi_implicit_euler")
    if any(t.startswith("springs") for t in failed) and se:
        out.append(
            f"- **springs ({se.value:.1f} ns per particle-step with Euler, {se.extra['vs_numpy']:.1f}x the "
            "grid-slice NumPy).** The force is gathered per "
            "particle through the CSR adjacency (offsets, the other end, the spring's stiffness and rest "
            "length: three dependent loads, then a `sqrt` and a divide per spring, about four springs per "
            "particle), and a coupled tick needs two loops (forces of all particles, then the update) "
            f"because no particle may move before every force is known; {share('springs, semi_implicit_euler')}. "
            "The NumPy form it is compared with is not the general one: it uses the grid's structure "
            "(array slices, no index arrays), the fastest NumPy can do; the general pair-list NumPy "
            "(`numpy-pairs`) is in the table too, and the engine is several times faster than that one. "
            "A per-entry copy of the spring law (no `spring_of` indirection) was tried and measured no "
            "faster (one thread, CPU time: 29-35 against 28-29 ns per particle-step), so it was dropped. "
            f"RK4 runs four such gathers plus the writes of the stage rows ({share('springs, rk4')}).\n")
    for integrator in BENCH_INTEGRATORS:
        c = find(results, "charges", integrator=integrator)
        if c and any(t.startswith(f"charges, {integrator}") for t in failed):
            out.append(
                f"- **charges, {integrator} ({c.value:.3f} ns per pair).** The tick is all kernel time "
                f"({share('charges, ' + integrator)}), in the all-pairs loop. That loop is vectorised 8-wide "
                "(a stand-alone copy's optimised LLVM IR has `<8 x float>` `sqrt` and `fdiv`): one square root "
                "and one division per pair, unit-stride loads of positions and charges (this CPU, AMD EPYC "
                "Zen 1, runs 256-bit square roots and divides as two 128-bit halves). Positions are stored "
                "as (x, y) pairs, so the vector loop also deinterleaves them; a stand-alone kernel of the "
                "same form ran no faster than the engine, so the gap to the issue's 0.43 ns is not in the "
                "engine's structure, and what exactly the hand-written kernel did differently is not known "
                "here. Halving the work with Newton's third law would need a scatter of the reaction "
                "forces (float atomics, not reproducible) or a tiled reduction; neither is done.\n")
    sm = find(results, "small")
    if sm and any(t.startswith("small") for t in failed):
        out.append(
            f"- **small ({sm.value:.1f} µs per tick).** Ten particles are no work: the tick is one kernel "
            f"launch, and {share('small, rk4')}; the rest is Taichi's Python-side launch (argument "
            "packing, the compiled-kernel lookup) and the world's clock bookkeeping.\n")
    for name in ("fountain", "charges", "springs"):
        sc = find(results, f"scene:{name}", "scene", kind="target")
        if sc and any(t.startswith(f"scene {name} at") for t in failed):
            msg = (f"- **scene {name} at {sc.extra['particles']:,} ({sc.value:.1f} frames/s).** A 60 Hz frame "
                   f"runs {sc.extra['ticks_per_frame']} ticks and takes {sc.extra['frame_ms']:.1f} ms. ")
            c = find(results, "charges", integrator=sc.integrator)
            if name == "charges" and c:
                n = sc.extra["particles"]
                msg += (f"At {c.value:.3f} ns per pair (the charges workload) the pair forces alone cost "
                        f"{c.value * n * (n - 1) * 1e-6:.1f} ms per tick; 60 frames/s with 4 ticks per frame "
                        f"needs {1e3 / 240 / (n * (n - 1)) * 1e6:.3f} ns per pair.")
            out.append(msg + "\n")
    for kind in ("cold", "warm"):
        for name in ("fountain", "charges", "springs"):
            st = find(results, f"startup:{name}", "scene", kind=kind)
            if st and any(t.startswith(f"scene {name} {kind}") for t in failed):
                out.append(f"- **{name} {kind} start ({st.value:.2f} s).** Measured from the scene module's import "
                           "to the first written frame: importing Taichi, `ti.init`, building the world, compiling "
                           "(or loading from the offline cache) the tick, painter and GGUI kernels, and the first "
                           "draw with software Vulkan.\n")
    return "\n".join(out)


# -- command line ----------------------------------------------------------------------------------
def parse_args(argv=None) -> argparse.Namespace:
    p = OneLineParser(prog="python -m taichi_quantum.bench",
                description="Benchmark the engine against NumPy and the memory-bandwidth bound.")
    p.add_argument("--workload", action="append", choices=WORKLOADS,
                   help="run only this workload (repeatable; default: all)")
    p.add_argument("--integrator", action="append", choices=BENCH_INTEGRATORS,
                   help="only this integrator for fountain/springs/charges (repeatable; default: both)")
    p.add_argument("--json", action="store_true", help="print one JSON object per result instead of the table")
    p.add_argument("--repeats", type=positive_int, default=7, help="timed repeats per measurement (default 7)")
    p.add_argument("--threads", type=positive_int, default=None, help="CPU threads for Taichi (default: all)")
    p.add_argument("--arch", choices=("cpu", "cuda", "vulkan", "metal", "opengl"), default="cpu",
                   help="Taichi backend (default cpu)")
    p.add_argument("--fountain", type=positive_int, default=1_000_000, help="fountain particles (default 1,000,000)")
    p.add_argument("--springs", type=positive_int, default=256, help="springs grid side (default 256)")
    p.add_argument("--charges", type=positive_int, default=4096, help="charged particles (default 4096)")
    p.add_argument("--triad", type=positive_int, default=1 << 24, help="triad array length (default 2^24)")
    p.add_argument("--frames", type=positive_int, default=60, help="timed frames per scene (default 60)")
    p.add_argument("--profile", action="store_true", help="also run Taichi's kernel profiler (on for a full run)")
    p.add_argument("--output", default=None,
                   help="write the Markdown report here (default: docs/benchmarks.md for a full run, none otherwise)")
    p.add_argument("--no-write", action="store_true", help="do not write docs/benchmarks.md")
    args = p.parse_args(argv)
    if args.charges < 2 or args.springs < 2:
        p.error("--charges and --springs must be >= 2")
    full = args.workload is None and args.integrator is None
    args.workloads = tuple(args.workload or WORKLOADS)
    args.integrators = tuple(dict.fromkeys(args.integrator or BENCH_INTEGRATORS))
    args.profile = args.profile or full
    args.output = None if args.no_write else (args.output or (str(DOC) if full else None))
    if args.output:
        check_output_file(p, args.output)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    started, load_start = time.time(), load_average()
    command = "python -m taichi_quantum.bench" + ("" if argv is None and len(sys.argv) == 1 else
                                                  " " + " ".join(sys.argv[1:] if argv is None else argv))
    tq.init(arch=args.arch, precision="f32", threads=args.threads)
    timer, np_timer = Timer(args.repeats), Timer(max(3, args.repeats // 2))
    results: list[Result] = []

    def emit(new):
        for r in new:
            results.append(r)
            if args.json:
                print(json.dumps(asdict(r)), flush=True)

    w, it = args.workloads, args.integrators
    if "triad" in w:
        emit([bench_triad(timer, args.triad)])
    if "fountain" in w:
        emit(bench_fountain(args.fountain, it, timer, np_timer))
    if "springs" in w:
        emit(bench_springs(args.springs, it, timer, np_timer))
    if "charges" in w:
        emit(bench_charges(args.charges, it, Timer(max(3, args.repeats // 2)), Timer(3)))
    if "small" in w:
        emit(bench_small(timer, np_timer))
    if "scenes" in w:
        emit(bench_scenes(args.frames))
    if "startup" in w:
        emit(bench_startup())
    rows = targets(results)
    if not args.json:
        print(markdown(results))
        print(targets_markdown(rows))
    profile, stats = kernel_profile(args) if args.profile else ("", {})
    if args.profile and not args.json:
        print(profile)
    if args.output:
        write_doc(Path(args.output), results, rows, profile, stats, command, started, load_start)
        if not args.json:
            print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
