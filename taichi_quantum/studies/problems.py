"""Work-precision problems: each builds a world holding an ensemble of initial conditions and knows
the positions at its end time, exactly (docs/theory.md, Force laws) or from the NumPy float64 reference.

* ``oscillator``: particles on fixed zero-rest-length springs, ``x(t) = x0 cos wt + v0/w sin wt``.
* ``drag``: linear drag with gravity, ``v = v_inf + (v0 - v_inf) exp(-k1 t/m)`` and its integral.
* ``orbit``: circular orbits around a fixed attracting charge (softened Coulomb law).
* ``network``: a nonlinear spring network (a sheet hanging from its top row, released from a
  sheared, stretched shape) against :class:`~taichi_quantum.reference.Reference` (RK4, finer step).
* ``cluster``: like charges in a harmonic trap, the same way.

The reference is checked by self-convergence: it is run with N/4, N/2 and N steps; the ratio of
successive differences must be close to 2**4 = 16 (RK4 in its asymptotic range), and the error of
the N-step solution is estimated by Richardson as ``|x_N - x_N/2| / 15``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

import taichi_quantum as tq
from taichi_quantum.builders import GRAVITY, sheet_positions, sheet_springs
from taichi_quantum.reference import Reference


@dataclass
class Problem:
    """One problem: ``make_world()`` returns a fresh world in the initial state (positions ``x0``,
    velocities ``v0`` of the particles ``ids``); ``solution(world)`` the positions (n, 2) at
    ``end_time``."""

    name: str
    title: str
    end_time: float
    reference: str  # "exact" or "reference"
    x0: np.ndarray
    v0: np.ndarray
    build: object  # callable(World) -> None: adds the problem's particles and generators
    exact: object = None  # callable() -> positions at end_time, for exact problems
    gravity: bool = False
    velocity_dependent: bool = False  # a generator reads the velocity (drag)
    check: dict = field(default_factory=dict)  # the reference's self-convergence figures

    @property
    def ids(self) -> np.ndarray:
        return np.arange(len(self.x0))

    def make_world(self) -> tq.World:
        world = tq.World(capacity=len(self.x0), dim=2, integrator="rk4", gravity=GRAVITY,
                         gravity_enabled=self.gravity, check_every=0)
        self.build(world)
        return world

    def solution(self, world: tq.World, finest_steps: int) -> np.ndarray:
        """Positions at ``end_time``; for reference problems the float64 reference with
        ``2 * finest_steps`` RK4 steps (and its self-convergence check in ``check``)."""
        if self.reference == "exact":
            return self.exact()
        return self._reference_solution(world, 2 * finest_steps)

    def _reference_solution(self, world: tq.World, steps: int) -> np.ndarray:
        world.respawn(self.ids, self.x0, self.v0)
        results = {}
        for n in (steps // 4, steps // 2, steps):
            ref = Reference.from_world(world)
            ref.integrator = "rk4"
            dt = self.end_time / n
            for _ in range(n):
                ref.tick(dt)
            results[n] = ref.x
        quarter, half, full = (results[n] for n in (steps // 4, steps // 2, steps))
        diff_coarse = float(np.max(np.linalg.norm(quarter - half, axis=1)))
        diff_fine = float(np.max(np.linalg.norm(half - full, axis=1)))
        self.check = {"steps": steps, "ratio": diff_coarse / diff_fine if diff_fine > 0 else math.inf,
                      "error_estimate": diff_fine / 15.0}
        return full


def oscillator(count: int, rng: np.random.Generator) -> Problem:
    k = rng.uniform(0.5, 2.0, count)
    w = np.sqrt(k)  # unit masses
    x0 = rng.uniform(-1.0, 1.0, (count, 2))
    v0 = rng.uniform(-1.0, 1.0, (count, 2))
    end = 2.0

    def build(world):
        ids = world.add_particles(x0, v0, masses=1.0)
        world.add(tq.FixedSpring(ids, anchors=np.zeros((count, 2)), stiffness=k, rest_length=0.0))

    def exact():
        wt = (w * end)[:, None]
        return x0 * np.cos(wt) + v0 / w[:, None] * np.sin(wt)

    return Problem("oscillator", "harmonic oscillator (exact)", end, "exact", x0, v0, build, exact)


def drag(count: int, rng: np.random.Generator) -> Problem:
    k1 = rng.uniform(0.5, 2.0, count)
    m = rng.uniform(0.5, 2.0, count)
    x0 = rng.uniform(-1.0, 1.0, (count, 2))
    v0 = rng.uniform(-2.0, 2.0, (count, 2))
    end = 1.0

    def build(world):
        ids = world.add_particles(x0, v0, masses=m)
        world.add(tq.Drag(ids, k1=k1, k2=0.0))

    def exact():
        tau = (m / k1)[:, None]
        v_inf = np.asarray(GRAVITY)[None, :] * tau
        return x0 + v_inf * end + (v0 - v_inf) * tau * (1.0 - np.exp(-end / tau))

    return Problem("drag", "linear drag with gravity (exact)", end, "exact", x0, v0, build, exact,
                   gravity=True, velocity_dependent=True)


def orbit(count: int, rng: np.random.Generator) -> Problem:
    k_coulomb, eps, q, big_q = 1.0, 1e-3, 1.0, -1.0
    r = rng.uniform(0.7, 1.3, count)
    phase = rng.uniform(0.0, 2 * math.pi, count)
    speed = np.sqrt(k_coulomb * abs(q * big_q) * r / (r * r + eps))  # unit masses
    omega = speed / r
    x0 = np.stack([r * np.cos(phase), r * np.sin(phase)], axis=1)
    v0 = np.stack([-speed * np.sin(phase), speed * np.cos(phase)], axis=1)
    end = 2.0

    def build(world):
        ids = world.add_particles(x0, v0, masses=1.0, charges=q)
        world.add(tq.FixedMagnetism(ids, position=np.zeros(2), charge=big_q, k=k_coulomb, eps=eps))

    def exact():
        angle = phase + omega * end
        return np.stack([r * np.cos(angle), r * np.sin(angle)], axis=1)

    return Problem("orbit", "circular orbit around a fixed charge (exact)", end, "exact", x0, v0,
                   build, exact)


def network(side: int, rng: np.random.Generator) -> Problem:
    """A side x side sheet with structural and shear springs, its top row fixed, under gravity."""
    rest_pos = sheet_positions(side, side)
    pairs = sheet_springs(side)
    rest = np.linalg.norm(rest_pos[pairs[:, 0]] - rest_pos[pairs[:, 1]], axis=1)
    stiffness = rng.uniform(20.0, 40.0, len(pairs))
    fixed = np.arange(side)  # the top row
    masses = np.ones(side * side)
    masses[fixed] = math.inf
    # Released from a sheared, stretched shape: large, nonlinear motion.
    x0 = rest_pos * np.array([1.15, 1.1]) + np.stack([0.1 * rest_pos[:, 1], 0 * rest_pos[:, 1]], axis=1)
    x0 += rng.uniform(-0.1, 0.1, x0.shape)
    x0[fixed] = rest_pos[fixed]
    v0 = np.zeros_like(x0)

    def build(world):
        world.add_particles(x0, v0, masses=masses)
        world.add(tq.Spring(pairs, stiffness=stiffness, rest_length=rest))

    return Problem("network", f"nonlinear spring network {side}x{side} (reference)", 1.0, "reference",
                   x0, v0, build, gravity=True)


def cluster(count: int, rng: np.random.Generator) -> Problem:
    """Like charges repelling each other inside a harmonic trap."""
    angle = rng.uniform(0.0, 2 * math.pi, count)
    radius = np.sqrt(rng.uniform(0.05, 1.0, count))
    x0 = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    v0 = rng.uniform(-0.3, 0.3, (count, 2))

    def build(world):
        ids = world.add_particles(x0, v0, masses=1.0, charges=1.0)
        world.add(tq.FixedSpring(ids, anchors=np.zeros((count, 2)), stiffness=4.0, rest_length=0.0))
        world.add(tq.Magnetism(ids, k=0.05, eps=1e-2))

    return Problem("cluster", f"{count} like charges in a harmonic trap (reference)", 2.0, "reference",
                   x0, v0, build)


EXACT = {"oscillator": oscillator, "drag": drag, "orbit": orbit}


def exact_problems(particles: int, names=tuple(EXACT), seed: int = 2025) -> list[Problem]:
    """The exact problems ``names`` with ``particles`` each (the large ensembles; their own seed)."""
    rng = np.random.default_rng(seed)
    return [EXACT[name](particles, rng) for name in names]


def all_problems(particles: int, network_side: int, cluster_size: int, seed: int = 2024) -> list[Problem]:
    """The exact problems, then the reference ones (skipped when their size is 0)."""
    rng = np.random.default_rng(seed)
    problems = [make(particles, rng) for make in EXACT.values()]
    if network_side:
        problems.append(network(network_side, rng))
    if cluster_size:
        problems.append(cluster(cluster_size, rng))
    return problems
