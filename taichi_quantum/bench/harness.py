"""The measuring harness: timer and summary, the result row, compiling a world before timing, the
engine-vs-NumPy pair run, the bandwidth bound (triad), and what the machine was doing."""

import contextlib
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import taichi as ti

from taichi_quantum.cli import positive_int

from .baselines import np_step

#: Tick (s) of every engine workload (``world.tick(DT)``); the scenes use their own (240 Hz).
DT = 1e-3
#: The integrators the workloads are defined for (the scenes use their own defaults).
BENCH_INTEGRATORS = ("semi_implicit_euler", "rk4")
CHECK_TICKS = 5  # ticks after which the NumPy state is compared with the engine's
CHECK_TOL = 2e-4  # float32 tolerance of that comparison, relative to the state's scale
ROUNDS = 3  # interleaved timing rounds of the engine and its peers
#: Scene rows (``python -m scenes.bench``): untimed frames first (they compile the tick and the
#: scene's divergence checks, every 4-8 ticks), then the timed frames, then the cProfile frames.
SCENE_WARMUP = 12
SCENE_PROFILE_FRAMES = 20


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
    """Median and min-max of a function's run time over repeats (after a warm-up call); ``setup``,
    if given, runs untimed before every call (a reset of the state)."""

    def __init__(self, repeats: int):
        self.repeats = repeats

    def __call__(self, fn, warmup: int = 1, setup: Callable | None = None) -> np.ndarray:
        for _ in range(warmup):
            if setup:
                setup()
            fn()
        ti.sync()
        times = []
        for _ in range(self.repeats):
            if setup:
                setup()
                ti.sync()
            start = time.perf_counter()
            fn()
            ti.sync()
            times.append(time.perf_counter() - start)
        return np.array(times)


def summary(times: np.ndarray, scale: float) -> tuple:
    """(median, min, max) of ``times * scale``."""
    t = times * scale
    return float(np.median(t)), float(t.min()), float(t.max())


def compile_world(world) -> float:
    """Compile everything a timed tick can launch: the tick kernel and the divergence check run every
    ``check_every`` ticks (its first call takes the energy reference, the second compares with it).
    Returns the time it took (s)."""
    start = time.perf_counter()
    world.tick(DT)
    world.check_divergence()
    world.check_divergence()
    ti.sync()
    return time.perf_counter() - start


def state_error(world, x, v) -> float:
    """Largest difference between the engine's state and (x, v), relative to the state's scale."""
    ex = np.abs(world.positions() - x).max() / max(np.abs(x).max(), 1e-30)
    ev = np.abs(world.velocities() - v).max() / max(np.abs(v).max(), 1e-30)
    return float(max(ex, ev))


# -- the bandwidth bound ---------------------------------------------------------------------------
@ti.kernel
def _fill(a: ti.types.ndarray(), b: ti.types.ndarray(), c: ti.types.ndarray()):
    for i in range(a.shape[0]):
        a[i] = 0.0
        b[i] = 1.0
        c[i] = 2.0


@ti.kernel
def _triad(a: ti.types.ndarray(), b: ti.types.ndarray(), c: ti.types.ndarray(), s: ti.f32):
    for i in range(a.shape[0]):
        a[i] = b[i] + s * c[i]


def bench_triad(timer: Timer, n: int) -> Result:
    """STREAM triad ``a = b + s c`` in f32 as a Taichi kernel on ndarrays (they ran faster here than
    fields, so they give the stricter bound): 12 bytes per element in STREAM's count (two reads, one
    write); ``gbs_moved`` adds the write-allocate read of ``a``."""
    a, b, c = (ti.ndarray(ti.f32, n) for _ in range(3))
    _fill(a, b, c)
    start = time.perf_counter()
    _triad(a, b, c, 3.0)
    ti.sync()
    compile_s = time.perf_counter() - start
    times = timer(lambda: [_triad(a, b, c, 3.0) for _ in range(5)]) / 5
    assert float(a[n - 1]) == 7.0
    gbs = [12.0 * n / t / 1e9 for t in times]
    res = Result("triad", "triad", "-", f"{n:,} f32", "GB/s", float(np.median(gbs)), min(gbs), max(gbs),
                 timer.repeats, compile_s)
    # The write of `a` first reads its cache line (write-allocate): 16 B really move per element.
    # The ticks update x, v in place (no extra read), so the bound uses this traffic figure.
    res.extra["gbs_moved"] = res.value * 16 / 12
    return res


# -- the launch overhead ---------------------------------------------------------------------------
@ti.data_oriented
class BareLaunch:
    """The smallest kernel worth the name: one scalar argument, a 16-element loop writing a field.
    Its launch time is the unit of the ``overhead`` workload. ``launch_serial`` is the same kernel
    with its loop serialized: no hand-off to Taichi's thread pool, which is how a serial world's
    tick kernel runs. The hand-off waits for a pool thread to wake, which on a virtual machine
    costs tens of µs when its CPUs idle and far less when they are busy, so ``launch`` is the
    machine's parallel-launch cost and ``launch_serial`` the launch alone."""

    def __init__(self):
        fb = ti.FieldsBuilder()
        self.out = ti.field(ti.f32)
        fb.dense(ti.i, 16).place(self.out)
        self._tree = fb.finalize()

    @ti.kernel
    def launch(self, s: ti.f32):
        for i in range(16):
            self.out[i] = s * i

    @ti.kernel
    def launch_serial(self, s: ti.f32):
        ti.loop_config(serialize=True)
        for i in range(16):
            self.out[i] = s * i

    def close(self) -> None:
        self._tree.destroy()


# -- engine against NumPy ----------------------------------------------------------------------------
@dataclass(frozen=True)
class PairWorkload:
    """An engine workload timed against NumPy forms of the same physics (see :func:`run_pair`).

    ``setup(n, integrator) -> (world, [(label, accel), ...])`` builds the world and the NumPy
    accelerations (the first is the reference form); ``n`` is a particle count, or the side of the
    grid (``grid``); ``pairs``: the unit counts particle pairs, not particles."""
    name: str
    setup: Callable
    unit: str
    ticks: int  # engine ticks per timed repeat
    np_ticks: int  # NumPy ticks per timed repeat
    damping: float  # the world's damping; NumPy applies damping ** DT per tick
    check_ticks: int = CHECK_TICKS
    profile_ticks: int = 20  # ticks under the kernel profiler
    grid: bool = False
    pairs: bool = False

    def size(self, n: int) -> str:
        return f"{n}x{n}" if self.grid else f"{n:,}"

    def per_tick(self, n: int, integrator: str) -> float:
        """Factor from s/tick to ``unit`` (ns per particle-step or per pair evaluation)."""
        if self.pairs:
            evals = 4 if integrator == "rk4" else 1
            return 1e9 / (evals * n * (n - 1))
        return 1e9 / (n * n if self.grid else n)


def run_pair(work: PairWorkload, n: int, world, integrator: str, forms, timer: Timer, np_timer: Timer,
             params: dict | None = None, peer_classes=()) -> list:
    """Time the engine (``work.ticks`` per repeat), each NumPy form of ``forms`` (``np_ticks``) and
    each peer of ``peer_classes`` (see ``peers``; built from ``params``) on the same start state,
    after checking them against the engine after ``work.check_ticks`` ticks. The engine and the
    peers are timed in ``ROUNDS`` interleaved rounds (the machine's load drifts), NumPy once. The
    engine's ``vs_numpy`` is against the fastest NumPy form, ``vs_<peer>`` against each peer."""
    world.integrator = integrator
    damp = work.damping ** DT
    x0 = world.positions().astype(np.float32)
    v0 = world.velocities().astype(np.float32)
    compile_s = compile_world(world)
    world.respawn(np.arange(world.count), x0, v0)
    for _ in range(work.check_ticks):
        world.tick(DT)
    errors = []
    for _, fn in forms:
        x, v = x0.copy(), v0.copy()
        for _ in range(work.check_ticks):
            np_step(fn, x, v, integrator, DT, damp)
        errors.append(state_error(world, x, v))
    peers = []
    for cls in peer_classes:
        start = time.perf_counter()
        peer = cls(work.name, integrator, params, x0, v0, DT, damp)
        peer.step(work.check_ticks)
        peer.sync()
        peers.append((peer, time.perf_counter() - start, state_error(world, *peer.state())))
        peer.load(x0, v0)
    world.respawn(np.arange(world.count), x0, v0)

    size, per_tick = work.size(n), work.per_tick(n, integrator)
    round_timer = Timer(max(2, -(-timer.repeats // ROUNDS)))
    times, peer_times = [], [[] for _ in peers]
    for _ in range(ROUNDS):
        times.append(round_timer(lambda: [world.tick(DT) for _ in range(work.ticks)]) / work.ticks)
        for (peer, _, _), acc in zip(peers, peer_times):
            acc.append(round_timer(lambda: (peer.step(work.ticks), peer.sync())) / work.ticks)
    engine = Result(work.name, "engine", integrator, size, work.unit, *summary(np.concatenate(times), per_tick),
                    ROUNDS * round_timer.repeats, compile_s)
    out, numpy_rows = [engine], []
    for (label, fn), err in zip(forms, errors):
        x, v = x0.copy(), v0.copy()
        np_times = np_timer(lambda: [np_step(fn, x, v, integrator, DT, damp) for _ in range(work.np_ticks)],
                            warmup=0) / work.np_ticks
        numpy_rows.append(Result(work.name, label, integrator, size, work.unit, *summary(np_times, per_tick),
                                 np_timer.repeats, extra={"max_rel_diff": err, "agrees": bool(err <= CHECK_TOL)}))
    out += numpy_rows
    for (peer, peer_compile, err), acc in zip(peers, peer_times):
        row = Result(work.name, peer.label, integrator, size, work.unit, *summary(np.concatenate(acc), per_tick),
                     ROUNDS * round_timer.repeats, peer_compile, extra={"max_rel_diff": err,
                                                                        "agrees": bool(err <= CHECK_TOL)})
        out.append(row)
        engine.extra[f"vs_{peer.label}"] = row.value / engine.value
        peer.close()
    for r in out[1:]:
        if not r.extra["agrees"]:
            print(f"bench: {work.name}/{integrator}: {r.impl} and the engine differ by {r.extra['max_rel_diff']:.3g} "
                  f"(> {CHECK_TOL})", file=sys.stderr)
    engine.extra["vs_numpy"] = min(r.value for r in numpy_rows) / engine.value
    engine.extra["max_rel_diff"] = max(errors)
    return out


# -- the command lines (this package's and python -m scenes.bench) ------------------------------------
def add_run_flags(parser) -> None:
    """The flags every benchmark command line has: --json, --threads, --arch."""
    parser.add_argument("--json", action="store_true", help="print one JSON object per result instead of the table")
    parser.add_argument("--threads", type=positive_int, default=None, help="CPU threads for Taichi (default: all)")
    parser.add_argument("--arch", choices=("cpu", "cuda", "vulkan", "metal", "opengl"), default="cpu",
                        help="Taichi backend (default cpu)")


# -- the machine -------------------------------------------------------------------------------------
def load_average() -> tuple:
    """The 1/5/15-minute load averages (other work on the machine skews every timing)."""
    return os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3


def cpu_name(cpuinfo: str = "/proc/cpuinfo") -> str:
    """The first CPU of ``cpuinfo``: its model name, family and model, and its widest vector
    instructions. A virtual machine can give different hosts one name ("AMD EPYC" for Zen 1 and for
    Zen 5), and the timings differ between them by up to 3x, so a run says which it had."""
    info = {}
    with contextlib.suppress(OSError):
        with open(cpuinfo) as fh:
            for line in fh:
                if not line.strip():
                    break
                key, _, value = line.partition(":")
                info.setdefault(key.strip(), value.strip())
    flags = set(info.get("flags", "").split())
    vector = next((name for flag, name in (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("sse4_2", "SSE4.2"))
                   if flag in flags), None)
    details = [platform.machine()]
    if "cpu family" in info and "model" in info:
        details.append(f"family {info['cpu family']} model {info['model']}")
    details += [vector] if vector else []
    return f"{info.get('model name', 'unknown CPU')} ({', '.join(details)})"


def machine(load_start: tuple) -> str:
    end = load_average()
    return (f"{cpu_name()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
            f"Taichi {'.'.join(map(str, ti.__version__))}, NumPy {np.__version__}; load average (1/5/15 min) "
            f"{load_start[0]:.2f} / {load_start[1]:.2f} / {load_start[2]:.2f} at the start, "
            f"{end[0]:.2f} / {end[1]:.2f} / {end[2]:.2f} at the end")
