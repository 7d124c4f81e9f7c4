"""The classical fourth-order Runge-Kutta method, in the course's stage scheme."""
import math

import taichi as ti

from .base import Integrator


class RK4(Integrator):
    """The course's RK4: accelerations at stage 0, Euler by h/2, h/2, h from the base state to
    stages 1-3, then the weighted combination ``(k0 + 2 k1 + 2 k2 + k3) / 6``.

    R(w) = 1 + w + w^2/2 + w^3/6 + w^4/24: on the oscillator it damps slightly up to z = 2 sqrt 2."""

    name, order, force_evals, stability_limit = "rk4", 4, 4, 2 * math.sqrt(2)

    @classmethod
    def stability_function(cls, w):
        return 1 + w + w ** 2 / 2 + w ** 3 / 6 + w ** 4 / 24

    @ti.func
    def body(self, st: ti.template(), d: ti.template(), n, dt, damp):
        if ti.static(st.fused):
            # Per-particle forces only: the four stages stay in registers.
            ti.loop_config(serialize=st.serial)
            for i in range(st.first(d), st.first(d) + n):
                x0, v0 = d.x[0, i], d.v[0, i]
                a0 = st.accel(d, i, x0, v0, 0)
                x1, v1 = x0 + dt / 2 * v0, v0 + dt / 2 * a0
                a1 = st.accel(d, i, x1, v1, 0)
                x2, v2 = x0 + dt / 2 * v1, v0 + dt / 2 * a1
                a2 = st.accel(d, i, x2, v2, 0)
                x3, v3 = x0 + dt * v2, v0 + dt * a2
                a3 = st.accel(d, i, x3, v3, 0)
                d.x[0, i] = x0 + dt / 6 * (v0 + 2 * v1 + 2 * v2 + v3)
                d.v[0, i] = damp * (v0 + dt / 6 * (a0 + 2 * a1 + 2 * a2 + a3))
        else:
            st.euler_to(d, n, 0, dt / 2)
            st.euler_to(d, n, 1, dt / 2)
            st.euler_to(d, n, 2, dt)
            st.prepare(d, 3)
            if ti.static(st.emitting()):
                ti.loop_config(serialize=st.serial)
                for i in range(st.first(d), st.first(d) + n):
                    a3 = st.accel(d, i, d.x[3, i], d.v[3, i], 3)
                    d.x[0, i] += dt / 6 * (d.v[0, i] + 2 * d.v[1, i] + 2 * d.v[2, i] + d.v[3, i])
                    d.v[0, i] = damp * (d.v[0, i] + dt / 6 * (d.a[0, i] + 2 * d.a[1, i] + 2 * d.a[2, i] + a3))
