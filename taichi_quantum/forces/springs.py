"""Springs: between two particles (:class:`Spring`) and from a particle to a fixed point
(:class:`FixedSpring`), one law for both (:class:`SpringLaw`)."""

import numpy as np
import taichi as ti

from .. import _checks
from ..arena import Array
from .base import Copied, ForceGenerator, Parameter, incidence, per_item, same_shape


class SpringLaw(ForceGenerator):
    """The spring law shared by both spring kinds: ``F = -(|d| - rest) k d/|d|`` with the *signed*
    extension (a compressed spring pushes) and zero force at zero length (no normalised zero vector).
    Subclasses keep one stiffness and rest length per spring in the arrays ``stiffness``/``rest``."""

    #: The law's arrays, one row per spring: stiffness, rest length, and the spring's clamped
    #: Jacobian (filled once per implicit tick).
    LAW = (Array("stiffness"), Array("rest"), Array("jac", "matrix"))
    #: How many ends gather each spring: 2 when both ends do, each then taking half its energy.
    ENDS_GATHERED = 1

    stiffness = Parameter(per_item(), doc="Spring constants (N/m), one per spring.", array="stiffness")
    rest_length = Parameter(per_item(), doc="Rest lengths (m), one per spring.", array="rest")

    def _stiffest(self, ends: np.ndarray, inv_mass: np.ndarray) -> float:
        """4 k w over the springs and their particles ``ends``: a particle between springs feels up
        to twice the stiffness (for a chain, omega_max <= 2 sqrt(k/m))."""
        if not self.size:
            return 0.0
        return 4.0 * float(self._stiffness.max()) * float(inv_mass[ends].max())

    @ti.func
    def spring_force(self, p: ti.template(), d, k):
        """Force on the end at ``d`` from the other end (or anchor) of spring ``k`` (``p``: this
        generator's arrays)."""
        length = d.norm()
        f = ti.Vector.zero(self._real, d.n)
        if length > 0:
            f = -(length - p.rest[k]) * p.stiffness[k] / length * d
        return f

    @ti.func
    def spring_energy(self, p: ti.template(), d, k):
        stretch = d.norm() - p.rest[k]
        return 0.5 * p.stiffness[k] * stretch * stretch

    @ti.func
    def spring_jacobian(self, p: ti.template(), d, k):
        """dF/dd of spring ``k``'s law, with the geometric term clamped for implicit solvers.

        Exactly, ``dF/dd = -k (u u^T + (1 - rest/|d|) (I - u u^T))`` with ``u = d/|d|``. For a
        compressed spring (``|d| < rest``) the factor of the second (geometric) term is negative, so
        dF/dd has a positive eigenvalue across the spring (the buckling direction) and the implicit
        system ``M - h^2 dF/dx`` can become indefinite. As is usual in implicit cloth solvers the
        factor is clamped to ``max(0, 1 - rest/|d|)``: ``-dF/dd`` stays positive semi-definite (the
        solve is a damped approximation across compressed springs only). At zero length the factor
        is 1 for ``rest = 0`` (the law is ``-k d`` there) and 0 otherwise (no direction).
        """
        stiffness, rest = p.stiffness[k], p.rest[k]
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

    # -- the loops over the instance's springs at row s, one for both kinds: a subclass gives each
    # spring's ``extension(d, p, k, s)`` (the vector the law takes, from the spring's first end)
    @ti.func
    def per_spring(self, d: ti.template(), s, serial: ti.template(), jacobian: ti.template()):
        """Each spring once at the positions of row s: its clamped Jacobian into ``jac`` when
        ``jacobian``, else (``Spring``) the force on its first end into ``pair_force``."""
        p = ti.static(self.view(d))
        first, end = self.span(d, "springs")
        ti.loop_config(serialize=serial)
        for k in range(first, end):
            dx = self.extension(d, p, k, s)
            if ti.static(jacobian):
                p.jac[k] = self.spring_jacobian(p, dx, k)
            else:
                p.pair_force[k] = self.spring_force(p, dx, k)

    @ti.func
    def prepare_jacobian(self, d: ti.template(), s, serial: ti.template()):
        """jac[k] = spring k's clamped Jacobian at the positions of row s, once per implicit tick (the
        CG iterations then only read it). A two-ended spring's is taken from its first end; from the
        second it is the same bits (the law's Jacobian is even in d: the norm, u u^T and rest/|d| do
        not change sign)."""
        self.per_spring(d, s, serial, True)

    # -- the gathers over a particle's CSR entries (``offsets`` by particle row), one for both kinds:
    # a subclass's ``entry(d, p, e, s)`` says which spring entry ``e`` is and where that spring's
    # other end is at row s (a particle or an anchor)

    @ti.func
    def force(self, d: ti.template(), i, xi, vi, s):
        """Particle i's springs at stage row s, evaluated from its end."""
        p = ti.static(self.view(d))
        at = self.row(d, i)
        f = ti.Vector.zero(self._real, xi.n)
        for e in range(p.offsets[at], p.offsets[at + 1]):
            k, far = self.entry(d, p, e, s)
            f += self.spring_force(p, xi - far, k)
        return f

    @ti.func
    def jacobian_diagonal(self, d: ti.template(), i, s):
        """dF_i/dx_i: the (dim, dim) diagonal block of the clamped Jacobian of particle i's springs
        (``prepare_jacobian`` at row s; for preconditioners)."""
        p = ti.static(self.view(d))
        at = self.row(d, i)
        jac = ti.Matrix.zero(self._real, self._dim, self._dim)
        for e in range(p.offsets[at], p.offsets[at + 1]):
            k, _ = self.entry(d, p, e, s)
            jac += p.jac[k]
        return jac

    @ti.func
    def potential(self, d: ti.template(), i):
        p = ti.static(self.view(d))
        at = self.row(d, i)
        u = ti.cast(0.0, self._real)
        for e in range(p.offsets[at], p.offsets[at + 1]):
            k, far = self.entry(d, p, e, 0)
            energy = self.spring_energy(p, d.x[0, i] - far, k)
            if ti.static(self.ENDS_GATHERED == 2):
                energy = 0.5 * energy
            u += energy
        return u


class Spring(SpringLaw):
    """Particle-particle springs, ``pairs`` of shape (M, 2).

    The first particle of a pair feels ``-(|d| - rest) k d/|d|`` with ``d = x_first - x_second``, the
    second the opposite. stiffness (N/m): scalar or one per spring, >= 0. rest_length (m): scalar, one
    per spring (>= 0), or ``None`` for the distances at the moment the springs are added.
    """

    coupled = True
    implicit_role = "jacobian"
    ids_name = "pairs"
    ENDS_GATHERED = 2
    snapshot_fields = (("pairs", "ids"), ("stiffness", "array"), ("rest_length", "array"))
    #: Per spring: its ends (particle rows) and the force on its first end at the last prepare()
    #: (the second end feels the opposite). Per end of a spring ("ends", a CSR grouped by particle:
    #: ``offsets[row(i)]..offsets[row(i) + 1]`` are particle i's): the other end's particle row, the
    #: spring, and the spring signed for the gather of pair_force (k when i is the first end, -1 - k
    #: when it is the second).
    POOLS = {"springs": SpringLaw.LAW + (Array("first", "int"), Array("second", "int"), Array("pair_force", "vector")),
             "ends": (Array("other", "int"), Array("spring_of", "int"), Array("signed_spring", "int")),
             "particles": (Array("offsets", "int"),)}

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

    @classmethod
    def example(cls, ids, x):
        """A chain through ``ids`` in order."""
        return cls(np.stack([ids[:-1], ids[1:]], axis=1), stiffness=10.0)

    @property
    def size(self) -> int:
        return len(self._pairs)

    pairs = Copied("The springs' particle pairs (M, 2) (a copy).")

    def bind(self, binding):
        if self._rest_length is None:
            x = binding.positions()
            self._rest_length = np.linalg.norm(x[self._pairs[:, 0]] - x[self._pairs[:, 1]], axis=1)
        super().bind(binding)

    def lengths(self, slots):
        return {"springs": len(self._pairs), "ends": 2 * len(self._pairs), "particles": slots}

    def _upload(self):
        m, first = len(self._pairs), self._state.first
        a, b = self._pairs[:, 0], self._pairs[:, 1]
        offsets, order = incidence(np.concatenate([a, b]), self._state.slots - 1)
        springs = self.base("springs") + np.arange(m)
        self._csr = {"offsets": offsets, "other": np.concatenate([b, a])[order]}
        self._write("offsets", self.base("ends") + offsets)
        self._write("other", first + self._csr["other"])
        self._write("spring_of", np.concatenate([springs] * 2)[order])
        self._write("signed_spring", np.concatenate([springs, -1 - springs])[order])
        self._write("first", first + a)
        self._write("second", first + b)
        self._write_parameters()

    def entries(self):
        return 2 * self.size  # each spring is gathered from both ends

    def max_frequency_squared(self, inv_mass):
        return self._stiffest(self._pairs.reshape(-1), inv_mass)

    @ti.func
    def entry(self, d: ti.template(), p: ti.template(), e, s):
        """End entry e's spring and the other end's position at row s (``force`` evaluates each
        spring from both ends: the implicit solver's gather)."""
        return p.spring_of[e], d.x[s, p.other[e]]

    @ti.func
    def extension(self, d: ti.template(), p: ti.template(), k, s):
        """Spring k's ``d = x_first - x_second`` at row s."""
        return d.x[s, p.first[k]] - d.x[s, p.second[k]]

    @ti.func
    def prepare(self, d: ti.template(), s, serial: ti.template()):
        """pair_force[k] = the force of spring k on its first end at row s: each spring once."""
        self.per_spring(d, s, serial, False)

    @ti.func
    def prepared_force(self, d: ti.template(), i, xi, vi, s):
        """The signed pair forces of particle i's springs, summed in CSR order (fixed, no atomics).
        Bitwise the same as ``force``: the law is odd in d, and d = x_b - x_a is exactly -(x_a - x_b)."""
        p = ti.static(self.view(d))
        r = self.row(d, i)
        f = ti.Vector.zero(self._real, xi.n)
        for e in range(p.offsets[r], p.offsets[r + 1]):
            code = p.signed_spring[e]
            if code >= 0:
                f += p.pair_force[code]
            else:
                f -= p.pair_force[-1 - code]
        return f

    @ti.func
    def jacobian_apply(self, d: ti.template(), i, dx: ti.template(), o, s):
        """(dF_i/dx) dx: the clamped Jacobian of particle i's springs (``prepare_jacobian`` at row s)
        applied to the displacement field ``dx`` (particle row j at ``dx[j + o]``), gathered over
        i's springs."""
        p = ti.static(self.view(d))
        at = self.row(d, i)
        f = ti.Vector.zero(self._real, self._dim)
        for e in range(p.offsets[at], p.offsets[at + 1]):
            jac = p.jac[p.spring_of[e]]
            u = dx[i + o] - dx[p.other[e] + o]
            # one left-to-right chain per component, f[r] + J[r,0] u[0] + J[r,1] u[1] + ...: the
            # order software Vulkan (lavapipe) computes ``f += jac @ u`` in, whatever the source
            # says (docs/theory.md#floating-point-determinism), so written out the CPU computes it too
            for r in ti.static(range(self._dim)):
                for c in ti.static(range(self._dim)):
                    f[r] += jac[r, c] * u[c]
        return f

    def coupling(self) -> tuple[np.ndarray, np.ndarray]:
        """The particles' CSR of this Jacobian's off-diagonal blocks, on the host: ``offsets``
        (capacity + 1) and ``other`` (the far end of each entry), the order ``add_coupling_blocks``
        walks (for the multigrid hierarchy, ``integrators.amg``)."""
        return self._csr["offsets"], self._csr["other"]

    @ti.func
    def add_coupling_blocks(self, d: ti.template(), i, scale, m: ti.template(), slots, row_start):
        """Add ``scale J_e`` to the assembled row of particle ``i`` for each of its springs ``e``, at
        block ``row_start + m.mg_int[slots + e]`` of the world's multigrid runs (``e`` counted in
        this generator's CSR): the off-diagonal blocks of ``M - h^2 K`` (zero towards a fixed
        particle, whose velocity never changes)."""
        p = ti.static(self.view(d))
        at = self.row(d, i)
        ends, _ = self.span(d, "ends")
        for e in range(p.offsets[at], p.offsets[at + 1]):
            if d.inv_mass[p.other[e]] > 0:
                k = row_start + m.mg_int[m.ints + slots + e - ends]
                m.mg_blk[m.blocks + k] += scale * p.jac[p.spring_of[e]]



def _same_length_ids(gen, value, name):
    """FixedSpring ``ids`` at run time: the same number of springs, each naming a particle."""
    new = _checks.ids(value, unique=False)
    if new.shape != gen._ids.shape:
        raise ValueError(f"ids must keep the length {len(gen._ids)}, got {len(new)}")
    if gen._binding is not None:
        _checks.ids_in_world(new, "FixedSpring ids", gen._binding.count())
    return new


class FixedSpring(SpringLaw):
    """Springs from particles ``ids`` to fixed points ``anchors`` (one row per id), same law as
    :class:`Spring` with ``d = x - anchor``. stiffness (N/m) and rest_length (m): scalar or one per
    spring, >= 0. ``anchors``, ``stiffness``, ``rest_length`` and ``ids`` (same length) can be set at
    run time: the springs scene pins a particle to the mouse pointer this way.
    """

    snapshot_fields = (("ids", "ids"), ("anchors", "array"), ("stiffness", "array"), ("rest_length", "array"))
    implicit_role = "jacobian"
    #: Per spring: its anchor, its particle row and the spring its CSR entry names (``entry``, grouped
    #: by particle: ``offsets[row(i)]..offsets[row(i) + 1]`` are particle i's).
    POOLS = {"springs": SpringLaw.LAW + (Array("anchor", "vector"), Array("particle", "int"), Array("entry", "int")),
             "particles": (Array("offsets", "int"),)}

    ids = Parameter(_same_length_ids, doc="Particle ids of the springs (a copy; may repeat).")
    anchors = Parameter(same_shape, doc="Fixed points (M, dim), m.", array="anchor")

    def __init__(self, ids, anchors, stiffness=1.0, rest_length=0.0):
        super().__init__()
        self._ids = _checks.ids(ids, unique=False)
        self._anchors = _checks.real_array(anchors, "anchors", (len(self._ids), -1))
        self.stiffness, self.rest_length = stiffness, rest_length

    @classmethod
    def example(cls, ids, x):
        """The first particle held at its position."""
        return cls(ids[:1], anchors=x[:1], stiffness=10.0)

    def check_binding(self, count, dim):
        super().check_binding(count, dim)
        if self._anchors.shape[1] != dim:
            raise ValueError(f"anchors must have shape ({len(self._ids)}, {dim}), got {self._anchors.shape}")

    def lengths(self, slots):
        return {"springs": len(self._ids), "particles": slots}

    def _upload(self):
        offsets, order = incidence(self._ids, self._state.slots - 1)
        springs = self.base("springs")
        self._write("offsets", springs + offsets)
        self._write("entry", springs + order)
        self._write("particle", self._state.first + self._ids)
        self._write_parameters()

    def max_frequency_squared(self, inv_mass):
        return self._stiffest(self._ids, inv_mass)

    @ti.func
    def entry(self, d: ti.template(), p: ti.template(), e, s):
        """Entry e's spring and its anchor."""
        k = p.entry[e]
        return k, p.anchor[k]

    @ti.func
    def extension(self, d: ti.template(), p: ti.template(), k, s):
        """Fixed spring k's ``d = x - anchor`` at row s."""
        return d.x[s, p.particle[k]] - p.anchor[k]

    @ti.func
    def jacobian_apply(self, d: ti.template(), i, dx: ti.template(), o, s):
        """(dF_i/dx) dx for particle i's fixed springs (``prepare_jacobian`` at row s): their diagonal
        block is the only non-zero block of their Jacobian."""
        return self.jacobian_diagonal(d, i, s) @ dx[i + o]
