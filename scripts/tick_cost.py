"""Time per tick with every generator registered, for a few particle counts (the engine-core
closing figure). Usage: python scripts/tick_cost.py [--integrator rk4] [--counts 10 1000 100000]

Every particle has drag and a fixed charge; a chain of springs joins all particles; every tenth is
on a fixed spring; all-pairs magnetism acts among the first min(n, 256) particles (so the pair
count stays bounded). f32 on the CPU; the median of 5 repeats of 200 ticks after a warm-up.
"""
import argparse
import statistics
import time

import numpy as np

import taichi_quantum as tq


def build(n: int, integrator: str) -> tq.World:
    rng = np.random.default_rng(0)
    world = tq.World(capacity=n, integrator=integrator, damping=0.9, check_every=100)
    ids = world.add_particles(rng.uniform(0, 1, (n, 2)), rng.uniform(-0.1, 0.1, (n, 2)),
                              masses=rng.uniform(0.5, 1.5, n), charges=rng.choice([-1.0, 1.0], n))
    world.add(tq.Drag(ids, k1=0.02, k2=0.005))
    world.add(tq.Spring(np.stack([ids[:-1], ids[1:]], 1), stiffness=100.0))
    world.add(tq.FixedSpring(ids[::10], anchors=world.positions()[::10], stiffness=50.0))
    world.add(tq.Magnetism(ids[:min(n, 256)], k=1e-4, eps=1e-3))
    world.add(tq.FixedMagnetism(ids, position=(0.5, 0.5), charge=1.0, k=1e-4, eps=1e-3))
    return world


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--integrator", default="rk4", choices=tq.INTEGRATORS)
    p.add_argument("--counts", type=int, nargs="+", default=[10, 1000, 100000])
    args = p.parse_args()
    tq.init(arch="cpu", precision="f32")
    print(f"| particles | {args.integrator} tick (median of 5 x 200 ticks) | min | max |")
    print("|---:|---:|---:|---:|")
    for n in args.counts:
        with build(n, args.integrator) as world:
            world.tick(1e-3)  # compile
            runs = []
            for _ in range(5):
                start = time.perf_counter()
                for _ in range(200):
                    world.tick(1e-3)
                runs.append((time.perf_counter() - start) / 200 * 1e6)
            print(f"| {n:,} | {statistics.median(runs):.1f} us | {min(runs):.1f} | {max(runs):.1f} |")


if __name__ == "__main__":
    main()
