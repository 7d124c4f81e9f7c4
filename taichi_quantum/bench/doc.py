"""The tables (results, targets), docs/benchmarks.md and the README's block of benchmark figures:
the prose is the hand-written template ``benchmarks_template.md`` next to this file; this module
fills its parts in. Each target is named by what it bounds."""

import math
import os
import re
import time
from pathlib import Path

from taichi_quantum.builders import TICK

from .harness import BENCH_INTEGRATORS, CHECK_TICKS, CHECK_TOL, SCENE_PROFILE_FRAMES, SCENE_WARMUP, machine
from .peers import WARP_MISSING, WarpPeer
from .workloads import OVERHEAD_TICKS

TEMPLATE = Path(__file__).with_name("benchmarks_template.md")
SCENES = ("fountain", "charges", "springs")
#: The peers' row labels (``peers``) and their names in the tables.
PEERS = {"warp-cpu": "Warp CPU", "hand-taichi": "hand Taichi"}
#: Rows whose state is checked against the engine's.
CHECKED = ("numpy", "numpy-pairs") + tuple(PEERS)
#: Bytes one fused semi-implicit Euler tick of the fountain must move per particle: read x, v
#: (2 x 8 B), inv_mass (4 B), the drag's k1, k2 (8 B); write x, v (16 B).
FOUNTAIN_BYTES = 44


def template_parts(path: Path = TEMPLATE) -> dict:
    """The template's parts, name -> text (without the blank lines around it)."""
    pieces = re.split(r"^<!-- part: (\w+) -->\n", path.read_text(encoding="utf-8"), flags=re.M)
    return {name: text.strip("\n") for name, text in zip(pieces[1::2], pieces[2::2])}


# -- tables ------------------------------------------------------------------------------------------
def find(results, workload, impl="engine", integrator=None, kind=None):
    for r in results:
        if r.workload == workload and r.impl == impl and (integrator is None or r.integrator == integrator) \
                and (kind is None or r.extra.get("kind") == kind):
            return r
    return None


def targets(results) -> list:
    """(target, measured, met) rows of every target this run measured."""
    rows = []
    triad = find(results, "triad", "triad")
    fe = find(results, "fountain", integrator="semi_implicit_euler")
    fr = find(results, "fountain", integrator="rk4")
    if fe and triad:
        moved = triad.extra["gbs_moved"]
        bound = FOUNTAIN_BYTES / moved  # ns (bytes / GB/s)
        ratio = fe.value / bound
        rows.append(("fountain, semi-implicit Euler: <= 1.3x the bandwidth bound",
                     f"{fe.value:.2f} ns vs bound {bound:.2f} ns ({FOUNTAIN_BYTES} B / {moved:.2f} GB/s, the triad's "
                     f"bytes moved incl. write-allocate; STREAM's 12 B count: {triad.value:.2f} GB/s, bound "
                     f"{FOUNTAIN_BYTES / triad.value:.2f} ns): {ratio:.2f}x", ratio <= 1.3))
    if fe:
        rows.append(("fountain, semi-implicit Euler: >= 4x faster than NumPy",
                     f"{fe.extra['vs_numpy']:.1f}x", fe.extra["vs_numpy"] >= 4))
    if fe and fr:
        ratio = fr.value / fe.value
        rows.append(("fountain, RK4: <= 2.5x semi-implicit Euler", f"{fr.value:.2f} / {fe.value:.2f} ns = {ratio:.2f}x",
                     ratio <= 2.5))
    se = find(results, "springs", integrator="semi_implicit_euler")
    sr = find(results, "springs", integrator="rk4")
    if se:
        rows.append(("springs, semi-implicit Euler: >= 8x faster than NumPy", f"{se.extra['vs_numpy']:.1f}x",
                     se.extra["vs_numpy"] >= 8))
    if se and sr:
        ratio = sr.value / se.value
        rows.append(("springs, RK4: <= 5x semi-implicit Euler", f"{sr.value:.1f} / {se.value:.1f} ns = {ratio:.2f}x",
                     ratio <= 5))
    for integrator in BENCH_INTEGRATORS:
        c = find(results, "charges", integrator=integrator)
        if c:
            rows.append((f"charges, {integrator}: <= 0.5 ns per pair", f"{c.value:.3f} ns", c.value <= 0.5))
            rows.append((f"charges, {integrator}: >= 20x faster than NumPy", f"{c.extra['vs_numpy']:.1f}x",
                         c.extra["vs_numpy"] >= 20))
    sm = find(results, "small")
    if sm:
        rows.append(("small, RK4: <= 150 µs per tick", f"{sm.value:.1f} µs", sm.value <= 150))
    rows += overhead_targets(results)
    rows += peer_targets(results)
    rows += compile_targets(results) + fast_math_targets(results)
    rows += implicit_targets(results)
    for name in SCENES:
        s = find(results, f"scene:{name}", "scene", kind="target")
        if s:
            rows.append((f"scene {name} at {s.extra['particles']:,}, 240 Hz ticks: >= 60 frames/s (simulation)",
                         f"{s.value:.1f} frames/s ({s.extra['frame_ms']:.2f} ms/frame)", s.value >= 60))
    # a start-up bound, then a tighter one for each kind of start
    for kind, limit in (("cold", 5.0), ("warm", 2.0), ("cold", 4.0), ("warm", 1.5)):
        for name in SCENES:
            s = find(results, f"startup:{name}", "scene", kind=kind)
            if s:
                rows.append((f"scene {name} {kind} start to first frame: < {limit:g} s", f"{s.value:.2f} s",
                             s.value < limit))
    for r in results:
        if r.impl in CHECKED and not r.extra.get("agrees", True):
            rows.append((f"{r.workload}/{r.integrator}: {r.impl} agrees with the engine (rel. {CHECK_TOL:g})",
                         f"{r.extra['max_rel_diff']:.2g}", False))
    return rows


#: (workload, integrator, the limits part that explains a miss, speed-up over Warp CPU needed).
WARP_TARGETS = (("fountain", "semi_implicit_euler", "peer_fountain", 1.2), ("fountain", "rk4", "peer_fountain", 1.2),
                ("springs", "semi_implicit_euler", "peer_springs", 1.2),
                ("charges", "semi_implicit_euler", "peer_charges", 8.0))


def warp_target(work: str, integrator: str, need: float) -> str:
    """The name of the target "at least ``need`` times as fast as Warp on the CPU"."""
    method = "RK4" if integrator == "rk4" else "semi-implicit Euler"
    return f"{work}, {method}: >= {need:g}x faster than Warp CPU"


def peer_targets(results) -> list:
    """The targets against Warp on the CPU, and the fountain's bandwidth bound against both triads (1.5x)."""
    rows = []
    triad = find(results, "triad", "triad")
    fe = find(results, "fountain", integrator="semi_implicit_euler")
    sized = find(results, "triad", "triad", kind="fountain-sized")
    if fe and triad:
        bound = FOUNTAIN_BYTES / triad.extra["gbs_moved"]
        text = f"{fe.value:.2f} / {bound:.2f} ns = {fe.value / bound:.2f}x"
        if sized:
            small = FOUNTAIN_BYTES / sized.extra["gbs_moved"]
            text += (f" (against the fountain-sized triad, {sized.extra['gbs_moved']:.2f} GB/s moved: bound "
                     f"{small:.2f} ns, {fe.value / small:.2f}x)")
        rows.append(("fountain, semi-implicit Euler: <= 1.5x the bandwidth bound", text,
                     fe.value / bound <= 1.5))
    for work, integrator, _, need in WARP_TARGETS:
        r = find(results, work, integrator=integrator)
        if r and "vs_warp-cpu" in r.extra:
            ratio = r.extra["vs_warp-cpu"]
            hand = r.extra.get("vs_hand-taichi")
            rows.append((warp_target(work, integrator, need),
                         f"{ratio:.2f}x" + (f" (hand Taichi: {hand:.2f}x)" if hand else ""), ratio >= need))
    return rows


def overhead_pairs(results):
    """(before, after) rows of the overhead workload, in the order measured."""
    rows = [r for r in results if r.workload == "overhead"]
    return [(b, a) for b, a in zip(rows, rows[1:]) if b.extra.get("kind") == "before" and a.extra.get("kind") == "after"]


def overhead_label(row) -> str:
    per = "frame" if row.unit.endswith("frame") else "tick"
    return f"{row.size}, {row.integrator}: {row.impl} per {per}"


def overhead_targets(results) -> list:
    """The launch-overhead targets: each "after" row against its bound in bare launches."""
    rows = []
    for before, after in overhead_pairs(results):
        target = after.extra["target"]
        rows.append((f"launch overhead, {overhead_label(after)}: <= {target:g}x a bare launch",
                     f"{after.value:.2f} µs = {after.extra['vs_launch']:.3f}x (before, tick(): {before.value:.1f} µs = "
                     f"{before.extra['vs_launch']:.2f}x)", after.extra["vs_launch"] <= target))
    return rows


def overhead_table(results, parts: dict) -> str:
    """The before/after section of the overhead workload ("" when it did not run)."""
    launch, serial = find(results, "overhead", "launch"), find(results, "overhead", "launch-serialized")
    pairs = overhead_pairs(results)
    if not launch or not serial or not pairs:
        return ""
    lines = ["| world | integrator | unit | bare launch next to it (µs) | serialized launch next to it (µs) | "
             "before: tick() calls | after: run()/simulate() | after / before | target | met |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for before, after in pairs:
        ok = after.extra["vs_launch"] <= after.extra["target"]
        lines.append(f"| {after.size} | {after.integrator} | {after.unit} | {fmt(after.extra['launch_us'])} | "
                     f"{fmt(after.extra['serial_launch_us'])} | {fmt(before.value)} "
                     f"({before.extra['vs_launch']:.2f}x; {before.extra['vs_serial_launch']:.2f}x serialized) | "
                     f"{fmt(after.value)} ({after.extra['vs_launch']:.3f}x) | "
                     f"{after.value / before.value:.3f} | <= {after.extra['target']:g}x | {'yes' if ok else '**no**'} |")
    text = parts["overhead"].format(launch=launch.value, serial=serial.value, ticks=OVERHEAD_TICKS)
    return "\n" + text + "\n\n" + "\n".join(lines) + "\n"


def fmt(value: float) -> str:
    if value == 0 or not math.isfinite(value):
        return f"{value}"
    digits = max(0, 2 - int(math.floor(math.log10(abs(value)))))
    return f"{value:,.{min(digits, 3)}f}"


def notes(r) -> str:
    """The notes column of one result row."""
    out = []
    if "vs_numpy" in r.extra:
        out.append(f"{r.extra['vs_numpy']:.1f}x NumPy")
    for label, name in PEERS.items():
        if f"vs_{label}" in r.extra:
            out.append(f"{r.extra[f'vs_{label}']:.2f}x {name}")
    if "max_rel_diff" in r.extra and r.impl in CHECKED:
        out.append(f"state vs engine after {CHECK_TICKS} ticks: {r.extra['max_rel_diff']:.1e} rel")
    if "ticks_per_s" in r.extra:
        out.append(f"{r.extra['ticks_per_s']:,.0f} ticks/s, {r.extra['ticks_per_frame']} ticks/frame, "
                   f"{r.extra['frame_ms']:.2f} ms/frame")
    if "grid" in r.extra:
        out.append(f"grid {r.extra['grid']}")
    if "process_s" in r.extra:
        out.append(f"whole process {r.extra['process_s']:.2f} s, renderer {r.extra['renderer']}")
    if "vs_launch" in r.extra:
        out.append(f"{r.extra['vs_launch']:.3f}x a bare launch, {r.extra['vs_serial_launch']:.3f}x a serialized one")
    if "physics_us" in r.extra:
        out.append(f"physics alone (checks off, 100 frames in one run()): {r.extra['physics_us']:.0f} µs/frame")
    if "gbs_moved" in r.extra:
        out.append(f"STREAM count (12 B/element); {r.extra['gbs_moved']:.2f} GB/s moved incl. write-allocate")
    if "note" in r.extra:
        out.append(r.extra["note"])
    return "; ".join(out)


def markdown(results) -> str:
    lines = ["| workload | implementation | integrator | size | median | min-max | unit | compile/start (s) | notes |",
             "|---|---|---|---|---:|---:|---|---:|---|"]
    for r in results:
        comp = "" if r.compile_s is None else f"{r.compile_s:.2f}"
        lines.append(f"| {r.workload} | {r.impl} | {r.integrator} | {r.size} | {fmt(r.value)} | "
                     f"{fmt(r.low)}-{fmt(r.high)} | {r.unit} | {comp} | {notes(r)} |")
    return "\n".join(lines) + "\n"


#: The exact-math bounds: exact math (the default) against fast math of the same run, per workload.
FAST_MATH_BOUND = {"fountain": 1.15, "springs": 1.15, "charges": 1.2}


def fast_math_targets(results) -> list:
    """The exact-math targets: each engine row under exact math against its ``engine-fast-math``
    row of the same run (the old speed, with machine-local bits)."""
    rows = []
    for r in results:
        fast = find(results, r.workload, "engine-fast-math", r.integrator) if r.impl == "engine" else None
        if fast is not None:
            bound, ratio = FAST_MATH_BOUND[r.workload], r.value / fast.value
            rows.append((f"exact-math cost: {r.workload}, {r.integrator}: <= {bound:g}x fast math",
                         f"{fmt(r.value)} / {fmt(fast.value)} {r.unit} = {ratio:.2f}x", ratio <= bound))
    return rows


def compile_targets(results) -> list:
    """The compile-once targets from the ``compile`` rows (see ``bench.compile``)."""
    def row(size):
        return next((r.value for r in results if r.workload == "compile" and r.size == size), None)

    rows = []
    first, second = row("cold cache, first world"), row("cold cache, second world")
    if first is not None and second is not None:
        rows.append(("compile: a second world of the same structure: <= 0.15 s and <= 5% of the first",
                     f"{second:.3f} s, {100 * second / first:.1f}% of {first:.2f} s",
                     second <= 0.15 and second <= 0.05 * first))
    switch = row("cold cache, switch back")
    if switch is not None:
        rows.append(("compile: switching to an integrator used before: <= 0.15 s", f"{switch:.3f} s",
                     switch <= 0.15))
    warm = row("warm cache, first world")
    if warm is not None:
        rows.append(("compile: a new process's first world, first run(10): <= 1 s", f"{warm:.2f} s",
                     warm <= 1.0))
    return rows


def implicit_targets(results) -> list:
    """Implicit Euler's targets from the ``implicit`` rows (see ``bench.implicit``)."""
    def sheet(side, k):
        return next((r for r in results if r.workload == "implicit" and r.extra.get("kind") == "sheet"
                     and r.extra["side"] == side and r.extra["k_per_m"] == k), None)

    def bank(integrator):
        return next((r for r in results if r.workload == "implicit" and r.extra.get("kind") == "bank"
                     and r.integrator == integrator), None)

    rows = []
    s64, s64soft, s128 = sheet(64, 1e8), sheet(64, 1e4), sheet(128, 1e8)
    if s64:
        rows.append(("implicit Euler: 64x64 sheet at k/m = 1e8: <= 20 ms per tick",
                     f"{s64.value:.1f} ms, {s64.extra['iterations']} iterations", s64.value <= 20))
    if s64 and s128:
        ratio = s128.value / s64.value
        rows.append(("implicit Euler: 128x128 costs <= 5x 64x64 (k/m = 1e8)", f"{ratio:.2f}x", ratio <= 5))
    if s64 and s64soft:
        ratio = s64.value / s64soft.value
        rows.append(("implicit Euler: k/m = 1e8 costs <= 3x k/m = 1e4 at 64x64", f"{ratio:.2f}x", ratio <= 3))
    sheets = [r for r in results if r.workload == "implicit" and r.extra.get("kind") == "sheet"]
    if sheets:
        bad = [r.size for r in sheets if not r.extra["converged"]]
        rows.append(("implicit Euler: every tick converges", "all" if not bad else "not: " + ", ".join(bad),
                     not bad))
    bi, br = bank("implicit_euler"), bank("rk4")
    if bi and br:
        ratio = bi.value / br.value
        rows.append(("implicit Euler: 256-oscillator bank <= 3x rk4 per tick through run()",
                     f"{bi.value:.1f} / {br.value:.1f} µs = {ratio:.2f}x", ratio <= 3))
    return rows


def targets_markdown(rows) -> str:
    lines = ["| target | measured | met |", "|---|---|---|"]
    lines += [f"| {t} | {m} | {'yes' if ok else '**no**'} |" for t, m, ok in rows]
    return "\n".join(lines) + "\n"


# -- the document ------------------------------------------------------------------------------------
def limits(results, rows, stats: dict, parts: dict) -> str:
    """What limits each target this run did not meet, from this run's numbers and kernel profile."""
    failed = [t for t, _, ok in rows if not ok]
    if not failed:
        return parts["all_met"] + "\n"

    def missed(prefix):
        return any(t.startswith(prefix) for t in failed)

    def share(label):
        if label not in stats:
            return parts["no_share"]
        wall, device = stats[label]
        return parts["share"].format(device_ms=device * 1e3, wall_ms=wall * 1e3, ratio=device / wall)

    out = [parts["limits"]]
    fe, fr = find(results, "fountain", integrator="semi_implicit_euler"), find(results, "fountain", integrator="rk4")
    if missed("fountain, RK4") and fe and fr:
        out.append(parts["fountain_rk4"].format(rk4=fr.value, euler=fe.value, share=share("fountain, rk4")))
    if missed("fountain, semi-implicit Euler: <=") and fe:
        out.append(parts["fountain_euler"].format(share=share("fountain, semi_implicit_euler")))
    se = find(results, "springs", integrator="semi_implicit_euler")
    if missed("springs") and se:
        out.append(parts["springs"].format(euler=se.value, vs_numpy=se.extra["vs_numpy"],
                                           share_euler=share("springs, semi_implicit_euler"),
                                           share_rk4=share("springs, rk4")))
    for integrator in BENCH_INTEGRATORS:
        c = find(results, "charges", integrator=integrator)
        if c and missed(f"charges, {integrator}"):
            out.append(parts["charges"].format(integrator=integrator, per_pair=c.value,
                                               share=share("charges, " + integrator)))
    for integrator in BENCH_INTEGRATORS:
        c, f = find(results, "charges", integrator=integrator), find(results, "charges", "engine-fast-math", integrator)
        if c and f and missed(f"exact-math cost: charges, {integrator}:"):
            out.append(parts["portable_charges"].format(integrator=integrator, exact=c.value, fast=f.value,
                                                        ratio=c.value / f.value))
    sm = find(results, "small")
    if sm and missed("small"):
        out.append(parts["small"].format(tick=sm.value, share=share("small, rk4")))
    for before, after in overhead_pairs(results):
        if not missed(f"launch overhead, {overhead_label(after)}:"):
            continue
        if "physics_us" in after.extra:
            physics, need = after.extra["physics_us"], after.extra["target"] * after.extra["launch_us"]
            out.append(parts["overhead_frame"].format(
                frame=after.value, ratio=after.extra["vs_launch"], launch=after.extra["launch_us"], physics=physics,
                share=physics / after.value, need=need, rest=after.value - physics,
                ticks=after.extra["ticks_per_frame"]))
        else:
            out.append(parts["overhead_tick"].format(
                label=overhead_label(after), value=after.value, ratio=after.extra["vs_launch"],
                ticks=OVERHEAD_TICKS, per_launch=after.extra["launch_us"] / OVERHEAD_TICKS))
    triad = find(results, "triad", "triad")
    for work, integrator, part, need in WARP_TARGETS:
        r, w, h = (find(results, work, impl, integrator) for impl in ("engine", "warp-cpu", "hand-taichi"))
        if r and w and warp_target(work, integrator, need) in failed:
            out.append(parts[part].format(integrator=integrator, ratio=r.extra["vs_warp-cpu"], engine=r.value,
                                          warp=w.value, hand=h.value if h else math.nan,
                                          bound=FOUNTAIN_BYTES / triad.extra["gbs_moved"] if triad else math.nan))
    for name in SCENES:
        sc = find(results, f"scene:{name}", "scene", kind="target")
        if sc and missed(f"scene {name} at"):
            msg = [parts["scene"].format(name=name, particles=sc.extra["particles"], fps=sc.value,
                                         ticks_per_frame=sc.extra["ticks_per_frame"], frame_ms=sc.extra["frame_ms"])]
            c = find(results, "charges", integrator=sc.integrator)
            if name == "charges" and c:
                pairs = sc.extra["particles"] * (sc.extra["particles"] - 1)
                msg.append(parts["scene_charges"].format(per_pair=c.value, tick_ms=c.value * pairs * 1e-6,
                                                         needed=TICK / pairs * 1e9))
            out.append(" ".join(msg))
    for kind in ("cold", "warm"):
        for name in SCENES:
            st = find(results, f"startup:{name}", "scene", kind=kind)
            if st and missed(f"scene {name} {kind}"):
                out.append(parts["startup"].format(name=name, kind=kind, seconds=st.value))
    return "\n".join(text + "\n" for text in out)


def scene_profiles(results, parts: dict) -> str:
    """The cProfile section of the scene rows that carry one ("" if none)."""
    profiled = [r for r in results if "profile" in r.extra]
    if not profiled:
        return ""
    text = "\n" + parts["scene_profiles"].format(frames=SCENE_PROFILE_FRAMES) + "\n"
    return text + "".join(f"\n#### {r.workload}, {r.size}\n\n```\n{r.extra['profile']}\n```\n" for r in profiled)


def warp_version() -> str:
    return f"Warp {WarpPeer.version()}" if WarpPeer else f"not installed in this run: {WARP_MISSING}"


def write_doc(path: Path, results, rows, profile: str, stats: dict, command: str, started: float,
              load_start: tuple) -> None:
    """Fill the template in with this run's tables, numbers and profiles and write it to ``path``."""
    parts = template_parts()
    text = parts["document"].format(
        command=command, date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(started)),
        elapsed=time.time() - started, machine=machine(load_start), scene_warmup=SCENE_WARMUP,
        check_ticks=CHECK_TICKS, warp=warp_version(), results=markdown(results), targets=targets_markdown(rows),
        limits=limits(results, rows, stats, parts), overhead=overhead_table(results, parts),
        scene_profiles=scene_profiles(results, parts),
        kernel_profile="\n" + parts["kernel_profile"] + "\n" + profile if profile else "")
    write_atomic(path, text)


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder, so that a reader or
    a killed run never sees half a document."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
