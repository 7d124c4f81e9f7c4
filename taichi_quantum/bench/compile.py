"""The ``compile`` workload: what a world costs before its physics (kernels compiled once per structure).

Each measurement runs in a child process (``python -m taichi_quantum.bench.compile CACHE``) so that
"a new process" is real: the first child starts with an empty Taichi disk cache (``CACHE``, through
``TI_OFFLINE_CACHE_FILE_PATH``), the second with the cache the first one filled. Each child times,
for the every-generator world (``builders.every_generator_world``, rk4, f32):

* ``first world``: building it and its first ``run(10)``;
* ``second world``: the same for a second world of the same structure (other size, other seed);
* ``switch back``: switching that world to implicit_euler and back to rk4 after a world used both
  (the time of the switch back and its ``run(10)``).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import taichi_quantum as tq
from taichi_quantum.builders import every_generator_world

from .harness import Result

RUN_TICKS = 10


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def probe(precision: str = "f32") -> dict:
    """The three times (s) in this process (see the module docstring)."""
    tq.init(arch="cpu", precision=precision)
    times = {}

    def first():
        with every_generator_world(10) as world:
            world.run(RUN_TICKS, 1 / 240)
            world.integrator = "implicit_euler"
            times["first implicit"] = _timed(lambda: world.run(RUN_TICKS, 1 / 240))

    times["first world"] = _timed(first) - times.get("first implicit", 0.0)
    second = {}

    def make_second():
        second["world"] = every_generator_world(17, seed=11)
        second["world"].run(RUN_TICKS, 1 / 240)

    times["second world"] = _timed(make_second)
    world = second["world"]
    world.integrator = "implicit_euler"
    world.run(RUN_TICKS, 1 / 240)

    def switch_back():
        world.integrator = "rk4"
        world.run(RUN_TICKS, 1 / 240)

    times["switch back"] = _timed(switch_back)
    world.close()
    return times


def bench_compile() -> list[Result]:
    """Two child processes (empty disk cache, then the filled one); one row per time."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="tq-bench-cache-") as cache:
        for process in ("cold cache", "warm cache"):
            env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=cache)
            out = subprocess.run([sys.executable, "-m", "taichi_quantum.bench.compile"], env=env,
                                 capture_output=True, text=True, check=True).stdout
            times = json.loads(out.strip().splitlines()[-1])
            for name, value in times.items():
                rows.append(Result("compile", "engine", "rk4", f"{process}, {name}", "s", value, value, value, 1,
                                   extra={"process": process}))
    return rows


if __name__ == "__main__":
    print(json.dumps(probe()))
