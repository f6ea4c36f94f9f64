"""The [winch] configuration and the ground winch's pieces, in process: off by default, errors that
name the key, the MAVLink actions' mapping onto the drum, and a short direct-mode climb whose winch
columns agree with the vehicle's motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scenarios import Scenario
from scenarios.direct import run_direct
from sitl import config as sim_config
from sitl import ground_winch, world
from sitl.winch_link import motor_current, status_flags


def winch_config(**winch) -> sim_config.SimConfig:
    return sim_config.from_dict({"winch": {"enabled": True, **winch}})


def test_off_by_default_and_the_fixed_tether_unchanged():
    config = sim_config.SimConfig()
    assert not config.winch.enabled
    assert "[winch]" in sim_config.to_toml(config)  # --print-config shows the table with its units
    assert sim_config.from_dict(sim_config.to_dict(config)) == config


@pytest.mark.parametrize(
    "winch, key, words",
    [
        ({"radius": -0.1}, "winch.radius", "must be > 0"),
        ({"tension": 80.0}, "winch.tension", "beyond the motor"),
        ({"rate": math.inf}, "winch.rate", "finite"),
        ({"mode": "spin"}, "winch.mode", "must be one of"),
        ({"initial_length": 200.0}, "winch.initial_length", "max_length"),
        ({"initial_length": 1.2}, "winch.initial_length", "anchor"),
        ({"linear_density": 0.0}, "winch.linear_density", "> 0"),
    ],
)
def test_bad_winch_values_name_the_key(winch, key, words):
    with pytest.raises(sim_config.ConfigError) as info:
        winch_config(**winch)
    assert info.value.key == key and words in str(info.value)


def test_the_winch_needs_an_anchored_tether():
    with pytest.raises(sim_config.ConfigError, match="anchored"):
        sim_config.from_dict({"winch": {"enabled": True}, "tether": {"anchored": False}})


@pytest.fixture(scope="module")
def winch_on_ground():
    config = winch_config()
    w = ground_winch.GroundWinch(config, world.build_model(config))
    return w, w.initial_state(config, 1e-3)


def test_actions_map_onto_drum_modes(winch_on_ground):
    w, s = winch_on_ground
    deployed = w.tether.deployed_length(s)
    expected = {
        ground_winch.WINCH_RELAXED: ("relax", None),
        ground_winch.WINCH_LOCK: ("lock", None),
        ground_winch.WINCH_HOLD: ("length", deployed),
        ground_winch.WINCH_RATE_CONTROL: ("rate", None),
        ground_winch.WINCH_RETRACT: ("retract", None),
        ground_winch.WINCH_ABANDON_LINE: ("rate", None),
    }
    for action, (mode, length) in expected.items():
        w.do_winch(s, 1, action, 0.0, -0.3)
        assert w.command.mode == mode, action
        if length is not None:
            assert w.command.length == pytest.approx(length)
    assert w.command.rate == w.drum.max_speed  # ABANDON_LINE: the whole line at the motor's speed
    w.do_winch(s, 1, ground_winch.WINCH_RETRACT, 0.0, -0.3)
    assert w.command.retract_rate == pytest.approx(0.3)
    w.do_winch(s, 0, ground_winch.WINCH_RELATIVE_LENGTH_CONTROL, -0.2, math.nan)
    assert (w.command.mode, w.command.length) == ("length", pytest.approx(deployed - 0.2))
    w.do_winch(s, 1, ground_winch.WINCH_RATE_CONTROL, 0.0, -0.3)
    assert w.command.rate == -0.3  # negative winds in, as common.xml defines
    for action in ground_winch.UNSUPPORTED_ACTIONS:
        with pytest.raises(ground_winch.WinchRefused) as info:
            w.do_winch(s, 1, action, 0.0, 0.0)
        assert info.value.unsupported
    assert w.command.mode == "rate"  # refusals leave the command in force


def test_status_flags_and_current_follow_the_reading():
    r = ground_winch.WinchReading(0.5, 0.0, 2.0, "lock", True, 0.2, True, False)
    assert status_flags(r) == 1 | 2 | 8  # healthy, fully retracted, clutch (brake) engaged
    assert motor_current(r, 48.0, 0.1) == 0.0
    r = ground_winch.WinchReading(5.0, 1.0, 3.0, "rate", False, -0.3, False, False)
    assert status_flags(r) == 1 | 4  # healthy, moving
    assert motor_current(r, 48.0, 0.1) == pytest.approx(0.3 * 10.0 / 48.0)  # |torque omega| / V


def test_direct_climb_pays_out_at_the_climb_rate_and_records_the_winch():
    scenario = Scenario.from_dict({
        "name": "winch_short_climb",
        "mode": "direct",
        "winch": {"enabled": True, "initial_length": 2.0, "max_length": 20.0},
        "steps": [{"action": "wait", "duration": 2.0}, {"action": "arm"},
                  {"action": "takeoff", "altitude": 6.0, "name": "climb"},
                  {"action": "hold", "duration": 1.0}],
    })
    rec = run_direct(scenario).recording
    assert rec.links == 41  # room for every link 20 m of cable makes
    for name in ("tether_length", "tether_slack", "winch_speed", "winch_tension",
                 "anchor_north", "anchor_east", "anchor_down"):
        assert rec.has(name)
    assert np.all(rec["anchor_north"] == 1.0) and np.all(rec["anchor_down"] == 0.0)
    t, altitude, length = rec.time, rec["altitude"], rec["tether_length"]
    climbing = (t > 3.0) & (altitude > 2.0) & (altitude < 5.0)
    assert climbing.sum() > 10
    # Taut and near vertical above a drum 1 m away: out = the straight line, its rate = the climb's.
    straight = np.hypot(altitude, np.hypot(rec["north"] - 1.0, rec["east"]))
    assert np.max(np.abs(length[climbing] - straight[climbing])) < 0.15
    rate = np.gradient(length, t)
    assert np.allclose(rec["winch_speed"][climbing], rate[climbing], atol=0.05)
    assert np.all(rec["winch_speed"][climbing] > 0.3)
    assert np.all(np.abs(rec["winch_tension"][climbing] - 3.0) < 1.0)  # the set tension at the drum
    assert np.all(rec["tension"][climbing] > rec["winch_tension"][climbing])  # plus the cable's weight


def test_dashboard_frame_shows_the_winch_from_truth(winch_on_ground):
    from sitl import truth
    from sitl.telemetry.dashboard_frame import FrameBuilder

    w, s = winch_on_ground
    reading = w.reading(s)
    snap = truth.Snapshot(0, s, 0.0, np.zeros(3), np.zeros(4), np.zeros(4), np.zeros(4), np.ones(4),
                          np.zeros(3), reading.as_dict())
    payload = truth.state_payload("v", w.model_of(s), snap, truth.TetherStatus(), truth.RunStatus(),
                                  (47.0, 8.0, 488.0))
    frame = FrameBuilder("v").build(1.0, payload, 1.0, {}, {})
    assert frame["winch_length"] == pytest.approx(reading.deployed)
    assert frame["winch_mode"] == reading.mode and frame["winch_tension"] == pytest.approx(reading.tension)
    assert FrameBuilder("v").build(1.0, {**payload, "tether": {}}, 1.0, {}, {})["winch_mode"] is None


def test_the_example_config_turns_the_winch_on():
    from pathlib import Path

    config = sim_config.load(Path(__file__).resolve().parents[2] / "examples" / "winch.toml")
    assert config.winch.enabled and config.winch.mode == "tension" and config.tether.anchored


def test_a_scenario_configures_the_autopilot_to_its_winch():
    scenario = Scenario.from_dict({"name": "w", "mode": "direct", "steps": [{"action": "arm"}],
                                   "winch": {"enabled": True, "max_speed": 0.8, "max_length": 60.0}})
    params = scenario.autopilot_params()
    assert params["TET_LENGTH"] == 60.0  # the reach limit: all the drum's cable
    for name in ("MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_TKO_SPEED"):
        assert params[name] == pytest.approx(0.8)  # no faster than the drum
    assert params["MPC_LAND_SPEED"] == pytest.approx(0.7)  # already slower: kept
    plain = Scenario.from_dict({"name": "p", "mode": "direct", "steps": [{"action": "arm"}]})
    plain = plain.autopilot_params()
    assert plain["MPC_TKO_SPEED"] == 1.5 and plain["TET_LENGTH"] == 10.0
