"""NumPy float64 reference implementation of the force generators, the integrators and the energy.

Written independently of the Taichi kernels (vectorised NumPy, scatter with ``np.add.at``), it is
the oracle of the tests and the studies: ``Reference.from_world(world)`` copies a world's state and
registries and then ticks on its own, with the same semantics (Verlet's acceleration cache,
leapfrog's leading velocity, damping ``v *= damping ** dt``). ``INTEGRATORS`` is the table of the
explicit integrators it implements, each a function ``step(ref, x, v, dt) -> (x, v)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .forces import Drag, FixedMagnetism, FixedSpring, Magnetism, Spring


def _spring_coeff(d: np.ndarray, stiffness, rest) -> np.ndarray:
    """Per-row factor c with F = c d: -(|d| - rest) k / |d|, 0 at zero length."""
    length = np.linalg.norm(d, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(length > 0, -(length - rest) * stiffness / length, 0.0)


def _coulomb_coeff(d: np.ndarray, kqq, eps) -> np.ndarray:
    r2 = np.sum(d * d, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(r2 > 0, kqq / ((r2 + eps) * np.sqrt(r2)), 0.0)


def _coulomb_energy(r, kqq, eps):
    if eps > 0:
        root = math.sqrt(eps)
        with np.errstate(divide="ignore"):
            return kqq / root * np.where(r > 0, np.arctan(root / np.where(r > 0, r, 1.0)), math.pi / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(r > 0, kqq / r, 0.0)


def _drag(gen, x, v, q, out):
    ids = gen.ids
    speed = np.linalg.norm(v[ids], axis=1)
    out[ids] = -(gen.k1 + gen.k2 * speed)[:, None] * v[ids]


def _spring(gen, x, v, q, out):
    a, b = gen.pairs[:, 0], gen.pairs[:, 1]
    d = x[a] - x[b]
    f = _spring_coeff(d, gen.stiffness, gen.rest_length)[:, None] * d
    np.add.at(out, a, f)
    np.add.at(out, b, -f)


def _fixed_spring(gen, x, v, q, out):
    d = x[gen.ids] - gen.anchors
    np.add.at(out, gen.ids, _spring_coeff(d, gen.stiffness, gen.rest_length)[:, None] * d)


def _magnetism(gen, x, v, q, out):
    ids = gen.ids
    d = x[ids][:, None, :] - x[ids][None, :, :]
    kqq = gen.k * q[ids][:, None] * q[ids][None, :]
    out[ids] = np.sum(_coulomb_coeff(d, kqq, gen.eps)[..., None] * d, axis=1)


def _fixed_magnetism(gen, x, v, q, out):
    ids = gen.ids
    d = x[ids] - gen.position
    out[ids] = _coulomb_coeff(d, gen.k * q[ids] * gen.charge, gen.eps)[:, None] * d


def _spring_energy(length, gen) -> float:
    return float(np.sum(0.5 * gen.stiffness * (length - gen.rest_length) ** 2))


def _magnetism_energy(gen, x, q) -> float:
    ids = gen.ids
    r = np.linalg.norm(x[ids][:, None, :] - x[ids][None, :, :], axis=-1)
    return float(np.sum(np.triu(_coulomb_energy(r, gen.k * q[ids][:, None] * q[ids][None, :], gen.eps), 1)))


#: Generator class -> (force into ``out``, potential energy or None for a dissipative force).
GENERATORS = {
    Drag: (_drag, None),
    Spring: (_spring, lambda gen, x, q: _spring_energy(np.linalg.norm(x[gen.pairs[:, 0]] - x[gen.pairs[:, 1]],
                                                                       axis=1), gen)),
    FixedSpring: (_fixed_spring, lambda gen, x, q: _spring_energy(np.linalg.norm(x[gen.ids] - gen.anchors, axis=1),
                                                                  gen)),
    Magnetism: (_magnetism, _magnetism_energy),
    FixedMagnetism: (_fixed_magnetism, lambda gen, x, q: float(np.sum(_coulomb_energy(
        np.linalg.norm(x[gen.ids] - gen.position, axis=1), gen.k * q[gen.ids] * gen.charge, gen.eps)))),
}


def _laws(gen):
    if type(gen) not in GENERATORS:
        raise TypeError(f"no reference for {type(gen).__name__}")
    return GENERATORS[type(gen)]


def forces(gen, x: np.ndarray, v: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Force (n, dim) of one generator (any object with the generators' public attributes)."""
    out = np.zeros_like(x)
    _laws(gen)[0](gen, x, v, q, out)
    return out


def potential(gen, x: np.ndarray, q: np.ndarray) -> float:
    """Potential energy (J) of one generator."""
    energy = _laws(gen)[1]
    return 0.0 if energy is None else energy(gen, x, q)


@dataclass
class Reference:
    """A float64 copy of a world that ticks with NumPy."""

    x: np.ndarray
    v: np.ndarray
    inv_mass: np.ndarray
    charge: np.ndarray
    generators: list
    gravity: np.ndarray
    integrator: str
    damping: float = 1.0
    _a: np.ndarray | None = field(default=None, repr=False)  # Verlet/leapfrog acceleration cache
    _lead: float = 0.0  # leapfrog: time by which v leads x

    @classmethod
    def from_world(cls, world) -> "Reference":
        g = world.gravity if world.gravity_enabled else np.zeros(world.dim)
        masses = world.masses()
        inv = np.where(np.isinf(masses), 0.0, 1.0 / masses)
        return cls(world.positions(), world.velocities(), inv, world.charges(), list(world.generators),
                   np.asarray(g, dtype=np.float64), world.integrator, world.damping)

    def accel(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        f = np.zeros_like(x)
        for gen in self.generators:
            f += forces(gen, x, v, self.charge)
        movable = (self.inv_mass > 0)[:, None]
        return np.where(movable, self.gravity + self.inv_mass[:, None] * f, 0.0)

    def tick(self, dt: float) -> None:
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"no reference for integrator {self.integrator!r}")
        x, v = INTEGRATORS[self.integrator](self, self.x, self.v, dt)
        self.x, self.v = x, self.damping ** dt * v

    def forces_changed(self) -> None:
        """The forces changed between ticks (a generator's parameter): the cached acceleration is
        stale, and leapfrog's leading velocity is brought back to x's time with the old one."""
        self.v, self._lead, self._a = self.velocities(), 0.0, None

    def velocities(self) -> np.ndarray:
        """Velocities at the time of ``x`` (leapfrog's lead removed)."""
        return self.v - self._lead * self._a if self._lead else self.v

    def energy(self) -> dict:
        movable = self.inv_mass > 0
        m = 1.0 / self.inv_mass[movable]
        v = self.velocities()[movable]
        kinetic = float(np.sum(0.5 * m * np.sum(v * v, axis=1)))
        pot = -float(np.sum(m * (self.x[movable] @ self.gravity)))
        pot += sum(potential(gen, self.x, self.charge) for gen in self.generators)
        return {"kinetic": kinetic, "potential": pot, "total": kinetic + pot}


# -- the integrators, one step each (damping is applied by Reference.tick) -------------------------
def _euler(ref, x, v, dt):
    a = ref.accel(x, v)
    return x + dt * v, v + dt * a


def _semi_implicit_euler(ref, x, v, dt):
    v = v + dt * ref.accel(x, v)
    return x + dt * v, v


def _midpoint(ref, x, v, dt):
    a0 = ref.accel(x, v)
    xm, vm = x + dt / 2 * v, v + dt / 2 * a0
    return x + dt * vm, v + dt * ref.accel(xm, vm)


def _kick_drift_kick(ref, x, v, dt, leapfrog: bool):
    """Verlet, and leapfrog with its velocity leading x by dt/2 between ticks."""
    if ref._a is None:
        ref._a = ref.accel(x, v)
    v = v + (dt / 2 - ref._lead if leapfrog else dt / 2) * ref._a
    x = x + dt * v
    # drag sees the lagging velocity extrapolated to x's time with the old acceleration
    ref._a = ref.accel(x, v + dt / 2 * ref._a)
    ref._lead = dt / 2 if leapfrog else 0.0
    return x, v + (dt if leapfrog else dt / 2) * ref._a


def _rk4(ref, x, v, dt):
    a0 = ref.accel(x, v)
    x1, v1 = x + dt / 2 * v, v + dt / 2 * a0
    a1 = ref.accel(x1, v1)
    x2, v2 = x + dt / 2 * v1, v + dt / 2 * a1
    a2 = ref.accel(x2, v2)
    x3, v3 = x + dt * v2, v + dt * a2
    a3 = ref.accel(x3, v3)
    return x + dt / 6 * (v + 2 * v1 + 2 * v2 + v3), v + dt / 6 * (a0 + 2 * a1 + 2 * a2 + a3)


_THETA = 1 / (2 - 2 ** (1 / 3))


def _forest_ruth(ref, x, v, dt):
    """Drift theta/2, kick theta, drift (1-theta)/2, kick 1-2 theta, drift (1-theta)/2, kick theta,
    drift theta/2. A kick of c dt uses the acceleration at the midpoint velocity vm of the kick,
    started at v + c dt/2 a_last (a_last kept across ticks) and, when a generator depends on the
    velocity, refined twice by vm = v + c dt/2 A(x, vm) (the symmetric kick). Whether a generator
    depends on the velocity is its own ``velocity_dependent`` flag, the one the engine reads."""
    if ref._a is None:
        ref._a = ref.accel(x, v)
    a = ref._a
    refine = 2 if any(gen.velocity_dependent for gen in ref.generators) else 0
    for drift, kick in ((_THETA / 2, _THETA), ((1 - _THETA) / 2, 1 - 2 * _THETA), ((1 - _THETA) / 2, _THETA)):
        x = x + drift * dt * v
        vm = v + kick / 2 * dt * a
        for _ in range(refine):
            vm = v + kick / 2 * dt * ref.accel(x, vm)
        a = ref.accel(x, vm)
        v = v + kick * dt * a
    ref._a = a
    return x + _THETA / 2 * dt * v, v


INTEGRATORS = {
    "euler": _euler,
    "semi_implicit_euler": _semi_implicit_euler,
    "midpoint": _midpoint,
    "verlet": lambda ref, x, v, dt: _kick_drift_kick(ref, x, v, dt, leapfrog=False),
    "leapfrog": lambda ref, x, v, dt: _kick_drift_kick(ref, x, v, dt, leapfrog=True),
    "rk4": _rk4,
    "forest_ruth": _forest_ruth,
}
