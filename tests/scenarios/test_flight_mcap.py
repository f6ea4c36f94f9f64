"""A scenario run leaves flight.mcap beside timeseries.csv, readable by the `mcap` reader with Foxglove
schemas (the checks: flight_checks.py; the sitl-mode run is checked in test_sitl_runs.py)."""

from __future__ import annotations

from pathlib import Path

from flight_checks import check_flight_mcap, read_mcap

from scenarios import Scenario, run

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
