"""The report's quick variant, run as the CLI in a subprocess (it re-initialises Taichi, also in
float32, which must not disturb this test session): its fitted orders and amplification factors
must agree with THEORY.md, so the committed report cannot silently go wrong."""
import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import taichi_quantum as tq
from taichi_quantum.builders import highest_frequency
from taichi_quantum.integrators import REGISTRY
from taichi_quantum.studies.accuracy import fit_order
from taichi_quantum.studies.stability import predicted_z

ROOT = Path(__file__).resolve().parents[1]


def _read(path: Path) -> list[dict]:
    with path.open() as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    proc = subprocess.run([sys.executable, "-m", "taichi_quantum.report", "--quick", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_outputs_exist(quick_report):
    for name in ("work_precision.csv", "orders.csv", "stability.csv", "stiffness.csv", "extreme.csv",
                 "long_run.csv", "report.md", "stability.png", "work_precision_oscillator.png"):
        assert (quick_report / name).stat().st_size > 0, name
    header = _read(quick_report / "work_precision.csv")[0].keys()
    assert {"problem", "integrator", "precision", "dt", "steps", "error", "seconds", "force_evals"} <= set(header)
    assert set(_read(quick_report / "stability.csv")[0]) >= {"integrator", "z", "measured", "theory"}


def test_every_integrator_is_studied(quick_report):
    rows = _read(quick_report / "work_precision.csv")
    assert {r["integrator"] for r in rows} == set(tq.INTEGRATORS)
    assert {r["precision"] for r in rows} == {"f32", "f64"}
    for r in rows:
        assert int(r["force_evals"]) == int(r["steps"]) * REGISTRY[r["integrator"]].force_evals


def test_fitted_orders_match_theory(quick_report):
    orders = _read(quick_report / "orders.csv")
    assert {o["problem"] for o in orders} >= {"oscillator", "drag", "orbit"}
    assert len(orders) == 3 * len(tq.INTEGRATORS)
    for o in orders:
        assert int(o["theory"]) == REGISTRY[o["integrator"]].order
        assert abs(float(o["fitted"]) - int(o["theory"])) <= 0.2, o


def test_amplification_matches_theory(quick_report):
    rows = _read(quick_report / "stability.csv")
    assert {r["integrator"] for r in rows} == set(tq.INTEGRATORS)
    for r in rows:
        assert float(r["theory"]) == pytest.approx(REGISTRY[r["integrator"]].amplification(float(r["z"])), rel=1e-5)
        assert float(r["measured"]) == pytest.approx(float(r["theory"]), rel=0.01), r


def test_stiffness_limits_near_the_bound(quick_report):
    for r in _read(quick_report / "stiffness.csv"):
        if math.isfinite(float(r["k_predicted"])):
            # a sweep in whole decades refined twice: within a factor 10^(1/4) of the prediction, give or
            # take the highest mode's share of the start energy
            assert 0.5 <= float(r["k_max_measured"]) / float(r["k_predicted"]) <= 2.0, r


def test_bad_flag_is_one_line_exit_2():
    proc = subprocess.run([sys.executable, "-m", "taichi_quantum.report", "--bogus"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "--bogus" in proc.stderr


def test_fit_order_recovers_a_known_slope():
    points = [(h, 3.0 * h ** 2) for h in (0.1, 0.05, 0.025, 0.0125)]
    assert fit_order(points, "f64")[0] == pytest.approx(2.0)
    assert math.isnan(fit_order(points[:2], "f64")[0])
    # only the finest points inside the window count: a pre-asymptotic coarse point is left out
    assert fit_order([(0.4, 0.5)] + points + [(0.00625, 1e-13)], "f64")[0] == pytest.approx(2.0)


def test_highest_frequency_of_a_chain():
    # Fixed - m - m - fixed, unit springs: modes w^2 = 1 and 3 (k/m).
    pos = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]
    masses = np.array([math.inf, 1.0, 1.0, math.inf])
    w = highest_frequency(np.array(pos), np.array([[0, 1], [1, 2], [2, 3]]), masses, stiffness=4.0)
    assert w == pytest.approx(math.sqrt(3 * 4.0))
    assert predicted_z("verlet", 1000) == pytest.approx(2.0, abs=1e-3)
