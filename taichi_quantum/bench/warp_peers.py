"""The benchmarked physics as NVIDIA Warp kernels on the CPU (``pip install .[bench]``), written the
way Warp's own examples write them: one thread per particle or spring, springs scattered into a
force array with ``atomic_add`` (Warp's CPU backend runs one thread, so the scatter is reproducible
there). Imported only when ``warp`` is installed (see ``peers``)."""

import numpy as np
import warp as wp

wp.config.log_level = wp.LOG_WARNING  # no greeting or module-load lines on stdout (--json)
DEVICE = "cpu"


@wp.func
def drag_accel(v: wp.vec2, inv_m: float, k1: float, k2: float, g: wp.vec2):
    return g - inv_m * (k1 + k2 * wp.length(v)) * v


@wp.kernel
def fountain_euler(x: wp.array(dtype=wp.vec2), v: wp.array(dtype=wp.vec2), inv_m: wp.array(dtype=float),
                   k1: wp.array(dtype=float), k2: wp.array(dtype=float), g: wp.vec2, dt: float, damp: float):
    i = wp.tid()
    vi = v[i] + dt * drag_accel(v[i], inv_m[i], k1[i], k2[i], g)
    x[i] = x[i] + dt * vi
    v[i] = damp * vi


@wp.kernel
def fountain_rk4(x: wp.array(dtype=wp.vec2), v: wp.array(dtype=wp.vec2), inv_m: wp.array(dtype=float),
                 k1: wp.array(dtype=float), k2: wp.array(dtype=float), g: wp.vec2, dt: float, damp: float):
    i = wp.tid()
    im = inv_m[i]
    c1 = k1[i]
    c2 = k2[i]
    x0 = x[i]
    v0 = v[i]
    a0 = drag_accel(v0, im, c1, c2, g)
    v1 = v0 + dt / 2.0 * a0
    a1 = drag_accel(v1, im, c1, c2, g)
    v2 = v0 + dt / 2.0 * a1
    a2 = drag_accel(v2, im, c1, c2, g)
    v3 = v0 + dt * a2
    a3 = drag_accel(v3, im, c1, c2, g)
    x[i] = x0 + dt / 6.0 * (v0 + 2.0 * v1 + 2.0 * v2 + v3)
    v[i] = damp * (v0 + dt / 6.0 * (a0 + 2.0 * a1 + 2.0 * a2 + a3))


@wp.kernel
def spring_forces(x: wp.array(dtype=wp.vec2), first: wp.array(dtype=int), second: wp.array(dtype=int),
                  stiffness: float, rest: float, f: wp.array(dtype=wp.vec2)):
    s = wp.tid()
    a = first[s]
    b = second[s]
    d = x[a] - x[b]
    length = wp.length(d)
    fs = wp.vec2(0.0, 0.0)
    if length > 0.0:
        fs = -(length - rest) * stiffness / length * d
    wp.atomic_add(f, a, fs)
    wp.atomic_sub(f, b, fs)


@wp.kernel
def anchor_forces(x: wp.array(dtype=wp.vec2), ids: wp.array(dtype=int), anchors: wp.array(dtype=wp.vec2),
                  stiffness: float, f: wp.array(dtype=wp.vec2)):
    t = wp.tid()
    i = ids[t]
    wp.atomic_add(f, i, -stiffness * (x[i] - anchors[t]))


@wp.kernel
def integrate_forces(x: wp.array(dtype=wp.vec2), v: wp.array(dtype=wp.vec2), f: wp.array(dtype=wp.vec2),
                     inv_m: float, g: wp.vec2, dt: float, damp: float):
    """Semi-implicit Euler from the accumulated force; clears it for the next tick."""
    i = wp.tid()
    vi = v[i] + dt * (g + inv_m * f[i])
    x[i] = x[i] + dt * vi
    v[i] = damp * vi
    f[i] = wp.vec2(0.0, 0.0)


@wp.kernel
def coulomb_forces(x: wp.array(dtype=wp.vec2), q: wp.array(dtype=float), k: float, eps: float, n: int,
                   f: wp.array(dtype=wp.vec2)):
    i = wp.tid()
    xi = x[i]
    kq = k * q[i]
    fi = wp.vec2(0.0, 0.0)
    for j in range(n):
        d = xi - x[j]
        r2 = wp.dot(d, d)
        if r2 > 0.0:
            fi += kq * q[j] / ((r2 + eps) * wp.sqrt(r2)) * d
    f[i] = fi


def _vec(a):
    return wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=wp.vec2, device=DEVICE)


def _arr(a, dtype=np.float32):
    return wp.array(np.ascontiguousarray(a, dtype=dtype), dtype=float if dtype == np.float32 else int, device=DEVICE)


class WarpPeer:
    """One workload's state in Warp arrays and its tick as Warp launches (see ``peers.Peer``)."""

    label = "warp-cpu"

    def __init__(self, work: str, integrator: str, p: dict, x0, v0, dt: float, damp: float):
        wp.init()
        self.n, self.dt, self.damp = len(x0), dt, damp
        self.x, self.v = _vec(x0), _vec(v0)
        self.g = wp.vec2(*np.asarray(p.get("gravity", (0.0, 0.0)), dtype=np.float32))
        if work == "fountain":
            kernel = fountain_euler if integrator == "semi_implicit_euler" else fountain_rk4
            args = [self.x, self.v, _arr(p["inv_mass"]), _arr(p["k1"]), _arr(p["k2"]), self.g, dt, damp]
            self.launches = [(kernel, self.n, args)]
        elif work == "springs":
            f = _vec(np.zeros_like(x0))
            pairs, top = p["pairs"], p["fixed"]
            self.launches = [
                (spring_forces, len(pairs), [self.x, _arr(pairs[:, 0], np.int32), _arr(pairs[:, 1], np.int32),
                                             p["stiffness"], p["rest"], f]),
                (anchor_forces, len(top), [self.x, _arr(top, np.int32), _vec(p["anchors"]), p["stiffness"], f]),
                (integrate_forces, self.n, [self.x, self.v, f, p["inv_mass"], self.g, dt, damp])]
        else:  # charges: unit masses, gravity off
            f = _vec(np.zeros_like(x0))
            self.launches = [(coulomb_forces, self.n, [self.x, _arr(p["charges"]), p["k"], p["eps"], self.n, f]),
                             (integrate_forces, self.n, [self.x, self.v, f, 1.0, self.g, dt, damp])]

    @staticmethod
    def version() -> str:
        return wp.config.version

    def load(self, x0, v0) -> None:
        self.x.assign(np.ascontiguousarray(x0, dtype=np.float32))
        self.v.assign(np.ascontiguousarray(v0, dtype=np.float32))

    def step(self, ticks: int) -> None:
        for _ in range(ticks):
            for kernel, dim, args in self.launches:
                wp.launch(kernel, dim=dim, inputs=args, device=DEVICE)

    def sync(self) -> None:
        wp.synchronize_device(DEVICE)

    def state(self):
        return self.x.numpy(), self.v.numpy()

    def close(self) -> None:
        pass
