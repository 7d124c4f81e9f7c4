"""Matplotlib figures of the studies (PNG, headless Agg backend)."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 (the backend must be chosen first)

MARKERS = "os^vD<>xP*"


def _style(names):
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return {name: (colors[i % len(colors)], MARKERS[i % len(MARKERS)]) for i, name in enumerate(names)}


def work_precision(rows: list[dict], problem: str, title: str, orders: dict, path: Path) -> None:
    """Error against run time (left) and against dt (right), a line per integrator; f32 dashed."""
    mine = [r for r in rows if r["problem"] == problem and math.isfinite(r["error"]) and r["error"] > 0]
    names = list(dict.fromkeys(r["integrator"] for r in mine))
    style = _style(names)
    fig, (ax_t, ax_h) = plt.subplots(1, 2, figsize=(12, 4.8))
    for name in names:
        color, marker = style[name]
        for precision, line in (("f64", "-"), ("f32", "--")):
            pts = sorted((r["dt"], r["seconds"], r["error"]) for r in mine
                         if r["integrator"] == name and r["precision"] == precision)
            if not pts:
                continue
            dt, sec, err = zip(*pts)
            order = orders.get(name)
            label = f"{name} ({precision})" if precision == "f32" else (
                f"{name} (order {order:.2f})" if order is not None and math.isfinite(order) else name)
            ax_t.loglog(sec, err, line, color=color, marker=marker, ms=4, label=label)
            ax_h.loglog(dt, err, line, color=color, marker=marker, ms=4, label=label)
    ax_t.set_xlabel("wall time of the run (s, median)")
    ax_h.set_xlabel("tick dt (s)")
    for ax in (ax_t, ax_h):
        ax.set_ylabel("max position error at end time (m)")
        ax.grid(True, which="both", alpha=0.3)
    ax_h.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Work-precision: {title}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def amplification(rows: list[dict], path: Path) -> None:
    names = list(dict.fromkeys(r["integrator"] for r in rows))
    style = _style(names)
    fig, ax = plt.subplots(figsize=(7.5, 5))
    for name in names:
        color, marker = style[name]
        pts = [(r["z"], r["measured"], r["theory"]) for r in rows if r["integrator"] == name]
        z, measured, theory = zip(*pts)
        ax.semilogy(z, theory, "-", color=color, lw=1, alpha=0.7)
        ax.semilogy(z, measured, marker, color=color, ms=4, ls="none", label=name)
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_xlabel("z = w h")
    ax.set_ylabel("per-step amplification |lambda|")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Amplification on the oscillator (markers: measured, lines: THEORY.md)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def stiffness(rows: list[dict], path: Path) -> None:
    names = [r["integrator"] for r in rows]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    xs = range(len(rows))
    cap = max(r["k_swept_up_to"] for r in rows)
    measured = [r["k_max_measured"] if r["k_max_measured"] < r["k_swept_up_to"] else cap for r in rows]
    predicted = [min(r["k_predicted"], cap) for r in rows]
    ax.bar([x - 0.2 for x in xs], measured, width=0.4, label="largest stable k, measured")
    ax.bar([x + 0.2 for x in xs], predicted, width=0.4, label="predicted from highest frequency")
    ax.set_yscale("log")
    ax.set_xticks(list(xs))
    ax.set_xticklabels(names, rotation=20, fontsize=8)
    ax.set_ylabel("spring stiffness k (N/m), unit masses")
    ax.legend(fontsize=8)
    ax.set_title("Largest stable stiffness of the spring network (bars at the top: none found)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def long_run(series: list[dict], z: float, path: Path) -> None:
    names = list(dict.fromkeys(r["integrator"] for r in series))
    style = _style(names)
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for name in names:
        pts = [(r["tick"], abs(r["deviation"])) for r in series
               if r["integrator"] == name and r["z"] == z and math.isfinite(r["deviation"]) and r["deviation"] != 0]
        if pts:
            ticks, dev = zip(*pts)
            ax.loglog(ticks, dev, "-", color=style[name][0], label=name)
    ax.set_xlabel("ticks")
    ax.set_ylabel("|E / E0 - 1|")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"Energy drift of an oscillator over a long run (z = w h = {z})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
