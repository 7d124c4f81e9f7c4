"""Force generators: drag, particle-particle and fixed-point springs, particle-particle and fixed
magnetism.

A generator is made from NumPy data (``Drag(ids, k1, k2)`` ...), checked at once, and bound to a world
by ``World.add``, which checks the ids against the world and allocates the generator's registry in its
own Taichi fields. Each generator provides two ``ti.func``s that the world fuses into its stage
kernels:

* ``force(i, xi, vi, s)``: the total force this generator puts on particle ``i`` whose position and
  velocity (stage row ``s``) are ``xi`` and ``vi``; other particles are read from row ``s``.
  Forces are *gathered* per particle (springs through a CSR adjacency, magnetism over all members),
  never scattered with float atomics, so sums run in a fixed order and results are bitwise
  reproducible on any thread count.
* ``potential(i)``: particle ``i``'s share of the generator's potential energy at row 0 (a pair
  energy is split half to each end).
* springs only: ``jacobian_apply(i, dx, s)`` and ``jacobian_diagonal(i, s)``, the (clamped) force
  Jacobian applied to a displacement field and its diagonal block, gathered the same way; the
  ``implicit_euler`` integrator uses them matrix-free.

Parameters a user changes at run time (stiffness, k, eps, anchors, the fixed charge) live in fields,
so setting them never recompiles a kernel.
"""
from __future__ import annotations

import math

import numpy as np
import taichi as ti

from . import _checks
from .state import padded_length


def _incidence(owners: np.ndarray, capacity: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR of entries grouped by owning particle: ``offsets`` (capacity + 1) and entry ``order``.

    A stable sort keeps each particle's entries in registration order, so the gather order (and the
    floating-point sum) is fixed.
    """
    order = np.argsort(owners, kind="stable")
    counts = np.bincount(owners, minlength=capacity)
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int32), order.astype(np.int32)


def _padded(arr: np.ndarray, dtype) -> np.ndarray:
    """``arr`` padded with zeros to the field length ``padded_length(len(arr))`` used for every
    registry field (never empty, and aligned for the Vulkan backend; see ``state.SLOT_ALIGN``)."""
    arr = np.asarray(arr, dtype=dtype)
    out = np.zeros((padded_length(arr.shape[0]),) + arr.shape[1:], dtype=dtype)
    out[:arr.shape[0]] = arr
    return out


class ForceGenerator:
    """Base of all generators: binding to one world, field allocation, run-time parameter writes."""

    #: True when the force on a particle reads other particles' positions (springs, magnetism):
    #: such forces need all positions of a stage to be final before anyone moves.
    coupled = False

    def __init__(self):
        self._world = None
        self._tree = None

    # -- binding (called by World.add) ---------------------------------------------------------
    def _check_world(self, world) -> None:
        """Raise if this generator cannot join ``world``; must not change anything."""
        if self._world is not None:
            raise ValueError(f"this {type(self).__name__} is already added to a world")

    def _allocate(self, world) -> None:
        """Create and fill this generator's fields (only after ``_check_world`` passed)."""
        self._world = world
        self._state = world._state
        self._real = world._state.real
        self._np_real = np.float64 if self._real == ti.f64 else np.float32
        fb = ti.FieldsBuilder()
        self._declare(fb, world._state.slots, world.dim)
        self._tree = fb.finalize()
        self._upload()

    def _declare(self, fb, capacity: int, dim: int) -> None:
        raise NotImplementedError

    def _upload(self) -> None:
        raise NotImplementedError

    def _destroy(self) -> None:
        if self._tree is not None:
            self._tree.destroy()
            self._tree = None

    def _set(self, attr: str, value, write=None) -> None:
        """Apply a checked parameter change: before binding it only updates the NumPy copy; after,
        it also tells the world (Verlet/leapfrog caches depend on the forces) and rewrites the fields
        (``write``, or the whole registry)."""
        if self._world is not None:
            self._world._check_alive()
            self._world._before_change()
        setattr(self, attr, value)
        if self._world is not None:
            (write or self._upload)()

    @property
    def ids(self) -> np.ndarray:
        """Particle ids this generator acts on (a copy)."""
        return self._ids.copy()

    @ti.func
    def potential(self, i):
        return ti.cast(0.0, self._real)


@ti.data_oriented
class Drag(ForceGenerator):
    """Drag ``F = -(k1 |v| + k2 |v|^2) v/|v|`` on each particle of ``ids``.

    k1 (N s/m) and k2 (N s^2/m^2): scalars or one value per id, >= 0. Written as
    ``-(k1 + k2 |v|) v``, which is exactly zero (never NaN) at zero velocity.
    """

    def __init__(self, ids, k1=0.0, k2=0.0):
        super().__init__()
        self._ids = _checks.ids(ids)
        self._k1 = _checks.per_item(k1, "k1", len(self._ids))
        self._k2 = _checks.per_item(k2, "k2", len(self._ids))

    def _check_world(self, world):
        super()._check_world(world)
        _checks.ids_in_world(self._ids, "Drag ids", world.count)

    def _declare(self, fb, capacity, dim):
        # Per-particle slots (zero for particles outside the registry): a gather needs no lookup.
        self.k1_field = ti.field(self._real)
        self.k2_field = ti.field(self._real)
        fb.dense(ti.i, capacity).place(self.k1_field, self.k2_field)
        self._capacity = capacity

    def _upload(self):
        for field, values in ((self.k1_field, self._k1), (self.k2_field, self._k2)):
            full = np.zeros(self._capacity, dtype=self._np_real)
            full[self._ids] = values
            field.from_numpy(full)

    @property
    def k1(self) -> np.ndarray:
        return self._k1.copy()

    @k1.setter
    def k1(self, value):
        k1 = _checks.per_item(value, "k1", len(self._ids))
        self._set("_k1", k1)

    @property
    def k2(self) -> np.ndarray:
        return self._k2.copy()

    @k2.setter
    def k2(self, value):
        k2 = _checks.per_item(value, "k2", len(self._ids))
        self._set("_k2", k2)

    @ti.func
    def force(self, i, xi, vi, s):
        return -(self.k1_field[i] + self.k2_field[i] * vi.norm()) * vi


class _SpringLaw:
    """The spring law shared by both spring kinds: ``F = -(|d| - rest) k d/|d|`` with the *signed*
    extension (a compressed spring pushes) and zero force at zero length (no normalised zero vector)."""

    @ti.func
    def spring_force(self, d, stiffness, rest):
        length = d.norm()
        f = ti.Vector.zero(self._real, d.n)
        if length > 0:
            f = -(length - rest) * stiffness / length * d
        return f

    @ti.func
    def spring_energy(self, d, stiffness, rest):
        stretch = d.norm() - rest
        return 0.5 * stiffness * stretch * stretch

    @ti.func
    def spring_jacobian(self, d, stiffness, rest):
        """dF/dd of the spring law, with the geometric term clamped for implicit solvers.

        Exactly, ``dF/dd = -k (u u^T + (1 - rest/|d|) (I - u u^T))`` with ``u = d/|d|``. For a
        compressed spring (``|d| < rest``) the factor of the second (geometric) term is negative, so
        dF/dd has a positive eigenvalue across the spring (the buckling direction) and the implicit
        system ``M - h^2 dF/dx`` can become indefinite. As is usual in implicit cloth solvers the
        factor is clamped to ``max(0, 1 - rest/|d|)``: ``-dF/dd`` stays positive semi-definite (the
        solve is a damped approximation across compressed springs only). At zero length the factor
        is 1 for ``rest = 0`` (the law is ``-k d`` there) and 0 otherwise (no direction).
        """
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
class Spring(ForceGenerator, _SpringLaw):
    """Particle-particle springs, ``pairs`` of shape (M, 2).

    The first particle of a pair feels ``-(|d| - rest) k d/|d|`` with ``d = x_first - x_second``, the
    second the opposite. stiffness (N/m): scalar or one per spring, >= 0. rest_length (m): scalar, one
    per spring (>= 0), or ``None`` for the distances at the moment the springs are added.
    """

    coupled = True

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
        m = len(self._pairs)
        self._stiffness = _checks.per_item(stiffness, "stiffness", m)
        self._rest = None if rest_length is None else _checks.per_item(rest_length, "rest_length", m)

    @property
    def pairs(self) -> np.ndarray:
        return self._pairs.copy()

    def _check_world(self, world):
        super()._check_world(world)
        _checks.ids_in_world(self._pairs.reshape(-1), "Spring pairs", world.count)

    def _allocate(self, world):
        if self._rest is None:
            x = world.positions()
            self._rest = np.linalg.norm(x[self._pairs[:, 0]] - x[self._pairs[:, 1]], axis=1)
        super()._allocate(world)

    def _declare(self, fb, capacity, dim):
        m = len(self._pairs)
        self.stiffness_field = ti.field(self._real)
        self.rest_field = ti.field(self._real)
        fb.dense(ti.i, padded_length(m)).place(self.stiffness_field, self.rest_field)
        # CSR adjacency: entries offsets[i]..offsets[i+1] are particle i's springs.
        self.offsets = ti.field(ti.i32)
        fb.dense(ti.i, padded_length(capacity + 1)).place(self.offsets)
        self.other = ti.field(ti.i32)
        self.spring_of = ti.field(ti.i32)
        fb.dense(ti.i, padded_length(2 * m)).place(self.other, self.spring_of)
        a, b = self._pairs[:, 0], self._pairs[:, 1]
        offsets, order = _incidence(np.concatenate([a, b]), capacity)
        self._csr = (offsets, _padded(np.concatenate([b, a])[order], np.int32),
                     _padded(np.concatenate([np.arange(len(a))] * 2)[order], np.int32))

    def _upload(self):
        offsets, other, spring_of = self._csr
        self.offsets.from_numpy(_padded(offsets, np.int32))
        self.other.from_numpy(other)
        self.spring_of.from_numpy(spring_of)
        self._write_law()

    def _write_law(self):
        self.stiffness_field.from_numpy(_padded(self._stiffness, self._np_real))
        self.rest_field.from_numpy(_padded(self._rest, self._np_real))

    @property
    def stiffness(self) -> np.ndarray:
        return self._stiffness.copy()

    @stiffness.setter
    def stiffness(self, value):
        k = _checks.per_item(value, "stiffness", len(self._pairs))
        self._set("_stiffness", k, self._write_law)

    @property
    def rest_length(self) -> np.ndarray | None:
        return None if self._rest is None else self._rest.copy()

    @rest_length.setter
    def rest_length(self, value):
        rest = _checks.per_item(value, "rest_length", len(self._pairs))
        self._set("_rest", rest, self._write_law)

    @ti.func
    def force(self, i, xi, vi, s):
        f = ti.Vector.zero(self._real, xi.n)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            k = self.spring_of[e]
            f += self.spring_force(xi - self._state.x[s, self.other[e]], self.stiffness_field[k], self.rest_field[k])
        return f

    @ti.func
    def jacobian_apply(self, i, dx, s):
        """(dF_i/dx) dx: the clamped Jacobian of particle i's springs (positions of row s) applied to
        the displacement field ``dx`` (one vector per particle), gathered over i's springs."""
        f = ti.Vector.zero(self._real, self._state.dim)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            k, j = self.spring_of[e], self.other[e]
            jac = self.spring_jacobian(self._state.x[s, i] - self._state.x[s, j], self.stiffness_field[k],
                                       self.rest_field[k])
            f += jac @ (dx[i] - dx[j])
        return f

    @ti.func
    def jacobian_diagonal(self, i, s):
        """dF_i/dx_i: the (dim, dim) diagonal block of the clamped Jacobian (for preconditioners)."""
        jac = ti.Matrix.zero(self._real, self._state.dim, self._state.dim)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            k = self.spring_of[e]
            jac += self.spring_jacobian(self._state.x[s, i] - self._state.x[s, self.other[e]],
                                        self.stiffness_field[k], self.rest_field[k])
        return jac

    @ti.func
    def potential(self, i):
        u = ti.cast(0.0, self._real)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            k = self.spring_of[e]
            d = self._state.x[0, i] - self._state.x[0, self.other[e]]
            u += 0.5 * self.spring_energy(d, self.stiffness_field[k], self.rest_field[k])
        return u


@ti.data_oriented
class FixedSpring(ForceGenerator, _SpringLaw):
    """Springs from particles ``ids`` to fixed points ``anchors`` (one row per id), same law as
    :class:`Spring` with ``d = x - anchor``. stiffness (N/m) and rest_length (m): scalar or one per
    spring, >= 0. ``anchors``, ``stiffness``, ``rest_length`` and ``ids`` (same length) can be set at
    run time: the springs scene pins a particle to the mouse pointer this way.
    """

    def __init__(self, ids, anchors, stiffness=1.0, rest_length=0.0):
        super().__init__()
        self._ids = _checks.ids(ids, unique=False)
        m = len(self._ids)
        self._anchors = _checks.real_array(anchors, "anchors", (m, -1))
        self._stiffness = _checks.per_item(stiffness, "stiffness", m)
        self._rest = _checks.per_item(rest_length, "rest_length", m)

    def _check_world(self, world):
        super()._check_world(world)
        _checks.ids_in_world(self._ids, "FixedSpring ids", world.count)
        if self._anchors.shape[1] != world.dim:
            raise ValueError(f"anchors must have shape ({len(self._ids)}, {world.dim}), got {self._anchors.shape}")

    def _declare(self, fb, capacity, dim):
        m = padded_length(len(self._ids))
        self.anchor_field = ti.Vector.field(dim, self._real)
        self.stiffness_field = ti.field(self._real)
        self.rest_field = ti.field(self._real)
        self.entry = ti.field(ti.i32)
        fb.dense(ti.i, m).place(self.anchor_field, self.stiffness_field, self.rest_field)
        # an i32 member beside f64 ones in one place() overlaps on Taichi's Vulkan backend
        fb.dense(ti.i, m).place(self.entry)
        self.offsets = ti.field(ti.i32)
        fb.dense(ti.i, padded_length(capacity + 1)).place(self.offsets)
        self._capacity = capacity

    def _upload(self):
        offsets, order = _incidence(self._ids, self._capacity)
        self.offsets.from_numpy(_padded(offsets, np.int32))
        self.entry.from_numpy(_padded(order, np.int32))
        self._write_anchors()
        self._write_law()

    def _write_law(self):
        self.stiffness_field.from_numpy(_padded(self._stiffness, self._np_real))
        self.rest_field.from_numpy(_padded(self._rest, self._np_real))

    def _write_anchors(self):
        self.anchor_field.from_numpy(_padded(self._anchors, self._np_real))

    @ForceGenerator.ids.setter
    def ids(self, value):
        new = _checks.ids(value, unique=False)
        if new.shape != self._ids.shape:
            raise ValueError(f"ids must keep the length {len(self._ids)}, got {len(new)}")
        if self._world is not None:
            _checks.ids_in_world(new, "FixedSpring ids", self._world.count)
        self._set("_ids", new)

    @property
    def anchors(self) -> np.ndarray:
        return self._anchors.copy()

    @anchors.setter
    def anchors(self, value):
        anchors = _checks.real_array(value, "anchors", self._anchors.shape)
        self._set("_anchors", anchors, self._write_anchors)

    @property
    def stiffness(self) -> np.ndarray:
        return self._stiffness.copy()

    @stiffness.setter
    def stiffness(self, value):
        k = _checks.per_item(value, "stiffness", len(self._ids))
        self._set("_stiffness", k, self._write_law)

    @property
    def rest_length(self) -> np.ndarray:
        return self._rest.copy()

    @rest_length.setter
    def rest_length(self, value):
        rest = _checks.per_item(value, "rest_length", len(self._ids))
        self._set("_rest", rest, self._write_law)

    @ti.func
    def force(self, i, xi, vi, s):
        f = ti.Vector.zero(self._real, xi.n)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            k = self.entry[e]
            f += self.spring_force(xi - self.anchor_field[k], self.stiffness_field[k], self.rest_field[k])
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
            jac += self.spring_jacobian(self._state.x[s, i] - self.anchor_field[k], self.stiffness_field[k],
                                        self.rest_field[k])
        return jac

    @ti.func
    def potential(self, i):
        u = ti.cast(0.0, self._real)
        for e in range(self.offsets[i], self.offsets[i + 1]):
            k = self.entry[e]
            u += self.spring_energy(self._state.x[0, i] - self.anchor_field[k], self.stiffness_field[k],
                                    self.rest_field[k])
        return u


class _CoulombLaw:
    """Softened Coulomb law ``F = k q1 q2 / (|d|^2 + eps)`` along ``d/|d|`` (like charges repel), zero
    for coincident charges; its potential ``U(r) = k q1 q2 / sqrt(eps) (pi/2 - atan(r/sqrt(eps)))``
    satisfies ``-dU/dr = F`` and tends to ``k q1 q2 / r`` as eps -> 0."""

    def _check_k_eps(self, k, eps):
        return _checks.scalar(k, "k", 0.0), _checks.scalar(eps, "eps", 0.0)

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

    def _write_params(self):
        self.k_field[None] = self._k
        self.eps_field[None] = self._eps

    def _declare_params(self, fb):
        self.k_field = ti.field(self._real)
        self.eps_field = ti.field(self._real)
        fb.place(self.k_field, self.eps_field)

    @property
    def k(self) -> float:
        return self._k

    @k.setter
    def k(self, value):
        k = _checks.scalar(value, "k", 0.0)
        self._set("_k", k, self._write_params)

    @property
    def eps(self) -> float:
        return self._eps

    @eps.setter
    def eps(self, value):
        eps = _checks.scalar(value, "eps", 0.0)
        self._set("_eps", eps, self._write_params)


@ti.data_oriented
class Magnetism(ForceGenerator, _CoulombLaw):
    """Pairwise softened Coulomb force between every two particles of ``ids`` (charges are the
    particles' own). k (N m^2/C^2) >= 0, eps (m^2) >= 0. Cost O(M^2) per evaluation."""

    coupled = True

    def __init__(self, ids, k=1.0, eps=1e-3):
        super().__init__()
        self._ids = _checks.ids(ids)
        self._k, self._eps = self._check_k_eps(k, eps)
        # ids first..first+M-1 in order (the usual case): the gather reads x[first + t] directly,
        # a unit-stride loop the compiler vectorises, instead of going through ``members``.
        first = int(self._ids[0]) if len(self._ids) else 0
        contiguous = np.array_equal(self._ids, np.arange(first, first + len(self._ids)))
        self._first = first if contiguous else -1

    def _check_world(self, world):
        super()._check_world(world)
        _checks.ids_in_world(self._ids, "Magnetism ids", world.count)

    def _declare(self, fb, capacity, dim):
        self.member = ti.field(ti.i32)
        fb.dense(ti.i, capacity).place(self.member)
        self.members = ti.field(ti.i32)
        fb.dense(ti.i, padded_length(len(self._ids))).place(self.members)
        self._declare_params(fb)
        self._capacity = capacity

    def _upload(self):
        mask = np.zeros(self._capacity, dtype=np.int32)
        mask[self._ids] = 1
        self.member.from_numpy(mask)
        self.members.from_numpy(_padded(self._ids, np.int32))
        self._write_params()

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
class FixedMagnetism(ForceGenerator, _CoulombLaw):
    """Softened Coulomb force between each particle of ``ids`` and one fixed charge ``charge`` at
    ``position`` (both settable at run time; charge 0 switches it off). k >= 0, eps >= 0."""

    def __init__(self, ids, position, charge=1.0, k=1.0, eps=1e-3):
        super().__init__()
        self._ids = _checks.ids(ids)
        self._position = _checks.real_array(position, "position", (-1,))
        self._charge = _checks.scalar(charge, "charge")
        self._k, self._eps = self._check_k_eps(k, eps)

    def _check_world(self, world):
        super()._check_world(world)
        _checks.ids_in_world(self._ids, "FixedMagnetism ids", world.count)
        if self._position.shape != (world.dim,):
            raise ValueError(f"position must have shape ({world.dim},), got {self._position.shape}")

    def _declare(self, fb, capacity, dim):
        self.member = ti.field(ti.i32)
        fb.dense(ti.i, capacity).place(self.member)
        self.position_field = ti.Vector.field(dim, self._real)
        self.charge_field = ti.field(self._real)
        fb.place(self.position_field, self.charge_field)
        self._declare_params(fb)
        self._capacity = capacity

    def _upload(self):
        mask = np.zeros(self._capacity, dtype=np.int32)
        mask[self._ids] = 1
        self.member.from_numpy(mask)
        self._write_point()
        self._write_params()

    def _write_point(self):
        self.position_field[None] = self._position.tolist()
        self.charge_field[None] = self._charge

    @property
    def position(self) -> np.ndarray:
        return self._position.copy()

    @position.setter
    def position(self, value):
        pos = _checks.vector(value, "position", len(self._position))
        self._set("_position", pos, self._write_point)

    @property
    def charge(self) -> float:
        return self._charge

    @charge.setter
    def charge(self, value):
        q = _checks.scalar(value, "charge")
        self._set("_charge", q, self._write_point)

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
