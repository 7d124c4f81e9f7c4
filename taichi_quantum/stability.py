"""Linear stability of the integrators on the harmonic oscillator ``x'' = -w^2 x``.

``amplification(name, z)`` is the spectral radius of one step's 2x2 matrix acting on ``(x, v/w)``
for ``z = w h`` (THEORY.md); ``STABILITY_LIMIT`` is the largest z with no growth (0: grows for every
z > 0).
"""
from __future__ import annotations

import math


def amplification(name: str, z: float) -> float:
    """Per-step amplification factor |lambda| of integrator ``name`` at ``z = w h``."""
    if name == "euler":
        return math.sqrt(1 + z * z)
    if name in ("semi_implicit_euler", "verlet", "leapfrog"):
        if z <= 2:
            return 1.0
        return abs((2 - z * z - z * math.sqrt(z * z - 4)) / 2)
    if name == "midpoint":
        return math.sqrt(1 + z ** 4 / 4)
    if name == "rk4":
        return math.sqrt((1 - z * z / 2 + z ** 4 / 24) ** 2 + (z - z ** 3 / 6) ** 2)
    if name == "implicit_euler":
        return 1 / math.sqrt(1 + z * z)
    raise ValueError(f"unknown integrator {name!r}")


STABILITY_LIMIT = {"euler": 0.0, "semi_implicit_euler": 2.0, "verlet": 2.0, "leapfrog": 2.0,
                   "midpoint": 0.0, "rk4": 2 * math.sqrt(2), "implicit_euler": math.inf}
