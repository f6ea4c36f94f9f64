"""Direct mode: every library scenario that names it passes its own criteria; the paper's figures come
out in the paper's style with the claims checked; the same scenario and seed give identical files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from scenarios import Scenario, run

LIBRARY = Path(__file__).resolve().parents[2] / "scenarios" / "library"
DIRECT = sorted(p.stem for p in LIBRARY.glob("*.toml") if Scenario.load(p).mode == "direct")
PAPER = ("paper_fig3", "paper_fig4", "paper_fig3_geometric", "paper_fig4_geometric")


@pytest.mark.parametrize("name", [n for n in DIRECT if n not in PAPER])
def test_library_scenario_passes_in_direct_mode(name: str, tmp_path: Path) -> None:
    result = run(Scenario.load(LIBRARY / f"{name}.toml"), tmp_path, progress=False, plots=False, mcap=False)
    failed = [
        f"{v.name}: {v.measured} vs {v.threshold} ({v.detail})" for v in result.verdicts if not v.passed
    ]
    assert result.passed, f"{name} failed: {failed}"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["passed"] is True
    assert all(c["passed"] for c in summary["criteria"])


@pytest.fixture(scope="module")
def paper_runs(tmp_path_factory) -> dict:
    out = {}
    for name in PAPER:
        directory = tmp_path_factory.mktemp(name)
        out[name] = run(
            Scenario.load(LIBRARY / f"{name}.toml"), directory, progress=False, plots=name == "paper_fig4",
            mcap=False,
        )
    return out


@pytest.mark.parametrize("name", PAPER)
def test_paper_scenario_checks_the_papers_claim(paper_runs: dict, name: str) -> None:
    result = paper_runs[name]
    assert result.passed, [(v.name, v.measured) for v in result.verdicts if not v.passed]
    theta = np.column_stack([result.series["theta_1"], result.series["theta_2"]])
    assert np.allclose(theta[0], 90.0)  # released horizontal, as the paper
    assert result.time[-1] == pytest.approx(10.0)
    last4 = result.time >= 6.0
    ranges = np.ptp(theta[last4], axis=0)
    if "fig3" in name:  # no steady state: the angles keep swinging tens of degrees
        assert np.all(ranges > 10.0)
    else:  # settled: within 10 deg of the final value from about 4 s, small swings at the end
        assert result.verdict("steady_after_about_4s").measured <= 4.5
        assert np.all(ranges < 15.0)


def test_springs_and_dampers_attenuate_the_swing(paper_runs: dict) -> None:
    for variant in ("", "_geometric"):
        free = paper_runs[f"paper_fig3{variant}"].series
        sprung = paper_runs[f"paper_fig4{variant}"].series
        late = free["time"] >= 7.0
        assert np.ptp(sprung["theta_2"][late]) < 0.3 * np.ptp(free["theta_2"][late])


def test_report_shows_our_figure_beside_the_quoted_claim(paper_runs: dict) -> None:
    result = paper_runs["paper_fig4"]
    out = result.out_dir
    for name in (
        "timeseries.csv",
        "summary.json",
        "report.md",
        "link_angles.png",
        "position.png",
        "attitude.png",
        "tension.png",
        "tether_shape.png",
    ):
        assert (out / name).is_file(), name
    assert (out / "link_angles.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (out / "report.md").read_text()
    assert "> It can be seen that, in spite of strong transient responses in the first 2 seconds" in report
    quote = report.index("> It can be seen")
    assert quote < report.index("![link angles](link_angles.png)") < report.index("| steady_after_about_4s |")
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time" and "theta_1" in header and "theta_2" in header and header[-1] == "mode"
    rows = np.genfromtxt(out / "timeseries.csv", delimiter=",", skip_header=1, usecols=range(len(header) - 1))
    assert np.median(np.diff(rows[:, 0])) <= 0.01  # at least 100 samples per second


TURBULENT_HOVER = {
    "name": "turbulent_hover",
    "mode": "direct",
    "preset": "paper",
    "seed": 7,
    "duration": 4.0,
    "wind": {"mean": [2.0, 0.0, 0.0], "turbulence_intensity": 1.5},
    "initial": {"state": "hovering", "position": [0.0, 0.0, -2.0], "tether": "horizontal"},
    "steps": [{"action": "hold", "duration": 4.0}],
    "criteria": [{"kind": "position_error", "max": 1.0}],
}


def test_direct_mode_is_deterministic(tmp_path: Path) -> None:
    scenario = Scenario.from_dict(TURBULENT_HOVER)
    first = run(scenario, tmp_path / "a", progress=False, plots=False, mcap=False)
    second = run(scenario, tmp_path / "b", progress=False, plots=False, mcap=False)
    assert (tmp_path / "a" / "timeseries.csv").read_bytes() == (
        tmp_path / "b" / "timeseries.csv"
    ).read_bytes()
    assert first.metrics == second.metrics
    reseeded = run(scenario.with_values({"seed": 8}), tmp_path / "c", progress=False, plots=False, mcap=False)
    assert not np.array_equal(reseeded.series["north"], first.series["north"])  # the seed reaches the wind


def test_result_object_carries_arrays_criteria_and_paths(tmp_path: Path) -> None:
    scenario = Scenario.from_dict(
        {
            "name": "api",
            "mode": "direct",
            "preset": "paper",
            "duration": 2.0,
            "environment": {"air_density": 0.0},
            "initial": {
                "state": "hovering",
                "position": [0.0, 0.0, -2.0],
                "tether": "angles",
                "polar_deg": [30.0, 60.0],
                "azimuth_deg": [0.0, 90.0],
            },
            "steps": [{"action": "hold", "duration": 2.0}],
            "criteria": [{"kind": "position_error", "max": 0.5}, {"kind": "min_altitude", "min": 1.5}],
        }
    )
    result = run(scenario, tmp_path, progress=False, plots=False, mcap=False)
    assert result.passed and result.exit_code == 0
    assert result.series["theta_1"][0] == pytest.approx(30.0)
    assert result.series["azimuth_2"][0] == pytest.approx(90.0)
    assert [v.name for v in result.verdicts] == ["position_error", "min_altitude", "timeline"]
    assert result.paths["timeseries"].is_file() and result.paths["report"].is_file()
    assert not math.isnan(result.metrics["tension_max_n"])
