"""Magnetism: the softened Coulomb law between every two charges (:class:`Magnetism`) and between
each charge and one fixed charge (:class:`FixedMagnetism`)."""
from __future__ import annotations

import math

import numpy as np
import taichi as ti

from .. import _checks
from ..state import padded_length
from .base import ForceGenerator, Parameter, padded, real, same_shape


class CoulombLaw(ForceGenerator):
    """Softened Coulomb law ``F = k q1 q2 / (|d|^2 + eps)`` along ``d/|d|`` (like charges repel), zero
    for coincident charges; its potential ``U(r) = k q1 q2 / sqrt(eps) (pi/2 - atan(r/sqrt(eps)))``
    satisfies ``-dU/dr = F`` and tends to ``k q1 q2 / r`` as eps -> 0. ``k`` and ``eps`` live in 0-d
    fields."""

    k = Parameter(real(0.0), "_write_law", "Magnetism constant (N m^2/C^2), >= 0.")
    eps = Parameter(real(0.0), "_write_law", "Softening (m^2), >= 0.")

    def _declare_law(self, fb):
        self.k_field = ti.field(self._real)
        self.eps_field = ti.field(self._real)
        fb.place(self.k_field, self.eps_field)

    def _write_law(self):
        self.k_field[None] = self._k
        self.eps_field[None] = self._eps

    def _declare_members(self, fb, capacity):
        """``member[i]`` = 1 for the particles of ``ids`` (a gather tests it without a lookup)."""
        self.member = ti.field(ti.i32)
        fb.dense(ti.i, capacity).place(self.member)

    def _upload_members(self):
        self.member.from_numpy(self._per_particle(np.ones(self.size)).astype(np.int32))

    @ti.func
    def coulomb_force(self, d, kqq, eps):
        # Branch-free (a select, not an if), so the all-pairs loop vectorises; the r2 = 0 lanes'
        # inf/NaN quotient is discarded by the select.
        r2 = d.dot(d)
        c = kqq / ((r2 + eps) * ti.sqrt(r2))
        return ti.select(r2 > 0, c, 0.0) * d

    @ti.func
    def coulomb_energy(self, d, kqq, eps):
        # pi/2 - atan(r / sqrt(eps)) = atan(sqrt(eps) / r) for r > 0: no cancellation at large r
        r = d.norm()
        u = ti.cast(0.0, self._real)
        if eps > 0:
            root = ti.sqrt(eps)
            angle = ti.cast(0.5 * math.pi, self._real)
            if r > 0:
                angle = self.atan_positive(root / r)
            u = kqq / root * angle
        elif r > 0:
            u = kqq / r
        return u

    @ti.func
    def atan_positive(self, x):
        """atan(x) for x > 0 in plain arithmetic: SPIR-V (Vulkan) has atan only for 32-bit floats.
        atan(x) = pi/2 - atan(1/x) maps x into [0, 1]; two half-angle steps
        atan(y) = 2 atan(y / (1 + sqrt(1 + y^2))) bring it below tan(pi/16) ~ 0.199, where the Taylor
        series y - y^3/3 + ... converges to double precision in 12 terms."""
        flip = x > 1
        y = 1 / x if flip else x
        for _ in ti.static(range(2)):
            y = y / (1 + ti.sqrt(1 + y * y))
        y2 = y * y
        series = ti.cast(0.0, self._real)
        for k in ti.static(range(11, -1, -1)):
            series = (1.0 if k % 2 == 0 else -1.0) / (2 * k + 1) + y2 * series
        angle = 4 * y * series
        return ti.cast(0.5 * math.pi, self._real) - angle if flip else angle


@ti.data_oriented
class Magnetism(CoulombLaw):
    """Pairwise softened Coulomb force between every two particles of ``ids`` (charges are the
    particles' own). k (N m^2/C^2) >= 0, eps (m^2) >= 0. Cost O(M^2) per evaluation."""

    coupled = True
    snapshot_fields = (("ids", "ids"), ("k", "scalar"), ("eps", "scalar"))

    def __init__(self, ids, k=1.0, eps=1e-3):
        super().__init__()
        self._ids = _checks.ids(ids)
        self.k, self.eps = k, eps
        # ids first..first+M-1 in order (the usual case): the gather reads x[first + t] directly,
        # a unit-stride loop the compiler vectorises, instead of going through ``members``.
        first = int(self._ids[0]) if len(self._ids) else 0
        contiguous = np.array_equal(self._ids, np.arange(first, first + len(self._ids)))
        self._first = first if contiguous else -1

    def entries(self):
        return self.size * self.size  # all pairs

    def _declare(self, fb, capacity, dim):
        self._declare_members(fb, capacity)
        self.members = ti.field(ti.i32)
        fb.dense(ti.i, padded_length(len(self._ids))).place(self.members)
        self._declare_law(fb)

    def _upload(self):
        self._upload_members()
        self.members.from_numpy(padded(self._ids, np.int32))
        self._write_law()

    @ti.func
    def force(self, i, xi, vi, s):
        f = ti.Vector.zero(self._real, xi.n)
        if self.member[i]:
            kq = self.k_field[None] * self._state.charge[i]
            eps = self.eps_field[None]
            for t in range(ti.static(len(self._ids))):
                j = t + ti.static(self._first) if ti.static(self._first >= 0) else self.members[t]
                # j == i needs no test: d = 0 there, and the law gives exactly zero at r = 0
                f += self.coulomb_force(xi - self._state.x[s, j], kq * self._state.charge[j], eps)
        return f

    @ti.func
    def potential(self, i):
        u = ti.cast(0.0, self._real)
        if self.member[i]:
            kq = self.k_field[None] * self._state.charge[i]
            for t in range(ti.static(len(self._ids))):
                j = self.members[t]
                if j != i:
                    u += 0.5 * self.coulomb_energy(self._state.x[0, i] - self._state.x[0, j],
                                                   kq * self._state.charge[j], self.eps_field[None])
        return u


@ti.data_oriented
class FixedMagnetism(CoulombLaw):
    """Softened Coulomb force between each particle of ``ids`` and one fixed charge ``charge`` at
    ``position`` (both settable at run time; charge 0 switches it off). k >= 0, eps >= 0."""

    snapshot_fields = (("ids", "ids"), ("position", "array"), ("charge", "scalar"), ("k", "scalar"),
                       ("eps", "scalar"))
    position = Parameter(same_shape, "_write_point", "Position (dim,) of the fixed charge, m.")
    charge = Parameter(real(), "_write_point", "The fixed charge (C); 0 switches the force off.")

    def __init__(self, ids, position, charge=1.0, k=1.0, eps=1e-3):
        super().__init__()
        self._ids = _checks.ids(ids)
        self._position = _checks.real_array(position, "position", (-1,))
        self.charge, self.k, self.eps = charge, k, eps

    def check_binding(self, count, dim):
        super().check_binding(count, dim)
        if self._position.shape != (dim,):
            raise ValueError(f"position must have shape ({dim},), got {self._position.shape}")

    def _declare(self, fb, capacity, dim):
        self._declare_members(fb, capacity)
        self.position_field = ti.Vector.field(dim, self._real)
        self.charge_field = ti.field(self._real)
        fb.place(self.position_field, self.charge_field)
        self._declare_law(fb)

    def _upload(self):
        self._upload_members()
        self._write_point()
        self._write_law()

    def _write_point(self):
        self.position_field[None] = self._position.tolist()
        self.charge_field[None] = self._charge

    @ti.func
    def force(self, i, xi, vi, s):
        f = ti.Vector.zero(self._real, xi.n)
        if self.member[i]:
            kqq = self.k_field[None] * self._state.charge[i] * self.charge_field[None]
            f = self.coulomb_force(xi - self.position_field[None], kqq, self.eps_field[None])
        return f

    @ti.func
    def potential(self, i):
        u = ti.cast(0.0, self._real)
        if self.member[i]:
            kqq = self.k_field[None] * self._state.charge[i] * self.charge_field[None]
            u = self.coulomb_energy(self._state.x[0, i] - self.position_field[None], kqq, self.eps_field[None])
        return u
