"""Particle state: the fields every tick reads and writes.

Hot data (touched every tick) is ``x``, ``v``, ``a`` with one row per integrator stage, as in the
course's RK4 design (``pos[4]``, ``vel[4]``, ``acc[4]``): row 0 is the particle's state, rows 1-3
are scratch for multi-stage integrators (and row 0 of ``a`` is the acceleration cache of
Verlet/leapfrog). Cold data (changed only when particles are added or respawned) is ``inv_mass``
and ``charge``. Forces are not stored: each particle gathers its total force in registers
(see ``forces``), so there is no force accumulator to clear and no float atomics.
"""

import numpy as np
import taichi as ti

STAGES = 4

#: Field lengths are rounded up to a multiple of this: Taichi's Vulkan backend misplaces the fields
#: that follow an odd-length 32-bit field in a tree that also holds 64-bit ones (measured with
#: lavapipe: the last particle's springs were lost with f64 and an even capacity).
SLOT_ALIGN = 8


def padded_length(n: int) -> int:
    """``n`` rounded up to a whole number of ``SLOT_ALIGN`` (at least one)."""
    return max(1, -(-n // SLOT_ALIGN)) * SLOT_ALIGN


@ti.data_oriented
class ParticleState:
    """Fields of ``capacity`` particles in ``dim`` dimensions, all in one SNode tree.

    Fields are ``slots = padded_length(capacity)`` long; the first ``count`` entries are particles.
    x, v, a: vector fields of shape (STAGES, slots) (position in m, velocity in m/s, acceleration
    in m/s^2). inv_mass: (capacity,), 1/kg, 0 for a fixed particle. charge: (capacity,).
    render: (capacity,) f32 positions for drawing. e_kin, e_pot: (capacity,) per-particle energy
    shares written by the energy kernel. gravity: 0-d, the acceleration
    applied to every movable particle (zero when gravity is switched off).
    """

    def __init__(self, capacity: int, dim: int, real):
        self.capacity, self.dim, self.real = capacity, dim, real
        self.np_real = "float64" if real == ti.f64 else "float32"
        self.slots = slots = padded_length(capacity)  # allocated length (>= capacity)
        fb = ti.FieldsBuilder()
        self.x = ti.Vector.field(dim, real)
        self.v = ti.Vector.field(dim, real)
        self.a = ti.Vector.field(dim, real)
        fb.dense(ti.ij, (STAGES, slots)).place(self.x)
        fb.dense(ti.ij, (STAGES, slots)).place(self.v)
        fb.dense(ti.ij, (STAGES, slots)).place(self.a)
        self.inv_mass = ti.field(real)
        self.charge = ti.field(real)
        self.e_kin = ti.field(real)
        self.e_pot = ti.field(real)
        # One array each for the hot per-particle scalars: a tick that reads inv_mass (or the
        # all-pairs loop that reads charge) moves 4 bytes per particle, not a 16-byte struct.
        fb.dense(ti.i, slots).place(self.inv_mass)
        fb.dense(ti.i, slots).place(self.charge)
        fb.dense(ti.i, slots).place(self.e_kin, self.e_pot)
        self.render = ti.Vector.field(dim, ti.f32)
        fb.dense(ti.i, slots).place(self.render)
        self.gravity = ti.Vector.field(dim, real)  # the effective gravity (zero when switched off)
        fb.place(self.gravity)
        self._tree = fb.finalize()

    def destroy(self) -> None:
        """Free the fields (Taichi can hold only a few hundred SNode trees per process)."""
        if self._tree is not None:
            self._tree.destroy()
            self._tree = None

    @ti.kernel
    def write(self, ids: ti.types.ndarray(), x: ti.types.ndarray(), v: ti.types.ndarray(),
              inv_mass: ti.types.ndarray(), charge: ti.types.ndarray()):
        """Set particles ``ids[t]`` to the given state (row 0) and clear their acceleration."""
        for t in range(ids.shape[0]):
            i = ids[t]
            for d in ti.static(range(self.dim)):
                self.x[0, i][d] = x[t, d]
                self.v[0, i][d] = v[t, d]
            self.a[0, i] = ti.Vector.zero(self.real, self.dim)
            self.inv_mass[i] = inv_mass[t]
            self.charge[i] = charge[t]
            self.render[i] = ti.cast(self.x[0, i], ti.f32)

    @ti.kernel
    def read(self, n: ti.i32, row: ti.template(), out: ti.types.ndarray()):
        """Copy row 0 of ``row`` (one of x, v, a) for the first n particles into ``out`` (n, dim)."""
        for i in range(n):
            for d in ti.static(range(self.dim)):
                out[i, d] = row[0, i][d]

    @ti.kernel
    def first_above_kinetic(self, n: ti.i32, bound: float, serial: ti.template()) -> ti.i32:
        """Lowest index of a movable particle whose kinetic energy ``|v|^2 / (2 w)`` exceeds
        ``bound``, n if none (an integer ``atomic_min``: the same answer on every thread count)."""
        first = n
        ti.loop_config(serialize=serial)
        for i in range(n):
            w = self.inv_mass[i]
            if w > 0 and 0.5 * self.v[0, i].dot(self.v[0, i]) > bound * w:
                ti.atomic_min(first, i)
        return first

    @ti.kernel
    def read_render(self, n: ti.i32, out: ti.types.ndarray()):
        for i in range(n):
            for d in ti.static(range(self.dim)):
                out[i, d] = self.render[i][d]

    @ti.kernel
    def interpolate(self, n: ti.i32, remaining: ti.f64, serial: ti.template()):
        """Render positions ``x + remaining * v`` (the course's ``interpolate``); ``serial``: on the
        launching thread (``Stages.serial``: a small world's frame pays no thread-pool wake-up)."""
        ti.loop_config(serialize=serial)
        for i in range(n):
            self.render[i] = ti.cast(self.x[0, i] + ti.cast(remaining, self.real) * self.v[0, i], ti.f32)

    def read_rows(self, n: int, row, exact: bool = False) -> np.ndarray:
        """Row 0 of ``row`` (x, v or a) for the first n particles: float64, or the world's own
        precision with ``exact``."""
        out = np.empty((n, self.dim), dtype=self.np_real)
        if n:
            self.read(n, row, out)
        return out if exact else out.astype(np.float64)

    def energy_shares(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The per-particle kinetic and potential energies the last energy kernel wrote (n,)."""
        return self.e_kin.to_numpy()[:n], self.e_pot.to_numpy()[:n]

    def read_render_rows(self, n: int) -> np.ndarray:
        """The render positions (n, dim), float32."""
        out = np.empty((n, self.dim), dtype=np.float32)
        if n:
            self.read_render(n, out)
        return out

    def load_rows(self, x, v, a, render, inv_mass, charge) -> None:
        """Replace whole fields: row 0 and the per-particle data of the first ``len(x)`` particles,
        zero elsewhere (``from_numpy`` copies the bits; no kernel converts anything)."""
        n = len(x)
        for field, rows in ((self.x, x), (self.v, v), (self.a, a)):
            full = np.zeros(field.shape + (self.dim,), dtype=self.np_real)
            full[0, :n] = rows
            field.from_numpy(full)
        full = np.zeros(self.render.shape + (self.dim,), dtype=np.float32)
        full[:n] = render
        self.render.from_numpy(full)
        for field, values in ((self.inv_mass, inv_mass), (self.charge, charge)):
            full = np.zeros(field.shape, dtype=self.np_real)
            full[:n] = values
            field.from_numpy(full)
