"""Magnetism: the softened Coulomb law between every two charges (:class:`Magnetism`) and between
each charge and one fixed charge (:class:`FixedMagnetism`)."""

import math

import numpy as np
import taichi as ti

from .. import _checks
from .base import ForceGenerator, Parameter, real, same_shape


class CoulombLaw(ForceGenerator):
    """Softened Coulomb law ``F = k q1 q2 / (|d|^2 + eps)`` along ``d/|d|`` (like charges repel), zero
    for coincident charges; its potential ``U(r) = k q1 q2 / sqrt(eps) (pi/2 - atan(r/sqrt(eps)))``
    satisfies ``-dU/dr = F`` and tends to ``k q1 q2 / r`` as eps -> 0. ``k`` and ``eps`` live in
    one-element arrays."""

    k = Parameter(real(0.0), "_write_law", "Magnetism constant (N m^2/C^2), >= 0.")
    eps = Parameter(real(0.0), "_write_law", "Softening (m^2), >= 0.")

    def _declare_law(self):
        self._array("k", 1)
        self._array("eps", 1)

    def _write_law(self):
        self._write("k", [self._k])
        self._write("eps", [self._eps])

    def _declare_members(self, capacity):
        """``member[i]`` = 1 for the particles of ``ids`` (a gather tests it without a lookup)."""
        self._array("member", capacity, "int")

    def _upload_members(self):
        self._write("member", self._per_particle(np.ones(self.size)))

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

    @classmethod
    def example(cls, ids, x):
        return cls(ids, k=1e-3, eps=1e-3)

    def entries(self):
        return self.size * self.size  # all pairs

    def static_code(self):
        # contiguous ids: the gather reads x[first + t], a unit-stride loop that vectorises
        return {"_contiguous": self._first >= 0}

    def _declare(self, capacity, dim):
        self._declare_members(capacity)
        self._array("members", len(self._ids), "int")
        self._array("first", 1, "int")
        self._declare_law()

    def _upload(self):
        self._upload_members()
        self._write("members", self._ids)
        self._write("first", [max(self._first, 0)])
        self._write_law()

    @ti.func
    def force(self, d: ti.template(), i, xi, vi, s):
        p = ti.static(self.view(d))
        f = ti.Vector.zero(self._real, xi.n)
        if p.member[i]:
            kq = p.k[0] * d.charge[i]
            eps = p.eps[0]
            first = p.first[0]
            for t in range(p.members.shape[0]):
                j = t + first if ti.static(self._contiguous) else p.members[t]
                # j == i needs no test: d = 0 there, and the law gives exactly zero at r = 0
                f += self.coulomb_force(xi - d.x[s, j], kq * d.charge[j], eps)
        return f

    @ti.func
    def potential(self, d: ti.template(), i):
        p = ti.static(self.view(d))
        u = ti.cast(0.0, self._real)
        if p.member[i]:
            kq = p.k[0] * d.charge[i]
            for t in range(p.members.shape[0]):
                j = p.members[t]
                if j != i:
                    u += 0.5 * self.coulomb_energy(d.x[0, i] - d.x[0, j], kq * d.charge[j], p.eps[0])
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

    @classmethod
    def example(cls, ids, x):
        """An attracting charge at the origin for the charges +1, a repelling one for -1."""
        return cls(ids, position=np.zeros(x.shape[1]), charge=-1.0, k=1e-3, eps=1e-3)

    def check_binding(self, count, dim):
        super().check_binding(count, dim)
        if self._position.shape != (dim,):
            raise ValueError(f"position must have shape ({dim},), got {self._position.shape}")

    def _declare(self, capacity, dim):
        self._declare_members(capacity)
        self._array("position", 1, "vector")
        self._array("charge", 1)
        self._declare_law()

    def _upload(self):
        self._upload_members()
        self._write_point()
        self._write_law()

    def _write_point(self):
        self._write("position", self._position[None])
        self._write("charge", [self._charge])

    @ti.func
    def force(self, d: ti.template(), i, xi, vi, s):
        p = ti.static(self.view(d))
        f = ti.Vector.zero(self._real, xi.n)
        if p.member[i]:
            kqq = p.k[0] * d.charge[i] * p.charge[0]
            f = self.coulomb_force(xi - p.position[0], kqq, p.eps[0])
        return f

    @ti.func
    def potential(self, d: ti.template(), i):
        p = ti.static(self.view(d))
        u = ti.cast(0.0, self._real)
        if p.member[i]:
            kqq = p.k[0] * d.charge[i] * p.charge[0]
            u = self.coulomb_energy(d.x[0, i] - p.position[0], kqq, p.eps[0])
        return u
