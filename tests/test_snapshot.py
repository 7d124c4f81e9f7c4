"""Snapshots: world.save / tq.World.load restore everything, continue bitwise, reject bad files."""
import json
import os
import zipfile

import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum import snapshot
from taichi_quantum.particles import Particles

from helpers import random_world


def build(make_world, integrator: str, dim: int = 2):
    """helpers.random_world (every generator kind, gravity, damping, one fixed particle, spare
    capacity) with a clock and a divergence check of its own for the snapshot to carry."""
    return random_world(make_world, np.random.default_rng(7), integrator, dim=dim, n=10, damping=0.7, spare=3,
                        delta=1 / 120, max_ticks_per_frame=5, check_every=7)


def advance(world, frames: int = 6) -> None:
    """Mixed use of the clock: odd frame times (interpolation, dropped ticks) and direct ticks."""
    for i in range(frames):
        world.simulate(1 / 60 + (0.05 if i == 3 else 0.0))
        world.tick(1 / 300)


def state_bytes(world) -> tuple:
    return (world.positions().tobytes(), world.velocities().tobytes(), world.render_positions().tobytes(),
            world.masses().tobytes(), world.charges().tobytes())


@pytest.fixture
def loaded():
    """tq.World.load, closing the loaded worlds after the test."""
    worlds = []

    def load(path, cls=tq.World):
        world = cls.load(path)
        worlds.append(world)
        return world

    yield load
    for world in worlds:
        world.close()


@pytest.mark.parametrize("integrator", tq.INTEGRATORS)
def test_restored_world_continues_bitwise(make_world, loaded, tmp_path, integrator):
    world = build(make_world, integrator)
    advance(world)
    assert world.dropped_time > 0  # the long frame hit the tick cap: that counter is saved too
    path = tmp_path / "snap.npz"
    world.save(path)
    copy = loaded(path)
    assert state_bytes(copy) == state_bytes(world)
    assert copy.energy() == world.energy()
    for w in (world, copy):
        advance(w, 9)
    assert state_bytes(copy) == state_bytes(world)
    clock = ("time", "tick_time", "ticks", "dropped_time")  # time and tick_time as exact fractions
    assert [copy.to_checkpoint()[0][k] for k in clock] == [world.to_checkpoint()[0][k] for k in clock]
    assert copy.energy() == world.energy()


def test_leapfrog_phase_and_cache_are_saved(make_world, loaded, tmp_path):
    world = build(make_world, "leapfrog")
    world.tick(0.01)
    settings, rows, _ = world.to_checkpoint()
    assert (settings["lead"], settings["acc_valid"]) == (0.005, True)
    world.save(tmp_path / "s.npz")
    copy = loaded(tmp_path / "s.npz")
    copy_settings, copy_rows, _ = copy.to_checkpoint()
    assert (copy_settings["lead"], copy_settings["acc_valid"]) == (0.005, True)
    # raw stored (leading) velocities and the acceleration cache, not only the synchronised ones
    for row in ("v", "a"):
        assert copy_rows[row].tobytes() == rows[row].tobytes()


def small(make_world, integrator: str):
    """Three particles under a fixed charge and drag, gravity on: few kernels to compile."""
    world = make_world(capacity=4, integrator=integrator, delta=1 / 100)
    ids = world.add_particles(np.array([[0.0, 1.0], [1.0, 0.5], [-0.5, -1.0]]),
                              np.array([[0.3, 0.0], [0.0, -0.2], [0.1, 0.1]]), masses=[1.0, 2.0, 0.5])
    world.add(tq.FixedMagnetism(ids, position=(0.0, 0.0), charge=1.0, k=0.5, eps=1e-2))
    world.add(tq.Drag(ids[:2], k1=0.1, k2=0.05))
    return world


@pytest.mark.parametrize("integrator", tq.INTEGRATORS)
def test_parameter_set_before_the_loaded_worlds_first_tick(make_world, loaded, tmp_path, integrator):
    """The loaded-leapfrog crash: a loaded world that had ticked (leapfrog: a velocity lead, no stages built yet)
    takes a generator parameter before its first tick, and continues bitwise like the original
    given the same change (the lead is taken out with the saved acceleration)."""
    world = small(make_world, integrator)
    world.run(7)
    world.save(tmp_path / "s.npz")
    copy = loaded(tmp_path / "s.npz")
    for w in (world, copy):
        w.generators[0].charge = -0.5  # the first call on the loaded world
    assert copy.to_checkpoint()[0]["lead"] == world.to_checkpoint()[0]["lead"] == 0.0
    assert state_bytes(copy) == state_bytes(world)
    for w in (world, copy):
        w.run(5)
    assert state_bytes(copy) == state_bytes(world)
    assert copy.energy() == world.energy()


FIRST_CALLS = {
    "charge": lambda w: setattr(w.generators[0], "charge", 2.0),
    "position": lambda w: setattr(w.generators[0], "position", (0.5, 0.5)),
    "drag": lambda w: setattr(w.generators[1], "k1", 0.3),
    "gravity": lambda w: setattr(w, "gravity", (0.0, -1.0)),
    "gravity_enabled": lambda w: setattr(w, "gravity_enabled", False),
    "integrator": lambda w: setattr(w, "integrator", "rk4"),
    "add_particles": lambda w: w.add_particles(np.array([[2.0, 2.0]])),
    "respawn": lambda w: w.respawn([1], np.array([[0.0, 2.0]])),
    "add": lambda w: w.add(tq.Drag([0], k1=0.2)),
}


@pytest.mark.parametrize("call", FIRST_CALLS)
def test_every_change_before_a_loaded_leapfrog_worlds_first_tick(make_world, loaded, tmp_path, call):
    """Each call that changes the forces or the state, first on a loaded leapfrog world (which
    holds a velocity lead): no error, and the same synchronised velocities as on the original."""
    world = small(make_world, "leapfrog")
    world.run(3)
    world.save(tmp_path / "s.npz")
    copy = loaded(tmp_path / "s.npz")
    assert copy.to_checkpoint()[0]["lead"] == 0.005
    for w in (world, copy):
        FIRST_CALLS[call](w)
    assert copy.to_checkpoint()[0]["lead"] == 0.0
    assert state_bytes(copy) == state_bytes(world)


def test_settings_and_generators_round_trip(make_world, loaded, tmp_path):
    world = build(make_world, "rk4", dim=3)
    world.gravity_enabled = False
    world.delta = None
    world.energy_growth_limit = 1e4
    world.solver.tolerance, world.solver.max_iterations = 1e-9, 33
    world.tick(0.01)
    world.save(tmp_path / "s.npz")
    copy = loaded(tmp_path / "s.npz")
    for name in ("capacity", "dim", "count", "integrator", "gravity_enabled", "damping", "delta",
                 "max_ticks_per_frame", "check_every", "energy_growth_limit", "time", "tick_time", "ticks"):
        assert getattr(copy, name) == getattr(world, name), name
    assert np.array_equal(copy.gravity, world.gravity)
    assert (copy.solver.tolerance, copy.solver.max_iterations) == (1e-9, 33)
    assert [type(g) for g in copy.generators] == [type(g) for g in world.generators]
    for mine, theirs in zip(world.generators, copy.generators):
        for param, _ in type(mine).snapshot_fields:
            assert np.array_equal(getattr(mine, param), getattr(theirs, param)), param


#: The parts a World is made of: every one is in its checkpoint (the fields, kernels and runtime
#: bookkeeping are rebuilt; the integrator is saved by name and caches, the solver by its settings).
PARTS = {"_generation", "_closed", "_state", "_particles", "_registry", "_control"}
#: The parts of its control (the settings): the integrators are saved by the current one's name and
#: caches, the solver by its settings and statistics.
CONTROL_PARTS = {"dim", "_schemes", "scheme", "_gravity", "_gravity_enabled", "_damping", "clock", "monitor"}


def test_every_world_attribute_is_restored(make_world, loaded, tmp_path):
    """A new World part must be added to the checkpoint (and to PARTS): the checkpoint of the copy
    equals the original's, settings, clock, caches, particle rows and generators."""
    world = build(make_world, "leapfrog")
    advance(world, 12)  # past a divergence check: the energy reference is set
    assert world.energy_reference is not None
    world.save(tmp_path / "s.npz")
    copy = loaded(tmp_path / "s.npz")
    assert set(vars(world)) == PARTS and set(vars(world._control)) == CONTROL_PARTS
    (mine, mine_rows, mine_gens), (theirs, their_rows, their_gens) = world.to_checkpoint(), copy.to_checkpoint()
    assert mine.keys() == theirs.keys()
    for name in mine:
        assert type(mine[name]) is type(theirs[name]) and np.array_equal(mine[name], theirs[name]), name
    assert {k: v.tobytes() for k, v in mine_rows.items()} == {k: v.tobytes() for k, v in their_rows.items()}
    assert [(kind, {k: v.tobytes() for k, v in p.items()}) for kind, p in mine_gens] == \
        [(kind, {k: v.tobytes() for k, v in p.items()}) for kind, p in their_gens]


def test_empty_world_round_trips(make_world, loaded, tmp_path):
    world = make_world(capacity=4)
    world.save(tmp_path / "e.npz")
    copy = loaded(tmp_path / "e.npz")
    assert copy.count == 0 and copy.capacity == 4 and copy.generators == ()
    copy.add_particles(np.zeros((2, 2)))
    copy.simulate(1 / 60)


def test_save_writes_the_exact_name_and_leaves_no_temporary(make_world, tmp_path):
    world = build(make_world, "euler")
    world.save(tmp_path / "no_suffix")
    world.save(str(tmp_path / "again.npz"))
    assert sorted(os.listdir(tmp_path)) == ["again.npz", "no_suffix"]


def test_save_rejects_bad_paths_and_generators(make_world, tmp_path):
    world = build(make_world, "euler")
    with pytest.raises(TypeError, match="path"):
        world.save(42)
    with pytest.raises(OSError):
        world.save(tmp_path / "missing_folder" / "s.npz")

    class Custom(tq.Drag):
        pass

    world.add(Custom([0], k1=0.1))
    with pytest.raises(TypeError, match="Custom"):
        world.save(tmp_path / "s.npz")
    assert os.listdir(tmp_path) == []
    world.close()
    with pytest.raises(RuntimeError, match="closed"):
        world.save(tmp_path / "s.npz")


# -- bad files ----------------------------------------------------------------------------------
class Counting(tq.World):
    """Counts the worlds built, so a test can see that a bad file created no Taichi field at all."""
    made = 0

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        type(self).made += 1


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """The members of a valid snapshot (made once per module)."""
    path = tmp_path_factory.mktemp("snap") / "good.npz"
    with build(lambda **kw: tq.World(**kw), "verlet") as world:
        world.tick(0.01)
        world.save(path)
    with np.load(path, allow_pickle=False) as archive:
        return path, {name: archive[name] for name in archive.files}


def rewrite(members: dict, path, meta_changes: dict | None = None, drop=(), **arrays):
    """Write a snapshot like ``members`` with some meta entries / arrays changed or dropped."""
    out = {k: v for k, v in members.items() if k not in drop}
    meta = json.loads(str(out.get("meta", members["meta"])))
    meta.update(meta_changes or {})
    for key in [k for k, v in (meta_changes or {}).items() if v is KeyError]:
        del meta[key]
    if "meta" not in drop:
        out["meta"] = np.array(json.dumps(meta))
    out.update(arrays)
    with open(path, "wb") as f:
        np.savez(f, **out)
    return path


def expect_rejected(path, match: str):
    Counting.made = 0
    with pytest.raises(ValueError, match=match):
        Counting.load(path)
    assert Counting.made == 0  # rejected before any Taichi field was created


def test_truncated_files_are_rejected(good, tmp_path):
    path, _ = good
    data = path.read_bytes()
    for cut in (0, 10, len(data) // 3, len(data) // 2, len(data) - 30, len(data) - 1):
        bad = tmp_path / f"cut{cut}.npz"
        bad.write_bytes(data[:cut])
        expect_rejected(bad, "snapshot")


def test_corrupt_and_foreign_files_are_rejected(good, tmp_path):
    path, members = good
    data = bytearray(path.read_bytes())
    data[len(data) // 2:len(data) // 2 + 64] = bytes(64)  # zeroed bytes inside a member: CRC fails
    (tmp_path / "zeroed.npz").write_bytes(bytes(data))
    expect_rejected(tmp_path / "zeroed.npz", "corrupt")
    (tmp_path / "text.npz").write_text("not a snapshot\n")
    expect_rejected(tmp_path / "text.npz", "corrupt")
    np.save(tmp_path / "single.npy", np.zeros(3))
    expect_rejected(tmp_path / "single.npy", "single .npy")
    with zipfile.ZipFile(tmp_path / "empty.zip", "w"):
        pass
    expect_rejected(tmp_path / "empty.zip", "meta")
    # an object array can only be read with pickle, which is never allowed
    with open(tmp_path / "pickled.npz", "wb") as f:
        np.savez(f, **{**members, "x": np.array([object()], dtype=object)})
    expect_rejected(tmp_path / "pickled.npz", "corrupt")


@pytest.mark.parametrize("change, match", [
    ({"format": "something.else"}, "format tag"),
    ({"version": 99}, "version"),
    ({"precision": "f32"}, "precision 'f32'"),
    ({"dim": 4}, "'dim'"),
    ({"count": 2}, "shape"),
    ({"count": 100}, "'count'"),
    ({"damping": 2.0}, "damping"),
    ({"damping": "0.5"}, "'damping' has the wrong type"),
    ({"integrator": "verlett"}, "unknown integrator"),
    ({"time": "1/0"}, "fraction"),
    ({"tick_time": "-1/3"}, "negative"),
    ({"ticks": True}, "'ticks' has the wrong type"),
    ({"gravity": [0.0]}, "gravity"),
    ({"generators": ["Drag", "Gravitron"]}, "unknown type 'Gravitron'"),
    ({"integrator_settings": {"tolerance": 3.0}}, "tolerance"),
    ({"integrator_settings": {"warp_speed": 9}}, "warp_speed"),
    ({"energy_growth_limit": 0.5}, "energy_growth_limit"),
    ({"lead": KeyError}, "'lead' is missing"),
])
def test_inconsistent_meta_is_rejected(good, tmp_path, change, match):
    _, members = good
    expect_rejected(rewrite(members, tmp_path / "bad.npz", change), match)


def test_inconsistent_arrays_are_rejected(good, tmp_path):
    _, members = good
    n = members["x"].shape[0]
    cases = [
        ({"x": members["x"].astype(np.float32)}, "dtype float32"),
        ({"v": members["v"][:-1]}, "shape"),
        ({"inv_mass": -members["inv_mass"] - 1}, "inv_mass"),
        ({"charge": np.full(n, np.nan)}, "charge"),
        ({"gen0.ids": np.array([0, n + 5])}, "outside"),
        ({"gen1.stiffness": -np.ones_like(members["gen1.stiffness"])}, "stiffness"),
        ({"gen1.pairs": np.array([[0, 0]])}, "itself"),
    ]
    for i, (arrays, match) in enumerate(cases):
        expect_rejected(rewrite(members, tmp_path / f"bad{i}.npz", **arrays), match)
    expect_rejected(rewrite(members, tmp_path / "nox.npz", drop=("x",)), "'x' is missing")
    expect_rejected(rewrite(members, tmp_path / "nometa.npz", drop=("meta",)), "meta")
    fixed_moving = members["v"].copy()
    fixed_moving[-1] = 1.0  # the last particle is fixed (inv_mass 0)
    expect_rejected(rewrite(members, tmp_path / "fixed.npz", v=fixed_moving), "fixed particle")


def test_missing_file_and_bad_path_type(tmp_path):
    with pytest.raises(FileNotFoundError):
        tq.World.load(tmp_path / "nothing.npz")
    with pytest.raises(TypeError, match="path"):
        tq.World.load(3.5)


def test_failure_while_building_closes_the_half_built_world(good, monkeypatch):
    path, _ = good
    made = []

    class Tracking(tq.World):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    def broken(*args, **kwargs):
        raise RuntimeError("device lost")

    monkeypatch.setattr(Particles, "restore", broken)
    with pytest.raises(RuntimeError, match="device lost"):
        Tracking.load(path)
    assert len(made) == 1 and made[0]._closed
