"""The aggregation multigrid hierarchy of the implicit solve: built once per topology, on the host.

``implicit_euler`` solves ``A dv = b`` with ``A = M - h^2 K`` by conjugate gradients (``cg``). With
each particle's own block as preconditioner (block Jacobi) the iterations grow with the stiffness
``h^2 k / m`` and the size (340 at k/m = 1e8 for a 64x64 hanging sheet against 28 at 1e4), because a
stiff network's smooth motions are the slowest to converge. A multigrid V-cycle as the
preconditioner removes them on coarser grids, so the iterations barely depend on either (docs/theory.md#the-multigrid-preconditioner).

The hierarchy is **smoothed aggregation** (Vanek, Mandel and Brezina, 1996): the particles are
grouped into aggregates of neighbours, each aggregate is one node of the next level, and the
tentative prolongation ``T`` copies a coarse node's value to every member (piecewise constant:
exactly the rigid translations, the motions a stiff network resists least). One damped Jacobi step
smooths it, ``P = (I - w D^-1 A) T`` with ``w = 2/3`` (``D^-1 A`` of a spring network has its
spectral radius below 2, so this is the usual ``4 / (3 rho)``), and the coarse matrices are the
Galerkin products ``A_{l+1} = P^T A_l P``. The patterns of ``P``, ``A P`` and ``P^T A P`` depend
only on the topology (the particle count and which particles the springs couple), never on
positions, stiffness or masses, so a world builds them once and every tick only refills the
numbers (``amg_kernels``):

* level 0's pattern is the particles' coupling graph, each row its diagonal block first and then
  its neighbours in increasing order; ``slots`` maps each entry of a coupled generator's CSR
  (``Spring``'s per-particle spring list) to the block of its row it adds to;
* the aggregation is the usual greedy one over that graph, in index order (a node whose neighbours
  are all free starts an aggregate with them; a node left over joins its first aggregated
  neighbour; anything still left is its own aggregate), so it is a pure function of the topology;
* each block of ``P``, ``A P`` and each coarse level lists what it sums, in increasing order: the
  sums have a fixed order.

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

    ``sizes``: each level's node count (level 0: the world's particles). Per level, at the offsets
    ``meta`` records (``META``; the tables follow ``meta`` in one int array, from ``tables_at``):
    the matrix pattern ``row_ptr``/``cols`` (each row's diagonal block first); for each level with a
    coarser one, the prolongation's pattern ``p_ptr``/``p_col``/``p_row``, what each of its blocks
    sums (``p_a_ptr``/``p_a``: the level's matrix entries of its row towards its aggregate;
    ``p_diag``: whether the row's node is in it), the pairs of each block of ``A P``
    (``ap_ptr``/``ap_a``/``ap_p``), the transpose's lists ``pt_ptr``/``pt_q``; and for each coarse
    level the pairs of each of its blocks (``src_ptr``/``src_p``/``src_ap``, into ``P`` and ``A P``
    of the level above). Every list is in increasing order: each sum has a fixed order.
    """

    META = ("nodes", "node_off", "blk_off", "row_ptr", "cols", "n_p", "n_ap", "p_blk", "ap_blk", "p_ptr",
            "p_col", "p_row", "p_a_ptr", "p_a", "p_diag", "ap_ptr", "ap_a", "ap_p", "pt_ptr", "pt_q",
            "src_ptr", "src_p", "src_ap")
    HEADER = ("levels", "tables_at") + tuple(f"slots_{g}" for g in range(MAX_COUPLED))
    TABLES = ("row_ptr", "cols", "p_ptr", "p_col", "p_row", "p_a_ptr", "p_a", "p_diag", "ap_ptr", "ap_a",
              "ap_p", "pt_ptr", "pt_q", "src_ptr", "src_p", "src_ap")

    def __init__(self, count: int, couplings: list[tuple[np.ndarray, np.ndarray]]):
        """``couplings`` (at most ``MAX_COUPLED``): per coupled generator, its CSR over the particles
        (``offsets`` of length ``count + 1`` or more, ``other``: the particle at the far end of each
        entry)."""
        rows_i, rows_j = [np.arange(count)], [np.arange(count)]
        for offsets, other in couplings:
            owner = np.repeat(np.arange(count), np.diff(offsets[:count + 1]))
            far = np.asarray(other[:len(owner)], np.int64)
            keep = far != owner
            rows_i.append(owner[keep])
            rows_j.append(far[keep])
        level, key = _pattern(np.concatenate(rows_i), np.concatenate(rows_j), count)
        self.slots = []
        for offsets, other in couplings:  # each CSR entry's block within its row
            owner = np.repeat(np.arange(count), np.diff(offsets[:count + 1]))
            far = np.asarray(other[:len(owner)], np.int64)
            entry = np.searchsorted(key, _order_key(owner, far, count))
            self.slots.append((entry - level["row_ptr"][owner]).astype(np.int32))
        self.levels = [level]
        while self.levels[-1]["nodes"] > COARSE_NODES and len(self.levels) < MAX_LEVELS:
            fine = self.levels[-1]
            agg, count_c = aggregate(fine)
            if count_c == 0 or count_c == int((agg >= 0).sum()):
                break  # nothing coupled, or nothing merged: coarsening stops
            self.levels.append(_coarsen(fine, agg, count_c))
        self._flatten()

    def _flatten(self) -> None:
        """Concatenate every table into ``ints`` and record the offsets in ``meta``."""
        chunks, size = [], 0
        stride = len(self.META)
        meta = np.full(len(self.HEADER) + stride * len(self.levels), -1, np.int64)
        node_off = blk_off = 0
        for l, lev in enumerate(self.levels):
            base = len(self.HEADER) + stride * l
            fields = {"nodes": lev["nodes"], "node_off": node_off, "blk_off": blk_off}
            blk_off += len(lev["cols"])
            if "p_col" in lev:
                fields.update(n_p=len(lev["p_col"]), n_ap=len(lev["ap_ptr"]) - 1, p_blk=blk_off,
                              ap_blk=blk_off + len(lev["p_col"]))
                blk_off += len(lev["p_col"]) + len(lev["ap_ptr"]) - 1
            for name in self.TABLES:
                if name in lev:
                    fields[name] = size
                    chunks.append(np.asarray(lev[name], np.int64))
                    size += len(lev[name])
            for k, name in enumerate(self.META):
                meta[base + k] = fields.get(name, -1)
            node_off += lev["nodes"]
        slot_offsets = np.cumsum([size] + [len(s) for s in self.slots])[:-1]
        chunks.extend(self.slots)
        meta[0], meta[1] = len(self.levels), len(meta)
        meta[2:2 + MAX_COUPLED] = 0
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


def _order_key(i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """A sort key putting entry (i, j) in row i, the diagonal first, then the columns increasing."""
    i, j = np.asarray(i, np.int64), np.asarray(j, np.int64)
    return i * (n + 1) + np.where(i == j, 0, j + 1)


def _pattern(i: np.ndarray, j: np.ndarray, n: int) -> tuple[dict, np.ndarray]:
    """The pattern of the entries (i, j) (duplicates merged; every row has its diagonal first) and
    the sorted keys of its entries."""
    key = np.unique(_order_key(i, j, n))
    rows = key // (n + 1)
    cols = np.where(key % (n + 1) == 0, rows, key % (n + 1) - 1)
    row_ptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n))])
    return {"nodes": n, "row_ptr": row_ptr, "cols": cols}, key


def _ranges(ptr: np.ndarray, items: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each item k, every index of ``ptr[items[k]]..ptr[items[k] + 1]``: (position of k, index)."""
    starts, ends = ptr[items], ptr[items + 1]
    lens = ends - starts
    which = np.repeat(np.arange(len(items)), lens)
    inner = np.arange(lens.sum()) - np.repeat(np.cumsum(lens) - lens, lens)
    return which, starts[which] + inner


def _lists(target: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR (ptr, order) grouping the items by ``target``, each group in item order."""
    order = np.argsort(target, kind="stable")
    return np.concatenate([[0], np.cumsum(np.bincount(target, minlength=count))]), order


def _coarsen(fine: dict, agg: np.ndarray, count_c: int) -> dict:
    """The smoothed prolongation of ``fine`` (its node -> aggregate ``agg``), the next level's pattern
    and every list that refills their numbers per tick (``Hierarchy``)."""
    n, row_ptr, cols = fine["nodes"], fine["row_ptr"], fine["cols"]
    fine["agg"] = agg
    row_of = np.repeat(np.arange(n), np.diff(row_ptr))
    # P = (I - w D^-1 A) T: row i has a block for each aggregate among i's row of A
    a_agg = agg[cols]
    towards = np.nonzero(a_agg >= 0)[0]  # the A entries that smooth into some aggregate
    p_key_of_a = row_of[towards] * count_c + a_agg[towards]
    p_key = np.unique(p_key_of_a)
    fine["p_row"], fine["p_col"] = p_key // count_c, p_key % count_c
    fine["p_ptr"] = np.concatenate([[0], np.cumsum(np.bincount(fine["p_row"], minlength=n))])
    fine["p_a_ptr"], order = _lists(np.searchsorted(p_key, p_key_of_a), len(p_key))
    fine["p_a"] = towards[order]
    fine["p_diag"] = (agg[fine["p_row"]] == fine["p_col"]).astype(np.int64)
    # A P: for A entry (i, k), every P block of row k
    e, q = _ranges(fine["p_ptr"], cols)
    ap_key_of_pair = row_of[e] * count_c + fine["p_col"][q]
    ap_key = np.unique(ap_key_of_pair)
    ap_row, ap_col = ap_key // count_c, ap_key % count_c
    fine["ap_ptr"], order = _lists(np.searchsorted(ap_key, ap_key_of_pair), len(ap_key))
    fine["ap_a"], fine["ap_p"] = e[order], q[order]
    # P^T (A P): for P block (i, I), every block (i, J) of A P
    ap_ptr_rows = np.concatenate([[0], np.cumsum(np.bincount(ap_row, minlength=n))])
    q2, r = _ranges(ap_ptr_rows, fine["p_row"])
    coarse, c_key = _pattern(fine["p_col"][q2], ap_col[r], count_c)
    coarse["src_ptr"], order = _lists(np.searchsorted(c_key, _order_key(fine["p_col"][q2], ap_col[r], count_c)),
                                      len(c_key))
    coarse["src_p"], coarse["src_ap"] = q2[order], r[order]
    # restriction P^T r: each aggregate's P blocks, by row
    fine["pt_ptr"], fine["pt_q"] = _lists(fine["p_col"], count_c)
    return coarse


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
