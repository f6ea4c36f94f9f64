"""The winch as the autopilot knows it (winch_status.py) and the follow target (follow_target.py), as
units, and the commander and navigator using them, without processes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot_bridge import follow_target, winch_status
from autopilot_bridge.commander import ACCEPTED, TEMPORARILY_REJECTED, Commander, LinkStatus
from autopilot_bridge.mission import MissionStore
from autopilot_bridge.navigator import Home, Navigator
from autopilot_bridge.params import ParamTable
from autopilot_bridge.topics import LandedState, NavState, TetherEstimate, VehicleEstimate

BRAKED = 1 | winch_status.CLUTCH_ENGAGED
FREE = 1 | 4  # healthy, moving


def make_params(**values: float) -> ParamTable:
    table = ParamTable()
    for name, value in values.items():
        assert table.set(name, value) is None
    return table


def flying_commander(params: ParamTable, position=(0.0, 0.0, -5.0)) -> Commander:
    """A commander in the air over home (NED origin), holding, with a healthy estimate."""
    nav = Navigator(params, MissionStore(lambda items: (0, "")))
    cmd = Commander(params, nav)
    est = VehicleEstimate(position=np.array(position, float), attitude_valid=True, position_valid=True,
                          origin_valid=True, origin_lat_deg=47.0, origin_lon_deg=8.0, origin_alt_m=500.0)
    cmd.last_estimate = est
    cmd.last_health = {"attitude": True, "gps": True, "position": True}
    cmd.home = Home(np.zeros(3), 47.0, 8.0, 500.0, True)
    cmd.first_home = np.zeros(3)
    cmd.armed, cmd.landed_state = True, LandedState.IN_AIR
    cmd._landed_before = LandedState.IN_AIR
    cmd.mode = NavState.AUTO_LOITER
    return cmd


# ---- the winch ---------------------------------------------------------------------------
def test_the_reach_is_the_cable_out_while_the_brake_holds_and_the_drums_otherwise():
    params = make_params(TET_LENGTH=50.0, TET_REACH_MARGIN=1.0, TET_WINCH_TOUT=2.0)
    winch = winch_status.WinchMonitor(params)
    assert winch.available_length(0.0) is None  # never heard: TET_LENGTH
    winch.on_status(10.0, 7.5, 0.0, 0.3, BRAKED)
    assert winch.available_length(11.0) == 7.5 and params.tether_reach(7.5) == 6.5
    winch.on_status(12.0, 7.5, 0.4, 0.3, FREE)  # paying out: the whole drum
    assert winch.available_length(12.5) is None
    winch.on_status(13.0, 7.5, 0.0, 0.3, BRAKED)
    assert winch.available_length(15.5) is None  # stale after TET_WINCH_TOUT: not trusted
    assert params.tether_reach(0.5) == 0.0  # less cable than the margin: nowhere to go


def test_the_drums_tension_is_in_newtons_and_only_while_fresh():
    params = make_params(TET_WINCH_TOUT=1.0)
    winch = winch_status.WinchMonitor(params)
    winch.on_status(0.0, 5.0, 0.0, 2.0, FREE)  # WINCH_STATUS carries kg
    assert winch.tension(0.5) == pytest.approx(2.0 * 9.80665)
    assert winch.tension(1.5) is None


def test_a_braked_drum_is_released_for_take_off_and_locked_after_the_climb():
    params = make_params(TET_WINCH_SPD=1.0, MPC_TKO_SPEED=1.5)
    winch = winch_status.WinchMonitor(params)
    winch.on_status(0.0, 5.0, 0.0, 0.3, BRAKED)
    winch.on_takeoff(0.1)
    winch.on_climb_done()
    assert [r.action for r in winch.requests] == [2, 3]  # RATE_CONTROL, then LOCK
    assert winch.requests[0].rate == 1.0  # the climb rate, limited by the winch's speed


def test_a_drum_in_constant_tension_is_left_alone_and_auto_off_sends_nothing():
    params = make_params()
    winch = winch_status.WinchMonitor(params)
    winch.on_status(0.0, 5.0, 0.3, 0.3, FREE)  # constant tension: not braked, it pays out by itself
    winch.on_takeoff(0.1)
    winch.on_descent(0.2, 0.5)
    winch.on_touchdown()
    assert winch.requests == []
    params.set("TET_WINCH_AUTO", 0)
    winch.on_status(1.0, 5.0, 0.0, 0.3, BRAKED)
    winch.on_takeoff(1.1)
    assert winch.requests == []


def test_a_landing_reels_in_at_the_rate_the_descent_frees_commanded_again_as_it_changes():
    params = make_params(TET_WINCH_SPD=0.6)
    winch = winch_status.WinchMonitor(params)
    winch.on_status(0.0, 12.0, 0.0, 0.3, BRAKED)
    winch.on_descent(1.0, 0.5)
    winch.on_descent(1.5, 0.2)  # changed, but less than a second since the last command
    winch.on_descent(2.0, 0.49)  # a second later but nearly the same rate: nothing new
    winch.on_descent(2.6, 0.2)
    winch.on_descent(4.0, 2.0)  # faster than the winch: its limit
    winch.on_touchdown()
    sent = [(r.action, r.rate) for r in winch.requests]
    assert sent[:-1] == [(2, -0.5), (2, -0.2), (2, -0.6)] and sent[-1][0] == 3


def test_the_tension_failsafe_reads_the_winch_while_it_is_fresh_and_the_estimate_after():
    params = make_params(TET_TENSION_MAX=15.0, TET_TENSION_T=0.5, TET_WINCH_TOUT=2.0, TET_FAIL_ACT=1)
    cmd = flying_commander(params)
    low = TetherEstimate(force_ned=np.array([0.0, 0.0, 5.0]), valid=True)
    cmd.winch.on_status(0.0, 8.0, 0.0, 2.0, FREE)  # 19.6 N at the drum, the estimate says 5 N
    for step in range(40):
        cmd._failsafes(step * 0.02, cmd.last_estimate, cmd.last_health, low, LinkStatus())
    assert cmd.failsafes["tether"].active
    assert cmd.texts[-1][1] == "Failsafe: tether tension 20 N at the winch, AUTO_LOITER"
    # the winch falls silent: the estimate (5 N) is what counts, the failsafe clears
    for step in range(40):
        cmd._failsafes(3.0 + step * 0.02, cmd.last_estimate, cmd.last_health, low, LinkStatus())
    assert not cmd.failsafes["tether"].active


def test_climbs_and_descents_are_no_faster_than_the_winch():
    params = make_params(TET_WINCH_SPD=0.8)
    nav = Navigator(params, MissionStore(lambda items: (0, "")))
    est = VehicleEstimate(position=np.array([0.0, 0.0, -5.0]), position_valid=True)
    sp = nav.update(NavState.AUTO_LOITER, est, Home(valid=True), 0.0, False)
    assert sp.max_up_speed == 0.8 and sp.max_down_speed == 0.8
    nav.enter(NavState.AUTO_LAND, est, Home(valid=True))
    sp = nav.update(NavState.AUTO_LAND, est, Home(valid=True), 0.0, False)
    assert sp.velocity[2] == pytest.approx(0.7)  # MPC_LAND_SPEED is already slower
    params.set("TET_WINCH_SPD", 0.0)  # no winch limit: the MPC_* values
    sp = nav.update(NavState.AUTO_LOITER, est, Home(valid=True), 0.0, False)
    assert sp.max_up_speed == params["MPC_Z_VEL_MAX_UP"]


def test_a_reposition_beyond_the_cable_out_of_a_braked_winch_is_refused():
    params = make_params(TET_LENGTH=60.0)
    cmd = flying_commander(params)
    cmd.winch.on_status(0.0, 6.0, 0.0, 0.3, BRAKED)
    cmd.now = 0.5
    assert "reach 5.0 m" in cmd.reach_problem(np.array([0.0, 0.0, -8.0]))
    cmd.winch.on_status(0.6, 6.0, 0.3, 0.3, FREE)
    cmd.now = 0.7
    assert cmd.reach_problem(np.array([0.0, 0.0, -8.0])) is None  # the drum can pay out


# ---- the follow target -------------------------------------------------------------------
def test_the_tracker_follows_others_only_and_predicts_by_the_velocity_until_the_timeout():
    params = make_params(MAV_SYS_ID=3)
    tracker = follow_target.FollowTracker(params)
    assert not tracker.on_message(0.0, 3, np.zeros(3), None)  # our own system
    assert tracker.on_message(0.0, 9, np.array([1.0, 2.0, 0.0]), np.array([2.0, 0.0, 0.0]))
    assert tracker.position_at(1.0) == pytest.approx([3.0, 2.0, 0.0])
    assert tracker.position_at(10.0) == pytest.approx([7.0, 2.0, 0.0])  # prediction stops at 3 s
    assert tracker.fresh(2.9) and not tracker.fresh(3.1)
    assert tracker.target.course == pytest.approx(0.0)


def test_arducopter_follows_foll_sysid_or_the_first_system_heard():
    params = make_params()
    tracker = follow_target.FollowTracker(params)
    tracker.sysid_param = "FOLL_SYSID"
    assert tracker.on_message(0.0, 5, np.zeros(3), None)
    assert not tracker.on_message(1.0, 6, np.zeros(3), None)  # latched onto 5
    assert tracker.on_message(12.0, 6, np.zeros(3), None)  # 5 silent for 10 s: forgotten
    params.set("FOLL_SYSID", 5)
    assert not tracker.on_message(13.0, 6, np.zeros(3), None)
    assert tracker.on_message(13.0, 5, np.zeros(3), None)


def test_px4_offsets_are_behind_the_course_and_arducopters_turn_with_it():
    params = make_params(FLW_TGT_DST=4.0, FLW_TGT_FA=180.0, FOLL_OFS_X=2.0, FOLL_OFS_Y=1.0, FOLL_OFS_TYPE=1)
    east = math.pi / 2
    assert follow_target.px4_offset(params, east) == pytest.approx([0.0, -4.0, 0.0], abs=1e-9)
    assert follow_target.ardupilot_offset(params, east) == pytest.approx([-1.0, 2.0, 0.0], abs=1e-9)
    params.set("FOLL_OFS_TYPE", 0)
    assert follow_target.ardupilot_offset(params, east) == pytest.approx([2.0, 1.0, 0.0])


def test_follow_mode_needs_a_target_and_flies_above_it_inside_the_reach():
    params = make_params(FLW_TGT_HT=6.0, TET_LENGTH=10.0)
    cmd = flying_commander(params)
    assert cmd.set_mode(NavState.AUTO_FOLLOW_TARGET, LinkStatus()).result == TEMPORARILY_REJECTED
    assert "Follow denied: no target" in cmd.texts[-1][1]
    cmd.follow.on_message(0.0, 2, np.array([3.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    assert cmd.set_mode(NavState.AUTO_FOLLOW_TARGET, LinkStatus()).result == ACCEPTED
    sp = cmd.navigator.update(cmd.mode, cmd.last_estimate, cmd.home, 1.0, False)
    assert sp.position == pytest.approx([4.0, 0.0, -6.0])  # above the target, predicted 1 s on
    assert sp.velocity == pytest.approx([1.0, 0.0, 0.0])  # its velocity fed forward
    cmd.follow.on_message(1.0, 2, np.array([20.0, 0.0, 0.0]), np.zeros(3))
    sp = cmd.navigator.update(cmd.mode, cmd.last_estimate, cmd.home, 1.0, False)
    assert np.linalg.norm(sp.position) == pytest.approx(9.0)  # the reach (10 - 1 m) from the anchor


def test_a_lost_target_holds_where_the_vehicle_is_and_says_so():
    params = make_params()
    cmd = flying_commander(params, (1.0, 1.0, -5.0))
    cmd.follow.on_message(0.0, 2, np.zeros(3), None)
    cmd.set_mode(NavState.AUTO_FOLLOW_TARGET, LinkStatus())
    sp = cmd.navigator.update(cmd.mode, cmd.last_estimate, cmd.home, 4.0, False)
    assert sp.position == pytest.approx([1.0, 1.0, -5.0])
    cmd._handle_navigator_events()
    assert cmd.mode == NavState.AUTO_FOLLOW_TARGET and "Follow target lost" in cmd.texts[-1][1]


def test_an_anchor_on_the_target_moves_with_it():
    params = make_params(TET_ANCHOR_MODE=1, TET_ANCHOR_ALT=1.5)
    cmd = flying_commander(params)
    assert cmd.anchor() == pytest.approx([0.0, 0.0, -1.5])  # no target yet: the fixed anchor
    cmd.follow.on_message(0.0, 2, np.array([30.0, 5.0, 0.0]), np.array([5.0, 0.0, 0.0]))
    cmd.now = 2.0
    assert cmd.anchor() == pytest.approx([40.0, 5.0, -1.5])
    assert cmd.reach_problem(np.array([40.0, 5.0, -6.0])) is None  # within reach of the moving anchor
    assert "from the tether anchor" in cmd.reach_problem(np.array([0.0, 0.0, -5.0]))
