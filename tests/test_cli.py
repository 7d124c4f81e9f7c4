"""Every command-line tool rejects bad flags with one line on stderr and exit status 2, never a
traceback: negative counts, unknown integrators, unwritable output folders, bad script files,
unknown flags. The tools run as subprocesses (all cases at once, a few in parallel)."""
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENES = ("scenes.fountain", "scenes.charges", "scenes.springs")


def cases(tmp: Path) -> dict:
    """(module, args) for each case id. ``tmp/blocker`` is a file, so no folder can be made under it."""
    blocked = str(tmp / "blocker" / "sub")
    out = {}
    for m in SCENES:
        out |= {
            f"{m} negative count": (m, ["--particles", "-5"]),
            f"{m} negative frames": (m, ["--offscreen", "--frames", "-1"]),
            f"{m} unknown integrator": (m, ["--integrator", "runge_kutta_9"]),
            f"{m} unwritable out": (m, ["--offscreen", "--frames", "1", "--particles", "50", "--out", blocked]),
            f"{m} missing script": (m, ["--offscreen", "--frames", "1", "--script", str(tmp / "none.json")]),
            f"{m} invalid script JSON": (m, ["--offscreen", "--frames", "1", "--script", str(tmp / "bad.json")]),
            f"{m} wrong script schema": (m, ["--offscreen", "--frames", "1", "--script", str(tmp / "schema.json")]),
            f"{m} unknown flag": (m, ["--warp-drive"]),
        }
    r, b, s, me = "taichi_quantum.report", "taichi_quantum.bench", "scenes.soak", "scenes.measure"
    out |= {
        f"{r} negative count": (r, ["--quick", "--long-ticks", "-3"]),
        f"{r} out is a file": (r, ["--quick", "--out", str(tmp / "blocker")]),
        f"{r} unwritable out": (r, ["--quick", "--out", blocked]),
        f"{r} unknown flag": (r, ["--fast"]),
        f"{b} negative count": (b, ["--repeats", "-1"]),
        f"{b} negative particles": (b, ["--workload", "fountain", "--fountain", "-5"]),
        f"{b} unknown integrator": (b, ["--integrator", "runge_kutta_9"]),
        f"{b} unwritable output": (b, ["--workload", "small", "--output", str(tmp / "blocker" / "bench.md")]),
        f"{b} unknown flag": (b, ["--warp-drive"]),
        f"{s} negative count": (s, ["--ticks", "-1"]),
        f"{s} zero particles": (s, ["--particles", "0"]),
        f"{s} unknown integrator": (s, ["--integrator", "runge_kutta_9"]),
        f"{s} bad report interval": (s, ["--report-every", "-2"]),
        f"{s} unknown flag": (s, ["--warp-drive"]),
        f"{me} negative frames": (me, ["--frames", "-1"]),
        f"{me} unwritable out": (me, ["--frames", "2", "--scenes", "springs", "--out", blocked]),
    }
    return out


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """Run every case once (4 at a time); case id -> (returncode, stdout, stderr)."""
    tmp = tmp_path_factory.mktemp("cli")
    (tmp / "blocker").write_text("a file where a folder should be\n")
    (tmp / "bad.json").write_text("{not json\n")
    (tmp / "schema.json").write_text(json.dumps({"pointer": "up and down"}))
    env = dict(os.environ, PYTHONPATH=str(ROOT), TI_LOG_LEVEL="error")

    def run(item):
        name, (module, args) = item
        proc = subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, env=env, capture_output=True,
                              text=True, timeout=240)
        return name, (proc.returncode, proc.stdout, proc.stderr)

    with ThreadPoolExecutor(max_workers=4) as pool:
        return dict(pool.map(run, cases(tmp).items()))


@pytest.mark.parametrize("case", sorted(cases(Path("/tmp"))))
def test_bad_flag_gives_one_line_and_status_2(results, case):
    code, stdout, stderr = results[case]
    lines = [line for line in stderr.splitlines() if line.strip() and not line.startswith("[Taichi]")]
    assert "Traceback" not in stdout + stderr, stderr[-2000:]
    assert code == 2, (code, stderr[-2000:])
    assert len(lines) == 1 and "error" in lines[0], lines


def test_soak_runs_and_reports(tmp_path):
    """A tiny soak (not a benchmark): the table comes out, the state stayed finite, status 0."""
    proc = subprocess.run([sys.executable, "-m", "scenes.soak", "--scene", "springs", "--particles", "64",
                           "--ticks", "300", "--json"], cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(next(line for line in proc.stdout.splitlines() if line.startswith("{")))
    assert result["scene"] == "springs" and result["finite"] and result["ticks"] >= 300
    assert result["ticks_per_s"] > 0 and result["rss_end_mib"] > 0
    assert "| springs |" in proc.stdout
