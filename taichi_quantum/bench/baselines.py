"""Plain vectorised NumPy versions of the benchmarked physics (float32): one tick of semi-implicit
Euler or RK4 (``np_step``) and the accelerations of the fountain, the spring grid and the charges.
What the engine's speed-up is measured against."""

import numpy as np

from taichi_quantum.builders import GRAVITY

GRAVITY_F32 = np.array(GRAVITY, dtype=np.float32)


def np_step(accel, x, v, integrator: str, dt: float, damp: float):
    """One tick of ``integrator`` (semi-implicit Euler or RK4) with ``accel(x, v)``, in place;
    ``damp`` multiplies the velocity at the end (the world's ``damping ** dt``)."""
    if integrator == "semi_implicit_euler":
        v += dt * accel(x, v)
        x += dt * v
    else:
        a0 = accel(x, v)
        x1, v1 = x + dt / 2 * v, v + dt / 2 * a0
        a1 = accel(x1, v1)
        x2, v2 = x + dt / 2 * v1, v + dt / 2 * a1
        a2 = accel(x2, v2)
        x3, v3 = x + dt * v2, v + dt * a2
        a3 = accel(x3, v3)
        x += dt / 6 * (v + 2 * v1 + 2 * v2 + v3)
        v += dt / 6 * (a0 + 2 * a1 + 2 * a2 + a3)
    if damp != 1.0:
        v *= np.float32(damp)


def fountain_accel(k1, k2, inv_m):
    """Gravity and per-particle linear + quadratic drag."""
    def accel(x, v):
        speed = np.sqrt(np.einsum("ij,ij->i", v, v))
        return GRAVITY_F32 - (inv_m * (k1 + k2 * speed))[:, None] * v
    return accel


def springs_accel(side: int, stiffness: float, rest: float, anchors, inv_m: float):
    """Structural grid springs through array slices (the fastest NumPy form), top row pinned."""
    def accel(x, v):
        g = x.reshape(side, side, 2)
        f = np.zeros_like(g)
        for d in (g[:, 1:] - g[:, :-1], g[1:, :] - g[:-1, :]):
            length = np.sqrt(np.einsum("...k,...k->...", d, d))
            pull = ((length - rest) * (stiffness / length))[..., None] * d  # force on the first end
            if d.shape[0] == side:
                f[:, 1:] -= pull
                f[:, :-1] += pull
            else:
                f[1:, :] -= pull
                f[:-1, :] += pull
        f[0] -= stiffness * (g[0] - anchors)  # fixed springs of rest length 0
        return (GRAVITY_F32 + inv_m * f).reshape(-1, 2)
    return accel


def pairs_accel(pairs, n: int, stiffness: float, rest: float, fixed, anchors, inv_m: float):
    """Springs from a pair list, summed per particle with ``np.bincount`` (the general form, as in
    ``taichi_quantum.reference``); fixed springs of rest length 0 at ``anchors``."""
    a, b = pairs[:, 0], pairs[:, 1]

    def accel(x, v):
        d = x[a] - x[b]
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        f = ((rest - length) * (stiffness / length))[:, None] * d  # on a; -f on b
        out = np.empty_like(x)
        for k in range(2):
            out[:, k] = np.bincount(a, f[:, k], n) - np.bincount(b, f[:, k], n)
        out[fixed] -= stiffness * (x[fixed] - anchors)
        return (GRAVITY_F32 + inv_m * out).astype(np.float32)
    return accel


def charges_accel(q, k: float, eps: float, block: int = 256):
    """All-pairs softened Coulomb force in row blocks (bounded temporaries); unit mass."""
    kq = (k * q).astype(np.float32)

    def accel(x, v):
        out = np.empty_like(x)
        for lo in range(0, len(x), block):
            d = x[lo:lo + block, None, :] - x[None, :, :]
            r2 = np.einsum("ijk,ijk->ij", d, d)
            with np.errstate(divide="ignore", invalid="ignore"):
                c = np.where(r2 > 0, 1.0 / ((r2 + np.float32(eps)) * np.sqrt(r2)), np.float32(0.0))
            c *= kq[lo:lo + block, None] * q[None, :]
            out[lo:lo + block] = np.einsum("ij,ijk->ik", c, d)
        return out
    return accel
