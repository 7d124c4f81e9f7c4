"""A world's memory is checked against what the process may have before anything is
allocated (``taichi_quantum.memory``), and a snapshot's sizes against the bytes it stores.

The refusals that must hold in a small process (a snapshot asking for 10^8 or 10^12 particles, a
registry larger than its stored rows, ``World(capacity=10**8, dim=3)`` with less memory than it
needs, ``World(capacity=2**31)``) each run in a child process with an address-space limit
(``setrlimit(RLIMIT_AS)``, set once Taichi has started); the child times the refused call and
reports its peak resident memory (``VmHWM``, which starts afresh at ``exec``; the parent's
``wait4``/``RUSAGE_CHILDREN`` ``ru_maxrss`` would not do: it counts the pages of the parent it was
forked from; measured here, a parent holding 331 MiB got 331 MiB back for a child whose ``VmHWM``
was 11 MiB). No test allocates more than a few tens of MiB.
"""
import io
import json
import os
import re
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import taichi as ti

import taichi_quantum as tq
from taichi_quantum import arena
from taichi_quantum import arena, memory, runtime
from taichi_quantum.builders import every_generator_world
from taichi_quantum.integrators.cg_kernels import scratch_layout
from taichi_quantum.state import ParticleState, padded_length

MIB = 2**20
#: The bounds on a refused call: its time and the process's peak resident memory.
REFUSAL_SECONDS, PEAK_RSS = 1.0, 200 * MIB
#: The address space a child may still map once Taichi has started (its RLIMIT_AS is set to its
#: VmSize then plus this).
CHILD_HEADROOM = 1024 * MIB

CHILD = r"""
import json, math, os, resource, sys, time
import numpy as np
import taichi_quantum as tq
from taichi_quantum import arena

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024

case, arg, headroom, limit = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
tq.init(arch="cpu", precision="f64", memory_limit=None if limit == "none" else int(limit))
soft = status("VmSize") + headroom
resource.setrlimit(resource.RLIMIT_AS, (soft, resource.getrlimit(resource.RLIMIT_AS)[1]))
report = {"rss_before": status("VmRSS")}
start = time.perf_counter()
try:
    if case == "load":
        tq.World.load(arg)
    elif case == "world":
        tq.World(**json.loads(arg))
    else:  # "nbytes": a world that fits, its nbytes against what the process's memory grew by
        tq.World(capacity=8).close()  # the kernels a new world runs, compiled before the count
        report["rss_before"] = status("VmRSS")
        world = tq.World(**json.loads(arg))
        report.update(nbytes=world.nbytes, held=arena.held_bytes(), rss_after=status("VmRSS"))
    report["error"] = None
except Exception as err:
    report.update(error=type(err).__name__, message=str(err))
report.update(seconds=time.perf_counter() - start, hwm=status("VmHWM"))
print("REPORT " + json.dumps(report), flush=True)
"""


def run_children(cases, tmp_path) -> list:
    """Run each ``(kind, argument, memory_limit)`` of ``cases`` in its own child (all at once);
    returns their reports (bytes: ``rss_before`` the call, the peak ``hwm``)."""
    children = []
    for i, (kind, arg, limit) in enumerate(cases):
        out = open(tmp_path / f"child{i}.txt", "w+")
        proc = subprocess.Popen([sys.executable, "-c", CHILD, kind, arg, str(CHILD_HEADROOM), str(limit)],
                                stdout=out, stderr=subprocess.STDOUT)
        children.append((proc, out))
    reports = []
    for proc, out in children:
        proc.wait()
        out.seek(0)
        text = out.read()
        out.close()
        lines = [line for line in text.splitlines() if line.startswith("REPORT ")]
        assert proc.returncode == 0 and lines, f"the child failed ({proc.returncode}):\n{text}"
        reports.append(json.loads(lines[-1][len("REPORT "):]))
    return reports


def needed_bytes(message: str) -> int:
    found = re.search(r"needs ([\d,]+) bytes", message)
    assert found, message
    return int(found.group(1).replace(",", ""))


# -- snapshots a careful user can make from a valid one ----------------------------------------------------
def members(path) -> dict:
    """The snapshot's members as .npy bytes, by member name."""
    with zipfile.ZipFile(path) as zf:
        return {info.filename: zf.read(info) for info in zf.infolist()}


def write_members(path, files: dict, compressed: tuple = ()) -> None:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in files.items():
            zf.writestr(name, data, zipfile.ZIP_DEFLATED if name in compressed else zipfile.ZIP_STORED)


def npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, arr, allow_pickle=False)
    return buf.getvalue()


def npy_header(arr: np.ndarray, rows: int) -> bytes:
    """The .npy header (magic included) of an array like ``arr`` with ``rows`` rows."""
    header = np.lib.format.header_data_from_array_1_0(arr)
    header["shape"] = (rows,) + arr.shape[1:]
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    return buf.getvalue()


def with_meta(path, out, **changes) -> None:
    files = members(path)
    meta = json.loads(str(np.load(path)["meta"]))
    meta.update(changes)
    files["meta.npy"] = npy_bytes(np.array(json.dumps(meta)))
    write_members(out, files)


def with_claimed_rows(path, out, member: str, rows: int) -> None:
    """``member``'s header claims ``rows`` rows; the bytes stored are still the original rows'."""
    files = members(path)
    arr = np.load(path)[member]
    files[member + ".npy"] = npy_header(arr, rows) + arr.tobytes()
    write_members(out, files)


def with_packed_rows(path, out, member: str, rows: int) -> None:
    """``member`` really holds ``rows`` rows (zeros), stored compressed: a small file that unpacks
    to ``rows`` times the row's bytes (written a MiB at a time)."""
    files = members(path)
    arr = np.load(path)[member]
    del files[member + ".npy"]
    write_members(out, files)
    info = zipfile.ZipInfo(member + ".npy")
    info.compress_type = zipfile.ZIP_DEFLATED
    with zipfile.ZipFile(out, "a") as zf, zf.open(info, "w", force_zip64=True) as f:
        f.write(npy_header(arr, rows))
        left = rows * arr[0].nbytes
        while left:
            f.write(bytes(min(left, MIB)))
            left -= min(left, MIB)


@pytest.fixture(scope="module")
def snapshots(tmp_path_factory):
    """A valid snapshot of a 12-particle world with every generator (3-D), and the edits of it that a
    careful user can make."""
    folder = tmp_path_factory.mktemp("snapshots")
    valid = folder / "valid.npz"
    with every_generator_world(12, dim=3) as world:
        world.save(valid)
    made = {"valid": valid}
    for name, capacity in (("capacity_1e8", 10**8), ("capacity_1e12", 10**12)):
        made[name] = folder / f"{name}.npz"
        with_meta(valid, made[name], capacity=capacity)
    made["claimed_rows"] = folder / "claimed_rows.npz"
    with_claimed_rows(valid, made["claimed_rows"], "gen1.pairs", 10**8)  # a Spring of 11 pairs claiming 10^8
    made["packed_rows"] = folder / "packed_rows.npz"
    with_packed_rows(valid, made["packed_rows"], "gen1.pairs", 3 * MIB)  # 48 MiB unpacked
    return made


def test_the_edited_snapshots_are_small_and_their_edits_are_what_they_claim(snapshots):
    for name, path in snapshots.items():
        assert os.path.getsize(path) < 200_000, name
    with zipfile.ZipFile(snapshots["claimed_rows"]) as zf, zf.open("gen1.pairs.npy") as f:
        np.lib.format.read_magic(f)
        assert np.lib.format.read_array_header_1_0(f)[0] == (10**8, 2)
    with zipfile.ZipFile(snapshots["packed_rows"]) as zf:
        assert zf.getinfo("gen1.pairs.npy").file_size > 48 * MIB


def test_oversized_snapshots_and_worlds_are_refused_in_a_small_process(snapshots, tmp_path):
    """Each refused with a ValueError naming the file or the parameter, within a second, the
    child's peak resident memory under 200 MiB; the valid snapshot loads in the same conditions."""
    cases = {
        "capacity_1e8": ("load", str(snapshots["capacity_1e8"]), "none"),
        "capacity_1e12": ("load", str(snapshots["capacity_1e12"]), "none"),
        "claimed_rows": ("load", str(snapshots["claimed_rows"]), "none"),
        "packed_rows": ("load", str(snapshots["packed_rows"]), 32 * MIB),
        "world_1e8_3d": ("world", json.dumps({"capacity": 10**8, "dim": 3}), "none"),
        "world_2_31": ("world", json.dumps({"capacity": 2**31}), "none"),
        "valid": ("load", str(snapshots["valid"]), "none"),
    }
    reports = dict(zip(cases, run_children(cases.values(), tmp_path)))
    for name, report in reports.items():
        if name == "valid":
            assert report["error"] is None, report
            continue
        assert report["hwm"] < PEAK_RSS, (name, report)
        assert report["hwm"] - report["rss_before"] < 32 * MIB, (name, report)
        assert report["error"] == "ValueError", (name, report)
        assert report["seconds"] < REFUSAL_SECONDS, (name, report)
        message = report["message"]
        if cases[name][0] == "load":
            assert message.startswith(f"snapshot {snapshots[name]}"), message
    # what each message says: the parameter, the bytes needed and available, or the array and its size
    slots = padded_length(10**8)
    for name in ("capacity_1e8", "world_1e8_3d"):
        message = reports[name]["message"]
        assert "capacity 100,000,000" in message and "RLIMIT_AS" in message and "available" in message, message
        assert needed_bytes(message) >= 3 * 4 * slots * 3 * 8  # x, v and a alone: 4 rows of f64 vectors
    for name, shape in (("capacity_1e12", (4, padded_length(10**12 + 1))), ("world_2_31", (4, padded_length(2**31 + 1)))):
        message = reports[name]["message"]
        assert "its array 'x' would hold" in message and str(shape) in message and "2,147,483,647" in message
    assert "'gen1.pairs' declares shape (100000000, 2)" in reports["claimed_rows"]["message"]
    assert "stores 176 bytes" in reports["claimed_rows"]["message"]  # 11 pairs of int64
    packed = reports["packed_rows"]["message"]
    assert "reading its arrays needs" in packed and "memory_limit=33,554,432" in packed, packed


def test_nbytes_is_what_the_process_holds(tmp_path):
    """Taichi zero-fills a new field tree, so the stores are resident at once: a child's resident
    memory grows by what its stores hold (``arena.held_bytes``), at least the world's nbytes (a
    100,000-particle 3-D world, 33 MB; its store rounds the rows up to a power of two). Growing the
    store also makes the copy kernels of its new tree in that window: a first pair of children puts
    them in Taichi's disk cache (compiling them took up to 25 MiB more), so the measured pair only
    loads them, the same for both sizes; the second child makes a world of twice the capacity, and
    the difference of the two growths is the difference of what their stores hold."""
    capacities = (100_000, 200_000)
    cases = [("nbytes", json.dumps({"capacity": c, "dim": 3}), "none") for c in capacities]
    (tmp_path / "warm").mkdir()
    run_children(cases, tmp_path / "warm")
    reports = run_children(cases, tmp_path)
    for report, capacity in zip(reports, capacities):
        assert report["error"] is None, report
        assert report["nbytes"] == memory.total_bytes(ParticleState.layout(capacity, 3, ti.f64))
        assert report["nbytes"] <= report["held"] <= 2 * report["nbytes"]
        grown = report["rss_after"] - report["rss_before"]
        assert 0.9 * report["nbytes"] <= grown <= 1.1 * report["held"] + 4 * MIB, report
    small, large = reports
    extra = (large["rss_after"] - large["rss_before"]) - (small["rss_after"] - small["rss_before"])
    held = large["held"] - small["held"]
    assert 0.9 * held - 4 * MIB <= extra <= 1.1 * held + 4 * MIB, reports


# -- in this process ------------------------------------------------------------------------------------
def test_nbytes_is_what_the_parts_declare():
    with every_generator_world(12, dim=3, integrator="rk4") as world:
        slots, real = padded_length(world.capacity + 1), runtime.RUNTIME.real
        declared = memory.total_bytes(ParticleState.layout(world.capacity, 3, real))
        declared += sum(memory.total_bytes(gen.declared(slots, 3, real)) for gen in world.generators)
        assert world.nbytes == declared
        before = world.nbytes
        world.integrator = "implicit_euler"
        world.run(2)  # the solver's scratch is allocated at the first implicit tick
        assert world.nbytes == before + memory.total_bytes(scratch_layout(slots, 3, real))
    assert world.nbytes == 0  # closed


def test_a_dry_run_allocates_nothing_and_leaves_the_generator_as_it_was():
    spring = tq.Spring(np.array([[0, 1], [1, 2]]), stiffness=3.0)
    before = dict(vars(spring))
    held = arena.held_bytes()
    arrays = spring.declared(24, 2, ti.f64)
    assert arena.held_bytes() == held
    assert vars(spring).keys() == before.keys() and all(vars(spring)[k] is v for k, v in before.items())
    assert {a.name for a in arrays} >= {"stiffness", "rest", "first", "second", "offsets", "jac"}
    assert dict((a.name, a.shape) for a in arrays)["offsets"] == (24,)
    with tq.World(capacity=16) as world:  # 24 particle rows: 16 + 1, rounded up to 8
        world.add_particles(np.random.default_rng(1).random((3, 2)))
        world.add(spring)
        assert spring.nbytes == memory.total_bytes(arrays)


def test_taichis_index_bound_is_checked_at_its_edge():
    """The largest 2-D capacity whose x (4 rows of 2 numbers a slot) Taichi can index, and the next."""
    edge = (memory.INDEX_LIMIT // 8) // 8 * 8 - 1  # the last whole number of 8-slot blocks, less the extra row
    memory.check_index_bound(ParticleState.layout(edge, 2, ti.f64), "capacity")
    with pytest.raises(ValueError, match=r"capacity.*'x' would hold 2,147,483,648 numbers"):
        memory.check_index_bound(ParticleState.layout(edge + 1, 2, ti.f64), "capacity")
    held = arena.held_bytes()
    with pytest.raises(ValueError, match=r"capacity.*'x' would hold"):
        tq.World(capacity=edge + 1)
    assert arena.held_bytes() == held


def test_from_checkpoint_still_refuses_what_is_not_a_generator_as_add_does():
    with tq.World(capacity=4) as world:
        settings, particles, _ = world.to_checkpoint()
    with pytest.raises(TypeError, match="add\\(\\) takes a force generator"):
        tq.World.from_checkpoint(settings, particles, [object()])


@pytest.fixture
def limited():
    """Taichi restarted with an explicit memory limit of 1 MiB (and back to the suite's set-up after)."""
    tq.init(arch="cpu", precision="f64", memory_limit=MIB)
    yield MIB
    tq.init(arch="cpu", precision="f64")


def test_a_world_over_the_limit_is_refused_and_allocates_nothing(limited):
    """A world needs what its rows would add to the stores: nothing where a free run fits (a
    closed world's rows are reused), else the grown tree (and the old one's copy while it is made)."""
    assert arena.held_bytes() == 0
    with pytest.raises(ValueError) as err:
        tq.World(capacity=10_000)  # 2.2 MiB of state
    message = str(err.value)
    assert "capacity 10,000" in message and "needs" in message
    assert f"only {MIB:,} bytes" in message and "memory_limit" in message
    assert arena.held_bytes() == 0
    with tq.World(capacity=1000, integrator="euler") as world:  # 232 kB, in the store's first tree
        held = arena.held_bytes()
        assert world.nbytes <= held < MIB
        with pytest.raises(ValueError, match="capacity 4,000"):
            tq.World(capacity=4000)  # the store would grow past the limit
        assert arena.held_bytes() == held
    with tq.World(capacity=1000) as world:  # the first one closed: its rows are reused
        assert arena.held_bytes() == held
        assert world.nbytes == memory.total_bytes(ParticleState.layout(1000, 2, ti.f64))


def test_a_refused_add_and_switch_leave_the_world_unchanged(limited):
    rng = np.random.default_rng(2)
    x = rng.random((200, 2))
    worlds = [tq.World(capacity=200, integrator="euler") for _ in range(2)]
    try:
        for world in worlds:
            world.add_particles(x, velocities=x[::-1])
            world.add(tq.Drag(np.arange(200), k1=0.5))
        big = tq.Spring(np.stack([np.zeros(20_000, int), np.ones(20_000, int)], 1))  # 1.9 MB of registry
        a, b = worlds
        held = arena.held_bytes()
        with pytest.raises(ValueError, match=r"generator \(Spring of 20,000 entries\) needs"):
            a.add(big)
        assert len(a.generators) == 1 and arena.held_bytes() == held and big.nbytes == 0
        other = tq.World(capacity=600, integrator="euler")  # fits in the state store's free rows
        try:
            memory.set_limit(arena.held_bytes() + 1000)  # no room for the solver's scratch store
            with pytest.raises(ValueError, match="integrator 'implicit_euler'"):
                other.integrator = "implicit_euler"
            assert other.integrator == "euler"
        finally:
            memory.set_limit(MIB)
            other.close()
        for world in worlds:
            world.run(20, dt=0.01)
        assert a.positions().tobytes() == b.positions().tobytes()
        assert a.velocities().tobytes() == b.velocities().tobytes()
    finally:
        for world in worlds:
            world.close()


def test_a_load_counts_what_is_already_held(limited, tmp_path):
    path = tmp_path / "w.npz"
    with tq.World(capacity=2500) as world:  # 580 kB, in a tree of 4,096 rows: a second one needs more
        world.add_particles(np.zeros((3, 2)))
        world.save(path)
        with pytest.raises(ValueError, match=rf"snapshot {re.escape(str(path))}.*capacity 2,500.*needs"):
            tq.World.load(path)
    with tq.World.load(path) as copy:
        assert copy.count == 3


@pytest.mark.parametrize("value, error", [(0, ValueError), (-1, ValueError), (1.5e9, TypeError),
                                          ("1000000", TypeError), (True, TypeError)])
def test_memory_limit_is_checked_before_taichi_restarts(value, error):
    generation = runtime.RUNTIME.generation
    with pytest.raises(error, match="memory_limit"):
        tq.init(arch="cpu", precision="f64", memory_limit=value)
    assert runtime.RUNTIME.generation == generation and memory.limit() is None


# -- the operating system's readings --------------------------------------------------------------------
def write_tree(root, files: dict) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_cgroup_v2_limit_less_usage_over_every_level(tmp_path):
    write_tree(tmp_path, {"memory.max": "max\n",  # the root sets none
                          "user/memory.max": "8000000\n", "user/memory.current": "3000000\n",
                          "user/memory.stat": "anon 1\ninactive_file 500000\n",
                          "user/job/memory.max": "max\n", "user/job/memory.current": "100\n"})
    rooms = memory._cgroup_room("0::/user/job\n", str(tmp_path))
    assert [r[0] for r in rooms] == [8_000_000 - (3_000_000 - 500_000)]
    assert "cgroup v2" in rooms[0][1] and "user/memory.max" in rooms[0][1]


def test_cgroup_v1_limit_and_its_unlimited_marker(tmp_path):
    write_tree(tmp_path, {"memory/memory.limit_in_bytes": "9223372036854771712\n",
                          "memory/box/memory.limit_in_bytes": "4000000\n",
                          "memory/box/memory.usage_in_bytes": "1000000\n",
                          "memory/box/memory.stat": "cache 5\ntotal_inactive_file 250000\n"})
    rooms = memory._cgroup_room("4:memory:/box\n3:cpu:/other\n", str(tmp_path))
    assert [r[0] for r in rooms] == [4_000_000 - 750_000]
    # a container sees its own cgroup as the root: the named path is not there
    write_tree(tmp_path / "c", {"memory/memory.limit_in_bytes": "5000\n", "memory/memory.usage_in_bytes": "7000\n"})
    assert [r[0] for r in memory._cgroup_room("4:memory:/elsewhere\n", str(tmp_path / "c"))] == [0]


def test_the_readings_give_a_positive_number_here():
    room = memory.available()
    assert room is not None and room[0] > 0 and room[1]
    meminfo = memory._meminfo_room()
    assert meminfo is not None and room[0] <= meminfo[0] * 1.01 + MIB  # the least of the readings


# -- docs/reliability.md's table ------------------------------------------------------------------------
RELIABILITY = os.path.join(os.path.dirname(__file__), "..", "docs", "reliability.md")
COLUMNS = ((2, ti.f32), (2, ti.f64), (3, ti.f32), (3, ti.f64))


def registries(m: int) -> dict:
    """One generator of each kind with ``m`` entries (a Magnetism of at most 2,048 for the exact kind)."""
    ids = np.arange(m)
    return {"Drag": tq.Drag(ids, k1=1.0), "Spring": tq.Spring(np.stack([ids, ids + 1], 1)),
            "FixedSpring": tq.FixedSpring(ids, anchors=np.zeros((m, 3))),
            "Magnetism up to 2,048 members": tq.Magnetism(ids[:1024] if m > 2048 else ids),
            "Magnetism over 2,048 members (the tree)": tq.Magnetism(ids),
            "FixedMagnetism": tq.FixedMagnetism(ids, position=np.zeros(3))}


def declared_costs(dim: int, real) -> dict:
    """Bytes per slot and per entry, from two sizes each (large, so padding and blocks average out)."""
    s1, s2 = 2**17, 2**18
    state = lambda c: memory.total_bytes(ParticleState.layout(c, dim, real))
    scratch = lambda c: memory.total_bytes(scratch_layout(c, dim, real))
    costs = {"state, per slot": (state(s2) - state(s1)) / (s2 - s1),
             "`implicit_euler` scratch, per slot": (scratch(s2) - scratch(s1)) / (s2 - s1)}
    for name in registries(8):
        m1, m2 = (1024, 2048) if "up to" in name else (2**15, 2**16)
        size = lambda m, s: memory.total_bytes(registries(m)[name].declared(s, dim, real))
        costs[f"{name}, per slot"] = (size(m1, s2) - size(m1, s1)) / (s2 - s1)
        costs[f"{name}, per entry"] = (size(m2, s2) - size(m1, s2)) / (m2 - m1)
    return costs


def test_the_reliability_table_is_what_the_parts_declare():
    with open(RELIABILITY) as f:
        text = f.read()
    table = text[text.index("| what | 2-D f32"):]
    rows = {}
    for line in table.splitlines()[2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = [int(c) for c in cells[1:]]
    for column, (dim, real) in enumerate(COLUMNS):
        costs = declared_costs(dim, real)
        assert set(rows) == set(costs)
        for name, cost in costs.items():
            assert rows[name][column] == round(cost), (name, dim, real, cost)
