"""Faults while saving: a save killed (SIGKILL) at random points, a disk that fills up, a failing fsync.

``world.save(path)`` to an existing path must leave under ``path`` either the previous snapshot or
the complete new one, never a half-written file that loads; a killed save's temporary (one hidden
name per target, ``snapshot.temporary_path``) is replaced by the next save, so they never pile up.

Each kill needs a fresh child process (Taichi's thread pool does not survive a fork), about 2-3 s
each here, two at a time. CI kills ``TQ_SAVE_KILLS`` children (default 4, about 15 s on the
2-core machine); ``TQ_SAVE_KILLS=200 pytest tests/test_save_faults.py`` runs it longer.
"""
import errno
import os
import random
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum import snapshot

ROOT = Path(__file__).resolve().parents[1]
KILLS = int(os.environ.get("TQ_SAVE_KILLS", "4"))
PARTICLES = 40_000  # a 3 MB snapshot: a save takes tens of ms, a wide window to be killed in

#: The child: builds the world of its seed, saves once elsewhere (compiles the read-back kernels),
#: says how long a save takes, then saves to the target over and over until it is killed.
CHILD = """
import sys, time
import numpy as np
import taichi_quantum as tq
target, warm, seed, n = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
tq.init(arch="cpu", precision="f64")
world = tq.World(capacity=n, gravity_enabled=False)
world.add_particles(np.random.default_rng(seed).uniform(-1, 1, (n, 2)))
world.add(tq.Drag([0, 1, 2], k1=0.1 * seed))
world.save(warm)
t0 = time.perf_counter()
world.save(warm)
print("ready", time.perf_counter() - t0, flush=True)
deadline = time.perf_counter() + 900  # only a guard against an orphan: the test kills it long before
while time.perf_counter() < deadline:
    world.save(target)
sys.exit(3)
"""


def positions(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (PARTICLES, 2))


def start_child(folder: Path, seed: int) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.Popen([sys.executable, "-c", CHILD, str(folder / "snap.npz"), str(folder / "warm.npz"),
                             str(seed), str(PARTICLES)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            env=env, cwd=ROOT)


def kill_at_random_points(children, rng, timeout: float = 300.0) -> None:
    """SIGKILL each child at a random point of its first saves: ``uniform(0, 2.5)`` times its own
    save time after it said ``ready <seconds per save>`` (each child on its own clock)."""
    pending = {child.stdout.fileno(): [child, b"", None] for child in children}  # child, output, kill time
    deadline = time.monotonic() + timeout
    while pending:
        now = time.monotonic()
        assert now < deadline, "a child did not start in time"
        for fd, (child, _, kill_time) in list(pending.items()):
            if kill_time is not None and now >= kill_time:
                child.send_signal(signal.SIGKILL)
                del pending[fd]
        waiting = [fd for fd, (_, _, kill_time) in pending.items() if kill_time is None]
        soonest = min([k for _, _, k in pending.values() if k is not None], default=now + 0.5)
        readable, _, _ = select.select(waiting, [], [], max(0.0, min(soonest, deadline) - now))
        for fd in readable:
            entry = pending[fd]
            chunk = os.read(fd, 4096)
            assert chunk, f"a child ended before it was ready (rc {entry[0].wait()}): {entry[1]!r}"
            entry[1] += chunk
            for line in entry[1].decode(errors="replace").split("\n")[:-1]:  # whole lines only
                if line.startswith("ready ") and entry[2] is None:
                    entry[2] = time.monotonic() + rng.uniform(0.0, 2.5 * float(line.split()[1]))


def which_snapshot(path, seeds) -> int | None:
    """The seed whose world ``path`` holds exactly, or None when it does not load (ValueError)."""
    try:
        world = tq.World.load(path)
    except ValueError:
        return None
    with world:
        assert world.count == PARTICLES
        x = world.positions()
        drag = world.generators[0].k1
    found = [s for s in seeds if np.array_equal(x, positions(s)) and np.array_equal(drag, np.full(3, 0.1 * s))]
    assert found, f"{path} loads but holds none of the worlds saved to it (a half-written file that loads)"
    return found[0]


def hidden(folder: Path) -> list:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_killed_saves_leave_the_old_or_the_new_file_and_one_temporary_at_most(tmp_path):
    rng = random.Random(1717)
    slots = [tmp_path / "a", tmp_path / "b"]  # two children at a time; each folder is reused
    with tq.World(capacity=PARTICLES, gravity_enabled=False) as world:
        world.add_particles(positions(0))
        world.add(tq.Drag([0, 1, 2], k1=0.0))
        for folder in slots:
            folder.mkdir()
            world.save(folder / "snap.npz")  # the old file: seed 0
    held = {folder: 0 for folder in slots}  # the seed of the world under each target now
    saved = {folder: [0] for folder in slots}  # every seed a child saved (or began to save) there
    outcomes = {"old": 0, "new": 0, "temporary complete": 0, "temporary partial": 0}
    seed = 1
    while seed <= KILLS:
        batch = [(folder, seed + i) for i, folder in enumerate(slots) if seed + i <= KILLS]
        children = [(folder, s, start_child(folder, s)) for folder, s in batch]
        try:
            kill_at_random_points([child for _, _, child in children], rng)
        finally:
            for _, _, child in children:
                child.kill()
                child.wait()
                child.stdout.close()
        for folder, s, child in children:
            saved[folder].append(s)
            assert child.returncode == -signal.SIGKILL
            now = which_snapshot(folder / "snap.npz", (held[folder], s))
            assert now is not None, "the snapshot under the target name does not load"
            outcomes["old" if now == held[folder] else "new"] += 1
            held[folder] = now
            temps = hidden(folder)
            assert temps in ([], [".snap.npz.partial"]), temps  # never a pile of temporaries
            if temps:
                # killed after the write: the temporary loads and is complete; otherwise it must not load.
                # It may be an earlier child's, when this one was killed before its save replaced it.
                partial = which_snapshot(folder / temps[0], saved[folder]) is None
                outcomes["temporary partial" if partial else "temporary complete"] += 1
        seed += len(batch)
    print(f"{KILLS} killed saves: {outcomes}")
    # the next save replaces a stale temporary and leaves none
    with tq.World.load(slots[0] / "snap.npz") as world:
        for folder in slots:
            world.save(folder / "snap.npz")
            assert hidden(folder) == []
            assert which_snapshot(folder / "snap.npz", (held[slots[0]],)) == held[slots[0]]


@pytest.fixture
def saved(tmp_path):
    """A small world and the path of its saved snapshot (the old file of the fault tests)."""
    world = tq.World(capacity=80, gravity_enabled=False)
    world.add_particles(np.random.default_rng(3).uniform(-1, 1, (64, 2)))
    world.add(tq.Drag(np.arange(8), k1=0.2))
    path = tmp_path / "s.npz"
    world.save(path)
    yield world, path
    world.close()


class FullDisk:
    """A file opened for writing that takes ``room`` bytes and then fails as a full disk does."""

    def __init__(self, f, room: int):
        self.f, self.room = f, room

    def write(self, data) -> int:
        if len(data) > self.room:
            self.f.write(bytes(data)[:self.room])
            self.room = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= len(data)
        return self.f.write(data)

    def __getattr__(self, name):
        return getattr(self.f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.f.close()


@pytest.mark.parametrize("room", [0.0, 0.01, 0.5, 0.99])
def test_a_full_disk_raises_and_leaves_the_old_file(saved, monkeypatch, room):
    """The disk fills up after ``room`` of the (old file's) size: at once, in the first member,
    in the middle, just before the zip's directory."""
    world, path = saved
    before = path.read_bytes()
    room = int(room * len(before))
    world.add_particles(np.zeros((3, 2)))  # the new save would differ from the old file
    monkeypatch.setattr(snapshot, "open", lambda name, mode: FullDisk(open(name, mode), room), raising=False)
    with pytest.raises(OSError, match="could not save the snapshot .*s.npz .*No space left on device") as info:
        world.save(path)
    assert info.value.errno == errno.ENOSPC
    assert path.read_bytes() == before
    assert os.listdir(path.parent) == ["s.npz"]  # the temporary was removed
    monkeypatch.undo()
    world.save(path)  # the world is unharmed: room again, the save goes through
    with tq.World.load(path) as copy:
        assert copy.count == 67


def test_a_failing_fsync_raises_and_leaves_the_old_file(saved, monkeypatch):
    world, path = saved
    before = path.read_bytes()
    world.add_particles(np.zeros((1, 2)))

    def fsync(fd):
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(snapshot.os, "fsync", fsync)
    with pytest.raises(OSError, match="could not save the snapshot .*Input/output error") as info:
        world.save(path)
    assert info.value.errno == errno.EIO
    assert path.read_bytes() == before and os.listdir(path.parent) == ["s.npz"]


def test_a_stale_temporary_is_replaced(saved):
    world, path = saved
    stale = Path(snapshot.temporary_path(path))
    assert stale == path.parent / ".s.npz.partial"
    stale.write_bytes(b"PK\x03\x04 half of a killed save")
    with pytest.raises(ValueError, match="corrupt"):
        tq.World.load(stale)
    world.save(path)
    assert os.listdir(path.parent) == ["s.npz"]
    with tq.World.load(path) as copy:
        assert np.array_equal(copy.positions(), world.positions())
