"""The aggregation multigrid hierarchy of the implicit solve: built once per topology, on the host.

``implicit_euler`` solves ``A dv = b`` with ``A = M - h^2 K`` by conjugate gradients (``cg``). With
each particle's own block as preconditioner (block Jacobi) the iterations grow with the stiffness
``h^2 k / m`` and the size (340 at k/m = 1e8 for a 64x64 hanging sheet against 28 at 1e4), because a
stiff network's smooth motions are the slowest to converge. A multigrid V-cycle as the
preconditioner removes them on coarser grids, so the iterations barely depend on either (docs/theory.md#the-multigrid-preconditioner).

The hierarchy is **plain (unsmoothed) aggregation**: the particles are grouped into aggregates of
neighbours, each aggregate is one node of the next level, and the prolongation copies a coarse
node's value to every member (piecewise constant: exactly the rigid translations). The coarse
matrices are the Galerkin products ``A_{l+1} = P^T A_l P``, which for this prolongation are plain
block sums: entry ``(I, J)`` of level ``l + 1`` is the sum of the level-``l`` blocks ``(a, b)`` with
``a`` in ``I`` and ``b`` in ``J``. Everything here depends only on the topology (the particle count
and which particles the springs couple), never on positions, stiffness or masses, so a world builds
it once and every tick only refills the numbers (``amg_kernels``):

* level 0's pattern is the particles' coupling graph, each row its diagonal block first and then
  its neighbours in increasing order; ``slots`` maps each entry of a coupled generator's CSR
  (``Spring``'s per-particle spring list) to the block of its row it adds to;
* the aggregation is the usual greedy one over that graph, in index order (a node whose neighbours
  are all free starts an aggregate with them; a node left over joins its first aggregated
  neighbour; anything still left is its own aggregate), so it is a pure function of the topology;
* each coarse entry lists its fine entries in increasing order: the sums have a fixed order.

Levels are added until one has at most ``COARSE_NODES`` nodes; that level is solved exactly (a
dense Cholesky factorisation per tick, ``dim * COARSE_NODES`` unknowns at most).
"""
from __future__ import annotations

import numpy as np

#: The coarsest level has at most this many nodes (its dense Cholesky factor is refilled per tick).
COARSE_NODES = 48
#: At most this many levels (a 128x128 sheet needs 4: 16,384 -> 1,849 -> 225 -> 25 nodes).
MAX_LEVELS = 8
#: At most this many coupled generators (``Spring`` instances) per world use the V-cycle.
MAX_COUPLED = 4


class Hierarchy:
    """The topology of the multigrid levels, as flat int32 tables for the device.

    ``nodes[l]``: level ``l``'s node count (level 0: the world's particles). For each level, in
    ``ints`` at the offsets in ``meta`` (see ``META``): ``row_ptr`` (nodes + 1, into the level's
    blocks), ``cols``; for each level below the coarsest: ``agg`` (its node -> the next level's node),
    and for the next level ``child_ptr``/``child`` (each coarse node's members, increasing) and
    ``src_ptr``/``src`` (each coarse entry's fine entries, increasing).
    """

    #: Per-level fields of ``meta`` (``META_STRIDE`` ints each, after ``HEADER`` ints).
    META = ("nodes", "node_off", "blk_off", "row_ptr", "cols", "agg", "child_ptr", "child", "src_ptr", "src")
    HEADER = ("levels", "tables_at") + tuple(f"slots_{g}" for g in range(MAX_COUPLED))

    def __init__(self, count: int, couplings: list[tuple[np.ndarray, np.ndarray]]):
        """``couplings`` (at most ``MAX_COUPLED``): per coupled generator, its CSR over the particles (``offsets`` of length
        ``count + 1`` or more, ``other``: the particle at the far end of each entry)."""
        neighbours = [set() for _ in range(count)]
        for offsets, other in couplings:
            for i in range(count):
                for e in range(offsets[i], offsets[i + 1]):
                    j = int(other[e])
                    if j != i:
                        neighbours[i].add(j)
        rows = [[i] + sorted(neighbours[i]) for i in range(count)]
        self.slots = []
        for offsets, other in couplings:
            slot = np.zeros(len(other), np.int32)
            for i in range(count):
                where = {j: k for k, j in enumerate(rows[i])}
                for e in range(offsets[i], offsets[i + 1]):
                    slot[e] = where[int(other[e])]
            self.slots.append(slot)
        self.levels = [self._pattern(rows)]
        while self.levels[-1]["nodes"] > COARSE_NODES and len(self.levels) < MAX_LEVELS:
            fine = self.levels[-1]
            agg, count_c = aggregate(fine)
            if count_c == 0 or count_c == int((agg >= 0).sum()):
                break  # nothing coupled, or nothing merged: coarsening stops
            self.levels.append(self._coarsen(fine, agg, count_c))
        self._flatten()

    @staticmethod
    def _pattern(rows: list[list[int]]) -> dict:
        row_ptr = np.zeros(len(rows) + 1, np.int64)
        row_ptr[1:] = np.cumsum([len(r) for r in rows])
        cols = np.array([j for r in rows for j in r], np.int64)
        return {"nodes": len(rows), "row_ptr": row_ptr, "cols": cols}

    def _coarsen(self, fine: dict, agg: np.ndarray, count_c: int) -> dict:
        fine["agg"] = agg
        row_of = np.repeat(np.arange(fine["nodes"]), np.diff(fine["row_ptr"]))
        ci, cj = agg[row_of], agg[fine["cols"]]
        kept = (ci >= 0) & (cj >= 0)  # blocks of nodes no coarser level carries add to nothing
        entries = np.nonzero(kept)[0]
        ci, cj = ci[kept], cj[kept]
        rows = [[I] for I in range(count_c)]
        seen = [set([I]) for I in range(count_c)]
        for I, J in zip(ci, cj):
            if J not in seen[I]:
                seen[I].add(J)
                rows[I].append(J)
        rows = [[r[0]] + sorted(r[1:]) for r in rows]
        coarse = self._pattern(rows)
        where = {}
        for I in range(count_c):
            for k, J in enumerate(rows[I]):
                where[(I, J)] = coarse["row_ptr"][I] + k
        target = np.array([where[(I, J)] for I, J in zip(ci, cj)], np.int64)
        order = np.argsort(target, kind="stable")  # each target's fine entries in increasing order
        coarse["src"] = entries[order]
        coarse["src_ptr"] = np.concatenate([[0], np.cumsum(np.bincount(target, minlength=len(coarse["cols"])))])
        members = np.argsort(agg, kind="stable")
        coarse["child"] = members[agg[members] >= 0]
        coarse["child_ptr"] = np.concatenate([[0], np.cumsum(np.bincount(agg[agg >= 0], minlength=count_c))])
        return coarse

    def _flatten(self) -> None:
        """Concatenate every table into ``ints`` and record the offsets in ``meta``."""
        chunks, size = [], 0
        stride = len(self.META)
        meta = np.zeros(len(self.HEADER) + stride * len(self.levels), np.int64)
        node_off = blk_off = 0
        for l, lev in enumerate(self.levels):
            base = len(self.HEADER) + stride * l
            fields = {"nodes": lev["nodes"], "node_off": node_off, "blk_off": blk_off}
            for name in ("row_ptr", "cols", "agg", "child_ptr", "child", "src_ptr", "src"):
                table = lev.get(name)
                if table is None:
                    fields[name] = -1
                    continue
                fields[name] = size
                chunks.append(np.asarray(table, np.int64))
                size += len(table)
            for k, name in enumerate(self.META):
                meta[base + k] = fields[name]
            node_off += lev["nodes"]
            blk_off += len(lev["cols"])
        for slot in self.slots:
            chunks.append(slot)
        slot_offsets = np.cumsum([size] + [len(s) for s in self.slots])[:-1]
        meta[0], meta[1] = len(self.levels), len(meta)
        meta[2:2 + len(slot_offsets)] = slot_offsets
        self.meta = meta.astype(np.int32)
        self.ints = (np.concatenate(chunks) if chunks else np.zeros(1)).astype(np.int32)
        self.total_nodes, self.total_blocks = node_off, blk_off

    @property
    def usable(self) -> bool:
        """Whether the V-cycle applies: at least one coarser level, and a coarsest level small
        enough for its dense factor."""
        return len(self.levels) >= 2 and self.levels[-1]["nodes"] <= COARSE_NODES

    @property
    def sizes(self) -> list[int]:
        """Node count per level, finest first."""
        return [lev["nodes"] for lev in self.levels]


def aggregate(level: dict) -> tuple[np.ndarray, int]:
    """Greedy aggregation of a level's graph in index order: (node -> aggregate, aggregate count).

    A node without neighbours gets -1: its row is its own block, which the smoother already
    inverts, so no coarser level carries it."""
    n, row_ptr, cols = level["nodes"], level["row_ptr"], level["cols"]
    agg = -np.ones(n, np.int64)
    coupled = np.diff(row_ptr) > 1
    count = 0
    for i in np.nonzero(coupled)[0]:  # a node whose neighbours are all unaggregated starts an aggregate with them
        nb = cols[row_ptr[i] + 1:row_ptr[i + 1]]
        if agg[i] < 0 and (agg[nb] < 0).all():
            agg[i] = count
            agg[nb] = count
            count += 1
    for i in np.nonzero(coupled)[0]:  # a node left over joins its first aggregated neighbour
        if agg[i] < 0:
            nb = cols[row_ptr[i] + 1:row_ptr[i + 1]]
            done = nb[agg[nb] >= 0]
            if len(done):
                agg[i] = agg[done[0]]
    for i in np.nonzero(coupled)[0]:  # what is still left is its own aggregate
        if agg[i] < 0:
            agg[i] = count
            count += 1
    return agg, count
