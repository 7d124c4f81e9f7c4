"""Particle state: the rows every tick reads and writes, in the state store's fields.

Hot data (touched every tick) is ``x``, ``v``, ``a`` with one row per integrator stage, as in the
course's RK4 design (``pos[4]``, ``vel[4]``, ``acc[4]``): row 0 is the particle's state, rows 1-3
are scratch for multi-stage integrators (and row 0 of ``a`` is the acceleration cache of
Verlet/leapfrog). Cold data (changed only when particles are added or respawned) is ``inv_mass``
and ``charge``. Forces are not stored: each particle gathers its total force in registers
(see ``forces``), so there is no force accumulator to clear and no float atomics.

Every array is a Taichi field of the process's *state store* for the world's dimension and
precision (``arena``): all worlds of that kind share the fields, each owning a run of particle
rows (from ``first``) and one world row (its gravity, its first particle row and where its header
starts). A kernel is compiled once per store version and reused by every world, whatever its size.
"""

from types import SimpleNamespace

import numpy as np
import taichi as ti

from . import arena, memory, runtime

STAGES = 4

#: Particle runs are rounded up to a multiple of this (and hold one row more than the capacity:
#: a CSR's ``offsets[i + 1]`` of the last particle stays in the world's own rows).
SLOT_ALIGN = 8


def padded_length(n: int) -> int:
    """``n`` rounded up to a whole number of ``SLOT_ALIGN`` (at least one)."""
    return max(1, -(-n // SLOT_ALIGN)) * SLOT_ALIGN


def vector_type(dim: int, real):
    return ti.types.vector(dim, real)


#: The state store's pools: the particles' rows and the worlds' rows.
PARTICLE_ARRAYS = (arena.Array("x", "vector", (STAGES,)), arena.Array("v", "vector", (STAGES,)),
                   arena.Array("a", "vector", (STAGES,)), arena.Array("inv_mass"), arena.Array("charge"),
                   arena.Array("e_kin"), arena.Array("e_pot"), arena.Array("render", "vector32"))
WORLD_ARRAYS = (arena.Array("gravity", "vector"), arena.Array("first", "int"), arena.Array("header_at", "int"))


def state_store(dim: int, real) -> arena.Store:
    """The state store of this runtime for ``dim`` and ``real``: particles, worlds and headers."""
    return arena.store(("state", dim, str(real)), lambda: arena.Store(
        f"the {dim}-D state", (arena.Pool("particles", PARTICLE_ARRAYS, 1024), arena.Pool("worlds", WORLD_ARRAYS, 64),
                               arena.Pool("header", (arena.Array("header", "int"),), 1024)), dim, real))


class ParticleState:
    """The rows of ``capacity`` particles in ``dim`` dimensions (see the module docstring).

    ``slots = padded_length(capacity + 1)`` rows from ``first``; the first ``count`` are particles.
    x, v, a: vectors of shape (STAGES, rows) (position in m, velocity in m/s, acceleration in
    m/s^2). inv_mass: 1/kg, 0 for a fixed particle. charge: C. render: f32 positions for drawing.
    e_kin, e_pot: per-particle energy shares written by the energy kernel. The world row ``world``
    holds gravity (the acceleration of every movable particle, zero when switched off), ``first``
    and where the world's header begins.
    """

    def __init__(self, capacity: int, dim: int, real):
        self.capacity, self.dim, self.real = capacity, dim, real
        self.np_real = runtime.numpy_real(real)
        self.slots = padded_length(capacity + 1)  # rows owned (>= capacity + 1)
        self.store = state_store(dim, real)
        self.store.check_cells("particles", self.slots, "capacity")
        self.first = self.store.allocate("particles", self.slots)
        self.world = self.store.allocate("worlds", 1)
        self.header, self.header_length = 0, 0
        arena.write(self.store, "first", self.world, np.array([self.first]))
        self._render_field = None
        self._generation = runtime.RUNTIME.generation

    @staticmethod
    def layout(capacity: int, dim: int, real) -> list:
        """The rows a state of ``capacity`` particles takes in the state store, declared without
        taking them (``memory``: a world's bytes are checked before it is made)."""
        slots = padded_length(capacity + 1)
        return ([memory.Array(a.name, arena.element_type(a.kind, dim, real), a.lead + (slots,) + a.trail)
                 for a in PARTICLE_ARRAYS] +
                [memory.Array(a.name, arena.element_type(a.kind, dim, real), a.lead + (1,) + a.trail)
                 for a in WORLD_ARRAYS])

    @property
    def fields(self) -> dict:
        return self.store.fields

    @property
    def alive(self) -> bool:
        """Whether the rows are still this state's: not destroyed, and no ``tq.init`` since."""
        return self.world is not None and self._generation == runtime.RUNTIME.generation

    def set_header(self, values) -> None:
        """Give the world a header run holding ``values`` (ints: its generators' bases and lengths)."""
        self._release_header()
        values = np.asarray(values, dtype=np.int32)
        self.header_length = max(1, len(values))
        self.header = self.store.allocate("header", self.header_length)
        if len(values):
            arena.write(self.store, "header", self.header, values)
        arena.write(self.store, "header_at", self.world, np.array([self.header]))

    def _release_header(self) -> None:
        if self.header_length:
            self.store.release("header", self.header, self.header_length)
            self.header_length = 0

    def destroy(self, render: bool = True) -> None:
        """Give the rows back (their store keeps them for the next world); ``render``: also destroy
        the GGUI render field's tree, if one was made."""
        if self.alive:
            self._release_header()
            self.store.release("particles", self.first, self.slots)
            self.store.release("worlds", self.world, 1)
            if render and self._render_field is not None:
                self._render_tree.destroy()
        self.world = None
        self._render_field = None

    @property
    def nbytes(self) -> int:
        """Bytes of the store this state's rows hold."""
        return self.store.bytes_for("particles", self.slots) + self.store.bytes_for("worlds", 1)

    def write_gravity(self, g) -> None:
        arena.write(self.store, "gravity", self.world, np.asarray(g, dtype=self.np_real).reshape(1, self.dim))

    def write(self, ids: np.ndarray, x, v, inv_mass, charge) -> None:
        """Set particles ``ids`` to the given state (row 0) and clear their acceleration."""
        f = self.fields
        _kernels().write(self.first, ids, x, v, inv_mass, charge, f["x"], f["v"], f["a"], f["inv_mass"], f["charge"], f["render"])

    def read_rows(self, n: int, name: str, exact: bool = False) -> np.ndarray:
        """Row 0 of ``name`` (x, v or a) for the first n particles: float64, or the world's own
        precision with ``exact``."""
        out = np.empty((n, self.dim), dtype=self.np_real)
        if n:
            _kernels().read_row0(self.first, n, self.fields[name], out)
        return out if exact else out.astype(np.float64)

    def read(self, name: str, n: int) -> np.ndarray:
        """The first n rows of a per-particle array (``inv_mass``, ``e_kin`` ...)."""
        return arena.read(self.store, name, self.first, n)

    def first_above_kinetic(self, n: int, bound: float, serial: bool) -> int:
        """Lowest index of a movable particle whose kinetic energy ``|v|^2 / (2 w)`` exceeds
        ``bound``, n if none (an integer ``atomic_min``: the same answer on every thread count)."""
        f = self.fields
        return _kernels().first_above_kinetic(self.first, n, bound, f["v"], f["inv_mass"], serial)

    def interpolate(self, n: int, remaining: float, serial: bool) -> None:
        """Render positions ``x + remaining * v`` (the course's ``interpolate``); ``serial``: on the
        launching thread (``Stages.serial``: a small world's frame pays no thread-pool wake-up)."""
        f = self.fields
        _kernels().interpolate(self.first, n, remaining, f["x"], f["v"], f["render"], serial)

    def energy_shares(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The per-particle kinetic and potential energies the last energy kernel wrote (n,)."""
        return self.read("e_kin", n), self.read("e_pot", n)

    def read_render_rows(self, n: int) -> np.ndarray:
        """The render positions (n, dim), float32."""
        return self.read("render", n)

    def render_field(self, n: int):
        """A Taichi vector field holding the render positions, for GGUI (which draws fields only):
        allocated on first use (a tree of its own), refreshed from the store on every call."""
        if self._render_field is None:
            fb = ti.FieldsBuilder()
            self._render_field = ti.Vector.field(self.dim, ti.f32)
            fb.dense(ti.i, self.slots).place(self._render_field)
            self._render_tree = fb.finalize()
        if n:
            _kernels().copy_to_field(self.first, n, self.fields["render"], self._render_field)
        return self._render_field

    def load_rows(self, x, v, a, render, inv_mass, charge) -> None:
        """Replace the world's rows: row 0 and the per-particle data of the first ``len(x)``
        particles, zero elsewhere (copies of the bits; no kernel converts anything)."""
        n = len(x)
        for name, rows in (("x", x), ("v", v), ("a", a)):
            full = np.zeros((STAGES, self.slots, self.dim), dtype=self.np_real)
            full[0, :n] = rows
            arena.write(self.store, name, self.first, full)
        full = np.zeros((self.slots, self.dim), dtype=np.float32)
        full[:n] = render
        arena.write(self.store, "render", self.first, full)
        for name, values in (("inv_mass", inv_mass), ("charge", charge)):
            full = np.zeros(self.slots, dtype=self.np_real)
            full[:n] = values
            arena.write(self.store, name, self.first, full)


# -- kernels over the state's rows (compiled once per store version) --------------------------------
#: The state kernels of the current runtime. Not module-level kernels: a kernel keeps every field it
#: was called with (its template arguments), and with them an earlier runtime's whole program.
_KERNELS = runtime.RuntimeCache()


def _kernels():
    return _KERNELS.get("state", _make_kernels)


def _make_kernels() -> SimpleNamespace:
    """The state's read/write kernels (fields as template arguments: compiled per store version)."""
    @ti.kernel
    def _write(first: ti.i32, ids: ti.types.ndarray(), x: ti.types.ndarray(), v: ti.types.ndarray(),
               inv_mass: ti.types.ndarray(), charge: ti.types.ndarray(), xs: ti.template(), vs: ti.template(),
               accs: ti.template(), inv_masses: ti.template(), charges: ti.template(), render: ti.template()):
        for t in range(ids.shape[0]):
            i = first + ids[t]
            for d in ti.static(range(xs.n)):
                xs[0, i][d] = x[t, d]
                vs[0, i][d] = v[t, d]
                accs[0, i][d] = 0.0
                render[i][d] = ti.cast(x[t, d], ti.f32)
            inv_masses[i] = inv_mass[t]
            charges[i] = charge[t]

    @ti.kernel
    def _read_row0(first: ti.i32, n: ti.i32, row: ti.template(), out: ti.types.ndarray()):
        for i in range(n):
            for d in ti.static(range(row.n)):
                out[i, d] = row[0, first + i][d]

    @ti.kernel
    def _first_above_kinetic(first: ti.i32, n: ti.i32, bound: float, v: ti.template(), inv_mass: ti.template(),
                             serial: ti.template()) -> ti.i32:
        found = n
        ti.loop_config(serialize=serial)
        for i in range(n):
            w = inv_mass[first + i]
            vi = v[0, first + i]
            if w > 0 and 0.5 * vi.dot(vi) > bound * w:
                ti.atomic_min(found, i)
        return found

    @ti.kernel
    def _interpolate(first: ti.i32, n: ti.i32, remaining: float, x: ti.template(), v: ti.template(),
                     render: ti.template(), serial: ti.template()):
        ti.loop_config(serialize=serial)
        for i in range(first, first + n):
            render[i] = ti.cast(x[0, i] + remaining * v[0, i], ti.f32)

    @ti.kernel
    def _copy_to_field(first: ti.i32, n: ti.i32, render: ti.template(), field: ti.template()):
        for i in range(n):
            field[i] = render[first + i]

    return SimpleNamespace(write=_write, read_row0=_read_row0, first_above_kinetic=_first_above_kinetic,
                           interpolate=_interpolate, copy_to_field=_copy_to_field)
