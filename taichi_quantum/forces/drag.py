"""Drag: a force against each particle's velocity, linear and quadratic in the speed."""
from __future__ import annotations

import numpy as np
import taichi as ti

from .. import _checks
from .base import ForceGenerator, Parameter, per_item


@ti.data_oriented
class Drag(ForceGenerator):
    """Drag ``F = -(k1 |v| + k2 |v|^2) v/|v|`` on each particle of ``ids``.

    k1 (N s/m) and k2 (N s^2/m^2): scalars or one value per id, >= 0. Written as
    ``-(k1 + k2 |v|) v``, which is exactly zero (never NaN) at zero velocity.
    """

    velocity_dependent = True
    snapshot_fields = (("ids", "ids"), ("k1", "array"), ("k2", "array"))
    k1 = Parameter(per_item(), doc="Linear drag coefficients (N s/m), one per id.")
    k2 = Parameter(per_item(), doc="Quadratic drag coefficients (N s^2/m^2), one per id.")

    def __init__(self, ids, k1=0.0, k2=0.0):
        super().__init__()
        self._ids = _checks.ids(ids)
        self.k1, self.k2 = k1, k2

    def _declare(self, fb, capacity, dim):
        # Per-particle slots (zero for particles outside the registry): a gather needs no lookup.
        self.k1_field = ti.field(self._real)
        self.k2_field = ti.field(self._real)
        fb.dense(ti.i, capacity).place(self.k1_field, self.k2_field)

    def _upload(self):
        self.k1_field.from_numpy(self._per_particle(self._k1))
        self.k2_field.from_numpy(self._per_particle(self._k2))

    def max_damping_rate(self, inv_mass: np.ndarray) -> float:
        return float((self._k1 * inv_mass[self._ids]).max()) if self.size else 0.0

    @ti.func
    def force(self, i, xi, vi, s):
        return -(self.k1_field[i] + self.k2_field[i] * vi.norm()) * vi
