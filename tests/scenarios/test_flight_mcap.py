"""A scenario run leaves flight.mcap beside timeseries.csv, readable by the `mcap` reader with Foxglove
schemas (the checks: flight_checks.py; the sitl-mode run is checked in test_sitl_runs.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from flight_checks import check_flight_mcap, read_mcap

from scenarios import Scenario, ScenarioError, run

SHORT_HOVER = {
    "name": "mcap",
    "mode": "direct",
    "preset": "paper",
    "duration": 1.0,
    "initial": {
        "state": "hovering",
        "position": [1.0, -2.0, -3.0],
        "tether": "angles",
        "polar_deg": [30.0, 60.0],
        "azimuth_deg": [0.0, 90.0],
    },
    "steps": [{"action": "hold", "duration": 1.0}],
    "criteria": [{"kind": "min_altitude", "min": 1.0}],
}


def test_a_direct_run_writes_flight_mcap(tmp_path: Path) -> None:
    result = run(Scenario.from_dict(SHORT_HOVER), tmp_path, progress=False, plots=False)
    assert result.paths["mcap"] == tmp_path / "flight.mcap"
    assert "flight.mcap" in result.summary["files"].values()
    check_flight_mcap(tmp_path, "drone1")
    first_strip = read_mcap(tmp_path / "flight.mcap").messages["/drone1/tether/scene"][0][1]
    assert len(first_strip.entities[0].lines[0].points) == 3  # the paper's two links: three nodes


def test_an_unwritable_flight_mcap_is_a_warning_and_the_run_stands(tmp_path: Path, caplog) -> None:
    (tmp_path / "flight.mcap").mkdir()  # in the way: the file cannot be created
    result = run(Scenario.from_dict(SHORT_HOVER), tmp_path, progress=False, plots=False)
    assert result.passed and "mcap" not in result.paths
    assert (tmp_path / "timeseries.csv").is_file() and (tmp_path / "summary.json").is_file()
    assert any("flight.mcap" in r.getMessage() and r.levelname == "WARNING" for r in caplog.records)


def test_output_mcap_false_leaves_the_file_out_and_the_caller_can_override_it(tmp_path: Path) -> None:
    off = Scenario.from_dict({**SHORT_HOVER, "output": {"mcap": False}})
    result = run(off, tmp_path / "off", progress=False, plots=False)
    assert result.passed and "mcap" not in result.paths
    assert not (tmp_path / "off" / "flight.mcap").exists() and (tmp_path / "off" / "timeseries.csv").is_file()
    assert "flight.mcap" not in result.summary["files"].values()
    forced = run(off, tmp_path / "on", progress=False, plots=False, mcap=True)
    assert forced.paths["mcap"] == tmp_path / "on" / "flight.mcap"
    check_flight_mcap(tmp_path / "on", "drone1")
    skipped = run(Scenario.from_dict(SHORT_HOVER), tmp_path / "skipped", progress=False, plots=False,
                  mcap=False)
    assert "mcap" not in skipped.paths and not (tmp_path / "skipped" / "flight.mcap").exists()


def test_the_command_lines_no_mcap_leaves_the_file_out(tmp_path: Path) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_TOML)
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "scenarios.cli", "scenario", "run", str(scenario), "--out",
                           str(out), "--no-plots", "--no-mcap", "--quiet"], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    assert (out / "timeseries.csv").is_file() and not (out / "flight.mcap").exists()


def test_a_bad_output_mcap_names_the_field(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError) as raised:
        Scenario.from_dict({**SHORT_HOVER, "output": {"mcap": "yes"}})
    assert raised.value.key == "output.mcap" and "expected true or false" in raised.value.message


SHORT_TOML = """
name = "short"
mode = "direct"
preset = "paper"
duration = 0.5

[initial]
state = "hovering"
position = [0.0, 0.0, -3.0]

[[steps]]
action = "hold"
duration = 0.5

[[criteria]]
kind = "min_altitude"
min = 1.0
"""
