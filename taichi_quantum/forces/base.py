"""What every force generator shares: declared parameters, the binding to a world, its registry rows.

A generator is made from NumPy data (``Drag(ids, k1, k2)`` ...), checked at once, and bound to a
world by ``World.add``, which checks the ids against the world and gives the generator rows in its
class's *store* (``arena``): Taichi fields shared by every instance of the class in the process
(per dimension and precision), declared once on the class by pool (:attr:`ForceGenerator.POOLS`).
An instance owns a run of rows in each pool (its springs, its members, one row per particle of its
world ...); their bases and lengths are in its world's header, so the kernels, compiled once per
*structure* (the generator kinds in their order, precision, dimension ...), serve every world of
that structure. Indices stored in a registry are the store's own rows (a spring's ends are particle
rows of the state store, a CSR's offsets rows of the entry pool): runs never move, so a gather
reads them as they are. Each generator provides ``ti.func``s that the integrators' stage kernels
call, all taking the world's frame ``d`` first (the state fields and the world row ``d.w``); a
generator reads its own fields through ``p = ti.static(self.view(d))`` (``p.offsets[...]``), its
runs through :meth:`ForceGenerator.span` and :meth:`ForceGenerator.row`, and the particles'
through ``d`` (``d.x[s, j]``, ``j`` a particle row):

* ``force(d, i, xi, vi, s)``: the total force this generator puts on particle ``i`` whose position
  and velocity (stage row ``s``) are ``xi`` and ``vi``; other particles are read from row ``s``.
  Forces are *gathered* per particle (springs through a CSR adjacency, magnetism over all members),
  never scattered with float atomics, so sums run in a fixed order and results are bitwise
  reproducible on any thread count.
* ``prepare(d, s, serial)`` and ``prepared_force(d, i, xi, vi, s)`` (coupled generators): ``prepare``
  is one parallel loop over the generator's entries that evaluates, once, what several particles
  share at stage row ``s`` (a spring's force, needed by both its ends); the integrators' stages run
  it before each loop that gathers forces at row ``s``, and ``prepared_force`` then gathers those
  results. By default ``prepare`` does nothing and ``prepared_force`` is ``force``. ``force`` itself
  needs no ``prepare`` (the implicit solver calls it directly). What ``prepare`` stores may depend
  only on the positions of row ``s``: a stage may gather at another velocity than row ``s``'s (the
  kicks' extrapolated or iterated velocities), and a fused loop (no coupled generator) never calls it.
* ``potential(d, i)``: particle ``i``'s share of the generator's potential energy at row 0 (a pair
  energy is split half to each end). ``prepare_potential(d, serial)`` runs before the energy loop
  (by default nothing; ``Magnetism`` with ``theta > 0`` builds its tree there).
* springs only: ``prepare_jacobian(d, s, serial)`` (each spring's clamped force Jacobian, once per
  implicit tick), then ``jacobian_apply(d, i, dx, s)`` and ``jacobian_diagonal(d, i, s)``, that
  Jacobian applied to a displacement array and its diagonal block, gathered the same way; the
  ``implicit_euler`` integrator uses them without assembling a matrix.

The kernels are compiled from a *code twin* of the first generator of a structure
(:meth:`ForceGenerator.code_twin`: its class, slot, precision, dimension and ``static_code()``, no
data), so a ``ti.func`` can read nothing of one world's data at compile time: sizes and parameters
are array contents, read at run time.

Parameters a user changes at run time are :class:`Parameter` descriptors: declared once, each gives
the copy-out getter and the check-then-write setter, and lives in an array, so setting it never
recompiles a kernel.
"""

import copy
from collections import namedtuple
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np
import taichi as ti

from .. import _checks, arena, memory
from ..state import ParticleState


def incidence(owners: np.ndarray, capacity: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR of entries grouped by owning particle: ``offsets`` (capacity + 1) and entry ``order``.

    A stable sort keeps each particle's entries in registration order, so the gather order (and the
    floating-point sum) is fixed.
    """
    order = np.argsort(owners, kind="stable")
    counts = np.bincount(owners, minlength=capacity)
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int32), order.astype(np.int32)


def per_item(low: float = 0.0):
    """Parameter check: a scalar broadcast to, or one value per, registry entry; each >= ``low``."""
    return lambda gen, value, name: _checks.per_item(value, name, gen.size, low)


def real(low: float | None = None):
    """Parameter check: one finite real number (>= ``low`` if given)."""
    return lambda gen, value, name: _checks.scalar(value, name, low)


def same_shape(gen, value, name):
    """Parameter check: a finite array of the shape the parameter already has."""
    return _checks.real_array(value, name, getattr(gen, "_" + name).shape)


class Copied:
    """A value of the registry a generator was made from, read-only: reading returns a copy of a
    NumPy array (so callers cannot change a registry behind the world's back); assigning raises."""

    def __init__(self, doc: str):
        self.__doc__ = doc

    def __set_name__(self, owner, name: str) -> None:
        self.name, self.slot = name, "_" + name

    def __get__(self, gen, owner=None):
        if gen is None:
            return self
        value = getattr(gen, self.slot)
        return value.copy() if isinstance(value, np.ndarray) else value

    def __set__(self, gen, value) -> None:
        raise AttributeError(f"{type(gen).__name__}.{self.name} cannot be set")


class Parameter(Copied):
    """A generator parameter, declared once on the class.

    ``gen.name`` returns a copy of the value (:class:`Copied`); ``gen.name = value`` runs
    ``check(gen, value, name)`` (which raises ``TypeError``/``ValueError`` before anything
    changes), then stores it and, once the generator is bound, rewrites its fields: the one array
    named ``array`` (laid out as its pool says, :meth:`ForceGenerator.write_array`), else
    ``write(gen)`` (a function of the generator, for a parameter that fills several arrays), else
    the whole registry (``gen._upload()``).
    """

    def __init__(self, check: Callable, write: Callable[["ForceGenerator"], None] | None = None, doc: str = "",
                 *, array: str | None = None):
        if write is not None and array is not None:
            raise TypeError("a Parameter takes write or array, not both")
        self.check, self.write, self.array, self.__doc__ = check, write, array, doc

    def __set__(self, gen, value) -> None:
        gen._set(self, self.check(gen, value, self.name))


class Revisions:
    """How many parameter writes a world's generators have had: each write adds one; the world
    reads the count before its next tick (``Registry.behind``). Data, not a callback: a write never
    runs the world's code."""

    __slots__ = ("count",)

    def __init__(self):
        self.count = 0


@dataclass(frozen=True)
class Binding:
    """What a generator sees of the world it joined: the particle fields, the particle count, the
    positions (for defaults taken at add time) and the world's :class:`Revisions`, which a
    parameter write counts in. Nothing goes back up."""

    state: ParticleState
    count: Callable[[], int]
    positions: Callable[[], np.ndarray]
    revisions: Revisions


@lru_cache(maxsize=None)
def _view_type(names: tuple):
    """The namedtuple a generator's ``view`` returns (a tuple, so ``ti.static`` accepts it)."""
    return namedtuple("ArrayView", names)


def generator_store(cls, dim: int, real) -> arena.Store:
    """The store of generator class ``cls``'s pools for this runtime, ``dim`` and ``real``."""
    return arena.store(("generator", cls, dim, str(real)), lambda: arena.Store(
        f"{cls.__name__}'s registry", tuple(arena.Pool(name, arrays) for name, arrays in cls.POOLS.items()), dim, real))


#: The values of :attr:`ForceGenerator.implicit_role`.
IMPLICIT_ROLES = ("jacobian", "explicit", None)
#: The functions a generator of ``implicit_role = "jacobian"`` gives (and, when coupled, the second set).
JACOBIAN_FUNCTIONS = ("prepare_jacobian", "jacobian_apply", "jacobian_diagonal")
COUPLING_FUNCTIONS = ("coupling", "add_coupling_blocks")


class ForceGenerator:
    """Base of all generators: binding to one world, registry rows, run-time parameter writes."""

    def __init_subclass__(cls, **kwargs):
        """A class's declared capabilities are checked when it is defined: its pools, its implicit
        role and the functions that role needs. Every subclass is made ``ti.data_oriented``."""
        super().__init_subclass__(**kwargs)
        if cls.implicit_role not in IMPLICIT_ROLES:
            raise TypeError(f"{cls.__name__}.implicit_role must be one of {IMPLICIT_ROLES}, got {cls.implicit_role!r}")
        if cls.implicit_role == "jacobian":
            needed = JACOBIAN_FUNCTIONS + (COUPLING_FUNCTIONS if cls.coupled else ())
            missing = [name for name in needed if getattr(cls, name, None) is None]
            if missing:
                raise TypeError(f"{cls.__name__} declares implicit_role = 'jacobian' but does not define "
                                f"{', '.join(missing)}")
        for pool, arrays in cls.POOLS.items():
            if not all(isinstance(a, arena.Array) for a in arrays):
                raise TypeError(f"{cls.__name__}.POOLS[{pool!r}] must hold arena.Array declarations")
        ti.data_oriented(cls)  # see Integrator.__init_subclass__: a class need not be decorated itself

    #: The registry's arrays by pool, declared once on the class (``arena.Array``s): every instance
    #: owns a run of rows of each pool, of the lengths :meth:`lengths` gives. A pool named
    #: ``"particles"`` has one row per particle slot of the world (read at :meth:`row`).
    POOLS: dict = {}

    #: True when the force on a particle reads other particles' positions (springs, magnetism):
    #: such forces need all positions of a stage to be final before anyone moves.
    coupled = False

    #: True when ``prepare`` is too big to inline at every force evaluation of a tick (the Coulomb
    #: tree's build and walk): a parallel tick then runs every generator's ``prepare`` as one kernel
    #: of its own, compiled once per structure, between segments of the tick (``TickKernels``).
    prepare_in_own_kernel = False

    #: True when the force depends on the particle's velocity (drag): integrators that need the
    #: velocity at the positions' time (Forest-Ruth's symmetric kicks) then iterate for it.
    velocity_dependent = False

    #: What ``implicit_euler`` does with this generator (``IMPLICIT_ROLES``): ``"jacobian"``, its
    #: stiffness joins the linear solve (it gives ``prepare_jacobian``, ``jacobian_apply`` and
    #: ``jacobian_diagonal``, and, when ``coupled``, ``coupling`` and ``add_coupling_blocks``);
    #: ``"explicit"``, its force enters the right-hand side only (weak or dense forces: drag,
    #: magnetism); ``None``, not declared: a world holding it refuses ``implicit_euler``.
    implicit_role = None

    #: The constructor's parameters as the snapshot stores them: (name, kind), kind ``"ids"``
    #: (an int64 array), ``"array"`` (float64) or ``"scalar"`` (a float).
    snapshot_fields: tuple = ()

    #: What the particle ids are called in messages (``"pairs"`` for springs).
    ids_name = "ids"

    def __init__(self):
        self._binding: Binding | None = None
        self._runs: arena.Runs | None = None  # its store's runs, once bound
        self.slot = ""  #: this generator's position in its world's structure (``g0``, ``g1`` ...)

    @property
    def size(self) -> int:
        """Number of registry entries (particles, springs): the length of per-entry parameters."""
        return len(self._ids)

    ids = Copied("Particle ids this generator acts on (a copy).")

    # -- binding (called by World.add) ---------------------------------------------------------
    def check_binding(self, count: int, dim: int) -> None:
        """Raise if this generator cannot join a world of ``count`` particles in ``dim``
        dimensions; changes nothing."""
        if self._binding is not None:
            raise ValueError(f"this {type(self).__name__} is already added to a world")
        _checks.ids_in_world(self._ids, f"{type(self).__name__} {self.ids_name}", count)

    def bind(self, binding: Binding) -> None:
        """Take this generator's rows and fill them (only after ``check_binding`` passed)."""
        state = binding.state
        self._real, self._dim = state.real, state.dim
        store = generator_store(type(self), state.dim, state.real)
        lengths = self.lengths(state.slots)
        for pool, length in lengths.items():
            store.check_cells(pool, length, f"{type(self).__name__} {self.ids_name}")
        self._binding, self._state, self._store = binding, state, store
        self._runs = arena.Runs(store, lengths)
        self._upload()

    def destroy(self) -> None:
        """Give the rows back (``World.close`` calls this)."""
        if self._runs is not None and self._state.world is not None:
            self._runs.release()
        self._runs = None

    @property
    def nbytes(self) -> int:
        """Bytes of its store's fields this generator's rows hold (0 before it is added)."""
        return 0 if self._runs is None else self._runs.nbytes

    def lengths(self, slots: int) -> dict:
        """Rows of each pool (``POOLS``) this instance needs in a world of ``slots`` particle rows."""
        raise NotImplementedError

    def lengths_in(self, slots: int, dim: int, real) -> dict:
        """:meth:`lengths` before binding, for a world of ``slots`` rows, ``dim`` and ``real`` (asked
        of a throw-away copy, so this generator is unchanged)."""
        probe = copy.copy(self)
        probe._dim, probe._real = dim, real
        return probe.lengths(slots)

    def declared(self, slots: int, dim: int, real) -> list:
        """The runs (``memory.Array``) that binding to a world of ``slots`` particle rows in ``dim``
        dimensions and precision ``real`` would take, without taking them (``World.add`` checks the
        memory with it before ``bind``)."""
        lengths = self.lengths_in(slots, dim, real)
        return [memory.Array(a.name, arena.element_type(a.kind, dim, real), a.lead + (lengths[pool],) + a.trail)
                for pool, arrays in self.POOLS.items() for a in arrays]

    def layout(self, slots: int, dim: int, real) -> tuple[list, list]:
        """The store runs and arrays (``arena.require``'s arguments) that binding to a world of
        ``slots`` particle rows would take, without taking them."""
        return ([(generator_store(type(self), dim, real), self.lengths_in(slots, dim, real))],
                self.declared(slots, dim, real))

    def _upload(self) -> None:
        """Fill this instance's rows (at ``bind``, and when a parameter without ``array`` or ``write``
        changes): here its parameters' arrays; a class with other arrays writes them, then calls this."""
        self._write_parameters()

    @property
    def store(self) -> arena.Store:
        """Its class's store (bound generators only)."""
        return self._store

    def base(self, pool: str) -> int:
        """The first row of this instance's run of ``pool`` (bound generators only)."""
        return self._runs.bases[pool]

    def header(self) -> list[int]:
        """This generator's part of its world's header: each pool's base and length, in ``POOLS`` order."""
        return [v for pool in self.POOLS for v in (self._runs.bases[pool], self._runs.lengths[pool])]

    def _write(self, name: str, values) -> None:
        """Copy ``values`` into this instance's rows of array ``name`` (converted to its type; shorter
        is zero-padded to the run)."""
        pool, decl = self._find(name)
        base, length = self._runs.bases[pool], self._runs.lengths[pool]
        dtype = arena.numpy_type(decl.kind, self._real)
        full = np.zeros((length,) + decl.trail + arena.element_shape(decl.kind, self._dim), dtype=dtype)
        values = np.asarray(values, dtype=dtype)
        full[:len(values)] = values
        arena.write(self._store, name, base, full)

    @classmethod
    def _find(cls, name: str):
        for pool, arrays in cls.POOLS.items():
            for decl in arrays:
                if decl.name == name:
                    return pool, decl
        raise KeyError(f"{cls.__name__} has no array {name!r}")

    # -- what the world's kernels see --------------------------------------------------------------
    def static_code(self) -> dict:
        """Attributes (beyond class, precision and dimension) that change this generator's compiled
        code; they are part of the world's structure key and copied to the code twin."""
        return {}

    def structure(self) -> tuple:
        """This generator's part of the world's structure key (what its compiled code depends on):
        its class, its store's version and ``static_code()``."""
        return (type(self), self._store.version, tuple(sorted(self.static_code().items())))

    def code_twin(self, slot: str, column: int, serial: bool = False) -> "ForceGenerator":
        """A data-free object of this class that the structure's kernels are compiled from: the
        ``slot``, precision, dimension, its store's current fields, where its bases start in the
        world header (``column``), ``static_code()`` and whether the structure runs serially
        (``_serial``: a generator may then compile smaller code with the same arithmetic), nothing
        of this world."""
        twin = object.__new__(type(self))
        twin.slot, twin._real, twin._dim, twin._serial = slot, self._real, self._dim, serial
        twin._fields = dict(self._store.fields)
        twin._columns = {pool: column + 2 * k for k, pool in enumerate(self.POOLS)}
        twin.__dict__.update(self.static_code())
        return twin

    def view(self, d):
        """This generator's fields by their own names (in Taichi scope: call as
        ``p = ti.static(self.view(d))``; only on a code twin)."""
        return _view_type(tuple(self._fields))(*self._fields.values())

    @ti.func
    def span(self, d: ti.template(), pool: ti.template()):
        """(first, end) rows of this instance's run of ``pool`` in the world of frame ``d``."""
        at = d.header_at[d.w] + ti.static(self._columns[pool])
        first = d.header[at]
        return first, first + d.header[at + 1]

    @ti.func
    def row(self, d: ti.template(), i):
        """The row of particle row ``i`` in this instance's ``"particles"`` pool."""
        return i - d.first_row[d.w] + d.header[d.header_at[d.w] + ti.static(self._columns["particles"])]

    @ti.func
    def one(self, d: ti.template()):
        """The row of this instance's per-instance values (its ``"instance"`` pool, one row)."""
        return d.header[d.header_at[d.w] + ti.static(self._columns["instance"])]

    def _set(self, param: Parameter, value) -> None:
        """Store a checked parameter: before binding only the NumPy copy changes; after, the
        generator's fields are rewritten as the parameter says, and the write is counted in the
        world's ``Revisions``."""
        bound = self._binding is not None
        if bound and (self._runs is None or not self._state.alive):
            raise RuntimeError(f"the world of this {type(self).__name__} is closed (or tq.init() was called again)")
        setattr(self, param.slot, value)
        if bound:
            if param.array is not None:
                self.write_array(param.array, value)
            elif param.write is not None:
                param.write(self)
            else:
                self._upload()
            self._binding.revisions.count += 1

    def write_array(self, name: str, values) -> None:
        """Fill array ``name`` from a parameter's value, laid out by its pool: one value per id
        into the world's particle rows (``"particles"``), the instance's one row (``"instance"``),
        or one row per entry (any other pool)."""
        pool, _ = self._find(name)
        if pool == "particles":
            values = self._per_particle(values)
        elif pool == "instance":
            values = np.asarray(values)[None]
        self._write(name, values)

    def _write_parameters(self) -> None:
        """Fill the array of every parameter declared with ``array`` from its value (an ``_upload``
        calls this for its share of the registry)."""
        for name in self.parameters():
            param = getattr(type(self), name)
            if param.array is not None:
                self.write_array(param.array, getattr(self, param.slot))

    def _per_particle(self, values: np.ndarray) -> np.ndarray:
        """A run of the world's particle rows holding ``values`` at this generator's ids, zero elsewhere."""
        full = np.zeros(self._state.slots, dtype=np.float64)
        full[self._ids] = values
        return full

    @classmethod
    def example(cls, ids: np.ndarray, x: np.ndarray) -> "ForceGenerator":
        """A representative instance over the particles ``ids`` at positions ``x`` (one row per id):
        the every-generator world (``builders.every_generator_world``) and the tests that enumerate
        ``GENERATORS`` build one of each generator this way."""
        raise NotImplementedError(f"{cls.__name__} has no example")

    @classmethod
    def parameters(cls) -> tuple[str, ...]:
        """The names of the run-time parameters (the :class:`Parameter` descriptors)."""
        return tuple(name for klass in reversed(cls.__mro__) for name, attr in vars(klass).items()
                     if isinstance(attr, Parameter))

    def checkpoint(self) -> dict:
        """The constructor's arguments, as the snapshot stores them (see ``snapshot_fields``)."""
        return {name: np.asarray(getattr(self, name), dtype=np.int64 if kind == "ids" else np.float64)
                for name, kind in self.snapshot_fields}

    def entries(self) -> int:
        """How many force terms one evaluation gathers (the work of a tick, for ``Stages.serial``)."""
        return self.size

    # -- what the divergence monitor asks -----------------------------------------------------
    def max_frequency_squared(self, inv_mass: np.ndarray) -> float:
        """An upper bound of omega^2 (1/s^2) this generator's stiffness gives a particle (0: none)."""
        return 0.0

    def max_damping_rate(self, inv_mass: np.ndarray) -> float:
        """The largest linear drag rate k1/m (1/s) it puts on a particle (0: none)."""
        return 0.0

    @ti.func
    def prepare(self, d: ti.template(), s, serial: ti.template()):
        """Evaluate what the entries share at stage row ``s`` (nothing here; see the module docstring).
        ``serial``: run the loop on the launching thread (``Stages.serial``)."""
        pass

    @ti.func
    def prepare_potential(self, d: ti.template(), serial: ti.template()):
        """Evaluate what the entries' ``potential`` shares at row 0, before the energy loop (nothing
        here)."""
        pass

    @ti.func
    def prepared_force(self, d: ti.template(), i, xi, vi, s):
        """The force on particle ``i`` at row ``s`` once ``prepare(s)`` ran (here: ``force``)."""
        return self.force(d, i, xi, vi, s)

    @ti.func
    def potential(self, d: ti.template(), i):
        return ti.cast(0.0, self._real)
