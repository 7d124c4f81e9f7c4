"""The tables (results, issue 6's targets) and docs/benchmarks.md: the prose is the hand-written
template ``benchmarks_template.md`` next to this file; this module fills its parts in."""

import math
import re
import time
from pathlib import Path

from taichi_quantum.builders import TICK

from .harness import BENCH_INTEGRATORS, CHECK_TICKS, CHECK_TOL, SCENE_PROFILE_FRAMES, SCENE_WARMUP, machine

TEMPLATE = Path(__file__).with_name("benchmarks_template.md")
SCENES = ("fountain", "charges", "springs")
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
    """(target, measured, met) rows of issue 6's targets that this run measured."""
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
    for name in SCENES:
        s = find(results, f"scene:{name}", "scene", kind="target")
        if s:
            rows.append((f"scene {name} at {s.extra['particles']:,}, 240 Hz ticks: >= 60 frames/s (simulation)",
                         f"{s.value:.1f} frames/s ({s.extra['frame_ms']:.2f} ms/frame)", s.value >= 60))
    for kind, limit in (("cold", 5.0), ("warm", 2.0)):
        for name in SCENES:
            s = find(results, f"startup:{name}", "scene", kind=kind)
            if s:
                rows.append((f"scene {name} {kind} start to first frame: < {limit:g} s", f"{s.value:.2f} s",
                             s.value < limit))
    for r in results:
        if r.impl.startswith("numpy") and not r.extra.get("agrees", True):
            rows.append((f"{r.workload}/{r.integrator}: NumPy agrees with the engine (rel. {CHECK_TOL:g})",
                         f"{r.extra['max_rel_diff']:.2g}", False))
    return rows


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
    if "max_rel_diff" in r.extra and r.impl.startswith("numpy"):
        out.append(f"state vs engine after {CHECK_TICKS} ticks: {r.extra['max_rel_diff']:.1e} rel")
    if "ticks_per_s" in r.extra:
        out.append(f"{r.extra['ticks_per_s']:,.0f} ticks/s, {r.extra['ticks_per_frame']} ticks/frame, "
                   f"{r.extra['frame_ms']:.2f} ms/frame")
    if "grid" in r.extra:
        out.append(f"grid {r.extra['grid']}")
    if "process_s" in r.extra:
        out.append(f"whole process {r.extra['process_s']:.2f} s, renderer {r.extra['renderer']}")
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


def targets_markdown(rows) -> str:
    lines = ["| target (issue 6) | measured | met |", "|---|---|---|"]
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
    sm = find(results, "small")
    if sm and missed("small"):
        out.append(parts["small"].format(tick=sm.value, share=share("small, rk4")))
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


def write_doc(path: Path, results, rows, profile: str, stats: dict, command: str, started: float,
              load_start: tuple) -> None:
    """Fill the template in with this run's tables, numbers and profiles and write it to ``path``."""
    parts = template_parts()
    text = parts["document"].format(
        command=command, date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(started)),
        elapsed=time.time() - started, machine=machine(load_start), scene_warmup=SCENE_WARMUP,
        check_ticks=CHECK_TICKS, results=markdown(results), targets=targets_markdown(rows),
        limits=limits(results, rows, stats, parts), scene_profiles=scene_profiles(results, parts),
        kernel_profile="\n" + parts["kernel_profile"] + "\n" + profile if profile else "")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
