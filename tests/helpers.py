"""Small builders shared by the tests, and the integrator sets they are parametrised over.

The sets are read from the registry (``taichi_quantum.integrators.REGISTRY``), never kept by hand:
a new integrator class gets every test whose set it belongs to.
"""
import numpy as np

import taichi_quantum as tq
from taichi_quantum.integrators import REGISTRY

#: Every explicit integrator (the NumPy reference implements exactly these).
EXPLICIT = tuple(name for name in tq.INTEGRATORS if not REGISTRY[name].implicit)
#: The explicit symplectic ones: their energy error on the oscillator stays bounded.
SYMPLECTIC = tuple(name for name in EXPLICIT if REGISTRY[name].symplectic)


def oscillator(make_world, integrator: str, k: float = 1.0, m: float = 1.0, x0=(1.0, 0.0), v0=(0.0, 0.0),
               **kwargs):
    """One particle on a fixed spring of rest length 0 at the origin (w = sqrt(k/m)), no gravity."""
    world = make_world(capacity=1, integrator=integrator, gravity_enabled=False, **kwargs)
    ids = world.add_particles(np.array([x0], dtype=float), np.array([v0], dtype=float), masses=m)
    spring = world.add(tq.FixedSpring(ids, anchors=np.zeros((1, 2)), stiffness=k))
    return world, spring


def random_world(make_world, rng, integrator: str, dim: int = 2, n: int = 12, damping: float = 1.0,
                 spare: int = 4, **world_kwargs):
    """A small world with every generator kind registered on random particles, gravity (random),
    damping, and one fixed particle (the last, mass inf, at rest); ``spare`` unused slots of
    capacity. ``world_kwargs`` go to the World (delta, max_ticks_per_frame, check_every, ...)."""
    world = make_world(capacity=n + spare, dim=dim, integrator=integrator, damping=damping,
                       gravity=rng.uniform(-3, 3, dim), **world_kwargs)
    masses = rng.uniform(0.5, 2.0, n)
    masses[-1] = np.inf
    velocities = rng.uniform(-1, 1, (n, dim))
    velocities[-1] = 0.0
    ids = world.add_particles(rng.uniform(-1, 1, (n, dim)), velocities, masses=masses,
                              charges=rng.uniform(-1, 1, n))
    world.add(tq.Drag(ids[:6], k1=rng.uniform(0, 0.3, 6), k2=0.1))
    world.add(tq.Spring(np.array([[0, 1], [1, 2], [3, 4], [2, 5], [4, n - 1]]), stiffness=rng.uniform(1, 20, 5)))
    world.add(tq.FixedSpring(ids[6:9], anchors=rng.uniform(-1, 1, (3, dim)), stiffness=3.0, rest_length=0.2))
    world.add(tq.Magnetism(ids[4:], k=0.05, eps=1e-2))
    world.add(tq.FixedMagnetism(ids[:5], position=rng.uniform(-1, 1, dim), charge=-1.0, k=0.05, eps=1e-2))
    return world
