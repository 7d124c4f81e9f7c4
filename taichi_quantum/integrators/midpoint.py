"""The midpoint method (RK2)."""
import taichi as ti

from .base import Integrator


@ti.data_oriented
class Midpoint(Integrator):
    """RK2 midpoint: evaluate at ``(x + h/2 v, v + h/2 a)`` and take the full step with that slope.

    R(w) = 1 + w + w^2/2: |lambda| = sqrt(1 + z^4/4), a slow growth."""

    name, order, force_evals, stability_limit = "midpoint", 2, 2, 0.0

    @classmethod
    def stability_function(cls, w):
        return 1 + w + w * w / 2

    @ti.func
    def body(self, st: ti.template(), n, dt, damp):
        st.euler_to(n, 0, dt / 2)
        st.prepare(1)
        ti.loop_config(serialize=st.serial)
        for i in range(n):
            a1 = st.accel(i, st.x[1, i], st.v[1, i], 1)
            st.x[0, i] += dt * st.v[1, i]
            st.v[0, i] = damp * (st.v[0, i] + dt * a1)
