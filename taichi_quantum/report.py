"""``python -m taichi_quantum.report [--quick] [--out DIR] [--long-ticks N]``: run the studies and
write ``work_precision.csv``, ``tick_loop.csv``, ``orders.csv``, ``tree_error.csv``, ``stability.csv``,
``stiffness.csv``, ``implicit_cost.csv``, ``extreme.csv``, ``long_run.csv``, the PNG plots and ``report.md`` into DIR (default ``docs/report``).

``--quick`` is the CI size (under a minute); the committed report is the full size (under 10
minutes on 2 cores). The study code is the same in both; see :mod:`taichi_quantum.studies`. Each
measured table in ``report.md`` says what theory predicts and links to its section of
``docs/theory.md``.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import time
from pathlib import Path

import taichi_quantum as tq
from taichi_quantum.cli import OneLineParser, check_output_folder, positive_int
from taichi_quantum.studies import FULL, QUICK, plots
from taichi_quantum.studies.accuracy import fastest, fit_orders, run_problem
from taichi_quantum.studies.extreme import CASES, extreme_study, long_run_study
from taichi_quantum.studies.implicit_cost import PRECONDITIONERS, implicit_cost_study
from taichi_quantum.studies.problems import all_problems, exact_problems
from taichi_quantum.studies.tree_error import tree_error_study
from taichi_quantum.progress import Progress
from taichi_quantum.studies.stability import (amplification_study, damped_eigenvalues, stability_regions,
                                              stiffness_study)
from taichi_quantum.studies.writeup import DAMPED_Z, DAMPED_ZETA, markdown

DEFAULT_OUT = Path("docs/report")


def parse_args(argv=None) -> argparse.Namespace:
    parser = OneLineParser(prog="python -m taichi_quantum.report",
                     description="Error against run time and stability studies of every integrator.")
    parser.add_argument("--quick", action="store_true", help="the small CI variant (under a minute)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    parser.add_argument("--long-ticks", type=positive_int, default=None,
                        help=f"ticks of the long energy-drift run, with no time cap (default: {QUICK.long_ticks} "
                             f"quick, {FULL.long_ticks} full, each integrator cut short after "
                             f"{FULL.long_seconds:g} s)")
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


# -- the run ----------------------------------------------------------------------------------------
def run(cfg, out: Path, long_ticks: int, long_seconds: float, command: str = "") -> dict:
    """Run every study at size ``cfg`` and write the outputs into ``out``; returns the results.
    long_ticks, long_seconds: length and time cap (per integrator) of the long energy-drift run;
    command: how the report was asked for (named in its header)."""
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    load_start = os.getloadavg()[0]
    tq.init(arch="cpu", precision="f64")
    integrators = list(tq.INTEGRATORS)
    extreme_names = [n for n in integrators if cfg.extreme_integrators is None or n in cfg.extreme_integrators]
    problems = all_problems(cfg.particles, cfg.network_side, cfg.cluster_size)
    large = exact_problems(cfg.large_particles, cfg.large_problems) if cfg.large_particles else []
    n_int = len(integrators)
    cases = [c for c in CASES if cfg.extreme_cases is None or c.key in cfg.extreme_cases]
    total = ((len(problems) + len(large) + len(cfg.f32_problems)) * n_int * cfg.levels + 3 * n_int
             + len(cases) * len(extreme_names) + len(cfg.tree_cases) * (1 + len(cfg.tree_thetas))
             + len(PRECONDITIONERS) * len(cfg.implicit_stiffness))

    sections = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        sections[name] = sections.get(name, 0.0) + now - clock
        clock = now

    rows, loops = [], []
    with Progress(total) as progress:
        for problem in problems:
            got, loop = run_problem(problem, integrators, cfg, progress, "f64", "small",
                                    tick_loop_steps=cfg.tick_loop_steps if problem.name == "oscillator" else 0)
            rows += got
            loops += loop
            lap(f"work-precision {problem.name} ({len(problem.x0):,})")
        for problem in large:
            got, loop = run_problem(problem, integrators, cfg, progress, "f64", "large", cfg.large_max_run_seconds,
                                    tick_loop_steps=max(8, cfg.tick_loop_steps // 8) if problem.name == "oscillator" else 0)
            rows += got
            loops += loop
            lap(f"work-precision {problem.name} ({len(problem.x0):,})")
        tree = tree_error_study(cfg, progress)
        lap("tree error")
        amp = amplification_study(integrators, cfg, progress)
        lap("amplification")
        stiff, network = stiffness_study(integrators, cfg, progress)
        lap("stiffness sweep")
        implicit = implicit_cost_study(cfg, progress)
        lap("implicit cost")
        extreme = extreme_study(cases, extreme_names, cfg, progress)
        lap("extreme cases")
        long_summary, long_series = long_run_study(integrators, long_ticks, long_seconds, progress)
        lap("long runs")

        # float32 last: re-initialising Taichi invalidates every world made before.
        tq.init(arch="cpu", precision="f32")
        for problem in problems:
            if problem.name in cfg.f32_problems:
                rows += run_problem(problem, integrators, cfg, progress, "f32", "small")[0]
        tq.init(arch="cpu", precision="f64")
        lap("float32")
    regions = stability_regions()
    orders = fit_orders(rows, problems)

    results = {"cfg": cfg, "problems": problems, "large": large, "integrators": integrators, "rows": rows,
               "loops": loops, "orders": orders, "tree": tree, "fastest": fastest(rows), "amplification": amp,
               "stiffness": stiff, "network": network, "implicit": implicit, "extreme": extreme, "cases": cases, "sections": sections,
               "long": long_summary, "long_series": long_series, "long_ticks": long_ticks,
               "long_seconds": long_seconds, "regions": regions, "command": command,
               "load": (load_start, os.getloadavg()[0])}
    write_outputs(results, out)
    results["seconds"] = time.perf_counter() - started
    (out / "report.md").write_text(markdown(results))
    return results


def write_outputs(res: dict, out: Path) -> None:
    """The CSV files and the figures (report.md is written last, once the total time is known)."""
    write_csv(out / "work_precision.csv", res["rows"])
    write_csv(out / "tick_loop.csv", res["loops"])
    write_csv(out / "orders.csv", res["orders"])
    write_csv(out / "tree_error.csv", res["tree"])
    write_csv(out / "stability.csv", res["amplification"])
    write_csv(out / "stiffness.csv", res["stiffness"])
    write_csv(out / "implicit_cost.csv", res["implicit"])
    write_csv(out / "extreme.csv", res["extreme"])
    write_csv(out / "long_run.csv", res["long"])
    for problem in res["problems"]:
        fitted = {(o["size"], o["integrator"]): o["fitted"] for o in res["orders"] if o["problem"] == problem.name}
        plots.work_precision(res["rows"], problem.name, problem.title, fitted, out / f"work_precision_{problem.name}.png")
    plots.tree_error(res["tree"], out / "tree_error.png")
    plots.amplification(res["amplification"], out / "stability.png")
    damped = {z: damped_eigenvalues(DAMPED_ZETA, [z]) for z in DAMPED_Z}
    plots.stability_regions(res["regions"], DAMPED_ZETA, damped, out / "stability_regions.png")
    plots.stiffness(res["stiffness"], out / "stiffness.png")
    plots.implicit_cost(res["implicit"], out / "implicit_cost.png")
    plots.long_run(res["long_series"], 0.1, out / "long_run.png")


def main(argv=None) -> int:
    args = parse_args(argv)
    cfg = QUICK if args.quick else FULL
    command = "python -m taichi_quantum.report" + (" " + " ".join(sys.argv[1:] if argv is None else argv)).rstrip()
    if args.long_ticks is None:
        res = run(cfg, args.out, cfg.long_ticks, cfg.long_seconds, command)
    else:
        res = run(cfg, args.out, args.long_ticks, math.inf, command)
    print(f"report written to {args.out / 'report.md'} in {res['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
