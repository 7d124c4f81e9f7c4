"""Linear stability on the harmonic oscillator ``x'' = -w^2 x``, from one tick's matrix.

With ``z = w h``, one tick of a linear integrator maps ``(x, v/w)`` by a 2x2 matrix; its spectral
radius is the per-step amplification factor |lambda|. The partitioned (symplectic) integrators are
products of drifts ``x += c h v`` and kicks ``v += c h a`` (``docs/theory.md#integrators``), whose
matrices are :func:`drift` and :func:`kick`; their one-tick matrices have determinant 1, so
|lambda| = 1 while ``|trace| <= 2`` and grows beyond. With damping (``v *= c`` after each tick) the
tick is ``diag(1, c) M``; :func:`growth_onset` finds its stability limit from any ``M(z)``.
"""
from __future__ import annotations

import functools
import math

import numpy as np


def drift(c: float, z: float) -> np.ndarray:
    """``x += c h v`` on (x, v/w): [[1, c z], [0, 1]]."""
    return np.array([[1.0, c * z], [0.0, 1.0]])


def kick(c: float, z: float) -> np.ndarray:
    """``v += c h a = -c h w^2 x`` on (x, v/w): [[1, 0], [-c z, 1]]."""
    return np.array([[1.0, 0.0], [-c * z, 1.0]])


def sequence(steps, z: float) -> np.ndarray:
    """The matrix of ``steps`` applied in order, each ``("drift" | "kick", c)``."""
    out = np.eye(2)
    for kind, c in steps:
        out = (drift if kind == "drift" else kick)(c, z) @ out
    return out


def spectral_radius(matrix: np.ndarray) -> float:
    """Largest |eigenvalue| of a 2x2 matrix; for determinant 1 exactly ``|t| + sqrt(t^2 - 1)`` with
    t = trace/2 when |t| > 1, else 1."""
    det = float(np.linalg.det(matrix))
    t = float(np.trace(matrix)) / 2
    if abs(det - 1.0) < 1e-12:
        return 1.0 if abs(t) <= 1 else abs(t) + math.sqrt(t * t - 1)
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


def rotation(r: complex) -> np.ndarray:
    """The matrix on (x, v/w) of a scheme with stability function R at ``r = R(iz)``: R(iz) acting
    as a complex number on ``x - i v/w``, a scaled rotation [[Re r, Im r], [-Im r, Re r]]."""
    r = complex(r)
    return np.array([[r.real, r.imag], [-r.imag, r.real]])


def damped_stable(matrix: np.ndarray, c: float, tol: float = 1e-12) -> bool:
    """No growth of the damped tick ``diag(1, c) M`` (``v *= c`` after the step): both eigenvalues in
    the closed unit disk, by Schur-Cohn on ``T_c = M11 + c M22`` and ``D_c = c det M``:
    ``D_c <= 1`` and ``|T_c| <= 1 + D_c`` (docs/theory.md#damping-and-stability)."""
    trace = matrix[0, 0] + c * matrix[1, 1]
    det = c * (matrix[0, 0] * matrix[1, 1] - matrix[0, 1] * matrix[1, 0])
    return det <= 1 + tol and abs(trace) <= 1 + det + tol


#: The z at which :func:`growth_onset` looks for the first growth: steps of 1/32 up to 8, then
#: factors of 1.25 up to about 1e4 (a band of growth narrower than a step before the first is missed).
ONSET_GRID = tuple(k / 32 for k in range(1, 257)) + tuple(8 * 1.25 ** k for k in range(1, 33))


@functools.lru_cache(maxsize=256)
def growth_onset(tick_matrix, c: float) -> float:
    """The largest z with no growth on (0, z] of the damped tick ``diag(1, c) tick_matrix(z)``
    (``inf`` when none up to :data:`ONSET_GRID`'s end): the first grid point with growth, refined
    by bisection; growth below ``damped_stable``'s 1e-12 per tick counts as none (so a scheme that
    grows for every z gets a limit near 0, not 0). Cached per (``tick_matrix``, ``c``): a scene asks
    every frame."""
    lo = 0.0
    for z in ONSET_GRID:
        if not damped_stable(tick_matrix(z), c):
            hi = z
            break
        lo = z
    else:
        return math.inf
    while hi - lo > 1e-13 * hi:
        mid = (lo + hi) / 2
        if damped_stable(tick_matrix(mid), c):
            lo = mid
        else:
            hi = mid
    return lo
