"""The Barnes-Hut tree of :class:`~taichi_quantum.forces.magnetism.Magnetism` (``theta > 0`` and
more than ``EXACT_MAX`` members): the softened Coulomb field of M charges in O(M log M), rebuilt
from the positions at every force evaluation, deterministic on every backend
(docs/theory.md#the-coulomb-tree).

:class:`CoulombTree` is a mixin of ``Magnetism``: it declares the tree's arrays and provides the
``ti.func``s that ``Magnetism.prepare`` (:meth:`~CoulombTree.build_tree`, then
:meth:`~CoulombTree.tree_walk`), ``prepare_potential`` (the same at row 0, for the energy),
``prepared_force`` and ``potential`` call. Every step is a parallel loop over members, blocks,
digits, nodes or groups, in the tick kernel itself (no host round trip; at theta = 0 each loop
runs zero times, and a world small enough to run serially compiles none of them):

1. **Morton codes.** The members' bounding box (a min/max per block of members, then one thread
   over the blocks), then each member's 30-bit Morton code in the cube of the box's largest side
   (10 bits per axis in 3-D, 15 in 2-D).
2. **Sort.** A least-significant-digit radix sort of (code, member index) in three passes of 10
   bits: per pass, each block of members counts its digits serially into its own column of the
   histogram, the digit totals are scanned, and each block scatters its members in order. Stable,
   so equal codes stay in member order: the sorted order is a pure function of the positions.
3. **Tree.** Karras' binary radix tree (HPG 2012) over the sorted keys, ties between equal codes
   broken by the sorted index: each of the M - 1 internal nodes finds its range and split by binary
   search, in parallel. Node ``n`` covers the sorted members ``node_first[n]..node_last[n]`` and
   has the left child ``node_left[n]``; ``node_after[t]`` is the node the depth-first walk visits
   after a subtree whose range ends at ``t`` (the right child of the node that splits at ``t``; -1
   after ``M - 1``), so the walk needs no stack.
4. **Multipoles.** Each internal node sums its members directly, in sorted order: its centre ``c``
   (the ``|q|``-weighted centroid; the box centre if every charge is 0), then about it the charge
   ``Q``, the dipole ``D = sum q y``, and the full second and third moments ``M2 = sum q y y`` and
   ``M3 = sum q y y y`` (``y`` = member - c; not traceless: the softened kernel is not harmonic),
   and the radius ``b``, the distance from ``c`` to the farthest corner of the node's box. Mixed
   signs need no special case: a neutral node keeps its dipole and higher moments.
5. **Walk.** Each group of ``GROUP`` consecutive sorted members walks the tree once: a node that
   holds no member of the group with ``b + theta b_group < theta |c_group - c|`` (then every member
   has ``b < theta r``) adds the softened kernel's Taylor series to third order at each member; a
   node of at most ``LEAF`` members otherwise is summed pair by pair; any other node is opened.
   Each member's sum runs in the walk's order, fixed by the tree.

No step uses atomics; every sum has one thread and a fixed order, so the forces are bitwise the
same on any thread count.
"""

import itertools
import math
from collections import namedtuple

import numpy as np
import taichi as ti

from .. import _checks
from ..runtime import RUNTIME

#: Bits of a radix-sort digit (three passes sort a 30-bit Morton code).
DIGIT_BITS = 10
DIGITS = 1 << DIGIT_BITS
#: Morton bits per axis (3 x 10 or 2 x 15 = 30 bits).
AXIS_BITS = {2: 15, 3: 10}
#: A node of at most this many members is summed directly (leaf bucket), never expanded.
LEAF = 8
#: Members per block of the box reduction and the sort: large on the CPU (a few blocks per core),
#: small on a GPU (many threads).
TILE = {"cpu": 4096}
GPU_TILE = 256
#: Consecutive sorted members that walk the tree together (one interaction list).
GROUP = 32
#: Up to this many members the tree is never used (theta acts only above it): the exact sum is then
#: as fast, and a world that small may run serially (``stages.SERIAL_WORK`` = 128^2 pair entries),
#: whose kernels are then compiled without the tree.
EXACT_MAX = 128
#: ``member[i]`` of a member whose force the tree gives (1: the exact sum's member).
TREE_MEMBER = 2
#: atan(y) / y on [0, 1] as a polynomial in y^2 (a degree-11 least-squares fit, NumPy's Chebyshev
#: ``chebfit`` on 400,001 points; written out so that the bits never depend on a LAPACK): relative
#: error 2.6e-10 on atan, far below the tree's own error. The tree's potential walk needs one atan
#: per accepted node and per near pair; the exact sum's 12-term series behind two half-angle steps
#: (``CoulombLaw.atan_positive``, 3 divisions and 2 square roots) made the energy 3-4x a force walk.
ATAN_POLY = (0.9999999999537443, -0.3333333190026003, 0.1999992623587268, -0.14284217562905124,
             0.11095256844419452, -0.08990197633996241, 0.07276261352019694, -0.05487847989645074,
             0.03496274065703209, -0.016697627023095827, 0.005107904429556133, -0.0007333482817847987)
#: The charges scene's theta: RMS relative acceleration error <= 1e-3 at its density and law, on
#: uniform and clustered charges and on the scene's own states (docs/theory.md#the-coulomb-tree;
#: 0.3 reached 1.05e-3 on the scene's state after 2 s).
SCENE_THETA = 0.25


def tuples(dim: int, order: int) -> list:
    """The independent components of a symmetric tensor of ``order`` in ``dim`` dimensions, as
    sorted axis tuples: (0, 0), (0, 1), (1, 1) for a 2-D second moment."""
    return list(itertools.combinations_with_replacement(range(dim), order))


class Layout(namedtuple("Layout", "dim charge dipole second third radius stride")):
    """Where a node's numbers lie in its row of ``node``: the centre (dim), Q, D (dim), the second
    moment M2 and the third moment M3 (their independent components, :func:`tuples`), the radius b.
    2-D: 13 reals, 3-D: 24. A tuple, so that ``ti.static`` takes it."""

    @classmethod
    def of(cls, dim: int) -> "Layout":
        second = 2 * dim + 1
        third = second + len(tuples(dim, 2))
        radius = third + len(tuples(dim, 3))
        return cls(dim, dim, dim + 1, second, third, radius, radius + 1)

    def at(self, *axes) -> int:
        """The offset of the moment component of these axes (any order: the tensors are symmetric)."""
        start = {2: self.second, 3: self.third}[len(axes)]
        return start + tuples(self.dim, len(axes)).index(tuple(sorted(axes)))


class CoulombTree:
    """The tree arrays and ``ti.func``s of a ``Magnetism`` (mixed into its class; see the module
    docstring). ``theta`` (the generator's ``Parameter``) lives in ``tree_param[0]``; the sizes of
    the world's tree (members, sort blocks, members per block, walk groups) in ``tree_size``.

    Portability (the Vulkan subset): no loop body reads a variable set outside its loop (every
    size is read from ``tree_size`` where it is used), nothing divides an array's shape, and the
    loops that gather every generator's force read one array of the tree (``tree_force``; whether
    to is ``member[i]``): Taichi 1.7.4 on lavapipe runs a loop of more than 32 arrays wrongly."""

    def _declare_tree(self, capacity: int, dim: int) -> None:
        m = len(self._ids)
        self._tree_sizes = self._sizes(m)
        blocks = self._tree_sizes[1]
        self._array("tree_param", 1)  # theta
        self._array("tree_size", len(self._tree_sizes), "int")
        self._array("tree_range", 2, "int")  # the walk groups first..last - 1 of the potential walk
        self._array("tree_force", capacity, "vector")  # the walk's force, by particle id
        self._array("tree_pot", capacity)  # the potential walk's potential, by particle id
        for name in ("key_a", "key_b", "val_a", "val_b"):
            self._array(name, m, "int")  # the sort's ping-pong buffers: codes and member indices
        self._array("hist", DIGITS * blocks, "int")  # digit-major: hist[digit * blocks + block]
        self._array("digit_base", DIGITS, "int")
        self._array("box_part", 2 * blocks, "vector")  # each block's min and max
        self._array("box", 2, "vector")  # lo, then (scale, ...) in box[1][0]
        self._array("xs", m, "vector")  # positions and charges in sorted order
        self._array("qs", m)
        self._array("node_first", m - 1, "int")  # internal node n covers sorted members first..last
        self._array("node_last", m - 1, "int")
        self._array("node_left", m - 1, "int")
        self._array("node_after", m, "int")
        self._array("node", (m - 1) * Layout.of(dim).stride)

    @staticmethod
    def _sizes(m: int) -> tuple:
        """(members, sort blocks, members per block, walk groups) of a tree of m members."""
        tile = TILE.get(RUNTIME.arch, GPU_TILE)
        blocks = max(1, -(-m // tile))
        return m, blocks, max(1, -(-m // blocks)), -(-m // GROUP)

    def _upload_tree(self) -> None:
        self._write("tree_size", self._tree_sizes)
        self._write("tree_range", [0, self._tree_sizes[3]])
        self._write_theta()

    def potential_share(self, part: int, parts: int) -> None:
        """Let the tree's potential walk (``theta > 0``) of the following ``World.energy()`` calls
        cover only share ``part`` (0 <= part < parts) of ``parts`` equal shares of its walk groups;
        the other members keep the potential of their last walk. Each call rebuilds the same tree
        from the same positions, so after every share on one state (in any order) ``energy()`` is
        that state's tree energy, the same bits as in one call: a caller can spread an energy over
        several calls (the charges scene's HUD, one share a frame). ``potential_share(0, 1)``, the
        default, walks every group. Checked before anything is written."""
        part, parts = _checks.count(part, "part", 0), _checks.count(parts, "parts", 1)
        if part >= parts:
            raise ValueError(f"part must be < parts = {parts}, got {part}")
        if not self._arrays:
            raise RuntimeError("potential_share: the generator is not in a world yet")
        groups = self._tree_sizes[3]
        self._write("tree_range", [part * groups // parts, (part + 1) * groups // parts])

    def _write_theta(self) -> None:
        """theta into ``tree_param``, and the members' flag: ``member[i]`` is 2 where the gather
        takes the tree's force (theta > 0, more than EXACT_MAX members), 1 where it sums exactly."""
        on = self._theta > 0 and len(self._ids) > EXACT_MAX
        self._write("tree_param", [self._theta if on else 0.0])
        self._write("member", self._per_particle(np.full(self.size, TREE_MEMBER if on else 1)))

    @ti.func
    def _tree_members(self, p: ti.template()):
        """The members a tree loop runs over: all of them when theta > 0, none at theta = 0."""
        m = 0
        if p.tree_param[0] > 0:
            m = p.tree_size[0]
        return m

    # -- 1. Morton codes ---------------------------------------------------------------------------
    @ti.func
    def _spread(self, v):
        """The bits of ``v`` moved to every ``dim``-th position (Morton interleaving)."""
        if ti.static(self._dim == 3):
            v = (v | (v << 16)) & 0x030000FF
            v = (v | (v << 8)) & 0x0300F00F
            v = (v | (v << 4)) & 0x030C30C3
            v = (v | (v << 2)) & 0x09249249
        else:
            v = (v | (v << 8)) & 0x00FF00FF
            v = (v | (v << 4)) & 0x0F0F0F0F
            v = (v | (v << 2)) & 0x33333333
            v = (v | (v << 1)) & 0x55555555
        return v

    @ti.func
    def _morton(self, x, lo, scale):
        top = ti.static(float((1 << AXIS_BITS[self._dim]) - 1))
        code = 0
        for k in ti.static(range(self._dim)):
            # clamped as a float, then as an integer (a NaN position casts to anything)
            q = ti.cast(ti.min(ti.max((x[k] - lo[k]) * scale, 0.0), top), ti.i32)
            q = ti.min(ti.max(q, 0), ti.static(int(top)))
            code |= self._spread(q) << (self._dim - 1 - k)
        return code

    @ti.func
    def _block(self, p: ti.template(), b):
        """Block b's members: sorted or member positions ``start..end - 1``."""
        m, tile = p.tree_size[0], p.tree_size[2]
        return b * tile, ti.min(m, (b + 1) * tile)

    @ti.func
    def _bounds(self, d: ti.template(), p: ti.template(), s, serial: ti.template()):
        """box[0] = the members' lower corner, box[1][0] = the quantisation scale (cells per m)."""
        ti.loop_config(serialize=serial)
        for b in range(p.tree_size[1] if self._tree_members(p) > 0 else 0):
            start, end = self._block(p, b)
            x0 = d.x[s, p.members[ti.min(start, p.tree_size[0] - 1)]]
            lo, hi = x0, x0
            for t in range(start, end):
                x = d.x[s, p.members[t]]
                lo, hi = ti.min(lo, x), ti.max(hi, x)
            p.box_part[2 * b] = lo
            p.box_part[2 * b + 1] = hi
        ti.loop_config(serialize=True)
        for _ in range(1 if self._tree_members(p) > 0 else 0):
            lo, hi = p.box_part[0], p.box_part[1]
            for b in range(1, p.tree_size[1]):
                lo, hi = ti.min(lo, p.box_part[2 * b]), ti.max(hi, p.box_part[2 * b + 1])
            side = (hi - lo).max()
            scale = ti.cast(0.0, self._real)
            if side > 0:
                scale = ti.static(float((1 << AXIS_BITS[self._dim]) - 1)) / side
            p.box[0] = lo
            p.box[1] = ti.Vector([scale] * self._dim)

    # -- 2. the radix sort ---------------------------------------------------------------------------
    @ti.func
    def _sort_pass(self, p: ti.template(), shift: ti.template(), key_in: ti.template(), val_in: ti.template(),
                   key_out: ti.template(), val_out: ti.template(), serial: ti.template()):
        """One stable counting pass on the digit ``(key >> shift) & (DIGITS - 1)``."""
        ti.loop_config(serialize=serial)
        for b in range(p.tree_size[1] if self._tree_members(p) > 0 else 0):  # each block: its own column
            blocks = p.tree_size[1]
            start, end = self._block(p, b)
            for g in range(DIGITS):
                p.hist[g * blocks + b] = 0
            for t in range(start, end):
                g = (key_in[t] >> shift) & (DIGITS - 1)
                p.hist[g * blocks + b] = p.hist[g * blocks + b] + 1
        ti.loop_config(serialize=serial)
        for g in range(DIGITS if self._tree_members(p) > 0 else 0):
            blocks = p.tree_size[1]
            total = 0
            for b in range(blocks):
                total += p.hist[g * blocks + b]
            p.digit_base[g] = total
        ti.loop_config(serialize=True)
        for _ in range(1 if self._tree_members(p) > 0 else 0):
            run = 0
            for g in range(DIGITS):
                count = p.digit_base[g]
                p.digit_base[g] = run
                run += count
        ti.loop_config(serialize=serial)
        for g in range(DIGITS if self._tree_members(p) > 0 else 0):  # the digit's start in each block
            blocks = p.tree_size[1]
            run = p.digit_base[g]
            for b in range(blocks):
                count = p.hist[g * blocks + b]
                p.hist[g * blocks + b] = run
                run += count
        ti.loop_config(serialize=serial)
        for b in range(p.tree_size[1] if self._tree_members(p) > 0 else 0):  # each block scatters in order
            blocks = p.tree_size[1]
            start, end = self._block(p, b)
            for t in range(start, end):
                g = (key_in[t] >> shift) & (DIGITS - 1)
                at = p.hist[g * blocks + b]
                p.hist[g * blocks + b] = at + 1
                key_out[at] = key_in[t]
                val_out[at] = val_in[t]

    # -- 3. the binary radix tree ------------------------------------------------------------------
    @ti.func
    def _common(self, p: ti.template(), m, i, j):
        """Length of the common prefix of the keys (code, index) at sorted i and j; -1 off the ends."""
        r = -1
        if j >= 0 and j < m:
            a, b = p.key_b[i], p.key_b[j]
            if a != b:
                r = ti.math.clz(a ^ b)
            else:
                r = 32 + ti.math.clz(i ^ j)
        return r

    @ti.func
    def _internal_node(self, p: ti.template(), i):
        """Range, split and children of internal node i (Karras 2012, algorithm 4)."""
        m = p.tree_size[0]
        step = 1 if self._common(p, m, i, i + 1) > self._common(p, m, i, i - 1) else -1
        floor = self._common(p, m, i, i - step)
        reach = 2
        while self._common(p, m, i, i + reach * step) > floor:
            reach <<= 1
        length = 0
        t = reach >> 1
        while t >= 1:
            if self._common(p, m, i, i + (length + t) * step) > floor:
                length += t
            t >>= 1
        j = i + length * step
        prefix = self._common(p, m, i, j)
        split = 0
        t = length
        while True:
            t = (t + 1) >> 1
            if self._common(p, m, i, i + (split + t) * step) > prefix:
                split += t
            if t <= 1:
                break
        gamma = i + split * step + ti.min(step, 0)
        first, last = ti.min(i, j), ti.max(i, j)
        leaves = m - 1  # node ids: internal 0..m-2, then leaf t is m-1+t
        p.node_first[i] = first
        p.node_last[i] = last
        p.node_left[i] = gamma + leaves if first == gamma else gamma
        p.node_after[gamma] = gamma + 1 + leaves if last == gamma + 1 else gamma + 1

    # -- 4. multipoles ------------------------------------------------------------------------------
    @ti.func
    def _node_moments(self, p: ti.template(), n):
        """Centre, Q, D, M2, M3 and b of internal node n from its members in sorted order: one pass
        for the box and the centre, one for the moments about the centre."""
        lay = ti.static(Layout.of(self._dim))
        a, b = p.node_first[n], p.node_last[n]
        origin = p.xs[a]
        weight = ti.cast(0.0, self._real)
        w1 = ti.Vector.zero(self._real, self._dim)
        lo, hi = origin, origin
        for u in range(a, b + 1):
            x = p.xs[u]
            weight += ti.abs(p.qs[u])
            w1 += ti.abs(p.qs[u]) * (x - origin)
            lo, hi = ti.min(lo, x), ti.max(hi, x)
        centre = 0.5 * (lo + hi)
        if weight > 0:
            centre = origin + w1 / weight
        row = ti.Vector.zero(self._real, lay.stride)
        for u in range(a, b + 1):
            q = p.qs[u]
            y = p.xs[u] - centre
            row[lay.charge] += q
            for k in ti.static(range(self._dim)):
                row[lay.dipole + k] += q * y[k]
            for order in ti.static((2, 3)):
                for axes in ti.static(tuples(self._dim, order)):
                    term = q
                    for k in ti.static(axes):
                        term *= y[k]
                    row[ti.static(lay.at(*axes))] += term
        far = ti.max(centre - lo, hi - centre)
        for k in ti.static(range(self._dim)):
            row[k] = centre[k]
        row[lay.radius] = far.norm()
        base = n * lay.stride
        for k in ti.static(range(lay.stride)):
            p.node[base + k] = row[k]

    @ti.func
    def build_tree(self, d: ti.template(), s, serial: ti.template()):
        """Steps 1-4 at stage row ``s`` (every loop empty when ``theta`` is 0)."""
        p = ti.static(self.view(d))
        self._bounds(d, p, s, serial)
        ti.loop_config(serialize=serial)
        for t in range(self._tree_members(p)):
            p.key_a[t] = self._morton(d.x[s, p.members[t]], p.box[0], p.box[1][0])
            p.val_a[t] = t
        self._sort_pass(p, 0, p.key_a, p.val_a, p.key_b, p.val_b, serial)
        self._sort_pass(p, DIGIT_BITS, p.key_b, p.val_b, p.key_a, p.val_a, serial)
        self._sort_pass(p, 2 * DIGIT_BITS, p.key_a, p.val_a, p.key_b, p.val_b, serial)
        ti.loop_config(serialize=serial)
        for t in range(self._tree_members(p)):
            j = p.members[p.val_b[t]]
            p.xs[t] = d.x[s, j]
            p.qs[t] = d.charge[j]
            if t == p.tree_size[0] - 1:
                p.node_after[t] = -1
        ti.loop_config(serialize=serial)
        for i in range(ti.max(self._tree_members(p) - 1, 0)):
            self._internal_node(p, i)
        ti.loop_config(serialize=serial)
        for n in range(ti.max(self._tree_members(p) - 1, 0)):
            self._node_moments(p, n)

    # -- 5. the walk ----------------------------------------------------------------------------------
    @ti.func
    def _kernel_terms(self, r2, eps):
        """g and its derivatives g', g'', g''' in u = r^2, for g(u) = 1 / (sqrt(u) (u + eps)), the
        softened field's radial factor (the field of a unit charge at offset R is R g). With
        l = g'/g = -(1/(2u) + 1/(u + eps)): g'' = g (l^2 + l'), g''' = g (l^3 + 3 l l' + l'')."""
        inv_u = 1.0 / r2
        inv_ue = 1.0 / (r2 + eps)
        g = inv_ue / ti.sqrt(r2)
        l0 = -(0.5 * inv_u + inv_ue)
        l1 = 0.5 * inv_u * inv_u + inv_ue * inv_ue
        l2 = -(inv_u * inv_u * inv_u + 2.0 * inv_ue * inv_ue * inv_ue)
        return g, g * l0, g * (l0 * l0 + l1), g * (l0 * l0 * l0 + 3.0 * l0 * l1 + l2)

    @ti.func
    def _contractions(self, row, r):
        """The node's moments (its ``row``) contracted with the offset r: D.r, M2 r, tr M2, r.M2 r,
        the vector tr M3 (M3_abb), the vector M3:rr (M3_abc r_b r_c) and r.M3:rr."""
        lay = ti.static(Layout.of(self._dim))
        dim = ti.static(self._dim)
        dr = ti.cast(0.0, self._real)
        tr2 = ti.cast(0.0, self._real)
        m2r = ti.Vector.zero(self._real, dim)
        tr3 = ti.Vector.zero(self._real, dim)
        m3rr = ti.Vector.zero(self._real, dim)
        for a in ti.static(range(dim)):
            dr += row[lay.dipole + a] * r[a]
            tr2 += row[ti.static(lay.at(a, a))]
            for b in ti.static(range(dim)):
                m2r[a] += row[ti.static(lay.at(a, b))] * r[b]
                tr3[a] += row[ti.static(lay.at(a, b, b))]
                for c in ti.static(range(dim)):
                    m3rr[a] += row[ti.static(lay.at(a, b, c))] * (r[b] * r[c])
        return dr, m2r, tr2, r.dot(m2r), tr3, m3rr, r.dot(m3rr)

    @ti.func
    def _expansion_field(self, row, r, eps):
        """The field at offset r from a node's centre (``row``: its numbers), the softened kernel's
        Taylor series to third order in the members' offsets (docs/theory.md):
        E = r (Q g - 2 g' D.r + g' tr M2 + 2 g'' r.M2 r - 2 g'' r.tr M3 - 4/3 g''' r.M3:rr)
        - g D + 2 g' M2 r - g' tr M3 - 2 g'' M3:rr."""
        lay = ti.static(Layout.of(self._dim))
        g, g1, g2, g3 = self._kernel_terms(r.dot(r), eps)
        dr, m2r, tr2, rm2r, tr3, m3rr, rm3rr = self._contractions(row, r)
        dip = ti.Vector([row[lay.dipole + k] for k in ti.static(range(self._dim))])
        radial = (row[lay.charge] * g - 2.0 * g1 * dr + g1 * tr2 + 2.0 * g2 * rm2r - 2.0 * g2 * tr3.dot(r)
                  - (4.0 / 3.0) * g3 * rm3rr)
        return radial * r - g * dip + 2.0 * g1 * m2r - g1 * tr3 - 2.0 * g2 * m3rr

    @ti.func
    def _kernel_potential(self, r, eps):
        """phi(r) = atan(sqrt(eps) / r) / sqrt(eps) (1 / r for eps = 0; 0 at r = eps = 0), r >= 0: the
        softened potential of a unit charge (``coulomb_energy`` without the charges), its atan from
        ``ATAN_POLY`` on the smaller of sqrt(eps) / r and r / sqrt(eps): one division."""
        u = ti.cast(0.0, self._real)
        if eps > 0:
            root = ti.sqrt(eps)
            y = ti.min(root, r) / ti.max(root, r)
            t = y * y
            poly = ti.cast(0.0, self._real)
            for k in ti.static(range(len(ATAN_POLY) - 1, -1, -1)):
                poly = poly * t + ti.static(ATAN_POLY[k])
            angle = y * poly
            if root > r:  # atan(root / r) = pi / 2 - atan(r / root)
                angle = ti.static(0.5 * math.pi) - angle
            u = angle / root
        elif r > 0:
            u = 1.0 / r
        return u

    @ti.func
    def _expansion_potential(self, row, r, eps):
        """The potential at offset r from a node's centre, to the same order:
        Q phi + g D.r - g tr M2 / 2 - g' r.M2 r + g' r.tr M3 + 2/3 g'' r.M3:rr."""
        lay = ti.static(Layout.of(self._dim))
        r2 = r.dot(r)
        g, g1, g2, _ = self._kernel_terms(r2, eps)
        dr, m2r, tr2, rm2r, tr3, m3rr, rm3rr = self._contractions(row, r)
        return (row[lay.charge] * self._kernel_potential(ti.sqrt(r2), eps) + g * dr - 0.5 * g * tr2
                - g1 * rm2r + g1 * tr3.dot(r) + (2.0 / 3.0) * g2 * rm3rr)

    @ti.func
    def _group_walk(self, p: ti.template(), g, potential: ti.template()):
        """The field (``potential``: the potential) at the sorted members of group g into ``acc``
        (``pot``): one walk for the whole group; each accepted node and each near leaf is applied
        to every member in turn (an inner loop over the members, in order), the members' positions
        and sums held in local arrays."""
        lay = ti.static(Layout.of(self._dim))
        m = p.tree_size[0]
        leaves = m - 1
        eps, theta = p.eps[0], p.tree_param[0]
        g0 = g * GROUP
        cnt = ti.min(m, g0 + GROUP) - g0
        gx = [ti.Vector.zero(self._real, GROUP) for _ in ti.static(range(self._dim))]
        gf = [ti.Vector.zero(self._real, GROUP) for _ in ti.static(range(1 if potential else self._dim))]
        lo, hi = p.xs[g0], p.xs[g0]
        for u in range(cnt):
            xu = p.xs[g0 + u]
            lo, hi = ti.min(lo, xu), ti.max(hi, xu)
            for k in ti.static(range(self._dim)):
                gx[k][u] = xu[k]
        centre = 0.5 * (lo + hi)
        reach = theta * (0.5 * (hi - lo)).norm()  # theta times the group's radius
        n = 0
        while n >= 0:
            a, b = n - leaves, n - leaves
            if n < leaves:
                a, b = p.node_first[n], p.node_last[n]
            nxt = p.node_after[b]
            accept = False
            row = ti.Vector.zero(self._real, lay.stride)
            c = centre
            if n < leaves:
                base = n * lay.stride
                for k in ti.static(range(lay.stride)):
                    row[k] = p.node[base + k]
                c = ti.Vector([row[k] for k in ti.static(range(self._dim))])
                gap = row[lay.radius] + reach
                # b + theta b_group < theta |centre - c|: every member x has b < theta |x - c|
                accept = (b < g0 or a >= g0 + cnt) and gap * gap < theta * theta * (centre - c).norm_sqr()
            if accept:
                for u in range(cnt):
                    r = ti.Vector([gx[k][u] for k in ti.static(range(self._dim))]) - c
                    if ti.static(potential):
                        gf[0][u] += self._expansion_potential(row, r, eps)
                    else:
                        f = self._expansion_field(row, r, eps)
                        for k in ti.static(range(self._dim)):
                            gf[k][u] += f[k]
            elif b - a < LEAF:
                for v in range(a, b + 1):
                    xv, qv = p.xs[v], p.qs[v]
                    for u in range(cnt):
                        dx = ti.Vector([gx[k][u] for k in ti.static(range(self._dim))]) - xv
                        if ti.static(potential):
                            if g0 + u != v:
                                gf[0][u] += qv * self._kernel_potential(dx.norm(), eps)
                        else:
                            f = self.coulomb_force(dx, qv, eps)
                            for k in ti.static(range(self._dim)):
                                gf[k][u] += f[k]
            else:
                nxt = p.node_left[n]
            n = nxt
        for u in range(cnt):
            j = p.members[p.val_b[g0 + u]]
            if ti.static(potential):
                p.tree_pot[j] = gf[0][u]
            else:
                p.tree_force[j] = (p.k[0] * p.qs[g0 + u]) * ti.Vector([gf[k][u] for k in ti.static(range(self._dim))])

    @ti.func
    def tree_walk(self, d: ti.template(), serial: ti.template(), potential: ti.template()):
        """Step 5 for every group of ``GROUP`` consecutive sorted members (after ``build_tree``):
        ``tree_force`` (``potential``: ``tree_pot``) of every member."""
        p = ti.static(self.view(d))
        if ti.static(potential):  # the share of the groups that ``potential_share`` set
            ti.loop_config(serialize=serial)
            for g in range(p.tree_range[0] if self._tree_members(p) > 0 else 0,
                           p.tree_range[1] if self._tree_members(p) > 0 else 0):
                self._group_walk(p, g, True)
        else:
            ti.loop_config(serialize=serial)
            for g in range(p.tree_size[3] if self._tree_members(p) > 0 else 0):
                self._group_walk(p, g, False)

    @ti.func
    def tree_force(self, d: ti.template(), i):
        """The force on member i from the last force walk."""
        p = ti.static(self.view(d))
        return p.tree_force[i]

    @ti.func
    def tree_potential(self, d: ti.template(), i):
        """Member i's share k q_i phi_i / 2 of the pair energy from the last potential walk."""
        p = ti.static(self.view(d))
        return 0.5 * p.k[0] * d.charge[i] * p.tree_pot[i]

    @ti.func
    def tree_on(self, d: ti.template(), i):
        """Member i's force and energy come from the tree (``member[i]`` is TREE_MEMBER): a test on
        an array the gather reads anyway."""
        p = ti.static(self.view(d))
        return p.member[i] == TREE_MEMBER
