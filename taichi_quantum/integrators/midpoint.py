"""The midpoint method (RK2)."""
import math

import taichi as ti

from .base import Integrator


class Midpoint(Integrator):
    """RK2 midpoint: evaluate at ``(x + h/2 v, v + h/2 a)`` and take the full step with that slope.

    R(w) = 1 + w + w^2/2: |lambda| = sqrt(1 + z^4/4), a slow growth."""

    name, order, force_evals, stability_limit = "midpoint", 2, 2, 0.0

    @classmethod
    def stability_function(cls, w):
        return 1 + w + w * w / 2

    @classmethod
    def damped_stability_limit(cls, c):
        """With ``u = z^2/2``, ``T_c = (1 + c)(1 - u)`` and ``D_c = c (1 + u^2)``: ``D_c <= 1`` is
        ``u^2 <= (1 - c)/c`` (``z^4 <= 4 (1 - c)/c``; 0 undamped), and ``|T_c| <= 1 + D_c`` fails
        between the roots of ``c u^2 - (1 + c) u + 2 (1 + c)``, real for c < 1/7; the smaller,
        ``u1 = 4 (1 + c) / ((1 + c) + sqrt((1 + c)(1 - 7 c)))``, binds below c = 0.1133862 (the root
        of ``2 c^3 + 7 c^2 + 8 c = 1``), down to z = 2 at c = 0 (docs/theory.md#damping-and-stability)."""
        u = math.sqrt((1 - c) / c) if c > 0 else math.inf
        disc = (1 + c) * (1 - 7 * c)
        if disc > 0:
            u = min(u, 4 * (1 + c) / ((1 + c) + math.sqrt(disc)))
        return math.sqrt(2 * u)

    @ti.func
    def body(self, st: ti.template(), d: ti.template(), n, dt, damp):
        st.euler_to(d, n, 0, dt / 2)
        st.prepare(d, 1)
        if ti.static(st.emitting()):
            ti.loop_config(serialize=st.serial)
            for i in range(st.first(d), st.first(d) + n):
                a1 = st.accel(d, i, d.x[1, i], d.v[1, i], 1)
                d.x[0, i] += dt * d.v[1, i]
                d.v[0, i] = damp * (d.v[0, i] + dt * a1)
