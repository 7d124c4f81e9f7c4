"""The Barnes-Hut tree of :class:`~taichi_quantum.forces.magnetism.Magnetism` (``theta > 0`` and
more than ``EXACT_MAX`` members): the softened Coulomb field of M charges in O(M log M), rebuilt
from the positions at every force evaluation, deterministic (docs/theory.md#the-coulomb-tree).
Compiled for the CPU and CUDA; not on Taichi's SPIR-V backends (``tree_walk.SPIRV_ARCHS``,
Vulkan), where theta is kept and the exact sum runs.

:class:`CoulombTree` is a mixin of ``Magnetism``: it declares the tree's arrays and provides the
``ti.func``s that ``Magnetism.prepare`` (:meth:`~CoulombTree.build_tree`, then
:meth:`~CoulombTree.tree_walk`), ``prepare_potential`` (the same at row 0, for the energy),
``prepared_force`` and ``potential`` call (step 5, the walk, is :class:`~.tree_walk.TreeWalk`).
Every step is a parallel loop over members, blocks,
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

import numpy as np
import taichi as ti

from .. import _checks
from ..arena import Array
from ..runtime import RUNTIME
from .tree_walk import GROUP, SPIRV_ARCHS, TREE_MEMBER, Layout, TreeWalk, tuples

#: Bits of a radix-sort digit (three passes sort a 30-bit Morton code).
DIGIT_BITS = 10
DIGITS = 1 << DIGIT_BITS
#: Morton bits per axis (3 x 10 or 2 x 15 = 30 bits).
AXIS_BITS = {2: 15, 3: 10}
#: Members per block of the box reduction and the sort: large on the CPU (a few blocks per core),
#: small on a GPU (many threads).
TILE = {"cpu": 4096}
GPU_TILE = 256
#: Up to this many members the tree is never used (theta acts only above it) and none of its code is
#: compiled: the exact sum is nearly as fast there, and compiling the tree costs seconds (once per
#: structure: a tree world's tick is split, ``integrators/stages.py``), which the charges scene's
#: default 2,000 would pay before its first frame on a cold cache
#: (docs/architecture.md#the-figures-behind-the-codes-choices). Every serial world
#: (``stages.SERIAL_WORK`` = 128^2 pair entries) is below it.
EXACT_MAX = 2048
#: The charges scene's theta: RMS relative acceleration error <= 1e-3 at its density and law, on
#: uniform and clustered charges and on the scene's own states, with a margin
#: (docs/theory.md#the-coulomb-tree: the errors measured, 0.3's too).
SCENE_THETA = 0.25


class CoulombTree(TreeWalk):
    """The tree arrays and ``ti.func``s of a ``Magnetism`` (mixed into its class; see the module
    docstring). ``theta`` (the generator's ``Parameter``) lives in ``tree_param`` of the instance's
    ``"tree"`` row; the sizes of the world's tree (members, sort blocks, members per block, walk
    groups) in ``tree_size`` there.

    Every index the tree computes (a sorted position, a node, a block, a digit) is local to the
    instance, as in one world's own arrays, and each array is read at its run's first row plus that
    index: the key comparisons of the Karras tree (``_common``) use the local sorted positions.

    Portability: no loop body reads a variable set outside its loop (every size and run is read
    from ``tree_size`` and the header where it is used). Even so the walk does not compile on the
    SPIR-V backends (``tree_walk.SPIRV_ARCHS``), so there none of the tree's code is compiled
    (``tree_compiled``)."""

    #: The tree's pools, each instance's runs empty where it is not compiled (``tree_lengths``):
    #: "tree", one row: theta, the sizes, the walk groups first..last - 1 of the potential walk and
    #: the box (lo, then (scale, ...)); "tree_particles", one row per particle slot: the walk's force
    #: and potential; "sorted", one row per member: the sort's ping-pong buffers (codes and member
    #: indices), positions and charges in sorted order and the nodes (internal node n covers the
    #: sorted members first..last; m - 1 of them); "hist", digit-major (``hist[digit * blocks +
    #: block]``); "digits"; "box_part", each block's min and max; "node", ``Layout.stride`` reals
    #: per internal node.
    TREE_POOLS = {
        "tree": (Array("tree_param"), Array("tree_size", "int", trail=(4,)), Array("tree_range", "int", trail=(2,)),
                 Array("box", "vector", trail=(2,))),
        "tree_particles": (Array("tree_force", "vector"), Array("tree_pot")),
        "sorted": tuple(Array(name, "int") for name in ("key_a", "key_b", "val_a", "val_b")) + (
            Array("xs", "vector"), Array("qs")) + tuple(
            Array(name, "int") for name in ("node_first", "node_last", "node_left", "node_after")),
        "hist": (Array("hist", "int"),), "digits": (Array("digit_base", "int"),),
        "box_part": (Array("box_part", "vector"),), "node": (Array("node"),)}

    def tree_lengths(self, slots: int) -> dict:
        """The runs of the tree's pools (all empty where it is not compiled, ``tree_compiled``)."""
        if not self.tree_compiled:
            return {pool: 0 for pool in self.TREE_POOLS}
        m = len(self._ids)
        self._tree_sizes = self._sizes(m)
        blocks = self._tree_sizes[1]
        return {"tree": 1, "tree_particles": slots, "sorted": m, "hist": DIGITS * blocks, "digits": DIGITS,
                "box_part": 2 * blocks, "node": (m - 1) * Layout.of(self._dim).stride}

    @staticmethod
    def _sizes(m: int) -> tuple:
        """(members, sort blocks, members per block, walk groups) of a tree of m members."""
        tile = TILE.get(RUNTIME.arch, GPU_TILE)
        blocks = max(1, -(-m // tile))
        return m, blocks, max(1, -(-m // blocks)), -(-m // GROUP)

    @property
    def tree_compiled(self) -> bool:
        """Whether this structure's kernels hold the tree: only with more than ``EXACT_MAX`` members
        (``_tree``, a structure key: where theta cannot act, its runs are empty and none of its code
        is compiled), and not on the SPIR-V backends (``SPIRV_ARCHS``, Vulkan: the exact sum
        whatever theta)."""
        return self._tree and RUNTIME.arch not in SPIRV_ARCHS

    def _upload_tree(self) -> None:
        if self.tree_compiled:
            self._write("tree_size", [self._tree_sizes])
            self._write("tree_range", [[0, self._tree_sizes[3]]])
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
        if self._runs is None:
            raise RuntimeError("potential_share: the generator is not in a world yet")
        if self.tree_compiled:  # else the exact sum: nothing to share
            groups = self._tree_sizes[3]
            self._write("tree_range", [[part * groups // parts, (part + 1) * groups // parts]])

    def _write_theta(self) -> None:
        """theta into ``tree_param``, and the members' flag: ``member[i]`` is 2 where the gather
        takes the tree's force (theta > 0, more than EXACT_MAX members), 1 where it sums exactly."""
        on = self._theta > 0 and self.tree_compiled
        if self.tree_compiled:
            self._write("tree_param", [self._theta if on else 0.0])
        self._write("member", self._per_particle(np.full(self.size, TREE_MEMBER if on else 1)))

    @ti.func
    def _at(self, d: ti.template(), pool: ti.template()):
        """The first row of this instance's run of ``pool``."""
        first, _ = self.span(d, pool)
        return first

    @ti.func
    def _tree_row(self, d: ti.template(), i):
        """The row of particle row ``i`` in this instance's ``"tree_particles"`` run."""
        return i - d.first_row[d.w] + self._at(d, "tree_particles")

    @ti.func
    def _tree_members(self, d: ti.template(), p: ti.template()):
        """The members a tree loop runs over: all of them when theta > 0, none at theta = 0."""
        m = 0
        tr = self._at(d, "tree")
        if p.tree_param[tr] > 0:
            m = p.tree_size[tr, 0]
        return m

    @ti.func
    def _tree_blocks(self, d: ti.template(), p: ti.template()):
        """The sort blocks a tree loop runs over (none at theta = 0)."""
        blocks = 0
        if self._tree_members(d, p) > 0:
            blocks = p.tree_size[self._at(d, "tree"), 1]
        return blocks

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
    def _block(self, p: ti.template(), tr, b):
        """Block b's members: sorted or member positions ``start..end - 1`` (``tr``: the tree row)."""
        m, tile = p.tree_size[tr, 0], p.tree_size[tr, 2]
        return b * tile, ti.min(m, (b + 1) * tile)

    @ti.func
    def _bounds(self, d: ti.template(), p: ti.template(), s, serial: ti.template()):
        """box[0] = the members' lower corner, box[1][0] = the quantisation scale (cells per m)."""
        ti.loop_config(serialize=serial)
        for b in range(self._tree_blocks(d, p)):
            tr, members, part = self._at(d, "tree"), self._at(d, "members"), self._at(d, "box_part")
            start, end = self._block(p, tr, b)
            x0 = d.x[s, p.members[members + ti.min(start, p.tree_size[tr, 0] - 1)]]
            lo, hi = x0, x0
            for t in range(start, end):
                x = d.x[s, p.members[members + t]]
                lo, hi = ti.min(lo, x), ti.max(hi, x)
            p.box_part[part + 2 * b] = lo
            p.box_part[part + 2 * b + 1] = hi
        ti.loop_config(serialize=True)
        for _ in range(1 if self._tree_members(d, p) > 0 else 0):
            tr, part = self._at(d, "tree"), self._at(d, "box_part")
            lo, hi = p.box_part[part], p.box_part[part + 1]
            for b in range(1, p.tree_size[tr, 1]):
                lo, hi = ti.min(lo, p.box_part[part + 2 * b]), ti.max(hi, p.box_part[part + 2 * b + 1])
            side = (hi - lo).max()
            scale = ti.cast(0.0, self._real)
            if side > 0:
                scale = ti.static(float((1 << AXIS_BITS[self._dim]) - 1)) / side
            p.box[tr, 0] = lo
            p.box[tr, 1] = ti.Vector([scale] * self._dim)

    # -- 2. the radix sort ---------------------------------------------------------------------------
    @ti.func
    def _sort_pass(self, d: ti.template(), p: ti.template(), shift: ti.template(), key_in: ti.template(),
                   val_in: ti.template(), key_out: ti.template(), val_out: ti.template(), serial: ti.template()):
        """One stable counting pass on the digit ``(key >> shift) & (DIGITS - 1)`` (the keys and
        values: arrays of the "sorted" pool)."""
        ti.loop_config(serialize=serial)
        for b in range(self._tree_blocks(d, p)):  # each block: its own column
            tr, sort, hist = self._at(d, "tree"), self._at(d, "sorted"), self._at(d, "hist")
            blocks = p.tree_size[tr, 1]
            start, end = self._block(p, tr, b)
            for g in range(DIGITS):
                p.hist[hist + g * blocks + b] = 0
            for t in range(start, end):
                g = (key_in[sort + t] >> shift) & (DIGITS - 1)
                p.hist[hist + g * blocks + b] = p.hist[hist + g * blocks + b] + 1
        ti.loop_config(serialize=serial)
        for g in range(DIGITS if self._tree_members(d, p) > 0 else 0):
            tr, hist, digits = self._at(d, "tree"), self._at(d, "hist"), self._at(d, "digits")
            blocks = p.tree_size[tr, 1]
            total = 0
            for b in range(blocks):
                total += p.hist[hist + g * blocks + b]
            p.digit_base[digits + g] = total
        ti.loop_config(serialize=True)
        for _ in range(1 if self._tree_members(d, p) > 0 else 0):
            digits = self._at(d, "digits")
            run = 0
            for g in range(DIGITS):
                count = p.digit_base[digits + g]
                p.digit_base[digits + g] = run
                run += count
        ti.loop_config(serialize=serial)
        for g in range(DIGITS if self._tree_members(d, p) > 0 else 0):  # the digit's start in each block
            tr, hist, digits = self._at(d, "tree"), self._at(d, "hist"), self._at(d, "digits")
            blocks = p.tree_size[tr, 1]
            run = p.digit_base[digits + g]
            for b in range(blocks):
                count = p.hist[hist + g * blocks + b]
                p.hist[hist + g * blocks + b] = run
                run += count
        ti.loop_config(serialize=serial)
        for b in range(self._tree_blocks(d, p)):  # each block scatters in order
            tr, sort, hist = self._at(d, "tree"), self._at(d, "sorted"), self._at(d, "hist")
            blocks = p.tree_size[tr, 1]
            start, end = self._block(p, tr, b)
            for t in range(start, end):
                g = (key_in[sort + t] >> shift) & (DIGITS - 1)
                at = p.hist[hist + g * blocks + b]
                p.hist[hist + g * blocks + b] = at + 1
                key_out[sort + at] = key_in[sort + t]
                val_out[sort + at] = val_in[sort + t]

    # -- 3. the binary radix tree ------------------------------------------------------------------
    @ti.func
    def _common(self, p: ti.template(), sort, m, i, j):
        """Length of the common prefix of the keys (code, index) at sorted i and j; -1 off the ends
        (``sort``: the first row of the "sorted" run)."""
        r = -1
        if j >= 0 and j < m:
            a, b = p.key_b[sort + i], p.key_b[sort + j]
            if a != b:
                r = ti.math.clz(a ^ b)
            else:
                r = 32 + ti.math.clz(i ^ j)
        return r

    @ti.func
    def _internal_node(self, d: ti.template(), p: ti.template(), i):
        """Range, split and children of internal node i (Karras 2012, algorithm 4)."""
        sort = self._at(d, "sorted")
        m = p.tree_size[self._at(d, "tree"), 0]
        step = 1 if self._common(p, sort, m, i, i + 1) > self._common(p, sort, m, i, i - 1) else -1
        floor = self._common(p, sort, m, i, i - step)
        reach = 2
        while self._common(p, sort, m, i, i + reach * step) > floor:
            reach <<= 1
        length = 0
        t = reach >> 1
        while t >= 1:
            if self._common(p, sort, m, i, i + (length + t) * step) > floor:
                length += t
            t >>= 1
        j = i + length * step
        prefix = self._common(p, sort, m, i, j)
        split = 0
        t = length
        while True:
            t = (t + 1) >> 1
            if self._common(p, sort, m, i, i + (split + t) * step) > prefix:
                split += t
            if t <= 1:
                break
        gamma = i + split * step + ti.min(step, 0)
        first, last = ti.min(i, j), ti.max(i, j)
        leaves = m - 1  # node ids: internal 0..m-2, then leaf t is m-1+t
        p.node_first[sort + i] = first
        p.node_last[sort + i] = last
        p.node_left[sort + i] = gamma + leaves if first == gamma else gamma
        p.node_after[sort + gamma] = gamma + 1 + leaves if last == gamma + 1 else gamma + 1

    # -- 4. multipoles ------------------------------------------------------------------------------
    @ti.func
    def _node_moments(self, d: ti.template(), p: ti.template(), n):
        """Centre, Q, D, M2, M3 and b of internal node n from its members in sorted order: one pass
        for the box and the centre, one for the moments about the centre."""
        lay = ti.static(Layout.of(self._dim))
        sort = self._at(d, "sorted")
        a, b = p.node_first[sort + n], p.node_last[sort + n]
        origin = p.xs[sort + a]
        weight = ti.cast(0.0, self._real)
        w1 = ti.Vector.zero(self._real, self._dim)
        lo, hi = origin, origin
        for u in range(sort + a, sort + b + 1):
            x = p.xs[u]
            weight += ti.abs(p.qs[u])
            w1 += ti.abs(p.qs[u]) * (x - origin)
            lo, hi = ti.min(lo, x), ti.max(hi, x)
        centre = 0.5 * (lo + hi)
        if weight > 0:
            centre = origin + w1 / weight
        row = ti.Vector.zero(self._real, lay.stride)
        for u in range(sort + a, sort + b + 1):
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
        base = self._at(d, "node") + n * lay.stride
        for k in ti.static(range(lay.stride)):
            p.node[base + k] = row[k]

    @ti.func
    def build_tree(self, d: ti.template(), s, serial: ti.template()):
        """Steps 1-4 at stage row ``s`` (every loop empty when ``theta`` is 0)."""
        p = ti.static(self.view(d))
        self._bounds(d, p, s, serial)
        ti.loop_config(serialize=serial)
        for t in range(self._tree_members(d, p)):
            tr, sort, members = self._at(d, "tree"), self._at(d, "sorted"), self._at(d, "members")
            p.key_a[sort + t] = self._morton(d.x[s, p.members[members + t]], p.box[tr, 0], p.box[tr, 1][0])
            p.val_a[sort + t] = t
        self._sort_pass(d, p, 0, p.key_a, p.val_a, p.key_b, p.val_b, serial)
        self._sort_pass(d, p, DIGIT_BITS, p.key_b, p.val_b, p.key_a, p.val_a, serial)
        self._sort_pass(d, p, 2 * DIGIT_BITS, p.key_a, p.val_a, p.key_b, p.val_b, serial)
        ti.loop_config(serialize=serial)
        for t in range(self._tree_members(d, p)):
            tr, sort, members = self._at(d, "tree"), self._at(d, "sorted"), self._at(d, "members")
            j = p.members[members + p.val_b[sort + t]]
            p.xs[sort + t] = d.x[s, j]
            p.qs[sort + t] = d.charge[j]
            if t == p.tree_size[tr, 0] - 1:
                p.node_after[sort + t] = -1
        ti.loop_config(serialize=serial)
        for i in range(ti.max(self._tree_members(d, p) - 1, 0)):
            self._internal_node(d, p, i)
        ti.loop_config(serialize=serial)
        for n in range(ti.max(self._tree_members(d, p) - 1, 0)):
            self._node_moments(d, p, n)
