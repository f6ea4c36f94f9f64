"""winch_climb on the real stack (physics server with the winch, autopilot, MAVLink ground station):
it passes its criteria in sitl mode too, and the ground station's flight.tlog holds the winch's
WINCH_STATUS (component 169) at >= 2 Hz of simulated time, its line length following the climb."""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from scenarios import Scenario, run

ROOT = Path(__file__).resolve().parents[2]

# Long lockstep flights (three processes on the serial path of every frame): beside another worker's
# tests each hop waits for a core and a flight took 4 - 5 times as long as alone (winch_climb 104 s
# against 22 s), and the follow step once missed its metre under such load. Alone they are faster
# overall and their timelines do not move.
pytestmark = pytest.mark.serial


@pytest.mark.integration
def test_winch_climb_passes_in_sitl_with_winch_status_in_the_tlog(tmp_path: Path) -> None:
    result = run(Scenario.load(ROOT / "scenarios" / "library" / "winch_climb.toml"), tmp_path, mode="sitl",
                 progress=False, plots=False, mcap=False)
    failed = [f"{v.name}: {v.measured} vs {v.threshold}" for v in result.verdicts if not v.passed]
    assert result.passed, failed

    log = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    statuses = []
    while (msg := log.recv_match(type="WINCH_STATUS")) is not None:
        statuses.append(msg)
    assert statuses and all((m.get_srcSystem(), m.get_srcComponent()) == (1, 169) for m in statuses)
    stamps = np.array([m.time_usec for m in statuses[1:]]) * 1e-6  # [0]: the waiting server's
    assert max(b - a for a, b in itertools.pairwise(stamps)) <= 0.5  # >= 2 Hz throughout
    assert stamps[-1] >= result.time[-1] - 1.0  # to the end of the flight
    # The status's line length is the truth's deployed length at the same simulated time.
    lengths = np.array([m.line_length for m in statuses[1:]])
    truth = np.interp(stamps, result.time, result.series["tether_length"])
    assert np.max(np.abs(lengths - truth)) < 0.1
    assert lengths.max() > 29.5 and lengths[0] < 3.5


@pytest.mark.integration
def test_ship_deck_hover_passes_in_sitl_with_the_base_in_the_tlog(tmp_path: Path) -> None:
    """On the stack the drone holds its place over the heaving deck; the ground station hears the winch
    (WINCH_STATUS) and the ship as a follow-me target (FOLLOW_TARGET from its own system id) at the
    anchor the time series records. The hold is cut to 15 s (of 30): the library scenario's own criteria
    over its whole hold are test_direct_runs' subject; here the stack is."""
    ship = Scenario.load(ROOT / "scenarios" / "library" / "ship_deck_hover.toml")
    steps = [dict(step, duration=15.0) if step.get("name") == "hold" else dict(step)
             for step in ship.data["steps"]]
    result = run(ship.with_values({"steps": steps}), tmp_path, mode="sitl", progress=False, plots=False,
                 mcap=False)
    failed = [f"{v.name}: {v.measured} vs {v.threshold}" for v in result.verdicts if not v.passed]
    assert result.passed, failed

    log = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    statuses, targets = [], []
    while (msg := log.recv_match(type=["WINCH_STATUS", "FOLLOW_TARGET"])) is not None:
        (statuses if msg.get_type() == "WINCH_STATUS" else targets).append(msg)
    assert statuses and all((m.get_srcSystem(), m.get_srcComponent()) == (1, 169) for m in statuses)
    stamps = np.array([m.time_usec for m in statuses[1:]]) * 1e-6
    assert max(b - a for a, b in itertools.pairwise(stamps)) <= 0.5 and stamps[-1] >= result.time[-1] - 1.0
    assert targets and all((m.get_srcSystem(), m.get_srcComponent()) == (101, 191) for m in targets)
    # FOLLOW_TARGET's altitude (AMSL) is the recorded anchor's height over home's ground (488 m): the deck.
    when = np.array([m.timestamp for m in targets[1:]]) * 1e-3
    heights = np.array([m.alt for m in targets[1:]]) - 488.0
    recorded = -np.interp(when, result.time, result.series["anchor_down"])
    assert np.max(np.abs(heights - recorded)) < 0.05
    assert np.ptp(heights) > 1.0  # the deck heaves


SHORT_FOLLOW = """
name = "short_follow"
description = "truck_follow cut short: the truck sets off at 16 s, the vehicle follows it 10 m up for 12 s."
mode = "sitl"
seed = 3

[params]
MPC_XY_VEL_MAX = 8.0

[tether]
link_length = 1.0

[winch]
enabled = true
initial_length = 3.0
tension = 3.0
max_length = 30.0

[base]
kind = "truck"
speed = 3.0
max_acceleration = 1.0
max_jerk = 1.0
start_time = 16.0  # after the take-off (done at 12.9 s) and the join: as the follow step starts

# The follow is measured, not the navigation: no wandering GNSS error (by default 0.3 m a horizontal
# axis and 0.5 m vertical, RMS; with it the vehicle stood 0.9 m from its target before the truck moved)
[sensors.gps]
horizontal_wander_m = 0.0
vertical_wander_m = 0.0
vertical_noise_m = 0.05  # the local origin's altitude is one fix: its noise offsets the whole flight

[initial]
state = "landed"
position = [0.0, 0.0, 0.0]

[[steps]]
action = "arm"

[[steps]]
action = "takeoff"
altitude = 10.0

[[steps]]  # over to the place above the winch (1 m north of the take-off point), the truck at rest
name = "join"
action = "follow"
up = 10.0
duration = 3.0

[[steps]]
name = "follow"
action = "follow"
up = 10.0
duration = 12.0

[[criteria]]
kind = "position_error"
during = "follow"
max = 1.0

[[criteria]]
kind = "min_base_travel"
during = "follow"
min = 15.0
"""


@pytest.mark.integration
def test_a_follow_step_flies_the_autopilots_follow_mode_in_sitl(tmp_path: Path) -> None:
    """The follow step on the stack (the library's truck_follow, shortened): the runner sets the follow
    parameters and AUTO.FOLLOW_TARGET, and the autopilot follows the server's truck by its FOLLOW_TARGET
    within a metre while the truck drives."""
    scenario = tmp_path / "short_follow.toml"
    scenario.write_text(SHORT_FOLLOW)
    result = run(Scenario.load(scenario), tmp_path / "run", progress=False, plots=False, mcap=False)
    failed = [f"{v.name}: {v.measured} vs {v.threshold}" for v in result.verdicts if not v.passed]
    assert result.passed, failed

    log = mavutil.mavlink_connection(str(tmp_path / "run" / "flight.tlog"))
    following = 0
    while (msg := log.recv_match(type="HEARTBEAT")) is not None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1):
            following += (msg.custom_mode >> 16) & 0xFF == 4 and msg.custom_mode >> 24 == 8  # AUTO, FOLLOW
    assert following >= 8  # a heartbeat a second through the following
