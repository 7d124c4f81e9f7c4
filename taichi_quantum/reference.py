"""NumPy float64 reference implementation of the force generators, the integrators and the energy.

Written independently of the Taichi kernels (vectorised NumPy, scatter with ``np.add.at``), it is
the oracle of the tests and the studies: ``Reference.from_world(world)`` copies a world's state and
registries and then ticks on its own, with the same semantics (Verlet's acceleration cache,
leapfrog's leading velocity, damping ``v *= damping ** dt``).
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


def forces(gen, x: np.ndarray, v: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Force (n, dim) of one generator (any object with the generators' public attributes)."""
    out = np.zeros_like(x)
    if isinstance(gen, Drag):
        ids = gen.ids
        speed = np.linalg.norm(v[ids], axis=1)
        out[ids] = -(gen.k1 + gen.k2 * speed)[:, None] * v[ids]
    elif isinstance(gen, Spring):
        a, b = gen.pairs[:, 0], gen.pairs[:, 1]
        d = x[a] - x[b]
        f = _spring_coeff(d, gen.stiffness, gen.rest_length)[:, None] * d
        np.add.at(out, a, f)
        np.add.at(out, b, -f)
    elif isinstance(gen, FixedSpring):
        d = x[gen.ids] - gen.anchors
        np.add.at(out, gen.ids, _spring_coeff(d, gen.stiffness, gen.rest_length)[:, None] * d)
    elif isinstance(gen, Magnetism):
        ids = gen.ids
        d = x[ids][:, None, :] - x[ids][None, :, :]
        kqq = gen.k * q[ids][:, None] * q[ids][None, :]
        out[ids] = np.sum(_coulomb_coeff(d, kqq, gen.eps)[..., None] * d, axis=1)
    elif isinstance(gen, FixedMagnetism):
        ids = gen.ids
        d = x[ids] - gen.position
        out[ids] = _coulomb_coeff(d, gen.k * q[ids] * gen.charge, gen.eps)[:, None] * d
    else:
        raise TypeError(f"no reference for {type(gen).__name__}")
    return out


def potential(gen, x: np.ndarray, q: np.ndarray) -> float:
    """Potential energy (J) of one generator."""
    if isinstance(gen, Spring):
        d = np.linalg.norm(x[gen.pairs[:, 0]] - x[gen.pairs[:, 1]], axis=1)
        return float(np.sum(0.5 * gen.stiffness * (d - gen.rest_length) ** 2))
    if isinstance(gen, FixedSpring):
        d = np.linalg.norm(x[gen.ids] - gen.anchors, axis=1)
        return float(np.sum(0.5 * gen.stiffness * (d - gen.rest_length) ** 2))
    if isinstance(gen, Magnetism):
        ids = gen.ids
        r = np.linalg.norm(x[ids][:, None, :] - x[ids][None, :, :], axis=-1)
        u = _coulomb_energy(r, gen.k * q[ids][:, None] * q[ids][None, :], gen.eps)
        return float(np.sum(np.triu(u, 1)))
    if isinstance(gen, FixedMagnetism):
        r = np.linalg.norm(x[gen.ids] - gen.position, axis=1)
        return float(np.sum(_coulomb_energy(r, gen.k * q[gen.ids] * gen.charge, gen.eps)))
    return 0.0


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
        x, v, name = self.x, self.v, self.integrator
        damp = self.damping ** dt
        if name == "euler":
            a = self.accel(x, v)
            x, v = x + dt * v, v + dt * a
        elif name == "semi_implicit_euler":
            v = v + dt * self.accel(x, v)
            x = x + dt * v
        elif name == "midpoint":
            a0 = self.accel(x, v)
            xm, vm = x + dt / 2 * v, v + dt / 2 * a0
            x, v = x + dt * vm, v + dt * self.accel(xm, vm)
        elif name in ("verlet", "leapfrog"):
            if self._a is None:
                self._a = self.accel(x, v)
            lead_kick = dt / 2 - self._lead if name == "leapfrog" else dt / 2
            v = v + lead_kick * self._a
            x = x + dt * v
            # drag sees the lagging velocity extrapolated to x's time with the old acceleration
            self._a = self.accel(x, v + dt / 2 * self._a)
            v = v + (dt if name == "leapfrog" else dt / 2) * self._a
            self._lead = dt / 2 if name == "leapfrog" else 0.0
        elif name == "rk4":
            a0 = self.accel(x, v)
            x1, v1 = x + dt / 2 * v, v + dt / 2 * a0
            a1 = self.accel(x1, v1)
            x2, v2 = x + dt / 2 * v1, v + dt / 2 * a1
            a2 = self.accel(x2, v2)
            x3, v3 = x + dt * v2, v + dt * a2
            a3 = self.accel(x3, v3)
            x = x + dt / 6 * (v + 2 * v1 + 2 * v2 + v3)
            v = v + dt / 6 * (a0 + 2 * a1 + 2 * a2 + a3)
        else:
            raise ValueError(f"no reference for integrator {name!r}")
        self.x, self.v = x, damp * v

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
