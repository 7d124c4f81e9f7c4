"""The multigrid preconditioner's device side: per tick the level matrices, per CG iteration a V-cycle.

The topology (``amg.Hierarchy``) comes from the host once; every tick, ``assemble`` refills the
numbers from the springs' Jacobians and ``vcycle`` applies the preconditioner ``z = V r``:

* level 0 is ``A = M - h^2 K`` assembled as blocks (row ``i``: its diagonal block
  ``m_i I - h^2 K_ii``, the block-Jacobi one, then ``+h^2 J_e`` per coupled neighbour); a fixed
  particle's row is the identity and its couplings are zero, as in the CG operator;
* each coarser level is the Galerkin sum of the finer one's blocks (``Hierarchy``'s ``src`` lists,
  each in a fixed order); each level's diagonal blocks are inverted for its smoother, and the
  coarsest is factorised densely (Cholesky, in place);
* the V-cycle: on each level a symmetric block Gauss-Seidel sweep pair from zero (forward, then
  backward), the residual, its sums over each aggregate as the next level's right-hand side; the
  exact solve at the coarsest level; then back up, each level adding its aggregate's correction to
  its nodes and sweeping the pair again. The same symmetric pair before and after makes ``V``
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

from .amg import MAX_COUPLED, Hierarchy

X, B, R = range(3)
HEADER, STRIDE = len(Hierarchy.HEADER), len(Hierarchy.META)
NODES, NODE_OFF, BLK_OFF, ROW_PTR, COLS, AGG, CHILD_PTR, CHILD, SRC_PTR, SRC = range(STRIDE)


@functools.lru_cache(maxsize=None)
def amg_pack_type(dim: int, real):
    vec, mat = ti.types.vector(dim, real), ti.types.matrix(dim, dim, real)
    return ti.types.argpack(mg_int=ti.types.ndarray(ti.i32, 1), mg_blk=ti.types.ndarray(mat, 1),
                            mg_dinv=ti.types.ndarray(mat, 1), mg_vec=ti.types.ndarray(vec, 2),
                            mg_dense=ti.types.ndarray(real, 1))


def amg_arrays(hierarchy: Hierarchy | None, dim: int, real) -> dict:
    """The pack's arrays for ``hierarchy`` (``None``: a placeholder whose level count 0 turns the
    V-cycle off: CG then uses block Jacobi)."""
    vec, mat = ti.types.vector(dim, real), ti.types.matrix(dim, dim, real)
    if hierarchy is None:
        ints = np.zeros(HEADER, np.int32)
        nodes = blocks = dense = 1
    else:
        ints = np.concatenate([hierarchy.meta, hierarchy.ints + 0]).astype(np.int32)
        nodes, blocks = hierarchy.total_nodes, hierarchy.total_blocks
        size = dim * hierarchy.sizes[-1]
        dense = size * size + size  # the factor, then the coarse right-hand side and solution
    arrays = {"mg_int": ti.ndarray(ti.i32, len(ints)), "mg_blk": ti.ndarray(mat, blocks),
              "mg_dinv": ti.ndarray(mat, nodes), "mg_vec": ti.ndarray(vec, (3, nodes)),
              "mg_dense": ti.ndarray(real, dense)}
    arrays["mg_int"].from_numpy(ints)
    return arrays


@ti.data_oriented
class Multigrid:
    """The V-cycle's ``ti.func``s for one structure (``CGKernels`` holds one when it is serial)."""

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
    def table(self, m: ti.template(), level, field, k):
        """Entry ``k`` of the level's int table ``field`` (the tables follow the meta in ``mg_int``,
        from ``tables_at``)."""
        return m.mg_int[m.mg_int[1] + self.meta(m, level, field) + k]

    @ti.func
    def on(self, m: ti.template()):
        return m.mg_int[0] >= 2

    # -- per tick --------------------------------------------------------------------------------------
    @ti.func
    def assemble(self, d: ti.template(), m: ti.template(), n, h):
        """Level 0 from the springs' Jacobians (``prepare_jacobian`` ran), then every coarser level,
        the inverse diagonal blocks and the coarsest level's Cholesky factor."""
        h2 = h * h
        eye = ti.Matrix.identity(self.real, self.dim)
        for i in range(n):
            start, end = self.table(m, 0, ROW_PTR, i), self.table(m, 0, ROW_PTR, i + 1)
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
        for l in range(1, levels):
            off, fine = self.meta(m, l, BLK_OFF), self.meta(m, l - 1, BLK_OFF)
            for e in range(self.table(m, l, ROW_PTR, self.meta(m, l, NODES))):
                s = ti.Matrix.zero(self.real, self.dim, self.dim)
                for t in range(self.table(m, l, SRC_PTR, e), self.table(m, l, SRC_PTR, e + 1)):
                    s += m.mg_blk[fine + self.table(m, l, SRC, t)]
                m.mg_blk[off + e] = s
        for l in range(levels):
            off, node = self.meta(m, l, BLK_OFF), self.meta(m, l, NODE_OFF)
            for i in range(self.meta(m, l, NODES)):
                m.mg_dinv[node + i] = m.mg_blk[off + self.table(m, l, ROW_PTR, i)].inverse()
        self.factorise(m, levels - 1)

    @ti.func
    def factorise(self, m: ti.template(), l):
        """The coarsest level as a dense matrix, then its Cholesky factor L (lower, in place)."""
        dim = ti.static(self.dim)
        nodes, off = self.meta(m, l, NODES), self.meta(m, l, BLK_OFF)
        size = nodes * dim
        for k in range(size * size):
            m.mg_dense[k] = 0.0
        for i in range(nodes):
            for e in range(self.table(m, l, ROW_PTR, i), self.table(m, l, ROW_PTR, i + 1)):
                j = self.table(m, l, COLS, e)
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
        for i in range(self.meta(m, l, NODES)):
            s = m.mg_vec[B, node + i]
            for e in range(self.table(m, l, ROW_PTR, i), self.table(m, l, ROW_PTR, i + 1)):
                s -= m.mg_blk[off + e] @ m.mg_vec[X, node + self.table(m, l, COLS, e)]
            m.mg_vec[R, node + i] = s

    @ti.func
    def gauss_seidel(self, m: ti.template(), l, backward: ti.template()):
        """One block Gauss-Seidel sweep on level l, in index order or (``backward``) reversed: each
        node's block solved with its neighbours' latest values."""
        off, node, nodes = self.meta(m, l, BLK_OFF), self.meta(m, l, NODE_OFF), self.meta(m, l, NODES)
        for k in range(nodes):
            i = nodes - 1 - k if ti.static(backward) else k
            s = m.mg_vec[B, node + i]
            start = self.table(m, l, ROW_PTR, i)
            for e in range(start + 1, self.table(m, l, ROW_PTR, i + 1)):  # the diagonal block is first
                s -= m.mg_blk[off + e] @ m.mg_vec[X, node + self.table(m, l, COLS, e)]
            m.mg_vec[X, node + i] = m.mg_dinv[node + i] @ s

    @ti.func
    def smooth(self, m: ti.template(), l):
        """A symmetric sweep pair (forward, then backward): the same before and after the coarse
        correction keeps the V-cycle symmetric."""
        self.gauss_seidel(m, l, False)
        self.gauss_seidel(m, l, True)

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
        fixed particles)."""
        levels = m.mg_int[0]
        for i in range(n):
            m.mg_vec[B, i] = vec[r_row, i]
        for l in range(levels - 1):
            node = self.meta(m, l, NODE_OFF)
            for i in range(self.meta(m, l, NODES)):
                m.mg_vec[X, node + i] = ti.Vector.zero(self.real, self.dim)
            self.smooth(m, l)
            self.residual(m, l)
            coarse = self.meta(m, l + 1, NODE_OFF)
            node = self.meta(m, l, NODE_OFF)
            for c in range(self.meta(m, l + 1, NODES)):
                s = ti.Vector.zero(self.real, self.dim)
                for t in range(self.table(m, l + 1, CHILD_PTR, c), self.table(m, l + 1, CHILD_PTR, c + 1)):
                    s += m.mg_vec[R, node + self.table(m, l + 1, CHILD, t)]
                m.mg_vec[B, coarse + c] = s
        self.coarse_solve(m, levels - 1)
        for k in range(levels - 1):
            l = levels - 2 - k
            coarse = self.meta(m, l + 1, NODE_OFF)
            node = self.meta(m, l, NODE_OFF)
            for i in range(self.meta(m, l, NODES)):
                a = self.table(m, l, AGG, i)
                if a >= 0:
                    m.mg_vec[X, node + i] += m.mg_vec[X, coarse + a]
            self.smooth(m, l)
        for i in range(n):
            zi = ti.Vector.zero(self.real, self.dim)
            if d.inv_mass[i] > 0:
                zi = m.mg_vec[X, i]
            vec[z_row, i] = zi
