"""Scenario files with several vehicles: [[vehicles]] tables, each with its own steps and criteria,
checked like the rest (file:line: key path: expected ...), and the library's two-vehicle scenario
flown on the real sitl stack (two servers, two autopilots, one Zenoh network)."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import pytest

from scenarios import Scenario, ScenarioError, run
from scenarios.loader import parse
from sitl.geodesy import Geodetic, LocalFrame

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[2]
TWO = ROOT / "scenarios" / "library" / "two_vehicles.toml"

FLEET = """\
name = "fleet"
spacing = 4.0

[[vehicles]]
name = "a"

[[vehicles.steps]]
action = "arm"

[[vehicles]]
offset = [3.0, -2.0]

[vehicles.params]
MPC_XY_P = 1.2

[[vehicles.steps]]
action = "arm"

[[vehicles.steps]]
name = "hold"
action = "hold"
duration = 2.0

[[vehicles.criteria]]
kind = "peak_tension"
during = "hold"
max = 10.0
"""


def _error(text: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        parse(text, "fleet.toml")
    return info.value


def test_each_vehicle_is_a_scenario_of_its_own_numbered_as_px4_instances() -> None:
    fleet = parse(FLEET, "fleet.toml")
    assert [v.name for v in fleet.vehicles] == ["a", "drone2"]
    a, b = (v.scenario for v in fleet.vehicles)
    assert [s.action for s in a.steps] == ["arm"] and [s.action for s in b.steps] == ["arm", "hold"]
    assert not a.criteria and b.criteria[0].kind == "peak_tension"
    assert a.autopilot_params()["MAV_SYS_ID"] == 1 and b.autopilot_params()["MAV_SYS_ID"] == 2
    assert b.autopilot_params()["MPC_XY_P"] == pytest.approx(1.2) and a.params.get("MPC_XY_P") is None
    ca, cb = a.sim_config(), b.sim_config()
    assert (ca.vehicle_name, cb.vehicle_name) == ("a", "drone2")
    home = LocalFrame(Geodetic(ca.home.latitude_deg, ca.home.longitude_deg, ca.home.altitude_m))
    north, east, _ = home.to_ned(cb.home.latitude_deg, cb.home.longitude_deg, cb.home.altitude_m)
    assert (north, east) == pytest.approx((3.0, -2.0), abs=1e-6)  # the offset wins over the spacing
    assert cb.wind.field_origin == (3.0, -2.0, 0.0) and ca.wind.field_origin == (0.0, 0.0, 0.0)
    assert (ca.sensors.instance, cb.sensors.instance) == (0, 1)
    spaced = parse(FLEET.replace("offset = [3.0, -2.0]", ""), "fleet.toml").vehicles[1]
    assert spaced.offset == (0.0, 4.0)


@pytest.mark.parametrize(
    ("text", "key", "line", "expected"),
    [
        (FLEET.replace('action = "hold"', 'action = "hover"'), "vehicles[1].steps[1].action", 21,
         "unknown step"),
        (FLEET.replace("MPC_XY_P = 1.2", "MPC_XY_P = 99.0"), "vehicles[1].params.MPC_XY_P", 14,
         "out of range"),
        (FLEET.replace('during = "hold"', 'during = "hod"'), "vehicles[1].criteria[0].during", 26,
         "no step is named"),
        (FLEET.replace("offset = [3.0, -2.0]", "offset = [3.0]"), "vehicles[1].offset", 11,
         "expected an array of 2 numbers"),
        (FLEET.replace('name = "a"', 'name = "drone2"'), "vehicles[1].name", 10, "unique"),
        (FLEET.replace('name = "a"', 'name = "a b"'), "vehicles[0].name", 5, "Zenoh key chunk"),
        (FLEET.replace('name = "a"', 'nme = "a"'), "vehicles[0].nme", 5, "unknown key"),
        (FLEET.replace("spacing = 4.0", 'spacing = 4.0\n[[steps]]\naction = "arm"'), "steps", 3,
         "its own steps"),
        (FLEET.replace("spacing = 4.0", 'mode = "direct"'), "mode", 2, "mode 'sitl' only"),
        ('name = "one"\nspacing = 4.0\n[[steps]]\naction = "arm"\n', "spacing", 2, "only used with"),
        ('name = "none"\nvehicles = []\n', "vehicles", 2, "non-empty array"),
    ],
)
def test_a_fleet_mistake_names_file_line_key_and_what_was_expected(text, key, line, expected) -> None:
    error = _error(text)
    assert error.key == key
    assert error.line == line, str(error)
    assert expected in error.message
    assert str(error).startswith(f"fleet.toml:{line}: {key}: ")


@pytest.mark.integration
def test_the_library_two_vehicle_scenario_flies_and_passes(tmp_path: Path) -> None:
    result = run(Scenario.load(TWO), tmp_path, progress=False, plots=False, mcap=False)
    assert result.passed, result.summary
    assert set(result.vehicles) == {"drone1", "drone2"}
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["passed"] is True
    assert {n: v["system_id"] for n, v in summary["vehicles"].items()} == {"drone1": 1, "drone2": 2}
    assert summary["vehicles"]["drone2"]["home_offset_m"] == [0.0, 5.0]
    assert "drone2/report.md" in (tmp_path / "report.md").read_text()
    # Each vehicle flew its own timeline and is judged on its own criteria.
    assert [v.name for v in result.vehicles["drone2"].verdicts] == [
        "hold_position", "hold_altitude", "landed_disarmed", "timeline"]
    assert result.verdict("drone2.hold_altitude").passed
    rows = {n: list(csv.DictReader((tmp_path / n / "timeseries.csv").open())) for n in result.vehicles}
    peak = {name: max(-float(r["down"]) for r in rows[name]) for name in rows}
    assert peak["drone1"] == pytest.approx(4.0, abs=0.8) and peak["drone2"] == pytest.approx(6.0, abs=0.8)
    # Two stacks, each its own system id and its own server placed 5 m east, one wind field.
    configs = {n: tomllib.loads((tmp_path / n / "sitl" / "sim.toml").read_text()) for n in result.vehicles}
    assert configs["drone2"]["wind"]["field_origin"] == [0.0, 5.0, 0.0]
    assert configs["drone1"]["zenoh"]["connect"] == []
    assert configs["drone2"]["zenoh"]["connect"] == configs["drone1"]["zenoh"]["listen"]  # one network
    assert "MAV_SYS_ID = 2" in (tmp_path / "drone2" / "sitl" / "params.toml").read_text()
    # The air drone1 felt at t reached drone2, 5 m downwind, at t + 1 s (carried east at 5 m/s).
    wind = {n: {round(float(r["time"]), 3): float(r["wind_east"]) for r in rows[n]} for n in rows}
    later = [(wind["drone1"][t - 1.0], w) for t, w in wind["drone2"].items() if t - 1.0 in wind["drone1"]]
    assert len(later) > 1000
    assert max(abs(a - b) for a, b in later) < 1e-9
    same_instant = [(wind["drone1"][t], w) for t, w in wind["drone2"].items() if t in wind["drone1"]]
    assert max(abs(a - b) for a, b in same_instant) > 0.05  # not the same air at the same instant


def test_a_fleet_asked_to_fly_in_direct_mode_is_refused_before_anything_runs(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="mode 'sitl' only"):
        run(Scenario.load(TWO), tmp_path / "out", mode="direct", progress=False)
    assert not (tmp_path / "out" / "drone1").exists()
