"""Sweeps: one row a run in results.csv, written as runs finish (so an interrupted sweep keeps them),
plots over the grid, local worker processes or a Dask cluster, and a bad value refused up front."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import tomli_w

from scenarios import Scenario, ScenarioError
from scenarios.sweep import parse_settings, run_sweep

# bit-identical runs and interrupted sweeps: run alone, not beside another worker (README, Tests)
pytestmark = pytest.mark.serial

ROOT = Path(__file__).resolve().parents[2]

SHORT_HOVER = {
    "name": "short_hover",
    "mode": "direct",
    "preset": "paper",
    "duration": 2.0,
    "environment": {"air_density": 0.0},
    "initial": {"state": "hovering", "position": [0.0, 0.0, -1.0], "tether": "horizontal"},
    "steps": [{"action": "hold", "duration": 2.0, "name": "hover"}],
    "criteria": [
        {"kind": "position_error", "max": 0.5, "name": "held"},
        {"kind": "links_not_settled", "min_range_deg": 1.0, "last": 1.0},
    ],
}


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_sweep_writes_one_row_per_run_with_parameters_and_metrics(tmp_path: Path) -> None:
    scenario = Scenario.from_dict(SHORT_HOVER)
    grid = parse_settings(["tether.stiffness=0,0.2", "tether.damping=0,0.1"])
    outcome = run_sweep(scenario, grid, tmp_path, workers=2, progress=False)
    rows = _rows(tmp_path / "results.csv")
    assert len(rows) == 4 and outcome.all_passed
    assert sorted((float(r["tether.stiffness"]), float(r["tether.damping"])) for r in rows) == [
        (0.0, 0.0),
        (0.0, 0.1),
        (0.2, 0.0),
        (0.2, 0.1),
    ]
    for r in rows:
        assert r["passed"] == "True"
        assert float(r["held"]) < 0.5 and float(r["tension_max_n"]) > 0.0
        assert (Path(r["out_dir"]) / "summary.json").is_file()
    # damping takes energy out of the swing: less range over the last 4 s with it than without
    by_point = {(float(r["tether.stiffness"]), float(r["tether.damping"])): r for r in rows}
    assert float(by_point[(0.2, 0.1)]["theta_range_last4s_max_deg"]) < float(
        by_point[(0.0, 0.0)]["theta_range_last4s_max_deg"]
    )
    assert (tmp_path / "sweep_held.png").is_file()


def test_a_bad_value_stops_the_sweep_before_any_run(tmp_path: Path) -> None:
    scenario = Scenario.from_dict(SHORT_HOVER)
    with pytest.raises(ScenarioError, match=r"tether\.damping: expected a number >= 0.*tether\.damping': -1"):
        run_sweep(scenario, parse_settings(["tether.damping=0.1,-1"]), tmp_path, progress=False)
    assert not (tmp_path / "results.csv").exists()
    with pytest.raises(ScenarioError, match="KEY=V1,V2"):
        parse_settings(["tether.damping"])


@pytest.mark.integration
@pytest.mark.parametrize("workers", [1, 2])  # 2: forked workers and the figure server
def test_an_interrupted_sweep_keeps_the_rows_already_finished(tmp_path: Path, workers: int) -> None:
    path = tmp_path / "hover.toml"
    path.write_text(
        tomli_w.dumps(
            {**SHORT_HOVER, "duration": 4.0, "steps": [{"action": "hold", "duration": 4.0, "name": "hover"}]}
        )
    )
    out = tmp_path / "sweep"
    values = ",".join(f"{0.02 * i:g}" for i in range(16))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "scenarios.cli",
            "scenario",
            "sweep",
            str(path),
            "--set",
            f"tether.stiffness={values}",
            "--workers",
            str(workers),
            "--out",
            str(out),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # as from a terminal: a suite started in the background (`make test &`, nohup) hands its children
        # SIGINT ignored, and Python then keeps it ignored, so Ctrl-C would never reach the sweep
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    results = out / "results.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if results.exists() and len(results.read_text().splitlines()) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep finished before it could be interrupted"
    # Ctrl-C; if rows keep coming, press it again, as a user would (a SIGINT that lands between two
    # runs' bookkeeping must not be the only chance); once the sweep has stopped running it is writing
    # its summary and must be left to finish.
    def finished_rows() -> int:
        return len(results.read_text().splitlines()) - 1

    proc.send_signal(signal.SIGINT)
    seen = finished_rows()
    deadline = time.monotonic() + 60
    while proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.5)
        if proc.poll() is None and finished_rows() > seen:
            proc.send_signal(signal.SIGINT)
            seen = finished_rows()
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    rows = _rows(results)
    assert 1 <= len(rows) < 16
    assert all(r["passed"] in ("True", "False") and r["wall_time_s"] for r in rows)  # complete rows only
    assert "interrupted" in stdout
    assert "[" in stderr and "runs" in stderr  # the progress bar
    assert list(out.glob("sweep_*.png"))  # the finished rows' figures, drawn after the Ctrl-C


@pytest.mark.integration
def test_sweep_runs_on_a_dask_cluster(tmp_path: Path) -> None:
    import distributed  # the test extra installs it: a missing Dask is a failure, not a skip
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        outcome = run_sweep(
            Scenario.from_dict(SHORT_HOVER),
            parse_settings(["tether.stiffness=0,0.2"]),
            tmp_path,
            dask_address=cluster.scheduler_address,
            progress=False,
        )
    rows = _rows(tmp_path / "results.csv")
    assert len(rows) == 2 and outcome.all_passed
    assert {float(r["tether.stiffness"]) for r in rows} == {0.0, 0.2}


def _volatile_free(rows: list[dict]) -> list[dict]:
    return sorted(({k: v for k, v in r.items() if k not in ("wall_time_s", "out_dir")} for r in rows),
                  key=lambda r: int(r["run"]))


FORKED_SWEEP = """
import json, sys
from pathlib import Path
from scenarios import Scenario, sweep

forked = []
can_fork = sweep._can_fork
sweep._can_fork = lambda: forked.append(can_fork()) or forked[-1]
out = sweep.run_sweep(Scenario.from_dict(json.loads(sys.argv[1])), sweep.parse_settings([sys.argv[2]]),
                      Path(sys.argv[3]), workers=2, progress=False)
print(json.dumps({"forked": forked, "figures": [str(p) for p in out.figures],
                  "matplotlib_here": "matplotlib" in sys.modules}))
"""


def test_warm_workers_give_the_rows_and_figures_of_a_serial_sweep(tmp_path: Path) -> None:
    """Workers forked after the warm-up (kernels loaded in the parent) compute what one process does,
    and the figures drawn on forked processes are the serial sweep's files, byte for byte. The forked
    sweep runs in a fresh process, as `tethersim sweep` does: this one has other threads (Dask's), and
    a process with threads is not forked (`_can_fork`)."""
    scenario = Scenario.from_dict(SHORT_HOVER)
    setting = "tether.stiffness=0,0.1,0.2"
    serial_out = run_sweep(scenario, parse_settings([setting]), tmp_path / "serial", workers=1,
                           progress=False)
    argv = [sys.executable, "-c", FORKED_SWEEP, json.dumps(SHORT_HOVER), setting, str(tmp_path / "pool")]
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    child = json.loads(done.stdout.strip().splitlines()[-1])
    assert child["forked"] == [True, True]  # the figures' server, then the runs' pool
    assert child["matplotlib_here"] is False  # the server drew the figures: the sweep never imported it
    pool_figures = [Path(p) for p in child["figures"]]
    serial, pool = _rows(tmp_path / "serial" / "results.csv"), _rows(tmp_path / "pool" / "results.csv")
    assert len(serial) == 3 and _volatile_free(pool) == _volatile_free(serial)
    assert [p.name for p in pool_figures] == [p.name for p in serial_out.figures]
    assert serial_out.figures and all(
        a.read_bytes() == b.read_bytes() for a, b in zip(serial_out.figures, pool_figures, strict=True))


FIGURE_SERVER = """
import json, sys
from pathlib import Path
from scenarios.sweep import FigureServer

out = Path(sys.argv[1])
idle = FigureServer(2)
idle.close()  # never handed rows (an interrupted sweep): it ends at once, cleanly
report = {"idle_exit": idle._process.exitcode}
failing = FigureServer(2)
try:
    rows = [{"run": 0, "x": 1.0, "m": 2.0}, {"run": 1, "x": 2.0, "m": 3.0}]
    failing.draw(["x"], rows, ["m"], out / "missing")
except RuntimeError as exc:
    report["error"] = str(exc)
failing.close()
report["failing_exit"] = failing._process.exitcode
dead = FigureServer(2)
dead._process.kill()
dead._process.join()
try:
    dead.draw(["x"], rows, ["m"], out)
except RuntimeError as exc:
    report["dead"] = str(exc)
dead.close()
print(json.dumps(report))
"""


def test_the_figure_server_ends_without_rows_and_reports_a_failed_or_lost_drawing(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-c", FIGURE_SERVER, str(tmp_path)], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["idle_exit"] == 0 and report["failing_exit"] == 0
    assert "drawing the sweep's figures failed" in report["error"] and "missing" in report["error"]
    assert "the figure server ended" in report["dead"]  # a server killed before the rows: said, not hung


def test_a_process_with_another_thread_is_not_forked() -> None:
    from scenarios import sweep

    stop = threading.Event()
    other = threading.Thread(target=stop.wait, daemon=True)
    other.start()
    try:
        assert not sweep._can_fork()
    finally:
        stop.set()
        other.join()


WARM_UP_CHECK = """
import json, sys
sys.path.insert(0, "tests")
from kernel_signatures import added_by
from scenarios import Scenario
from scenarios.runner import run
from scenarios.sweep import warm_up

warm_up()
scenario = Scenario.from_dict(json.loads(sys.argv[1]))
print(json.dumps(added_by(lambda: run(scenario, sys.argv[2], progress=False, plots=False))))
"""


def test_the_warm_up_loads_every_kernel_a_direct_run_calls(tmp_path: Path) -> None:
    """In a fresh process (so that no other test has loaded them), a direct run after warm_up() loads
    no further compiled kernel: a forked worker starts with all it needs."""
    argv = [sys.executable, "-c", WARM_UP_CHECK, json.dumps(SHORT_HOVER), str(tmp_path / "run")]
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(done.stdout.strip().splitlines()[-1]) == {}
