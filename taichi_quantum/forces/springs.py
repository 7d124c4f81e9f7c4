"""Springs: between two particles (:class:`Spring`) and from a particle to a fixed point
(:class:`FixedSpring`), one law for both (:class:`SpringLaw`)."""

import numpy as np
import taichi as ti

from .. import _checks
from ..state import padded_length
from .base import ForceGenerator, Parameter, incidence, padded, per_item, same_shape


class SpringLaw(ForceGenerator):
    """The spring law shared by both spring kinds: ``F = -(|d| - rest) k d/|d|`` with the *signed*
    extension (a compressed spring pushes) and zero force at zero length (no normalised zero vector).
    Subclasses keep one stiffness and rest length per spring in ``stiffness_field``/``rest_field``."""

    stiffness = Parameter(per_item(), "_write_law", "Spring constants (N/m), one per spring.")
    rest_length = Parameter(per_item(), "_write_law", "Rest lengths (m), one per spring.")

    def _declare_law(self, fb, m: int) -> None:
        self.stiffness_field = ti.field(self._real)
        self.rest_field = ti.field(self._real)
        fb.dense(ti.i, padded_length(m)).place(self.stiffness_field, self.rest_field)

    def _write_law(self):
        self.stiffness_field.from_numpy(padded(self._stiffness, self._np_real))
        self.rest_field.from_numpy(padded(self._rest_length, self._np_real))

    def _stiffest(self, ends: np.ndarray, inv_mass: np.ndarray) -> float:
        """4 k w over the springs and their particles ``ends``: a particle between springs feels up
        to twice the stiffness (for a chain, omega_max <= 2 sqrt(k/m))."""
        if not self.size:
            return 0.0
        return 4.0 * float(self._stiffness.max()) * float(inv_mass[ends].max())

    @ti.func
    def spring_force(self, d, k):
        """Force on the end at ``d`` from the other end (or anchor) of spring ``k``."""
        length = d.norm()
        f = ti.Vector.zero(self._real, d.n)
        if length > 0:
            f = -(length - self.rest_field[k]) * self.stiffness_field[k] / length * d
        return f

    @ti.func
    def spring_energy(self, d, k):
        stretch = d.norm() - self.rest_field[k]
        return 0.5 * self.stiffness_field[k] * stretch * stretch

    @ti.func
    def spring_jacobian(self, d, k):
        """dF/dd of spring ``k``'s law, with the geometric term clamped for implicit solvers.

        Exactly, ``dF/dd = -k (u u^T + (1 - rest/|d|) (I - u u^T))`` with ``u = d/|d|``. For a
        compressed spring (``|d| < rest``) the factor of the second (geometric) term is negative, so
        dF/dd has a positive eigenvalue across the spring (the buckling direction) and the implicit
        system ``M - h^2 dF/dx`` can become indefinite. As is usual in implicit cloth solvers the
        factor is clamped to ``max(0, 1 - rest/|d|)``: ``-dF/dd`` stays positive semi-definite (the
        solve is a damped approximation across compressed springs only). At zero length the factor
        is 1 for ``rest = 0`` (the law is ``-k d`` there) and 0 otherwise (no direction).
        """
        stiffness, rest = self.stiffness_field[k], self.rest_field[k]
        length = d.norm()
        eye = ti.Matrix.identity(self._real, d.n)
        jac = ti.Matrix.zero(self._real, d.n, d.n)
        if rest == 0:
            jac = -stiffness * eye
        elif length > 0:
            u = d / length
            c = ti.max(1.0 - rest / length, 0.0)
            jac = -stiffness * ((1.0 - c) * u.outer_product(u) + c * eye)
        return jac


@ti.data_oriented
class Spring(SpringLaw):
    """Particle-particle springs, ``pairs`` of shape (M, 2).

    The first particle of a pair feels ``-(|d| - rest) k d/|d|`` with ``d = x_first - x_second``, the
    second the opposite. stiffness (N/m): scalar or one per spring, >= 0. rest_length (m): scalar, one
    per spring (>= 0), or ``None`` for the distances at the moment the springs are added.
    """

    coupled = True
    ids_name = "pairs"
    snapshot_fields = (("pairs", "ids"), ("stiffness", "array"), ("rest_length", "array"))

    def __init__(self, pairs, stiffness=1.0, rest_length=None):
        super().__init__()
        arr = np.asarray(pairs)
        if arr.size == 0:
            arr = arr.reshape(0, 2)
        if arr.size and not np.issubdtype(arr.dtype, np.integer):
            raise TypeError(f"pairs must be integers, got dtype {arr.dtype}")
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise ValueError(f"pairs must have shape (M, 2), got {arr.shape}")
        self._pairs = arr.astype(np.int64)
        if np.any(self._pairs[:, 0] == self._pairs[:, 1]):
            bad = self._pairs[self._pairs[:, 0] == self._pairs[:, 1]][0]
            raise ValueError(f"pairs must join two different particles, got a spring from {bad[0]} to itself")
        self._ids = np.unique(self._pairs)
        self.stiffness = stiffness
        self._rest_length = None
        if rest_length is not None:
            self.rest_length = rest_length

    @property
    def size(self) -> int:
        return len(self._pairs)

    @property
    def pairs(self) -> np.ndarray:
        return self._pairs.copy()

    def bind(self, binding):
        if self._rest_length is None:
            x = binding.positions()
            self._rest_length = np.linalg.norm(x[self._pairs[:, 0]] - x[self._pairs[:, 1]], axis=1)
        super().bind(binding)

    def _declare(self, fb, capacity, dim):
        m = len(self._pairs)
        self._declare_law(fb, m)
        # Each spring's ends, and the force on its first end at the last prepare() (the second end
        # feels the opposite). The i32 and real fields are in separate place()s (Vulkan overlaps them).
        self.first, self.second = ti.field(ti.i32), ti.field(ti.i32)
        fb.dense(ti.i, padded_length(m)).place(self.first, self.second)
        self.pair_force = ti.Vector.field(dim, self._real)
        fb.dense(ti.i, padded_length(m)).place(self.pair_force)
        # CSR adjacency: entries offsets[i]..offsets[i+1] are particle i's springs: the other end,
        # the spring, and the spring signed for the gather of pair_force (k when i is the first end,
        # -1 - k when it is the second).
        self.offsets = ti.field(ti.i32)
        fb.dense(ti.i, padded_length(capacity + 1)).place(self.offsets)
        self.other = ti.field(ti.i32)
        self.spring_of = ti.field(ti.i32)
        fb.dense(ti.i, padded_length(2 * m)).place(self.other, self.spring_of)
        self.signed_spring = ti.field(ti.i32)
        fb.dense(ti.i, padded_length(2 * m)).place(self.signed_spring)
        a, b = self._pairs[:, 0], self._pairs[:, 1]
        offsets, order = incidence(np.concatenate([a, b]), capacity)
        springs = np.arange(m)
        self._csr = (offsets, padded(np.concatenate([b, a])[order], np.int32),
                     padded(np.concatenate([springs] * 2)[order], np.int32),
                     padded(np.concatenate([springs, -1 - springs])[order], np.int32))

    def _upload(self):
        offsets, other, spring_of, signed_spring = self._csr
        self.first.from_numpy(padded(self._pairs[:, 0], np.int32))
        self.second.from_numpy(padded(self._pairs[:, 1], np.int32))
        self.offsets.from_numpy(padded(offsets, np.int32))
        self.other.from_numpy(other)
        self.spring_of.from_numpy(spring_of)
        self.signed_spring.from_numpy(signed_spring)
        self._write_law()

    def entries(self):
        return 2 * self.size  # each spring is gathered from both ends

    def max_frequency_squared(self, inv_mass):
        return self._stiffest(self._pairs.reshape(-1), inv_mass)

    @ti.func
    def force(self, i, xi, vi, s):
        """Particle i's springs evaluated from its end (each spring twice per tick; the implicit
        solver's gather)."""
        f = ti.Vector.zero(self._real, xi.n)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            f += self.spring_force(xi - self._state.x[s, self.other[e]], self.spring_of[e])
        return f

    @ti.func
    def prepare(self, s, serial: ti.template()):
        """pair_force[k] = the force of spring k on its first end at row s: each spring once."""
        ti.loop_config(serialize=serial)
        for k in range(self.size):
            d = self._state.x[s, self.first[k]] - self._state.x[s, self.second[k]]
            self.pair_force[k] = self.spring_force(d, k)

    @ti.func
    def prepared_force(self, i, xi, vi, s):
        """The signed pair forces of particle i's springs, summed in CSR order (fixed, no atomics).
        Bitwise the same as ``force``: the law is odd in d, and d = x_b - x_a is exactly -(x_a - x_b)."""
        f = ti.Vector.zero(self._real, xi.n)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            code = self.signed_spring[e]
            if code >= 0:
                f += self.pair_force[code]
            else:
                f -= self.pair_force[-1 - code]
        return f

    @ti.func
    def jacobian_apply(self, i, dx, s):
        """(dF_i/dx) dx: the clamped Jacobian of particle i's springs (positions of row s) applied to
        the displacement field ``dx`` (one vector per particle), gathered over i's springs."""
        f = ti.Vector.zero(self._real, self._state.dim)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            j = self.other[e]
            jac = self.spring_jacobian(self._state.x[s, i] - self._state.x[s, j], self.spring_of[e])
            f += jac @ (dx[i] - dx[j])
        return f

    @ti.func
    def jacobian_diagonal(self, i, s):
        """dF_i/dx_i: the (dim, dim) diagonal block of the clamped Jacobian (for preconditioners)."""
        jac = ti.Matrix.zero(self._real, self._state.dim, self._state.dim)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            jac += self.spring_jacobian(self._state.x[s, i] - self._state.x[s, self.other[e]], self.spring_of[e])
        return jac

    @ti.func
    def potential(self, i):
        u = ti.cast(0.0, self._real)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            u += 0.5 * self.spring_energy(self._state.x[0, i] - self._state.x[0, self.other[e]], self.spring_of[e])
        return u


def _same_length_ids(gen, value, name):
    """FixedSpring ``ids`` at run time: the same number of springs, each naming a particle."""
    new = _checks.ids(value, unique=False)
    if new.shape != gen._ids.shape:
        raise ValueError(f"ids must keep the length {len(gen._ids)}, got {len(new)}")
    if gen._binding is not None:
        _checks.ids_in_world(new, "FixedSpring ids", gen._binding.count())
    return new


@ti.data_oriented
class FixedSpring(SpringLaw):
    """Springs from particles ``ids`` to fixed points ``anchors`` (one row per id), same law as
    :class:`Spring` with ``d = x - anchor``. stiffness (N/m) and rest_length (m): scalar or one per
    spring, >= 0. ``anchors``, ``stiffness``, ``rest_length`` and ``ids`` (same length) can be set at
    run time: the springs scene pins a particle to the mouse pointer this way.
    """

    snapshot_fields = (("ids", "ids"), ("anchors", "array"), ("stiffness", "array"), ("rest_length", "array"))
    ids = Parameter(_same_length_ids, doc="Particle ids of the springs (a copy; may repeat).")
    anchors = Parameter(same_shape, "_write_anchors", "Fixed points (M, dim), m.")

    def __init__(self, ids, anchors, stiffness=1.0, rest_length=0.0):
        super().__init__()
        self._ids = _checks.ids(ids, unique=False)
        self._anchors = _checks.real_array(anchors, "anchors", (len(self._ids), -1))
        self.stiffness, self.rest_length = stiffness, rest_length

    def check_binding(self, count, dim):
        super().check_binding(count, dim)
        if self._anchors.shape[1] != dim:
            raise ValueError(f"anchors must have shape ({len(self._ids)}, {dim}), got {self._anchors.shape}")

    def _declare(self, fb, capacity, dim):
        m = padded_length(len(self._ids))
        self.anchor_field = ti.Vector.field(dim, self._real)
        fb.dense(ti.i, m).place(self.anchor_field)
        self._declare_law(fb, len(self._ids))
        # an i32 member beside f64 ones in one place() overlaps on Taichi's Vulkan backend
        self.entry = ti.field(ti.i32)
        fb.dense(ti.i, m).place(self.entry)
        self.offsets = ti.field(ti.i32)
        fb.dense(ti.i, padded_length(capacity + 1)).place(self.offsets)
        self._capacity = capacity

    def _upload(self):
        offsets, order = incidence(self._ids, self._capacity)
        self.offsets.from_numpy(padded(offsets, np.int32))
        self.entry.from_numpy(padded(order, np.int32))
        self._write_anchors()
        self._write_law()

    def _write_anchors(self):
        self.anchor_field.from_numpy(padded(self._anchors, self._np_real))

    def max_frequency_squared(self, inv_mass):
        return self._stiffest(self._ids, inv_mass)

    @ti.func
    def force(self, i, xi, vi, s):
        f = ti.Vector.zero(self._real, xi.n)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            k = self.entry[e]
            f += self.spring_force(xi - self.anchor_field[k], k)
        return f

    @ti.func
    def jacobian_apply(self, i, dx, s):
        """(dF_i/dx) dx for particle i's fixed springs (positions of row s); see :class:`Spring`."""
        return self.jacobian_diagonal(i, s) @ dx[i]

    @ti.func
    def jacobian_diagonal(self, i, s):
        """dF_i/dx_i of particle i's fixed springs (the only non-zero block of their Jacobian)."""
        jac = ti.Matrix.zero(self._real, self._state.dim, self._state.dim)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            k = self.entry[e]
            jac += self.spring_jacobian(self._state.x[s, i] - self.anchor_field[k], k)
        return jac

    @ti.func
    def potential(self, i):
        u = ti.cast(0.0, self._real)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            k = self.entry[e]
            u += self.spring_energy(self._state.x[0, i] - self.anchor_field[k], k)
        return u
