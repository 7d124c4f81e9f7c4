"""The benchmarked physics as a plain Taichi kernel set ("hand Taichi"): what a Taichi user writes
without the engine, with default settings: f32 vector fields, one kernel per tick, the fountain's
tick in one loop, springs scattered into a force field with ``+=`` (float atomics: fast, but their
sum order, so the bits, changes with the thread count), charges gathered over all pairs."""

import numpy as np
import taichi as ti


@ti.data_oriented
class HandTaichiPeer:
    """One workload's state in its own fields and its tick as one kernel (see ``peers.Peer``)."""

    label = "hand-taichi"

    def __init__(self, work: str, integrator: str, p: dict, x0, v0, dt: float, damp: float):
        self.work, self.n, self.dt, self.damp = work, len(x0), dt, damp
        self.rk4 = integrator == "rk4"
        self.g = ti.Vector(list(np.asarray(p.get("gravity", (0.0, 0.0)), dtype=np.float32)), dt=ti.f32)
        fb = ti.FieldsBuilder()
        self.x, self.v, self.f = (ti.Vector.field(2, ti.f32) for _ in range(3))
        fb.dense(ti.i, self.n).place(self.x, self.v, self.f)
        if work == "fountain":
            self.inv_m, self.k1, self.k2 = (ti.field(ti.f32) for _ in range(3))
            fb.dense(ti.i, self.n).place(self.inv_m, self.k1, self.k2)
        elif work == "springs":
            self.m, self.fixed_count = len(p["pairs"]), len(p["fixed"])
            self.first, self.second = ti.field(ti.i32), ti.field(ti.i32)
            fb.dense(ti.i, self.m).place(self.first, self.second)
            self.fixed = ti.field(ti.i32)
            self.anchor = ti.Vector.field(2, ti.f32)
            fb.dense(ti.i, self.fixed_count).place(self.fixed, self.anchor)
            self.stiffness, self.rest, self.inv_mass = p["stiffness"], p["rest"], p["inv_mass"]
        else:
            self.q = ti.field(ti.f32)
            fb.dense(ti.i, self.n).place(self.q)
            self.k, self.eps = p["k"], p["eps"]
        self._tree = fb.finalize()
        if work == "fountain":
            self.inv_m.from_numpy(np.asarray(p["inv_mass"], np.float32))
            self.k1.from_numpy(np.asarray(p["k1"], np.float32))
            self.k2.from_numpy(np.asarray(p["k2"], np.float32))
        elif work == "springs":
            self.first.from_numpy(p["pairs"][:, 0].astype(np.int32))
            self.second.from_numpy(p["pairs"][:, 1].astype(np.int32))
            self.fixed.from_numpy(np.asarray(p["fixed"], np.int32))
            self.anchor.from_numpy(np.asarray(p["anchors"], np.float32))
        else:
            self.q.from_numpy(np.asarray(p["charges"], np.float32))
        self.load(x0, v0)

    def load(self, x0, v0) -> None:
        self.x.from_numpy(np.asarray(x0, np.float32))
        self.v.from_numpy(np.asarray(v0, np.float32))

    @ti.func
    def drag(self, i, v):
        return self.g - self.inv_m[i] * (self.k1[i] + self.k2[i] * v.norm()) * v

    @ti.kernel
    def fountain_euler(self, dt: ti.f32, damp: ti.f32):
        for i in self.x:
            v = self.v[i] + dt * self.drag(i, self.v[i])
            self.x[i] += dt * v
            self.v[i] = damp * v

    @ti.kernel
    def fountain_rk4(self, dt: ti.f32, damp: ti.f32):
        for i in self.x:
            x0, v0 = self.x[i], self.v[i]
            a0 = self.drag(i, v0)
            v1 = v0 + dt / 2 * a0
            a1 = self.drag(i, v1)
            v2 = v0 + dt / 2 * a1
            a2 = self.drag(i, v2)
            v3 = v0 + dt * a2
            a3 = self.drag(i, v3)
            self.x[i] = x0 + dt / 6 * (v0 + 2 * v1 + 2 * v2 + v3)
            self.v[i] = damp * (v0 + dt / 6 * (a0 + 2 * a1 + 2 * a2 + a3))

    @ti.kernel
    def springs_euler(self, dt: ti.f32, damp: ti.f32):
        for i in self.f:
            self.f[i] = ti.Vector([0.0, 0.0])
        for s in self.first:
            a, b = self.first[s], self.second[s]
            d = self.x[a] - self.x[b]
            length = d.norm()
            fs = ti.Vector([0.0, 0.0])
            if length > 0:
                fs = -(length - self.rest) * self.stiffness / length * d
            self.f[a] += fs
            self.f[b] -= fs
        for t in self.fixed:
            i = self.fixed[t]
            self.f[i] += -self.stiffness * (self.x[i] - self.anchor[t])
        for i in self.x:
            v = self.v[i] + dt * (self.g + self.inv_mass * self.f[i])
            self.x[i] += dt * v
            self.v[i] = damp * v

    @ti.kernel
    def charges_euler(self, dt: ti.f32, damp: ti.f32):
        for i in self.x:
            xi, kq = self.x[i], self.k * self.q[i]
            fi = ti.Vector([0.0, 0.0])
            for j in range(self.n):
                d = xi - self.x[j]
                r2 = d.dot(d)
                if r2 > 0:
                    fi += kq * self.q[j] / ((r2 + self.eps) * ti.sqrt(r2)) * d
            self.f[i] = fi
        for i in self.x:
            v = self.v[i] + dt * self.f[i]
            self.x[i] += dt * v
            self.v[i] = damp * v

    def step(self, ticks: int) -> None:
        tick = {"fountain": self.fountain_rk4 if self.rk4 else self.fountain_euler,
                "springs": self.springs_euler, "charges": self.charges_euler}[self.work]
        for _ in range(ticks):
            tick(self.dt, self.damp)

    def sync(self) -> None:
        ti.sync()

    def state(self):
        return self.x.to_numpy(), self.v.to_numpy()

    def close(self) -> None:
        self._tree.destroy()
