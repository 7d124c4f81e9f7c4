"""The multigrid preconditioner's device side: per tick the level matrices, per CG iteration a V-cycle.

The topology (``amg.Hierarchy``) comes from the host once; every tick, ``assemble`` refills the
numbers from the springs' Jacobians and ``vcycle`` applies the preconditioner ``z = V r``:

* level 0 is ``A = M - h^2 K`` assembled as blocks (row ``i``: its diagonal block
  ``m_i I - h^2 K_ii``, the block-Jacobi one, then ``+h^2 J_e`` per coupled neighbour); a fixed
  particle's row is the identity and its couplings are zero, as in the CG operator;
* then level by level: the inverse diagonal blocks, the smoothed prolongation
  ``P = (I - w D^-1 A) T``, ``A P`` and the next level ``P^T (A P)``, each block a sum over the
  lists of ``Hierarchy`` in their fixed order; the coarsest level is factorised densely (Cholesky,
  in place);
* the V-cycle: on each level a symmetric block Gauss-Seidel sweep pair from zero (forward, then
  backward), the residual, ``P^T`` of it as the next level's right-hand side; the
  exact solve at the coarsest level; then back up, each level adding ``P`` times the coarser
  correction and sweeping the pair again. The same symmetric pair before and after makes ``V``
  symmetric, as CG needs; masked to zero on fixed particles (where ``r`` is zero) it stays
  symmetric positive definite on the free ones. (Measured on hanging sheets, the pair needs half
  the iterations of two damped block-Jacobi sweeps at the same cost: docs/theory.md#the-multigrid-preconditioner.)

Everything runs in the serial CG kernel (one thread, fixed order: the bits do not depend on the
thread count). Arrays (one argument pack, ``mg_`` names; Taichi counts every member against its
64 kernel arguments): ``mg_int`` (the ``Hierarchy``'s ``meta`` then ``ints``), ``mg_blk`` (every
level's blocks), ``mg_dinv`` (every node's inverse diagonal block), ``mg_vec`` (rows ``X``, ``B``,
``R`` over every level's nodes) and ``mg_dense`` (the coarsest level's factor).
"""
import functools

import numpy as np
import taichi as ti

from .. import runtime
from .amg import MAX_COUPLED, Hierarchy

#: The prolongation smoother's damping (``amg``: ``4 / (3 rho)`` with ``rho(D^-1 A) < 2``).
OMEGA = 2.0 / 3.0
X, B, R = range(3)
HEADER, STRIDE = len(Hierarchy.HEADER), len(Hierarchy.META)
(NODES, NODE_OFF, BLK_OFF, ROW_PTR, COLS, N_P, N_AP, P_BLK, AP_BLK, P_PTR, P_COL, P_ROW, P_A_PTR, P_A, P_DIAG,
 AP_PTR, AP_A, AP_P, PT_PTR, PT_Q, SRC_PTR, SRC_P, SRC_AP) = range(STRIDE)


@functools.lru_cache(maxsize=None)
def amg_pack_type(dim: int, real):
    vec, mat = ti.types.vector(dim, real), ti.types.matrix(dim, dim, real)
    return ti.types.argpack(mg_int=ti.types.ndarray(ti.i32, 1), mg_blk=ti.types.ndarray(mat, 1),
                            mg_dinv=ti.types.ndarray(mat, 1), mg_vec=ti.types.ndarray(vec, 2),
                            mg_dense=ti.types.ndarray(real, 1))


def amg_arrays(hierarchy: Hierarchy, dim: int, real) -> dict:
    """The pack's arrays for ``hierarchy``."""
    vec, mat = ti.types.vector(dim, real), ti.types.matrix(dim, dim, real)
    ints = np.concatenate([hierarchy.meta, hierarchy.ints]).astype(np.int32)
    nodes, blocks = hierarchy.total_nodes, hierarchy.total_blocks
    size = dim * hierarchy.sizes[-1]
    dense = size * size + size  # the factor, then the coarse right-hand side and solution
    arrays = {"mg_int": runtime.ndarray(ti.i32, len(ints)), "mg_blk": runtime.ndarray(mat, blocks),
              "mg_dinv": runtime.ndarray(mat, nodes), "mg_vec": runtime.ndarray(vec, (3, nodes)),
              "mg_dense": runtime.ndarray(real, dense)}
    arrays["mg_int"].from_numpy(ints)
    return arrays


@ti.data_oriented
class Multigrid:
    """The V-cycle's ``ti.func``s for one structure (``CGKernels`` holds one in its multigrid kind)."""

    def __init__(self, code, implicit):
        self.real, self.dim = code.real, code.dim
        self.implicit = implicit
        self.coupled = tuple(g for g in implicit if hasattr(g, "add_coupling_blocks"))
        assert len(self.coupled) <= MAX_COUPLED

    # -- tables --------------------------------------------------------------------------------------
    @ti.func
    def meta(self, m: ti.template(), level, field):
        return m.mg_int[HEADER + level * STRIDE + field]

    @ti.func
    def at(self, m: ti.template(), level, field):
        """Where the level's int table ``field`` starts in ``mg_int`` (the tables follow the meta,
        from ``tables_at``)."""
        return m.mg_int[1] + self.meta(m, level, field)

    # -- per tick --------------------------------------------------------------------------------------
    @ti.func
    def assemble(self, d: ti.template(), m: ti.template(), n, h):
        """Level 0 from the springs' Jacobians (``prepare_jacobian`` ran), then level by level the
        inverse diagonal blocks, ``P``, ``A P`` and the next level; the coarsest level's factor."""
        h2 = h * h
        eye = ti.Matrix.identity(self.real, self.dim)
        rp = self.at(m, 0, ROW_PTR)
        for i in range(n):
            start, end = m.mg_int[rp + i], m.mg_int[rp + i + 1]
            for k in range(start, end):
                m.mg_blk[k] = ti.Matrix.zero(self.real, self.dim, self.dim)
            if d.inv_mass[i] > 0:
                diag = (1.0 / d.inv_mass[i]) * eye
                for gen in ti.static(self.implicit):
                    diag -= h2 * gen.jacobian_diagonal(d, i, 0)
                m.mg_blk[start] = diag
                for g in ti.static(range(len(self.coupled))):
                    self.coupled[g].add_coupling_blocks(d, i, h2, m, m.mg_int[1] + m.mg_int[2 + g], start)
            else:
                m.mg_blk[start] = eye
        levels = m.mg_int[0]
        for l in range(levels):
            self.invert_diagonal(m, l)
            if l + 1 < levels:
                self.galerkin(m, l)
        self.factorise(m, levels - 1)

    @ti.func
    def invert_diagonal(self, m: ti.template(), l):
        off, node, rp = self.meta(m, l, BLK_OFF), self.meta(m, l, NODE_OFF), self.at(m, l, ROW_PTR)
        for i in range(self.meta(m, l, NODES)):
            m.mg_dinv[node + i] = m.mg_blk[off + m.mg_int[rp + i]].inverse()

    @ti.func
    def galerkin(self, m: ti.template(), l):
        """P, A P (level l) and A of level l + 1, each block summed over its list in order."""
        eye = ti.Matrix.identity(self.real, self.dim)
        a_off, node = self.meta(m, l, BLK_OFF), self.meta(m, l, NODE_OFF)
        p_off, ap_off = self.meta(m, l, P_BLK), self.meta(m, l, AP_BLK)
        p_row, p_a_ptr, p_a, p_diag = (self.at(m, l, P_ROW), self.at(m, l, P_A_PTR), self.at(m, l, P_A),
                                       self.at(m, l, P_DIAG))
        for q in range(self.meta(m, l, N_P)):
            s = ti.Matrix.zero(self.real, self.dim, self.dim)
            for t in range(m.mg_int[p_a_ptr + q], m.mg_int[p_a_ptr + q + 1]):
                s += m.mg_blk[a_off + m.mg_int[p_a + t]]
            pq = -OMEGA * (m.mg_dinv[node + m.mg_int[p_row + q]] @ s)
            if m.mg_int[p_diag + q] != 0:
                pq += eye
            m.mg_blk[p_off + q] = pq
        ap_ptr, ap_a, ap_p = self.at(m, l, AP_PTR), self.at(m, l, AP_A), self.at(m, l, AP_P)
        for r in range(self.meta(m, l, N_AP)):
            s = ti.Matrix.zero(self.real, self.dim, self.dim)
            for t in range(m.mg_int[ap_ptr + r], m.mg_int[ap_ptr + r + 1]):
                s += m.mg_blk[a_off + m.mg_int[ap_a + t]] @ m.mg_blk[p_off + m.mg_int[ap_p + t]]
            m.mg_blk[ap_off + r] = s
        c_off = self.meta(m, l + 1, BLK_OFF)
        src_ptr, src_p, src_ap = self.at(m, l + 1, SRC_PTR), self.at(m, l + 1, SRC_P), self.at(m, l + 1, SRC_AP)
        c_rp = self.at(m, l + 1, ROW_PTR)
        for e in range(m.mg_int[c_rp + self.meta(m, l + 1, NODES)]):
            s = ti.Matrix.zero(self.real, self.dim, self.dim)
            for t in range(m.mg_int[src_ptr + e], m.mg_int[src_ptr + e + 1]):
                s += m.mg_blk[p_off + m.mg_int[src_p + t]].transpose() @ m.mg_blk[ap_off + m.mg_int[src_ap + t]]
            m.mg_blk[c_off + e] = s

    @ti.func
    def factorise(self, m: ti.template(), l):
        """The coarsest level as a dense matrix, then its Cholesky factor L (lower, in place)."""
        dim = ti.static(self.dim)
        nodes, off = self.meta(m, l, NODES), self.meta(m, l, BLK_OFF)
        rp, cols = self.at(m, l, ROW_PTR), self.at(m, l, COLS)
        size = nodes * dim
        for k in range(size * size):
            m.mg_dense[k] = 0.0
        for i in range(nodes):
            for e in range(m.mg_int[rp + i], m.mg_int[rp + i + 1]):
                j = m.mg_int[cols + e]
                for a in ti.static(range(dim)):
                    for b in ti.static(range(dim)):
                        m.mg_dense[(i * dim + a) * size + j * dim + b] = m.mg_blk[off + e][a, b]
        for j in range(size):
            s = m.mg_dense[j * size + j]
            for k in range(j):
                s -= m.mg_dense[j * size + k] * m.mg_dense[j * size + k]
            ljj = ti.sqrt(ti.max(s, 0.0))
            m.mg_dense[j * size + j] = ljj
            for i in range(j + 1, size):
                t = m.mg_dense[i * size + j]
                for k in range(j):
                    t -= m.mg_dense[i * size + k] * m.mg_dense[j * size + k]
                m.mg_dense[i * size + j] = t / ljj if ljj > 0 else 0.0

    # -- per CG iteration --------------------------------------------------------------------------------
    @ti.func
    def residual(self, m: ti.template(), l):
        """R = B - A X on level l."""
        off, node = self.meta(m, l, BLK_OFF), self.meta(m, l, NODE_OFF)
        rp, cols = self.at(m, l, ROW_PTR), self.at(m, l, COLS)
        for i in range(self.meta(m, l, NODES)):
            s = m.mg_vec[B, node + i]
            for e in range(m.mg_int[rp + i], m.mg_int[rp + i + 1]):
                s -= m.mg_blk[off + e] @ m.mg_vec[X, node + m.mg_int[cols + e]]
            m.mg_vec[R, node + i] = s

    @ti.func
    def smooth(self, m: ti.template(), l):
        """A symmetric block Gauss-Seidel sweep pair on level l: forward through the nodes, then back
        (each node's block solved with its neighbours' latest values). The same pair before and
        after the coarse correction keeps the V-cycle symmetric. One loop for both directions: each
        copy of a loop is compiled again (Taichi inlines every function)."""
        off, node, nodes = self.meta(m, l, BLK_OFF), self.meta(m, l, NODE_OFF), self.meta(m, l, NODES)
        rp, cols = self.at(m, l, ROW_PTR), self.at(m, l, COLS)
        for k in range(2 * nodes):
            i = k if k < nodes else 2 * nodes - 1 - k
            s = m.mg_vec[B, node + i]
            start = m.mg_int[rp + i]
            for e in range(start + 1, m.mg_int[rp + i + 1]):  # the diagonal block is first
                s -= m.mg_blk[off + e] @ m.mg_vec[X, node + m.mg_int[cols + e]]
            m.mg_vec[X, node + i] = m.mg_dinv[node + i] @ s

    @ti.func
    def coarse_solve(self, m: ti.template(), l):
        """X = A^-1 B on the coarsest level, by the Cholesky factor (forward, then back), in the
        scalars after the factor."""
        dim = ti.static(self.dim)
        nodes, node = self.meta(m, l, NODES), self.meta(m, l, NODE_OFF)
        size = nodes * dim
        y = size * size
        for i in range(nodes):
            for a in ti.static(range(dim)):
                m.mg_dense[y + i * dim + a] = m.mg_vec[B, node + i][a]
        for i in range(size):
            s = m.mg_dense[y + i]
            for k in range(i):
                s -= m.mg_dense[i * size + k] * m.mg_dense[y + k]
            lii = m.mg_dense[i * size + i]
            m.mg_dense[y + i] = s / lii if lii > 0 else 0.0
        for r in range(size):
            i = size - 1 - r
            s = m.mg_dense[y + i]
            for k in range(i + 1, size):
                s -= m.mg_dense[k * size + i] * m.mg_dense[y + k]
            lii = m.mg_dense[i * size + i]
            m.mg_dense[y + i] = s / lii if lii > 0 else 0.0
        for i in range(nodes):
            xi = ti.Vector.zero(self.real, dim)
            for a in ti.static(range(dim)):
                xi[a] = m.mg_dense[y + i * dim + a]
            m.mg_vec[X, node + i] = xi

    @ti.func
    def vcycle(self, d: ti.template(), m: ti.template(), vec: ti.template(), r_row, z_row, n):
        """``z = V r`` over the particles (``vec[r_row, i]`` in, ``vec[z_row, i]`` out; zero on
        fixed particles). The legs down and up are one loop over ``2 levels - 1`` steps, so that the
        smoother is compiled once."""
        levels = m.mg_int[0]
        for i in range(n):
            m.mg_vec[B, i] = vec[r_row, i]
        for step in range(2 * levels - 1):
            down = step < levels - 1
            l = step if step < levels else 2 * (levels - 1) - step
            if step == levels - 1:
                self.coarse_solve(m, l)
            else:
                node, coarse = self.meta(m, l, NODE_OFF), self.meta(m, l + 1, NODE_OFF)
                p_off = self.meta(m, l, P_BLK)
                if down:
                    for i in range(self.meta(m, l, NODES)):
                        m.mg_vec[X, node + i] = ti.Vector.zero(self.real, self.dim)
                else:  # add P times the coarser level's correction
                    p_ptr, p_col = self.at(m, l, P_PTR), self.at(m, l, P_COL)
                    for i in range(self.meta(m, l, NODES)):
                        s = m.mg_vec[X, node + i]
                        for q in range(m.mg_int[p_ptr + i], m.mg_int[p_ptr + i + 1]):
                            s += m.mg_blk[p_off + q] @ m.mg_vec[X, coarse + m.mg_int[p_col + q]]
                        m.mg_vec[X, node + i] = s
                self.smooth(m, l)
                if down:  # the residual, restricted: the coarser level's right-hand side P^T r
                    self.residual(m, l)
                    p_row, pt_ptr, pt_q = self.at(m, l, P_ROW), self.at(m, l, PT_PTR), self.at(m, l, PT_Q)
                    for c in range(self.meta(m, l + 1, NODES)):
                        s = ti.Vector.zero(self.real, self.dim)
                        for t in range(m.mg_int[pt_ptr + c], m.mg_int[pt_ptr + c + 1]):
                            q = m.mg_int[pt_q + t]
                            s += m.mg_blk[p_off + q].transpose() @ m.mg_vec[R, node + m.mg_int[p_row + q]]
                        m.mg_vec[B, coarse + c] = s
        for i in range(n):
            zi = ti.Vector.zero(self.real, self.dim)
            if d.inv_mass[i] > 0:
                zi = m.mg_vec[X, i]
            vec[z_row, i] = zi
