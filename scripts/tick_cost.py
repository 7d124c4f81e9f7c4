"""Time per tick with every generator registered, for a few particle counts (the engine-core
closing figure). Usage: python scripts/tick_cost.py [--integrator rk4] [--counts 10 1000 100000]

Every particle has drag and a fixed charge; a chain of springs joins all particles; every tenth is
on a fixed spring; all-pairs magnetism acts among the first min(n, 256) particles (so the pair
count stays bounded: unlike ``tq.builders.every_generator_world``, the benchmarks' small world with
magnetism among all). f32 on the CPU; the median of 5 repeats of 200 ticks of 1e-3 s, after the
benchmarks' warm-up (a tick and the divergence check compiled).
"""
import numpy as np

import taichi_quantum as tq
from taichi_quantum.bench.harness import DT, Timer, compile_world, summary
from taichi_quantum.cli import OneLineParser, positive_int

REPEATS, TICKS = 5, 200
MAX_CHARGED = 256  # particles in the all-pairs magnetism


def build(n: int, integrator: str) -> tq.World:
    rng = np.random.default_rng(0)
    world = tq.World(capacity=n, integrator=integrator, damping=0.9, check_every=100)
    ids = world.add_particles(rng.uniform(0, 1, (n, 2)), rng.uniform(-0.1, 0.1, (n, 2)),
                              masses=rng.uniform(0.5, 1.5, n), charges=rng.choice([-1.0, 1.0], n))
    world.add(tq.Drag(ids, k1=0.02, k2=0.005))
    world.add(tq.Spring(np.stack([ids[:-1], ids[1:]], 1), stiffness=100.0))
    world.add(tq.FixedSpring(ids[::10], anchors=world.positions()[::10], stiffness=50.0))
    world.add(tq.Magnetism(ids[:min(n, MAX_CHARGED)], k=1e-4, eps=1e-3))
    world.add(tq.FixedMagnetism(ids, position=(0.5, 0.5), charge=1.0, k=1e-4, eps=1e-3))
    return world


def main() -> None:
    p = OneLineParser(prog="python scripts/tick_cost.py", description=__doc__)
    p.add_argument("--integrator", default="rk4", choices=tq.INTEGRATORS)
    p.add_argument("--counts", type=positive_int, nargs="+", default=[10, 1000, 100000])
    args = p.parse_args()
    tq.init(arch="cpu", precision="f32")
    timer = Timer(REPEATS)
    print(f"| particles | {args.integrator} tick (median of {REPEATS} x {TICKS} ticks) | min | max |")
    print("|---:|---:|---:|---:|")
    for n in args.counts:
        with build(n, args.integrator) as world:
            compile_world(world)
            times = timer(lambda: [world.tick(DT) for _ in range(TICKS)], warmup=0) / TICKS
            median, low, high = summary(times, 1e6)
            print(f"| {n:,} | {median:.1f} us | {low:.1f} | {high:.1f} |")


if __name__ == "__main__":
    main()
