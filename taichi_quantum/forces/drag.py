"""Drag: a force against each particle's velocity, linear and quadratic in the speed."""

import numpy as np
import taichi as ti

from .. import _checks
from ..arena import Array
from .base import ForceGenerator, Parameter, per_item


class Drag(ForceGenerator):
    """Drag ``F = -(k1 |v| + k2 |v|^2) v/|v|`` on each particle of ``ids``.

    k1 (N s/m) and k2 (N s^2/m^2): scalars or one value per id, >= 0. Written as
    ``-(k1 + k2 |v|) v``, which is exactly zero (never NaN) at zero velocity.
    """

    velocity_dependent = True
    implicit_role = "explicit"  # weak in the scenes (k1 h / m far below Euler's limit 2)
    #: Per-particle coefficients (zero for particles outside the registry): a gather needs no lookup.
    POOLS = {"particles": (Array("k1"), Array("k2"))}
    snapshot_fields = (("ids", "ids"), ("k1", "array"), ("k2", "array"))
    k1 = Parameter(per_item(), doc="Linear drag coefficients (N s/m), one per id.", array="k1")
    k2 = Parameter(per_item(), doc="Quadratic drag coefficients (N s^2/m^2), one per id.", array="k2")

    def __init__(self, ids, k1=0.0, k2=0.0):
        super().__init__()
        self._ids = _checks.ids(ids)
        self.k1, self.k2 = k1, k2

    @classmethod
    def example(cls, ids, x):
        return cls(ids, k1=0.01, k2=0.001)

    def lengths(self, slots):
        return {"particles": slots}

    def max_damping_rate(self, inv_mass: np.ndarray) -> float:
        return float((self._k1 * inv_mass[self._ids]).max()) if self.size else 0.0

    @ti.func
    def force(self, d: ti.template(), i, xi, vi, s):
        p = ti.static(self.view(d))
        r = self.row(d, i)
        return -(p.k1[r] + p.k2[r] * vi.norm()) * vi
