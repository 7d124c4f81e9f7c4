"""A short text demo of the engine (``python -m taichi_quantum.demo``): a mass on a spring
integrated by every integrator, compared with the exact solution."""
import math

import numpy as np

import taichi_quantum as tq


def main() -> None:
    tq.init(arch="cpu", precision="f64")
    dt, steps = 0.05, 200  # 10 s of a 1 rad/s oscillator
    print(f"mass on a fixed spring, w = 1 rad/s, dt = {dt} s, t = {dt * steps:g} s")
    print(f"{'integrator':22s} {'x(t)':>12s} {'exact':>12s} {'|error|':>10s} {'energy drift':>13s}")
    exact = math.cos(dt * steps)
    for name in tq.INTEGRATORS:
        with tq.World(capacity=1, integrator=name, gravity_enabled=False) as world:
            ids = world.add_particles(np.array([[1.0, 0.0]]))
            world.add(tq.FixedSpring(ids, anchors=np.zeros((1, 2)), stiffness=1.0))
            e0 = world.energy()["total"]
            for _ in range(steps):
                world.tick(dt)
            x = world.positions()[0, 0]
            drift = world.energy()["total"] / e0 - 1
            print(f"{name:22s} {x:12.6f} {exact:12.6f} {abs(x - exact):10.2e} {drift:+13.2e}")


if __name__ == "__main__":
    main()
