"""Small builders and checks shared by the tests, and the integrator sets they are parametrised over.

The sets are read from the registry (``taichi_quantum.integrators.REGISTRY``), never kept by hand:
a new integrator class gets every test whose set it belongs to.
"""
import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum.integrators import REGISTRY
from taichi_quantum.reference import Reference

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


def tick_with_reference(world, ticks: int, dt: float = 2e-3) -> None:
    """Tick ``world`` and the NumPy oracle made from it now ``ticks`` times by ``dt``: positions and
    velocities agree within 1e-12 of the scale (1 + the largest coordinate), every energy within
    1e-12 relative (or absolute, near zero)."""
    ref = Reference.from_world(world)
    for _ in range(ticks):
        world.tick(dt)
        ref.tick(dt)
    scale = 1 + np.abs(ref.x).max()
    assert np.abs(world.positions() - ref.x).max() < 1e-12 * scale
    assert np.abs(world.velocities() - ref.velocities()).max() < 1e-12 * scale
    e, e_ref = world.energy(), ref.energy()
    for key in ("kinetic", "potential", "total"):
        assert e[key] == pytest.approx(e_ref[key], rel=1e-12, abs=1e-12), key


# -- a window's stats rows (scenes' --log), read independently of the frame rate ----------------------
# A row is written at the end of its frame: ``ticks`` are that frame's ticks, ``cpu_ms`` and ``wall_ms``
# the time since the previous frame reached the same point (so mostly the previous frame's work).
def tick_length(row: dict) -> float:
    """The fixed tick length of a stats row's world (s): its simulated tick time over its ticks."""
    return float(row["tick_time"]) / max(1, int(row["total_ticks"]))


def ticks_between(first: dict, last: dict) -> int:
    """Ticks the world ran after the frame of row ``first`` up to the frame of row ``last``."""
    return int(last["total_ticks"]) - int(first["total_ticks"])


def rows_since(rows: list, tol: float = 0.02, **values: float) -> list:
    """The trailing rows whose columns all have the given values (within ``tol``): e.g. the rows
    since the pointer reached a place, ``rows_since(rows, pointer_x=x, pointer_y=y)``."""
    start = len(rows)
    while start > 0 and all(abs(float(rows[start - 1][k]) - v) <= tol for k, v in values.items()):
        start -= 1
    return rows[start:]


def frame_costs(rows: list, column: str = "cpu_ms") -> list:
    """(ticks, cost in ms) of each frame but the last: a frame's cost is the next row's ``column``
    (the time from this frame's input to the next one's, which holds this frame's ticks)."""
    return [(int(row["ticks"]), float(after[column])) for row, after in zip(rows, rows[1:])]


def stalls(costs: list, factor: float = 2.5, common: int = 5) -> list:
    """The frames (index, ticks, cost, bound) that cost more than ``factor`` x what frames with the
    same ticks cost (their median), so that a frame is judged against frames of the same work,
    however many ticks the pacer fitted in. Tick counts with fewer than ``common`` frames are judged
    against the nearest common count below, scaled per tick (an upper bound: a frame of t ticks
    costs at most t / t' times one of t' < t ticks), or the smallest common count above (with only
    frames of no tick below and none above, the largest median). Raises AssertionError when most
    frames have no common tick count (nothing to judge against)."""
    groups: dict = {}
    for ticks, cost in costs:
        groups.setdefault(ticks, []).append(cost)
    medians = {t: float(np.median(c)) for t, c in groups.items() if len(c) >= common}
    judged = sum(len(groups[t]) for t in medians)
    assert medians and judged >= len(costs) / 2, f"no tick count common enough to judge by: {sorted(groups)}"

    def expected(ticks: int) -> float:
        if ticks in medians:
            return medians[ticks]
        below = [t for t in medians if 0 < t < ticks]
        if below:
            t = max(below)
            return medians[t] * ticks / t
        return medians[min(t for t in medians if t > ticks)] if any(t > ticks for t in medians) \
            else max(medians.values())

    return [(i, t, cost, factor * expected(t)) for i, (t, cost) in enumerate(costs) if cost > factor * expected(t)]
