"""Linear stability on the harmonic oscillator ``x'' = -w^2 x``, from one tick's matrix.

With ``z = w h``, one tick of a linear integrator maps ``(x, v/w)`` by a 2x2 matrix; its spectral
radius is the per-step amplification factor |lambda|. The partitioned (symplectic) integrators are
products of drifts ``x += c h v`` and kicks ``v += c h a`` (``docs/theory.md#integrators``), whose
matrices are :func:`drift` and :func:`kick`; their one-tick matrices have determinant 1, so
|lambda| = 1 while ``|trace| <= 2`` and grows beyond.
"""
from __future__ import annotations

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
