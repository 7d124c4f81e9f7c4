"""``python -m taichi_quantum.report [--quick] [--out DIR] [--long-ticks N]``: run the studies and
write ``work_precision.csv``, ``orders.csv``, ``stability.csv``, ``stiffness.csv``, ``extreme.csv``,
``long_run.csv``, the PNG plots and ``report.md`` into DIR (default ``docs/report``).

``--quick`` is the CI size (well under a minute); the committed report is the full size. The study
code is the same in both; see :mod:`taichi_quantum.studies`.
"""
from __future__ import annotations

import argparse
import csv
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

import taichi_quantum as tq
from taichi_quantum.cli import OneLineParser, check_output_folder, positive_int
from taichi_quantum.integrators import REGISTRY
from taichi_quantum.studies import FULL, QUICK, plots
from taichi_quantum.studies.accuracy import FIT_POINTS, FIT_WINDOW, fastest, fit_orders, run_problem
from taichi_quantum.studies.extreme import CASES, extreme_study, long_run_study
from taichi_quantum.studies.problems import all_problems
from taichi_quantum.studies.progress import Progress
from taichi_quantum.studies.stability import amplification_study, stiffness_study

DEFAULT_OUT = Path("docs/report")


def parse_args(argv=None) -> argparse.Namespace:
    parser = OneLineParser(prog="python -m taichi_quantum.report",
                     description="Error against run time and stability studies of every integrator.")
    parser.add_argument("--quick", action="store_true", help="the small CI variant (well under a minute)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    parser.add_argument("--long-ticks", type=positive_int, default=None,
                        help=f"ticks of the long energy-drift run, with no time cap (default: {QUICK.long_ticks} "
                             f"quick, {FULL.long_ticks} full, each cut short after {FULL.long_seconds:g} s)")
    args = parser.parse_args(argv)
    check_output_folder(parser, args.out)
    return args


# -- output helpers ---------------------------------------------------------------------------------
def write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        path.write_text("")
        return
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def fmt(value, digits: int = 3) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "-"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return f"{value:.{digits}g}"
    return str(value)


def table(headers: list[str], rows: list[list]) -> str:
    def cell(value) -> str:
        return fmt(value).replace("|", "\\|")  # a bare | would end the cell

    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


# -- the run ----------------------------------------------------------------------------------------
def run(cfg, out: Path, long_ticks: int, long_seconds: float) -> dict:
    """Run every study at size ``cfg`` and write the outputs into ``out``; returns the results.
    long_ticks, long_seconds: length and time cap of the long energy-drift run."""
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    tq.init(arch="cpu", precision="f64")
    integrators = list(tq.INTEGRATORS)
    extreme_names = [n for n in integrators if cfg.extreme_integrators is None or n in cfg.extreme_integrators]
    problems = all_problems(cfg.particles, cfg.network_side, cfg.cluster_size)
    n_int = len(integrators)
    cases = [c for c in CASES if cfg.extreme_cases is None or c.key in cfg.extreme_cases]
    progress = Progress(len(problems) * n_int * cfg.levels + 3 * n_int + len(cases) * len(extreme_names)
                        + len(cfg.f32_problems) * n_int * cfg.levels)

    sections = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        sections[name] = now - clock
        clock = now

    rows = []
    for problem in problems:
        rows += run_problem(problem, integrators, cfg, progress, "f64")
        lap(f"work-precision {problem.name}")
    orders = fit_orders(rows, problems)
    amp = amplification_study(integrators, cfg, progress)
    lap("amplification")
    stiff, network = stiffness_study(integrators, cfg, progress)
    lap("stiffness sweep")
    extreme = extreme_study(cases, extreme_names, cfg, progress)
    lap("extreme cases")
    long_summary, long_series = long_run_study(integrators, long_ticks, long_seconds, progress)
    lap("long runs")

    # float32 last: re-initialising Taichi invalidates every world made before.
    tq.init(arch="cpu", precision="f32")
    for problem in problems:
        if problem.name in cfg.f32_problems:
            rows += run_problem(problem, integrators, cfg, progress, "f32")
    tq.init(arch="cpu", precision="f64")
    lap("float32")

    results = {"cfg": cfg, "problems": problems, "integrators": integrators, "rows": rows, "orders": orders,
               "fastest": fastest(rows), "amplification": amp, "stiffness": stiff, "network": network,
               "extreme": extreme, "cases": cases, "sections": sections, "long": long_summary, "long_series": long_series, "long_ticks": long_ticks,
               "long_seconds": long_seconds,
               "seconds": time.perf_counter() - started}
    write_outputs(results, out)
    return results


def write_outputs(res: dict, out: Path) -> None:
    write_csv(out / "work_precision.csv", res["rows"])
    write_csv(out / "orders.csv", res["orders"])
    write_csv(out / "stability.csv", res["amplification"])
    write_csv(out / "stiffness.csv", res["stiffness"])
    write_csv(out / "extreme.csv", res["extreme"])
    write_csv(out / "long_run.csv", res["long"])
    for problem in res["problems"]:
        fitted = {o["integrator"]: o["fitted"] for o in res["orders"] if o["problem"] == problem.name}
        plots.work_precision(res["rows"], problem.name, problem.title, fitted, out / f"work_precision_{problem.name}.png")
    plots.amplification(res["amplification"], out / "stability.png")
    plots.stiffness(res["stiffness"], out / "stiffness.png")
    plots.long_run(res["long_series"], 0.1, out / "long_run.png")
    (out / "report.md").write_text(markdown(res))


# -- report.md --------------------------------------------------------------------------------------
def _order(value: float) -> str:
    return "-" if math.isnan(value) else f"{value:.2f}"


def _orders_section(res) -> list[str]:
    names = res["integrators"]
    by = {(o["problem"], o["integrator"]): o for o in res["orders"]}
    rows = []
    for problem in res["problems"]:
        cells = []
        for name in names:
            o = by.get((problem.name, name))
            cells.append("-" if o is None else _order(o["fitted"]) + ("" if o["ok"] else " (!)"))
        rows.append([problem.name] + cells)
    rows.append(["theory"] + [str(REGISTRY[n].order) for n in names])
    notes = sorted({f"{o['integrator']} on {o['problem']}: {o['note']}" for o in res["orders"] if o["note"]})
    lines = ["## Fitted convergence orders", "",
             f"Least-squares slope of log(error) against log(dt) over the {FIT_POINTS} smallest steps whose "
             f"errors lie in [{FIT_WINDOW['f64'][0]:g}, {FIT_WINDOW['f64'][1]:g}] (float64; for the reference "
             "problems the floor is raised to 100x the reference's own error). (!) marks a fit more than 0.2 away from "
             "the theory.", "", table(["problem"] + names, rows), ""]
    if notes:
        lines += ["Not fitted:", ""] + [f"- {n}" for n in notes] + [""]
    return lines


def _reference_section(res) -> list[str]:
    refs = [p for p in res["problems"] if p.reference == "reference"]
    if not refs:
        return []
    lines = ["### How the references were checked", "",
             "The nonlinear problems are compared with the NumPy float64 `Reference` (RK4) at twice the "
             "finest step count of the sweep. It was run with N/4, N/2 and N steps: the ratio of the "
             "successive differences should be 2^4 = 16 (RK4 in its asymptotic range), and "
             "|x_N - x_N/2| / 15 estimates its own error (Richardson).", "",
             table(["problem", "reference steps N", "difference ratio (16 expected)", "error estimate (m)",
                    "smallest engine error in fits (m)"],
                   [[p.name, p.check["steps"], p.check["ratio"], p.check["error_estimate"],
                     min((r["error"] for r in res["rows"] if r["problem"] == p.name and r["precision"] == "f64"
                          and r["error"] >= max(FIT_WINDOW["f64"][0], 100 * p.check["error_estimate"])),
                         default=math.nan)] for p in refs]), ""]
    return lines


def _fastest_section(res) -> list[str]:
    targets = sorted({f["target"] for f in res["fastest"]}, reverse=True)
    by = {(f["problem"], f["target"]): f for f in res["fastest"]}
    rows = []
    for problem in res["problems"]:
        cells = []
        for t in targets:
            f = by[(problem.name, t)]
            cells.append(f"{f['integrator']} ({fmt(f['seconds'], 2)} s)" if f["integrator"] else "none")
        rows.append([problem.name] + cells)
    return ["## Which integrator wins at which accuracy", "",
            "The integrator with the shortest measured run (median wall time) that reached each error, "
            "per problem (float64):", "", table(["problem"] + [f"error <= {t:g}" for t in targets], rows), ""]


def _f32_section(res) -> list[str]:
    f32 = [r for r in res["rows"] if r["precision"] == "f32"]
    if not f32:
        return []
    rows = []
    for problem in dict.fromkeys(r["problem"] for r in f32):
        for name in res["integrators"]:
            best = {p: min((r["error"] for r in res["rows"] if r["problem"] == problem and r["integrator"] == name
                            and r["precision"] == p), default=math.nan) for p in ("f32", "f64")}
            rows.append([problem, name, best["f64"], best["f32"]])
    return ["## float32 against float64", "",
            "The smallest error reached over the step sweep (the rounding floor for the higher orders):", "",
            table(["problem", "integrator", "best error f64 (m)", "best error f32 (m)"], rows), ""]


def _stability_section(res) -> list[str]:
    amp = res["amplification"]
    names = res["integrators"]
    show_z = [0.5, 1.0, 1.5, 2.0, 2.1, 2.5, 2.8, 3.0]
    by = {(r["integrator"], round(r["z"], 6)): r for r in amp}
    rows = []
    for name in names:
        cells = []
        for z in show_z:
            r = by.get((name, z))
            cells.append("-" if r is None else f"{r['measured']:.6f} / {r['theory']:.6f}")
        rows.append([name] + cells)
    worst = max(amp, key=lambda r: abs(r["rel_error"]) if math.isfinite(r["rel_error"]) else math.inf)
    return ["## Stability", "", "### Amplification factor on the oscillator", "",
            "Measured as exp(log(A_n / A_0) / n), A = sqrt(x^2 + (v/w)^2), over "
            f"{res['cfg'].stability_ticks} steps (an oscillator whose A left [1e-20, 1e20] at a read-back was "
            "rescaled to A = 1 and the factor kept: the system is linear), against THEORY.md. "
            f"Largest relative difference over all {len(amp)} points: {abs(worst['rel_error']):.2%} "
            f"({worst['integrator']} at z = {worst['z']:g}). Cells: measured / theory.", "",
            table(["integrator"] + [f"z = {z:g}" for z in show_z], rows), "",
            "![amplification](stability.png)", ""]


def _stiffness_section(res) -> list[str]:
    net = res["network"]
    rows = []
    for r in res["stiffness"]:
        found = r["k_max_measured"] < r["k_swept_up_to"]
        measured = fmt(r["k_max_measured"]) if found else f"> {r['k_swept_up_to']:g}"
        rows.append([r["integrator"], measured, fmt(r["z_measured"]), fmt(r["z_limit"]), fmt(r["k_bound"]),
                     fmt(r["z_predicted"]), fmt(r["k_predicted"]),
                     fmt(r["k_max_measured"] / r["k_predicted"]) if found and math.isfinite(r["k_predicted"]) else "-",
                     r["ticks"], r["solver_failures"]])
    return ["### Stiff springs: largest stable stiffness", "",
            f"A {net['side']}x{net['side']} grid ({net['springs']} structural and shear springs, unit masses, "
            f"{net['fixed']} fixed), displaced 1% at random, ticked {net['ticks']} times at dt = {net['tick']:.6g} s "
            "(integrators with no stability limit 2% as often: each of their ticks is a CG solve; "
            "'CG failures' counts their ticks that hit the iteration cap). "
            f"Its highest normal-mode frequency (linearised at rest) is w_max = {net['w_per_sqrt_k']:.4f} sqrt(k/m). "
            f"Stable means finite with the energy below 1e3 times its start. The bound is k with w_max h = z_limit "
            f"(THEORY.md); the prediction applies the same 1e3 criterion to the highest mode: "
            f"amplification(z)^(2 x ticks) <= 1e3 (it also covers the integrators with no strict bound).",
            "", table(["integrator", "k_max measured", "z = w_max h there", "z_limit", "k bound",
                       "z predicted", "k predicted", "measured / predicted", "ticks", "CG failures"], rows), "",
            "![stiffness](stiffness.png)", ""]


def _extreme_section(res) -> list[str]:
    ext = res["extreme"]
    names = list(dict.fromkeys(r["integrator"] for r in ext))
    by = {(r["case"], r["integrator"]): r for r in ext}

    def cell(r):
        drift = r["energy_drift"]
        if r["diverged_at_tick"]:
            text = f"diverged, caught at tick {r['diverged_at_tick']}"
        elif not r["finite"]:
            text = "NOT finite, not caught"
        elif math.isfinite(drift) and abs(drift) > 1e6:
            text = f"finite but E grew by {fmt(drift, 2)}, not caught"
        else:
            text = f"finite, drift {fmt(drift, 2)}"
        if r["as_expected"] == "no":
            text += " **(unexpected)**"
        return text

    rows = [[case.name, case.expect] + [cell(by[(case.name, n)]) for n in names] for case in res["cases"]]
    detail = [[r["case"], r["integrator"], r["check"], r["as_expected"] or "-",
               f"{r['warnings']} ({r['first_warning']})" if r["warnings"] else "0"] for r in ext]
    return ["### Extreme cases", "",
            f"Each case ran {res['cfg'].extreme_ticks} ticks (the very large dt case half as many) with the "
            "engine's divergence check every 10 ticks. Energy drift is (E_end - E_0)/|E_0| (absolute when E_0 = 0; "
            "'-' when an energy is not finite).", "",
            table(["case", "expected"] + names, rows), "", "<details><summary>checks per case</summary>", "",
            table(["case", "integrator", "check", "as expected", "warnings"], detail), "", "</details>", ""]


def _long_section(res) -> list[str]:
    rows = [[r["integrator"], r["z"], r["ticks"], r["drift"], r["max_deviation"], r["theory_drift"]]
            for r in res["long"]]
    per_tick = {r["integrator"]: r["seconds"] / r["ticks"] for r in res["long"]}
    return ["### Very long runs", "",
            f"{res['long_ticks']} ticks (or as many as fit in {res['long_seconds']:g} s; column ticks) of "
            "dt = 1/240 s on one oscillator per z = w h (all in one world). drift is "
            "E/E0 - 1 at the end, max |E/E0 - 1| over 50 samples, theory the growth of the energy norm "
            "squared, amplification^(2n) - 1 (0 for the symplectic integrators, whose energy oscillates instead); "
            "'-' and inf: the energy overflowed. "
            "Wall time per tick: " + ", ".join(f"{n} {1e6 * s:.0f} us" for n, s in per_tick.items()) + ".", "",
            table(["integrator", "z", "ticks", "drift", "max deviation", "theory drift"], rows), "",
            "![long run](long_run.png)", ""]


def _findings(res) -> list[str]:
    lines = ["## Findings", ""]
    exact_ok = [o for o in res["orders"] if o["problem"] in ("oscillator", "orbit")]
    lines.append("- Fitted orders on the oscillator and the orbit: " + "; ".join(
        f"{o['integrator']} {_order(o['fitted'])} ({o['problem']})" for o in exact_ok) + ".")
    others = [o for o in res["orders"] if o["problem"] not in ("oscillator", "orbit")]
    lines.append("- On drag (velocity-dependent force), the spring network and the charge cluster: " + "; ".join(
        f"{o['integrator']} {_order(o['fitted'])} ({o['problem']})" for o in others) + ".")
    off = [o for o in res["orders"] if not o["ok"]]
    lines.append("- Fits more than 0.2 away from the theory: " + ("; ".join(
        f"{o['integrator']} on {o['problem']} {_order(o['fitted'])} (theory {o['theory']}"
        f"{', ' + o['note'] if o['note'] else ''})" for o in off) if off else "none") + ".")
    first = res["problems"][0].name
    per_tick = {}
    for name in res["integrators"]:
        mine = [r for r in res["rows"] if r["problem"] == first and r["integrator"] == name and r["precision"] == "f64"]
        long_runs = [r["seconds_min"] / r["steps"] for r in mine if r["steps"] >= 256]
        if long_runs:
            per_tick[name] = float(np.median(long_runs))
    line = (f"- Wall time per tick on the {first} ({len(res['problems'][0].x0)} particles; per run of >= 256 ticks "
            "the fastest of its repeats, the median over those runs), in microseconds: " + ", ".join(f"{n} {1e6 * t:.0f}" for n, t in per_tick.items()) + ".")
    explicit = [n for n in per_tick if not REGISTRY[n].implicit]
    if explicit:
        most = max(explicit, key=lambda n: REGISTRY[n].force_evals)
        least = min(explicit, key=lambda n: REGISTRY[n].force_evals)
        evals = REGISTRY[most].force_evals / REGISTRY[least].force_evals
        if evals > 1:
            cost = per_tick[most] / per_tick[least]
            line += (f" {most} evaluates the forces {evals:g}x as often per tick as {least} and costs {cost:.2f}x "
                     f"its tick: " + ("the fixed cost of a tick (launching its kernel from Python) dominates."
                                      if cost < evals / 2 else "the force evaluations dominate."))
    lines.append(line)
    for problem in res["problems"]:
        wins = [f for f in res["fastest"] if f["problem"] == problem.name and f["integrator"]]
        if wins:
            lines.append(f"- {problem.name}: " + ", ".join(f"error <= {f['target']:g}: {f['integrator']}"
                                                           for f in wins) + ".")
    amp = [r for r in res["amplification"] if math.isfinite(r["rel_error"])]
    lines.append(f"- Amplification factors: largest difference from THEORY.md "
                 f"{max(abs(r['rel_error']) for r in amp):.2%} over {len(amp)} (integrator, z) points.")
    lines.append("- Largest stable stiffness (measured / bound from the highest frequency): " + "; ".join(
        f"{r['integrator']} {fmt(r['k_max_measured'])}"
        + ("" if r["k_max_measured"] < r["k_swept_up_to"] else " (none found)")
        + f" / {fmt(r['k_bound'])}" for r in res["stiffness"]) + " N/m.")
    ext = res["extreme"]
    caught = sorted({r["key"] for r in ext if r["diverged_at_tick"]})
    unexpected = [f"{r['key']} ({r['integrator']}: {r['check']})" for r in ext if r["as_expected"] == "no"]
    lines.append(f"- Extreme cases ({len(res['cases'])}, keys as in `extreme.csv`): the engine caught a blow-up in "
                 f"{', '.join(caught) or 'none'}; not as expected: {'; '.join(unexpected) or 'none'}.")
    z_show = 0.1
    lines.append(f"- Energy drift E/E0 - 1 at z = w h = {z_show} after a long run: " + "; ".join(
        f"{r['integrator']} {fmt(r['drift'], 2)} ({r['ticks']} ticks)" for r in res["long"] if r["z"] == z_show) + ".")
    return lines + [""]


def markdown(res: dict) -> str:
    cfg = res["cfg"]
    times = ", ".join(f"{name} {sec:.0f} s" for name, sec in res["sections"].items())
    lines = ["# taichi_quantum: error against run time, and stability", "",
             f"Generated by `python -m taichi_quantum.report{' --quick' if cfg.name == 'quick' else ''}"
             f"{'' if res['long_ticks'] == cfg.long_ticks else ' --long-ticks ' + str(res['long_ticks'])}` "
             f"({cfg.name} size) in {res['seconds']:.0f} s on {platform.machine()} / Python "
             f"{platform.python_version()}, Taichi arch=cpu, NumPy {np.__version__}. All numbers below come from "
             "the CSV files next to this page.", "", f"Time per section: {times}.", ""]
    lines += _findings(res)
    lines += ["## Error against run time", "",
              "Each problem is an ensemble of particles (initial conditions drawn at random, fixed seed); the "
              "error is the largest position error over the ensemble at the end time; the time is the median "
              f"of {cfg.repeats} runs after a warm-up tick that compiled the kernels. force_evals in "
              "`work_precision.csv` counts force evaluations per particle over the run.", ""]
    for problem in res["problems"]:
        n = len(problem.x0)
        lines += [f"### {problem.title}", "", f"{n} particles, end time {problem.end_time:g} s.", "",
                  f"![{problem.name}](work_precision_{problem.name}.png)", ""]
    lines += _orders_section(res) + _reference_section(res) + _fastest_section(res) + _f32_section(res)
    lines += _stability_section(res) + _stiffness_section(res) + _extreme_section(res) + _long_section(res)
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    cfg = QUICK if args.quick else FULL
    if args.long_ticks is None:
        res = run(cfg, args.out, cfg.long_ticks, cfg.long_seconds)
    else:
        res = run(cfg, args.out, args.long_ticks, math.inf)
    print(f"report written to {args.out / 'report.md'} in {res['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
