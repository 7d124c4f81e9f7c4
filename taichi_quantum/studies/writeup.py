"""The text of ``report.md``: every section of the generated report, written from the studies'
results (``taichi_quantum.report.run``), with the theory it is checked against linked into
``docs/theory.md``."""
from __future__ import annotations

import math
import os
import platform

import numpy as np

from taichi_quantum.integrators import REGISTRY

from .accuracy import FIT_POINTS, FIT_WINDOW, per_tick_cost
from .implicit_cost import implicit_cost_finding, implicit_cost_section
from .text import PAGE, fmt, table, theory_link
from .tree_error import TIMED_TICKS as TREE_TIMED_TICKS


#: The damped oscillator marked on the stability-region figure: damping ratio and z = w h.
DAMPED_ZETA = 0.2
DAMPED_Z = (0.5, 1.0, 2.0, 2.8)


# -- report.md --------------------------------------------------------------------------------------
SIZES = ("small", "large")


def _order(value: float) -> str:
    return "-" if math.isnan(value) else f"{value:.2f}"


def _us(seconds: float) -> str:
    return "-" if not math.isfinite(seconds) else f"{1e6 * seconds:.3g}"


def _sizes(res) -> list[tuple[str, int]]:
    """(size, particles) of the exact problems, small first."""
    seen = dict.fromkeys((r["size"], r["particles"]) for r in res["rows"]
                         if r["problem"] == "oscillator" and r["precision"] == "f64")
    return sorted(seen, key=lambda sp: SIZES.index(sp[0]))


def _costs(res) -> dict:
    """{(size, integrator): (seconds per tick, fixed seconds per run)} on the oscillator."""
    return {(size, name): per_tick_cost(res["rows"], "oscillator", size, name)
            for size, _ in _sizes(res) for name in res["integrators"]}


def _tree_section(res) -> list[str]:
    """The Coulomb tree's force error against time per evaluation (``tree_error.csv``)."""
    rows = res["tree"]
    if not rows:
        return []
    body = [[r["case"], r["theta"], "exact" if r["theta"] == 0 else r["rms_error"],
             "exact" if r["theta"] == 0 else r["max_error"], 1e3 * r["seconds_per_eval"]] for r in rows]
    return ["### Force error against time per evaluation: the Coulomb tree", "",
            f"`Magnetism(theta)` on {rows[0]['charges']:,} charges (+1/-1 alternately, the charges scene's density "
            "and pair law; *uniform* in a box or *clustered* in 16 Plummer spheres), float64: the RMS and largest "
            "relative acceleration error of the tree against the exact sum (theta = 0), and the wall time of one "
            "force evaluation (one semi-implicit Euler tick, the median of "
            f"{TREE_TIMED_TICKS}). Here theta is the knob that the step count is for the integrators. Theory: "
            "a third-order expansion's error falls as theta^4, and an accepted node's error is bounded by "
            "(b/r)^4 with b < theta r; the method and the larger table are in "
            f"{theory_link('the-coulomb-tree', 'the Coulomb tree')}.", "",
            table(["case", "theta", "RMS rel. error", "max rel. error", "ms per evaluation"], body), "",
            "![tree error](tree_error.png)", ""]


def _orders_section(res) -> list[str]:
    names = res["integrators"]
    by = {(o["problem"], o["size"], o["integrator"]): o for o in res["orders"]}
    rows = []
    for problem, size, particles in dict.fromkeys((o["problem"], o["size"], o["particles"]) for o in res["orders"]):
        cells = []
        for name in names:
            o = by.get((problem, size, name))
            cells.append("-" if o is None else _order(o["fitted"]) + ("" if o["ok"] else " (!)"))
        rows.append([problem, f"{particles:,}"] + cells)
    rows.append(["theory", ""] + [str(REGISTRY[n].order) for n in names])
    notes = sorted({f"{o['integrator']} on {o['problem']} ({o['particles']:,}): {o['note']}"
                    for o in res["orders"] if o["note"]})
    lines = ["## Fitted convergence orders", "",
             f"Least-squares slope of log(error) against log(dt) over the {FIT_POINTS} smallest steps whose "
             f"errors lie in [{FIT_WINDOW['f64'][0]:g}, {FIT_WINDOW['f64'][1]:g}] (float64; for the reference "
             "problems the floor is raised to 100x the reference's own error). (!) marks a fit more than 0.2 away from "
             "the theory; the large ensembles' sweeps stop earlier (their runs are longer), so they fit coarser steps. "
             "Theory: an integrator of order p makes a global error O(h^p) at a fixed end time, so the slope is p "
             f"({theory_link('convergence-order', 'Convergence order')}).", "",
             table(["problem", "particles"] + names, rows), ""]
    if notes:
        lines += ["Not fitted:", ""] + [f"- {n}" for n in notes] + [""]
    return lines


def _reference_section(res) -> list[str]:
    refs = [p for p in res["problems"] if p.reference == "reference"]
    if not refs:
        return []
    lines = ["### How the references were checked", "",
             "The nonlinear problems are compared with the NumPy float64 `Reference` (RK4) at twice the "
             "finest step count of the sweep. It was run with N/4, N/2 and N steps, and |x_N - x_N/2| / 15 "
             "estimates its own error (Richardson). Theory: in its asymptotic range RK4's error falls 2^4 = 16-fold "
             f"per halving of the step, so the ratio of successive differences is 16 ({theory_link('rk4', 'RK4')}).",
             "", table(["problem", "reference steps N", "difference ratio (16 expected)", "error estimate (m)",
                        "smallest engine error in fits (m)"],
                       [[p.name, p.check["steps"], p.check["ratio"], p.check["error_estimate"],
                         min((r["error"] for r in res["rows"] if r["problem"] == p.name and r["precision"] == "f64"
                              and r["error"] >= max(FIT_WINDOW["f64"][0], 100 * p.check["error_estimate"])),
                             default=math.nan)] for p in refs]), ""]
    return lines


def _cost_section(res) -> list[str]:
    costs = _costs(res)
    sizes = _sizes(res)
    rows = []
    for name in res["integrators"]:
        evals = REGISTRY[name].force_evals
        row = [name, evals]
        for size, count in sizes:
            tick, fixed = costs[(size, name)]
            row += [_us(tick), f"{1e9 * tick / (count * evals):.3g}" if math.isfinite(tick) else "-"]
        row.append(_us(costs[(sizes[0][0], name)][1]))  # '-' for implicit_euler: a launch per tick
        rows.append(row)
    headers = ["integrator", "force evaluations per tick"]
    for size, count in sizes:
        headers += [f"us per tick, {count:,}", f"ns per particle and evaluation, {count:,}"]
    headers.append(f"fixed us per run(), {sizes[0][1]:,}")
    return ["## What a tick costs", "",
            "On the oscillator, from the work-precision runs: per tick, the median over runs of >= 256 ticks "
            "of their fastest repeat divided by the ticks (the longest run where the sweep stopped earlier); the "
            "fixed cost of one `run()` is the fastest run of <= 16 ticks less its ticks' share ('-' for "
            "implicit_euler, which launches every tick). "
            "Theory: a tick evaluates the forces `force_evals` times for every particle "
            f"({theory_link('at-a-glance', 'At a glance')}), so at a fixed size its cost should grow with that "
            "count, plus whatever a launch costs; implicit_euler adds a CG solve whose convergence test runs on the "
            f"host, one launch per tick ({theory_link('implicit-solver', 'Implicit solver')}).", "",
            table(headers, rows), ""] + _tick_loop_section(res)


def _tick_loop_section(res) -> list[str]:
    loops = res["loops"]
    if not loops:
        return []
    rows = [[r["integrator"], f"{r['particles']:,}", r["steps"], _us(r["tick_loop_seconds"] / r["steps"]),
             _us(r["run_seconds"] / r["steps"]), f"{r['speedup']:.3g}"] for r in loops]
    return ["### A loop of tick() against one run()", "",
            "The same ticks from the same start, timed both ways (fastest of 3): a Python loop of `tick(dt)` "
            "(one kernel launch and its Python bookkeeping per tick, how the report timed every run before) and "
            "one `run(ticks, dt)` (bitwise the same result). Theory: the result is the same bits either way "
            f"({theory_link('determinism', 'Determinism')}); only the launches differ: one per run on a small "
            "world on the CPU, one per tick on a large one.", "",
            table(["integrator", "particles", "ticks", "us per tick, tick() loop", "us per tick, run()",
                   "tick() loop / run()"], rows), ""]


def _fastest_section(res) -> list[str]:
    targets = sorted({f["target"] for f in res["fastest"]}, reverse=True)
    by = {(f["problem"], f["size"], f["target"]): f for f in res["fastest"]}
    counts = {(r["problem"], r["size"]): r["particles"] for r in res["rows"]}
    rows = []
    for problem, size in dict.fromkeys((f["problem"], f["size"]) for f in res["fastest"]):
        cells = []
        for t in targets:
            f = by[(problem, size, t)]
            if not f["integrator"]:
                cells.append("none")
                continue
            text = f"{f['integrator']} ({fmt(f['seconds'], 2)} s"
            if f["runner_up"]:
                text += f"; {f['runner_up']} {f['runner_up_seconds'] / f['seconds']:.2g}x"
            cells.append(text + ")")
        rows.append([problem, f"{counts[(problem, size)]:,}"] + cells)
    costs = _costs(res)
    fixed = float(np.nanmedian([costs[("small", n)][1] for n in res["integrators"]
                                if not REGISTRY[n].implicit and ("small", n) in costs] or [math.nan]))
    noise = (f" At the small size every run pays the fixed {_us(fixed)} us of one `run()` (see What a tick costs), "
             "so where the runs are a few dozen ticks (the loose errors) winners within about 1.2x of each other are "
             "a tie within the machine's noise." if math.isfinite(fixed) else "")
    evals_rows = []
    for problem, size in dict.fromkeys((f["problem"], f["size"]) for f in res["fastest"] if f["size"] == "small"):
        evals_rows.append([problem] + [f"{by[(problem, size, t)]['fewest_evals'] or 'none'}"
                                       + (f" ({by[(problem, size, t)]['fewest_evals_count']})"
                                          if by[(problem, size, t)]["fewest_evals"] else "") for t in targets])
    return ["## Which integrator wins at which accuracy", "",
            "Per problem and ensemble size (float64), the integrator with the shortest measured run (median wall "
            "time of one `run()`) that reached each error, and how much longer the next-best integrator's "
            "shortest such run took. 'none': no run of the sweep got there (the large sweeps stop after runs of "
            f"{res['cfg'].large_max_run_seconds:g} s). Theory: with an error C h^p and a cost of (evaluations per "
            "tick) x T/h, reaching an error e costs about evaluations x T (C/e)^(1/p): the highest order wins "
            "as e shrinks, the constant C and the evaluations per tick decide at loose e "
            f"({theory_link('convergence-order', 'Convergence order')}).{noise}", "",
            table(["problem", "particles"] + [f"error <= {t:g}" for t in targets], rows), "",
            "Counted in force evaluations per particle instead of seconds (small size; the count in brackets), "
            "the machine-independent form of the same question:", "",
            table(["problem"] + [f"error <= {t:g}" for t in targets], evals_rows), ""]


def _f32_section(res) -> list[str]:
    f32 = [r for r in res["rows"] if r["precision"] == "f32"]
    if not f32:
        return []
    rows = []
    for problem in dict.fromkeys(r["problem"] for r in f32):
        for name in res["integrators"]:
            best = {p: min((r["error"] for r in res["rows"] if r["problem"] == problem and r["integrator"] == name
                            and r["precision"] == p and r["size"] == "small"), default=math.nan)
                    for p in ("f32", "f64")}
            rows.append([problem, name, best["f64"], best["f32"]])
    return ["## float32 against float64", "",
            "The smallest error reached over the step sweep (small size). Theory: the truncation error falls as "
            f"h^p ({theory_link('convergence-order', 'Convergence order')}) until rounding, about n eps per run "
            "(eps = 1.2e-7 in float32, 2.2e-16 in float64), takes over: float32 stops improving near 1e-6, so only "
            "the higher orders are limited by it.", "",
            table(["problem", "integrator", "best error f64 (m)", "best error f32 (m)"], rows), ""]


def _regions_section(res) -> list[str]:
    reg = res["regions"]
    scalar = ", ".join(reg["modulus"])
    partitioned = ", ".join(reg["curves"])
    return ["### Stability regions", "",
            f"Left: the region |R(lambda h)| <= 1 of each integrator with a scalar stability function ({scalar}; "
            "each drawn from its class's own `stability_function`), the imaginary axis where the undamped "
            f"oscillator's lambda h = +-i z lies, and a damped oscillator's lambda h = z (-zeta +- i sqrt(1 - zeta^2)) "
            f"at zeta = {DAMPED_ZETA:g} for z = w h in {', '.join(f'{z:g}' for z in DAMPED_Z)}. Right: the partitioned "
            f"symplectic schemes ({partitioned}), whose tick on the oscillator is a 2x2 matrix rather than a scalar "
            "factor, by their |lambda|(z) from `amplification`. Theory: a step is stable where its lambda h lies in "
            "the region; euler's disk and midpoint's region touch the imaginary axis only at 0 (the undamped "
            "oscillator grows for every h), rk4's covers it up to 2 sqrt(2), implicit_euler is stable outside the "
            "disk |w - 1| < 1, so on the whole left half-plane "
            f"({theory_link('linear-stability', 'Linear stability')}, "
            f"{theory_link('damping-and-stability', 'Damping and stability')}).", "",
            "![stability regions](stability_regions.png)", ""]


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
    return ["## Stability", ""] + _regions_section(res) + ["### Amplification factor on the oscillator", "",
            "Measured as exp(log(A_n / A_0) / n), A = sqrt(x^2 + (v/w)^2), over "
            f"{res['cfg'].stability_ticks} steps (an oscillator whose A left [1e-20, 1e20] at a read-back was "
            "rescaled to A = 1 and the factor kept: the system is linear), against each integrator's "
            "`amplification(z)`. Theory: one tick is a 2x2 matrix on (x, v/w) whose spectral radius is "
            "|lambda|(z), sqrt(1 + z^2) for euler, 1 up to z = 2 for the second-order symplectic schemes, "
            f"1/sqrt(1 + z^2) for implicit_euler ({theory_link('linear-stability', 'Linear stability')}). "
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
            f"of the integrator; the prediction applies the same 1e3 criterion to the highest mode: "
            f"amplification(z)^(2 x ticks) <= 1e3 (it also covers the integrators with no strict bound). "
            "Theory: linearised, the network is a set of normal modes, each an oscillator, so it is stable "
            "when w_max h stays within the integrator's limit "
            f"({theory_link('spring-networks', 'Spring networks')}, "
            f"{theory_link('linear-stability', 'Linear stability')}).",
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
            "'-' when an energy is not finite). Theory: a step with w h or k1 h / m far beyond the "
            "integrator's limit multiplies the energy by |lambda|^2 per tick, so the check every 10 ticks "
            "catches it long before overflow, and the force laws give zero, not NaN, at zero length "
            f"({theory_link('divergence-detection', 'Divergence detection')}, "
            f"{theory_link('traps-of-older-engines', 'Traps of older engines')}).", "",
            table(["case", "expected"] + names, rows), "", "<details><summary>checks per case</summary>", "",
            table(["case", "integrator", "check", "as expected", "warnings"], detail), "", "</details>", ""]


def _long_section(res) -> list[str]:
    rows = [[r["integrator"], r["z"], r["ticks"], r["drift"], r["max_deviation"], r["theory_drift"]]
            for r in res["long"]]
    per_tick = {r["integrator"]: (r["seconds"] / r["ticks"], r["ticks"]) for r in res["long"]}
    short = [n for n, (_, ticks) in per_tick.items() if ticks < res["long_ticks"]]
    cap = (f" Cut short after {res['long_seconds']:g} s: {', '.join(short)} (a tick of implicit_euler is a CG "
           "solve launched from the host, one launch per tick; its energy has decayed long before)." if short else "")
    return ["### Very long runs", "",
            f"{res['long_ticks']:,} ticks of dt = 1/240 s on one oscillator per z = w h (all in one world), one "
            f"`run()` between samples, each integrator cut short after {res['long_seconds']:g} s (column ticks).{cap} "
            "drift is E/E0 - 1 at the end, max |E/E0 - 1| over the samples (spaced evenly in log(tick)), theory the "
            "growth of the energy norm squared, amplification^(2n) - 1 (0 for the symplectic integrators, whose "
            "energy oscillates instead); '-' and inf: the energy overflowed. Theory: per tick the energy norm is "
            "multiplied by amplification(z)^2 (1 + z^2 for euler, 1 + z^4/4 for midpoint, 1 - z^6/72 + z^8/576 for "
            "rk4, 1/(1 + z^2) for implicit_euler), while the symplectic schemes keep it in a bounded band however "
            f"long the run ({theory_link('energy-behaviour', 'Energy behaviour')}). "
            "Wall time per tick: " + ", ".join(f"{n} {_us(s)} us" for n, (s, _) in per_tick.items()) + ".", "",
            table(["integrator", "z", "ticks", "drift", "max deviation", "theory drift"], rows), "",
            "![long run](long_run.png)", ""]


def _dominates(cost: float, evals: float) -> str:
    return "the force evaluations dominate" if cost >= evals / 2 else "a fixed cost per tick dominates"


def _findings(res) -> list[str]:
    lines = ["## Findings", ""]
    small = [o for o in res["orders"] if o["size"] == "small"]
    large = [o for o in res["orders"] if o["size"] == "large"]
    lines.append("- Fitted orders (small ensembles): " + "; ".join(
        f"{p}: " + ", ".join(f"{o['integrator']} {_order(o['fitted'])}" for o in small if o["problem"] == p)
        for p in dict.fromkeys(o["problem"] for o in small)) + ".")
    if large:
        spread = max((abs(o["fitted"] - b["fitted"]) for o in large for b in small
                      if b["problem"] == o["problem"] and b["integrator"] == o["integrator"]
                      and math.isfinite(o["fitted"]) and math.isfinite(b["fitted"])), default=math.nan)
        lines.append(f"- The large ensembles ({large[0]['particles']:,} particles) fit the same orders: largest "
                     f"difference from the small ensembles' fit {spread:.2f}.")
    off = [o for o in res["orders"] if not o["ok"]]
    lines.append("- Fits more than 0.2 away from the theory: " + ("; ".join(
        f"{o['integrator']} on {o['problem']} ({o['particles']:,}) {_order(o['fitted'])} (theory {o['theory']}"
        f"{', ' + o['note'] if o['note'] else ''})" for o in off) if off else "none") + ".")
    costs = _costs(res)
    explicit = [n for n in res["integrators"] if not REGISTRY[n].implicit]
    most = max(explicit, key=lambda n: REGISTRY[n].force_evals)
    least = min(explicit, key=lambda n: REGISTRY[n].force_evals)
    evals = REGISTRY[most].force_evals / REGISTRY[least].force_evals
    for size, count in _sizes(res):
        tick = {n: costs[(size, n)][0] for n in res["integrators"]}
        ratio = tick[most] / tick[least]
        line = (f"- Cost per tick, oscillator, {count:,} particles ({size}), in us: "
                + ", ".join(f"{n} {_us(t)}" for n, t in tick.items()) + f". {most} evaluates the forces "
                f"{evals:g}x as often per tick as {least} and costs {ratio:.2g}x its tick: {_dominates(ratio, evals)}.")
        if size == "small":
            fixed = float(np.nanmedian([costs[(size, n)][1] for n in explicit]))
            line += (f" One `run()` has a fixed cost of about {_us(fixed)} us (median over the explicit "
                     f"integrators), as much as {fixed / tick[least]:.2g} ticks of {least}: runs shorter than that "
                     "are dominated by it.")
        else:
            per = float(np.median([1e9 * tick[n] / (count * REGISTRY[n].force_evals) for n in explicit]))
            line += f" About {per:.2g} ns per particle and force evaluation (median over the explicit integrators)."
        lines.append(line)
    loops = res["loops"]
    for size, count in _sizes(res):
        mine = {r["integrator"]: r for r in loops if r["particles"] == count}
        if mine and least in mine:
            speed = [r["speedup"] for r in mine.values() if not REGISTRY[r["integrator"]].implicit]
            lines.append(f"- A loop of `tick()` against one `run()` at {count:,} particles: {least} "
                         f"{_us(mine[least]['tick_loop_seconds'] / mine[least]['steps'])} against "
                         f"{_us(mine[least]['run_seconds'] / mine[least]['steps'])} us per tick; the explicit "
                         f"integrators' loops take {min(speed):.2g}x to {max(speed):.2g}x the time of `run()`"
                         + (" (one launch per tick either way: the same, within the machine's noise)."
                            if max(speed) < 2 else "."))
    for (problem, size) in dict.fromkeys((f["problem"], f["size"]) for f in res["fastest"]):
        wins = [f for f in res["fastest"] if f["problem"] == problem and f["size"] == size and f["integrator"]]
        if wins:
            count = next(r["particles"] for r in res["rows"] if r["problem"] == problem and r["size"] == size)
            lines.append(f"- Fastest to each error, {problem} ({count:,}): " + ", ".join(
                f"<= {f['target']:g}: {f['integrator']}" for f in wins) + ".")
    amp = [r for r in res["amplification"] if math.isfinite(r["rel_error"])]
    lines.append(f"- Amplification factors: largest difference from theory "
                 f"{max(abs(r['rel_error']) for r in amp):.2%} over {len(amp)} (integrator, z) points.")
    lines.append("- Largest stable stiffness (measured / bound from the highest frequency): " + "; ".join(
        f"{r['integrator']} {fmt(r['k_max_measured'])}"
        + ("" if r["k_max_measured"] < r["k_swept_up_to"] else " (none found)")
        + f" / {fmt(r['k_bound'])}" for r in res["stiffness"]) + " N/m.")
    lines += implicit_cost_finding(res["implicit"])
    ext = res["extreme"]
    caught = sorted({r["key"] for r in ext if r["diverged_at_tick"]})
    unexpected = [f"{r['key']} ({r['integrator']}: {r['check']})" for r in ext if r["as_expected"] == "no"]
    lines.append(f"- Extreme cases ({len(res['cases'])}, keys as in `extreme.csv`): the engine caught a blow-up in "
                 f"{', '.join(caught) or 'none'}; not as expected: {'; '.join(unexpected) or 'none'}.")
    z_show = 0.1
    lines.append(f"- Energy drift E/E0 - 1 at z = w h = {z_show} after a long run: " + "; ".join(
        f"{r['integrator']} {fmt(r['drift'], 2)} ({r['ticks']:,} ticks)" for r in res["long"] if r["z"] == z_show) + ".")
    return lines + [""]


def _changed(res) -> list[str]:
    """What the timing through run() changed, from this run's own tick()-loop measurement."""
    loops = {r["integrator"]: r for r in res["loops"] if r["size"] == "small"}
    costs = _costs(res)
    if not loops or "euler" not in loops or "rk4" not in loops:
        return []
    old = {n: loops[n]["tick_loop_seconds"] / loops[n]["steps"] for n in ("euler", "rk4")}
    count = loops["euler"]["particles"]
    ratio_old = old["rk4"] / old["euler"]
    ratio_new = costs[("small", "rk4")][0] / costs[("small", "euler")][0]
    text = (f"Until now every work-precision run was a Python loop of `tick()`: one kernel launch and its "
            f"bookkeeping per tick. Measured again here at {count:,} particles, such a loop costs "
            f"{_us(old['euler'])} us per tick for euler and {_us(old['rk4'])} us for rk4 ({ratio_old:.2g}x): "
            f"{_dominates(ratio_old, 4).replace('a fixed cost per tick', 'the launch')}, so the plots timed the "
            f"launch path. Through `run()` the whole run is one launch and a tick costs "
            f"{_us(costs[('small', 'euler')][0])} us (euler) and {_us(costs[('small', 'rk4')][0])} us (rk4), "
            f"{ratio_new:.2g}x: {_dominates(ratio_new, 4)}.")
    big = [c for s, c in _sizes(res) if s == "large"]
    if big:
        large_loops = [r["speedup"] for r in res["loops"] if r["size"] == "large" and not REGISTRY[r["integrator"]].implicit]
        ratio_big = costs[("large", "rk4")][0] / costs[("large", "euler")][0]
        text += (f" At {big[0]:,} particles a tick costs {_us(costs[('large', 'euler')][0])} us for euler and "
                 f"rk4 {ratio_big:.2g}x that ({_dominates(ratio_big, 4)})")
        text += (f"; there a tick is one launch of a parallel kernel either way, and a `tick()` loop takes "
                 f"{np.median(large_loops):.2g}x the time of one `run()` (median over the explicit integrators)."
                 if large_loops else ".")
    lines = ["## What changed since the report timed tick() loops", "", text, ""]
    for size, count in _sizes(res):
        mine = [f for f in res["fastest"] if f["size"] == size and f["integrator"]]
        by_ticks = sorted({f["fewest_ticks"] for f in mine})
        by_time = [f for f in mine if f["integrator"] != f["fewest_ticks"]]
        lines.append(f"- {count:,} particles: ranked by ticks alone (a fixed price per tick, what a `tick()` loop "
                     f"measures) the winners are {', '.join(by_ticks)}; ranked by `run()` time "
                     + (f"{len(by_time)} of {len(mine)} (problem, error) cells change: " + "; ".join(
                         f"{f['problem']} <= {f['target']:g}: {f['integrator']} (fewest ticks: {f['fewest_ticks']})"
                         for f in by_time) if by_time else f"all {len(mine)} (problem, error) cells keep their winner")
                     + ".")
    return lines + [""]


def markdown(res: dict) -> str:
    cfg = res["cfg"]
    times = ", ".join(f"{name} {sec:.0f} s" for name, sec in res["sections"].items())
    command = res["command"] or ("python -m taichi_quantum.report" + (" --quick" if cfg.name == "quick" else "")
                                 + ("" if res["long_ticks"] == cfg.long_ticks else f" --long-ticks {res['long_ticks']}"))
    load = res["load"]
    lines = ["# taichi_quantum: error against run time, and stability", "",
             f"Generated by `{command}` ({cfg.name} size) in {res['seconds']:.0f} s on {platform.machine()}, "
             f"{os.cpu_count()} CPU cores (load average {load[0]:.1f} at the start, {load[1]:.1f} at the end: "
             f"other work on the machine slows the timings), Python {platform.python_version()}, Taichi arch=cpu, "
             f"NumPy {np.__version__}. All numbers below come from the CSV files next to this page; the theory they "
             f"are checked against is [docs/theory.md]({PAGE}).", "", f"Time per section: {times}.", ""]
    lines += _findings(res)
    lines += _changed(res)
    lines += ["## Error against run time", "",
              "Each problem is an ensemble of particles (initial conditions drawn at random, fixed seed); the "
              "error is the largest position error over the ensemble at the end time; the time is that of one "
              f"`world.run(n, T/n)` from the initial state, the median of up to {cfg.repeats} runs (one run when "
              f"it takes longer than {cfg.single_run_seconds:g} s), after a warm-up tick that compiled the "
              "kernels. The exact problems run at two sizes: a small ensemble, whose whole run is one kernel "
              "launch on the CPU, and a large one, where a tick is one launch of a parallel kernel bound by its "
              "memory traffic and arithmetic. The right-hand panel counts force evaluations per particle "
              "(`force_evals` in `work_precision.csv`; forest_ruth's kicks iterate for the velocity under drag, 9 "
              "per tick there), which no machine changes.", ""]
    for problem in res["problems"]:
        counts = sorted({r["particles"] for r in res["rows"] if r["problem"] == problem.name})
        lines += [f"### {problem.title}", "",
                  f"{' and '.join(f'{c:,}' for c in counts)} particles, end time {problem.end_time:g} s.", "",
                  f"![{problem.name}](work_precision_{problem.name}.png)", ""]
    lines += _tree_section(res)
    lines += _orders_section(res) + _reference_section(res) + _cost_section(res) + _fastest_section(res)
    lines += _f32_section(res)
    lines += _stability_section(res) + _stiffness_section(res) + implicit_cost_section(res["implicit"])
    lines += _extreme_section(res) + _long_section(res)
    return "\n".join(lines)
