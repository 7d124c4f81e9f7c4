"""Magnetism: the softened Coulomb law between every two charges (:class:`Magnetism`) and between
each charge and one fixed charge (:class:`FixedMagnetism`)."""

import math

import numpy as np
import taichi as ti

from .. import _checks, runtime
from ..arena import Array
from .base import ForceGenerator, Parameter, real, same_shape
from .tree import EXACT_MAX, CoulombTree

#: Lanes of the all-pairs gather (a constant, never the machine's vector width): lane ``l`` sums the
#: members ``t = l, l + LANES, l + 2 LANES ...`` in that order, and the lanes are added in lane order
#: at the end. A fixed order the compiler can vectorise without reassociating (see
#: :meth:`Magnetism.prepared_force`), so the sum has the same bits on every CPU and backend.
LANES = 8
#: The names of the gather's per-coordinate member positions (structure of arrays).
LANE_AXES = ("lane_x", "lane_y", "lane_z")


class CoulombLaw(ForceGenerator):
    """Softened Coulomb law ``F = k q1 q2 / (|d|^2 + eps)`` along ``d/|d|`` (like charges repel), zero
    for coincident charges; its potential ``U(r) = k q1 q2 / sqrt(eps) (pi/2 - atan(r/sqrt(eps)))``
    satisfies ``-dU/dr = F`` and tends to ``k q1 q2 / r`` as eps -> 0. ``k`` and ``eps`` live in
    the instance's row (its ``"instance"`` pool, read at ``one(d)``)."""

    #: The law's per-instance values.
    LAW = (Array("k"), Array("eps"))
    #: ``member[row(i)]`` = 1 for the particles of ``ids`` (a gather tests it without a lookup).
    MEMBERS = (Array("member", "int"),)

    k = Parameter(real(0.0), doc="Magnetism constant (N m^2/C^2), >= 0.", array="k")
    eps = Parameter(real(0.0), doc="Softening (m^2), >= 0.", array="eps")

    def _upload_members(self):
        self._write("member", self._per_particle(np.ones(self.size)))

    @ti.func
    def coulomb_coefficient(self, r2, kqq, eps):
        """``c`` of the force ``c d`` at ``r2 = |d|^2``. Branch-free (a select, not an if), so the
        all-pairs loop vectorises; the r2 = 0 lanes' inf/NaN quotient is discarded by the select."""
        c = kqq / ((r2 + eps) * ti.sqrt(r2))
        return ti.select(r2 > 0, c, 0.0)

    @ti.func
    def coulomb_force(self, d, kqq, eps):
        return self.coulomb_coefficient(d.dot(d), kqq, eps) * d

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


class Magnetism(CoulombLaw, CoulombTree):
    """Pairwise softened Coulomb force between every two particles of ``ids`` (charges are the
    particles' own). k (N m^2/C^2) >= 0, eps (m^2) >= 0. ``theta = 0``: the exact sum over all
    pairs, O(M^2) per evaluation; ``theta > 0``: a Barnes-Hut tree rebuilt at every evaluation
    (``forces/tree.py``), O(M log M), its error set by theta (docs/theory.md#the-coulomb-tree)."""

    coupled = True
    implicit_role = "explicit"  # dense: the implicit step takes its exact sum (``force``) explicitly
    snapshot_fields = (("ids", "ids"), ("k", "scalar"), ("eps", "scalar"), ("theta", "scalar"))
    #: The members' particle rows (``members``) and the gather's structure of arrays (``lanes``,
    #: LANES-padded: see prepare; ``lane_z`` is unused in 2-D, the pools being the class's); per
    #: instance the law and the particle row of member 0 (``first``, read where the ids are
    #: contiguous); then the tree's pools (``CoulombTree.TREE_POOLS``, empty runs where it is not
    #: compiled).
    POOLS = {"particles": CoulombLaw.MEMBERS, "members": (Array("members", "int"),),
             "lanes": tuple(Array(name) for name in LANE_AXES) + (Array("lane_q"),),
             "instance": CoulombLaw.LAW + (Array("first", "int"),), **CoulombTree.TREE_POOLS}
    theta = Parameter(real(0.0), CoulombTree._write_theta,
                      "Opening angle of the tree (>= 0): 0 sums all pairs exactly; theta > 0 (with more "
                      "than tree.EXACT_MAX = 2048 members) expands a node of radius b (about its centre, "
                      "to third order) when b < theta r for every member of a walking group at distance "
                      "r, and gives the energy from the tree too. The implicit solver's explicit forces "
                      "(``force``) stay exact.")

    def __init__(self, ids, k=1.0, eps=1e-3, theta=0.0):
        super().__init__()
        self._ids = _checks.ids(ids)
        self._tree = len(self._ids) > EXACT_MAX  # where theta can act (``tree_compiled``)
        self.k, self.eps, self.theta = k, eps, theta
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
        return {"_contiguous": self._first >= 0, "_tree": self._tree, "_fast_math": runtime.RUNTIME.fast_math,
                "_cpu_threads": runtime.RUNTIME.cpu_threads}  # the tree walk's loop (TreeWalk.walk_groups)

    def lengths(self, slots):
        lanes = max(1, -(-len(self._ids) // LANES)) * LANES
        return {"particles": slots, "members": len(self._ids), "lanes": lanes, "instance": 1,
                **self.tree_lengths(slots)}

    def _upload(self):
        self._upload_members()
        self._write("members", self._state.first + self._ids)
        self._write("first", [self._state.first + max(self._first, 0)])
        for name in LANE_AXES + ("lane_q",):
            self._write(name, [])  # the padding: charge 0 at the origin (prepare fills the rest)
        self._write_parameters()
        self._upload_tree()

    @ti.func
    def member_id(self, p: ti.template(), o, members, t):
        """The particle row of member ``t`` (``o``: the instance's row, ``members``: the first row
        of its ``members`` run)."""
        j = 0
        if ti.static(self._contiguous):
            j = t + p.first[o]
        else:
            j = p.members[members + t]
        return j

    @ti.func
    def prepare(self, d: ti.template(), s, serial: ti.template()):
        """Copy the members' positions at row ``s`` and their charges into the gather's structure
        of arrays (``lane_x``/``lane_y``/``lane_z``, ``lane_q``: member order, padded to a multiple
        of ``LANES`` with charge 0 at the origin, whose terms are exactly zero)."""
        p = ti.static(self.view(d))
        lanes = ti.static(self.lane_arrays(p))
        first, end = self.span(d, "members")
        ti.loop_config(serialize=serial)
        for t in range(end - first):
            members, _ = self.span(d, "members")  # read in the loop: a body reads nothing set outside it
            at, _ = self.span(d, "lanes")
            j = self.member_id(p, self.one(d), members, t)
            xj = d.x[s, j]
            for k in ti.static(range(self._dim)):
                lanes[k][at + t] = xj[k]
            p.lane_q[at + t] = d.charge[j]
        if ti.static(not serial and self.tree_compiled):  # a serial world has at most tree.EXACT_MAX members
            self.build_tree(d, s, serial)  # theta > 0 only (each of its loops is empty at theta = 0)
            self.tree_walk(d, serial, False)

    @ti.func
    def prepare_potential(self, d: ti.template(), serial: ti.template()):
        """theta > 0: the tree of row 0 and the potential walk, for ``potential``."""
        if ti.static(not serial and self.tree_compiled):
            self.build_tree(d, 0, serial)
            self.tree_walk(d, serial, True)

    @property
    def prepare_in_own_kernel(self) -> bool:
        """With the tree compiled, ``prepare`` holds its build and walk (hundreds of loops): compiled
        once in the tick's prepare kernel instead of once per stage, where rk4 would inline it and
        compile it four times (the first ticks' times:
        docs/architecture.md#the-figures-behind-the-codes-choices)."""
        return self.tree_compiled

    def lane_arrays(self, p):
        """The per-coordinate position arrays of the view ``p`` (Python scope, under ``ti.static``)."""
        return tuple(getattr(p, name) for name in LANE_AXES[:self._dim])

    @ti.func
    def lane_position(self, lanes: ti.template(), t):
        """Member ``t``'s position from the per-coordinate arrays ``prepare`` filled."""
        xj = ti.Vector.zero(self._real, self._dim)
        for k in ti.static(range(self._dim)):
            xj[k] = lanes[k][t]
        return xj

    @ti.func
    def lane_sum(self, acc):
        """The force from the lane accumulators ``acc`` (dim x LANES), added in lane order."""
        f = ti.Vector.zero(self._real, self._dim)
        for k in ti.static(range(self._dim)):
            for l in ti.static(range(LANES)):
                f[k] += acc[k, l]
        return f

    @ti.func
    def lane_add(self, acc: ti.template(), k: ti.template(), l: ti.template(), c, xi, xj):
        """acc[k, l] += c (xi - xj)[k], the term of ``coulomb_force``. Coordinate 1 is written
        ``acc -= c (xj - xi)``: the same bits (IEEE negation is exact, xj - xi = -(xi - xj), and
        a - (-b) = a + b), another opcode. That only steers LLVM's SLP vectoriser, which would
        otherwise bundle each lane's x and y accumulators together (2-wide, a shuffle per term)
        instead of the 8 lanes of each coordinate (8-wide), several times slower
        (docs/architecture.md#the-figures-behind-the-codes-choices)."""
        if ti.static(k == 1):
            acc[k, l] -= c * (xj[k] - xi[k])
        else:
            acc[k, l] += c * (xi[k] - xj[k])

    @ti.func
    def prepared_force(self, d: ti.template(), i, xi, vi, s):
        """The all-pairs gather from the arrays ``prepare(s)`` filled: a run-time loop over groups
        of ``LANES`` members, unrolled over the lanes (``ti.static``), each lane its own accumulator.
        The lanes are independent chains over consecutive members, which the vectoriser packs
        into vector instructions with no reassociation (exact math keeps its bits). theta > 0:
        the force of the tree walk that ``prepare(s)`` ran."""
        p = ti.static(self.view(d))
        lanes = ti.static(self.lane_arrays(p))
        f = ti.Vector.zero(self._real, self._dim)
        if self.tree_on(d, i):
            f = self.tree_force(d, i)
        elif p.member[self.row(d, i)]:
            o = self.one(d)
            kq = p.k[o] * d.charge[i]
            eps = p.eps[o]
            at, end = self.span(d, "lanes")
            groups = (end - at) // LANES
            if ti.static(self._serial):
                # A serial world (fewer than 128 members) needs no vector code: lane by lane, the
                # same terms in the same order into one accumulator, added into f in lane order:
                # the unrolled gather's bits, compiled in a fraction of its time (each stage of a
                # tick inlines its own copy).
                for l in range(LANES):
                    a = ti.Vector.zero(self._real, self._dim)
                    for g in range(groups):
                        t = at + g * LANES + l
                        dx = xi - self.lane_position(lanes, t)
                        c = self.coulomb_coefficient(dx.dot(dx), kq * p.lane_q[t], eps)
                        a += c * dx  # lane_add's term, the same bits (see there)
                    f += a
            elif ti.static(self._fast_math):
                # init(fast_math=True) gives up portable bits, so the compiler may reassociate this
                # one chain into vector lanes of its own choosing, faster than the lanes below.
                members, members_end = self.span(d, "members")
                for t in range(at, at + members_end - members):
                    f += self.coulomb_force(xi - self.lane_position(lanes, t), kq * p.lane_q[t], eps)
            else:
                acc = ti.Matrix.zero(self._real, self._dim, LANES)
                # A do-while over the groups (there is always one: the arrays are LANES-padded). With a
                # for loop's zero-trip guard, LLVM's SLP vectoriser bundles each lane's x and y
                # accumulators together (2-wide, with a shuffle per term); with the guard gone it packs
                # the 8 lanes of each coordinate (8-wide), several times faster. The same bits.
                g = 0
                while True:
                    for l in ti.static(range(LANES)):
                        t = at + g * LANES + l
                        xj = self.lane_position(lanes, t)
                        # j == i needs no test: d = 0 there, and the law gives exactly zero at r = 0
                        dx = xi - xj
                        c = self.coulomb_coefficient(dx.dot(dx), kq * p.lane_q[t], eps)
                        for k in ti.static(range(self._dim)):
                            self.lane_add(acc, k, l, c, xi, xj)
                    g += 1
                    if g >= groups:
                        break
                f = self.lane_sum(acc)
        return f

    @ti.func
    def force(self, d: ti.template(), i, xi, vi, s):
        """The same sum as :meth:`prepared_force`, in the same lanes and order, read from the
        particle arrays directly (no ``prepare`` needed: the implicit solver's explicit forces). The
        padding's terms are exactly zero and an accumulator starting at +0.0 is never -0.0, so
        leaving them out changes no bit."""
        p = ti.static(self.view(d))
        f = ti.Vector.zero(self._real, self._dim)
        if p.member[self.row(d, i)]:
            o = self.one(d)
            kq = p.k[o] * d.charge[i]
            eps = p.eps[o]
            members, end = self.span(d, "members")
            m = end - members
            if ti.static(self._serial):  # lane by lane, as in prepared_force: the same bits
                for l in range(LANES):
                    a = ti.Vector.zero(self._real, self._dim)
                    for g in range((m + LANES - 1) // LANES):
                        t = g * LANES + l
                        if t < m:
                            j = self.member_id(p, o, members, t)
                            dx = xi - d.x[s, j]
                            a += self.coulomb_coefficient(dx.dot(dx), kq * d.charge[j], eps) * dx
                    f += a
            else:
                acc = ti.Matrix.zero(self._real, self._dim, LANES)
                for g in range((m + LANES - 1) // LANES):
                    for l in ti.static(range(LANES)):
                        t = g * LANES + l
                        if t < m:
                            j = self.member_id(p, o, members, t)
                            xj = d.x[s, j]
                            dx = xi - xj
                            c = self.coulomb_coefficient(dx.dot(dx), kq * d.charge[j], eps)
                            for k in ti.static(range(self._dim)):
                                self.lane_add(acc, k, l, c, xi, xj)
                f = self.lane_sum(acc)
        return f

    @ti.func
    def potential(self, d: ti.template(), i):
        """The exact pair sum; theta > 0: the tree's (``prepare_potential`` ran)."""
        p = ti.static(self.view(d))
        u = ti.cast(0.0, self._real)
        if self.tree_on(d, i):
            u = self.tree_potential(d, i)
        elif p.member[self.row(d, i)]:
            o = self.one(d)
            kq = p.k[o] * d.charge[i]
            first, end = self.span(d, "members")
            for t in range(first, end):
                j = p.members[t]
                if j != i:
                    u += 0.5 * self.coulomb_energy(d.x[0, i] - d.x[0, j], kq * d.charge[j], p.eps[o])
        return u


class FixedMagnetism(CoulombLaw):
    """Softened Coulomb force between each particle of ``ids`` and one fixed charge ``charge`` at
    ``position`` (both settable at run time; charge 0 switches it off). k >= 0, eps >= 0."""

    implicit_role = "explicit"
    snapshot_fields = (("ids", "ids"), ("position", "array"), ("charge", "scalar"), ("k", "scalar"),
                       ("eps", "scalar"))
    #: Per instance the fixed charge, its position and the law.
    POOLS = {"particles": CoulombLaw.MEMBERS,
             "instance": (Array("position", "vector"), Array("charge")) + CoulombLaw.LAW}

    position = Parameter(same_shape, doc="Position (dim,) of the fixed charge, m.", array="position")
    charge = Parameter(real(), doc="The fixed charge (C); 0 switches the force off.", array="charge")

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

    def lengths(self, slots):
        return {"particles": slots, "instance": 1}

    def _upload(self):
        self._upload_members()
        self._write_parameters()

    @ti.func
    def force(self, d: ti.template(), i, xi, vi, s):
        p = ti.static(self.view(d))
        f = ti.Vector.zero(self._real, xi.n)
        if p.member[self.row(d, i)]:
            o = self.one(d)
            kqq = p.k[o] * d.charge[i] * p.charge[o]
            f = self.coulomb_force(xi - p.position[o], kqq, p.eps[o])
        return f

    @ti.func
    def potential(self, d: ti.template(), i):
        p = ti.static(self.view(d))
        u = ti.cast(0.0, self._real)
        if p.member[self.row(d, i)]:
            o = self.one(d)
            kqq = p.k[o] * d.charge[i] * p.charge[o]
            u = self.coulomb_energy(d.x[0, i] - p.position[o], kqq, p.eps[o])
        return u
