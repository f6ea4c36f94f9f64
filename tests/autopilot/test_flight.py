"""The flight software in closed loop with vehicle_model's tethered quad, in-process (no sockets).

Tolerances: hover within 0.3 m of the setpoint per axis (the sensors are noisy, the GPS wanders
nowhere here), reposition within 0.5 m, landing detected and auto-disarm within 30 s.
"""

import math

import numpy as np
import pytest
from closed_loop import SENSOR_DT, ClosedLoop

from autopilot_bridge import geo
from autopilot_bridge import mission as m
from autopilot_bridge.commander import ACCEPTED, DENIED, INFO, TEMPORARILY_REJECTED
from autopilot_bridge.rotation import to_euler
from autopilot_bridge.topics import LandedState, NavState


def hovering(altitude=5.0, **kwargs) -> ClosedLoop:
    cl = ClosedLoop(**kwargs)
    c = cl.stack.commander
    cl.stack.params.set("MIS_TAKEOFF_ALT", altitude)
    assert cl.run(10.0, until=lambda l: l.stack.commander.preflight_failure() is None)
    assert c.arm().accepted and c.takeoff(math.nan).accepted
    assert cl.run(20.0, until=lambda l: l.stack.commander.mode == NavState.AUTO_LOITER)
    cl.run(3.0)
    return cl


def global_target(cl, north, east):
    e = cl.stack.estimator.estimate
    home = cl.stack.commander.home
    lat, lon, _ = geo.to_geodetic(
        home.position[0] + north,
        home.position[1] + east,
        0.0,
        e.origin_lat_deg,
        e.origin_lon_deg,
        e.origin_alt_m,
    )
    return lat, lon


@pytest.fixture(scope="module")
def flight():
    return hovering()


def test_arming_is_refused_until_the_estimate_has_converged():
    cl = ClosedLoop()
    cl.run(0.2)
    result = cl.stack.commander.arm()
    assert result.result == DENIED and result.reason.startswith("Preflight Fail: ")  # PX4's wording
    assert not cl.stack.commander.armed
    assert cl.stack.commander.arm(force=True).accepted  # force bypasses the checks


def test_the_start_up_gyro_calibration_is_told_to_the_ground_station_once():
    cl = ClosedLoop()
    cl.run(0.9)
    assert not cl.stack.estimator.attitude.initialised  # still averaging its first second
    cl.run(2.0)
    assert cl.stack.estimator.attitude.initialised
    assert [t for t in cl.stack.commander.texts if "Gyro" in t[1]] == [(INFO, "Gyro calibrated at start-up")]


def test_takeoff_hold_at_five_metres_with_the_default_tether(flight):
    cl = flight
    home = cl.stack.commander.home.position
    errors = []
    for _ in range(500):  # 2 s
        cl.step()
        errors.append(cl.state.position - (home + np.array([0.0, 0.0, -5.0])))
    errors = np.abs(np.array(errors))
    assert errors.max() < 0.3
    assert cl.stack.commander.landed_state == LandedState.IN_AIR
    assert cl.stack.tether.out.valid and 0.5 < cl.stack.tether.out.tension < 5.0  # about 5 m of 0.03 kg/m


def test_invalid_commands_are_denied_and_the_hover_holds(flight):
    cl = flight
    c = cl.stack.commander
    before = cl.state.position.copy()
    lat, lon = global_target(cl, 1.0, 0.0)
    for args in [
        (95.0, 8.5, 5.0),
        (lat, math.nan, 5.0),
        (lat, lon, -2.0),
        (lat, lon, 50.0),
        (*global_target(cl, 30.0, 0.0), 5.0),
        (lat, lon, math.inf),
    ]:
        result = c.reposition(args[0], args[1], args[2], True, math.nan, math.nan)
        assert result.result == DENIED, args
    assert c.change_speed(1, 99.0).result == DENIED
    cl.run(1.0)
    assert c.mode == NavState.AUTO_LOITER
    assert np.linalg.norm(cl.state.position - before) < 0.3


def test_pause_holds_here_and_a_yaw_only_reposition_turns_in_place(flight):
    """QGC's Pause: DO_REPOSITION with every field NaN; its heading change: only the yaw."""
    cl = flight
    c = cl.stack.commander
    assert c.reposition(math.nan, math.nan, math.nan, False, math.nan, math.nan).accepted
    here = cl.stack.estimator.estimate.position.copy()
    assert np.allclose(cl.stack.navigator.hold_target, here)
    assert c.reposition(math.nan, math.nan, math.nan, False, math.radians(90.0), math.nan).accepted
    assert abs(cl.stack.navigator.hold_yaw - math.radians(90.0)) < 1e-9
    cl.run(4.0)
    assert abs(to_euler(cl.stack.estimator.estimate.attitude)[2] - math.radians(90.0)) < 0.1
    assert np.linalg.norm(cl.stack.estimator.estimate.position - here) < 0.3
    assert c.mode == NavState.AUTO_LOITER
    assert c.reposition(math.nan, math.nan, math.nan, False, 0.0, math.nan).accepted
    cl.run(3.0)
    # A takeoff in the air below the vehicle: PX4 accepts it and stays at its altitude.
    c.texts.clear()
    altitude = c.home.position[2] - cl.stack.estimator.estimate.position[2]
    assert cl.stack.params.set("MIS_TAKEOFF_ALT", 2.5) is None
    assert c.takeoff(c.home.altitude_m + 3.0).accepted
    assert cl.stack.params.set("MIS_TAKEOFF_ALT", 5.0) is None
    assert any(t == "Already higher than takeoff altitude" for _, t in c.texts)
    assert cl.run(10.0, until=lambda l: l.stack.commander.mode == NavState.AUTO_LOITER)
    assert abs(c.home.position[2] - cl.stack.estimator.estimate.position[2] - altitude) < 0.3


def test_a_mission_is_flown_and_ends_landed():
    cl = ClosedLoop()
    c = cl.stack.commander
    assert cl.run(10.0, until=lambda l: l.stack.commander.preflight_failure() is None)
    e = cl.stack.estimator.estimate
    wps = [(0.0, 0.0, 3.0), (3.0, 0.0, 4.0), (3.0, 3.0, 4.0)]
    items = [m.MissionItem(0, m.FRAME_GLOBAL_RELATIVE_ALT_INT, m.CMD_TAKEOFF, z=3.0)]
    for seq, (n, east, alt) in enumerate(wps[1:], start=1):
        lat, lon, _ = geo.to_geodetic(n, east, 0.0, e.origin_lat_deg, e.origin_lon_deg, e.origin_alt_m)
        items.append(
            m.MissionItem(
                seq,
                m.FRAME_GLOBAL_RELATIVE_ALT_INT,
                m.CMD_WAYPOINT,
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                z=alt,
            )
        )
    items.append(m.MissionItem(len(items), m.FRAME_GLOBAL_RELATIVE_ALT_INT, m.CMD_LAND))
    store = cl.stack.mission
    store.on_count(len(items), 0, 0.0)
    for item in items:
        replies = store.on_item(item, 0, 0.0)
    assert replies == [m.SendAck(m.RESULT_ACCEPTED, 0)]
    assert c.arm().accepted and c.start_mission(0, cl.stack.link).accepted
    reached = []

    def done(loop):
        reached.extend(ev[1] for ev in loop.stack.commander.events_out if ev[0] == "reached")
        loop.stack.commander.events_out.clear()
        return not loop.stack.commander.armed

    assert cl.run(60.0, until=done)
    assert reached == [0, 1, 2, 3]
    assert np.linalg.norm(cl.state.position[:2] - np.array([3.0, 3.0])) < 0.6


def test_px4_multicopter_items_jump_heading_speed_loiter_time_are_flown():
    """DO_JUMP (repeat once), CONDITION_YAW, LOITER_TIME and DO_CHANGE_SPEED, as QGC plans them."""
    cl = ClosedLoop()
    c = cl.stack.commander
    assert cl.run(10.0, until=lambda l: l.stack.commander.preflight_failure() is None)
    e = cl.stack.estimator.estimate

    def place(n, east):
        lat, lon, _ = geo.to_geodetic(n, east, 0.0, e.origin_lat_deg, e.origin_lon_deg, e.origin_alt_m)
        return round(lat * 1e7), round(lon * 1e7)

    rel = m.FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [
        m.MissionItem(0, rel, m.CMD_TAKEOFF, z=3.0),
        m.MissionItem(1, m.FRAME_MISSION, m.CMD_CONDITION_YAW, param1=90.0, param2=30.0, param4=0.0),
        m.MissionItem(2, rel, m.CMD_WAYPOINT, *([0.0] * 3), math.nan, *place(2.0, 0.0), 3.0),
        m.MissionItem(3, rel, m.CMD_LOITER_TIME, 1.0, 0.0, 0.0, math.nan, *place(2.0, 2.0), 3.0),
        m.MissionItem(4, m.FRAME_MISSION, m.CMD_DO_JUMP, param1=2.0, param2=1.0),
        m.MissionItem(5, m.FRAME_MISSION, m.CMD_DO_CHANGE_SPEED, param1=1.0, param2=1.5, param3=-1.0),
        m.MissionItem(6, rel, m.CMD_LAND),
    ]
    store = cl.stack.mission
    store.on_count(len(items), 0, 0.0)
    for item in items:
        replies = store.on_item(item, 0, 0.0)
    assert replies == [m.SendAck(m.RESULT_ACCEPTED, 0)], store.last_rejection
    assert c.arm().accepted and c.start_mission(0, cl.stack.link).accepted
    reached, headings = [], []

    def done(loop):
        reached.extend(ev[1] for ev in loop.stack.commander.events_out if ev[0] == "reached")
        loop.stack.commander.events_out.clear()
        if 3 in reached:
            headings.append(to_euler(loop.stack.estimator.estimate.attitude)[2])
        return not loop.stack.commander.armed

    assert cl.run(90.0, until=done)
    assert reached == [0, 1, 2, 3, 4, 2, 3, 4, 5, 6]
    assert abs(np.median(headings) - math.radians(90.0)) < 0.1
    assert cl.stack.navigator.speed_override == 1.5
    assert np.linalg.norm(cl.state.position[:2] - np.array([2.0, 2.0])) < 0.6


def test_a_jump_to_no_such_item_is_refused():
    store = m.MissionStore()
    store.on_count(2, 0, 0.0)
    store.on_item(m.MissionItem(0, m.FRAME_GLOBAL_RELATIVE_ALT_INT, m.CMD_TAKEOFF, z=3.0), 0, 0.0)
    replies = store.on_item(m.MissionItem(1, m.FRAME_MISSION, m.CMD_DO_JUMP, param1=7.0, param2=1.0), 0, 0.0)
    assert replies == [m.SendAck(m.RESULT_INVALID_PARAM1, 0)] and "no item 7" in store.last_rejection


def test_mission_beyond_the_tether_is_refused():
    cl = ClosedLoop()
    assert cl.run(10.0, until=lambda l: l.stack.commander.preflight_failure() is None)
    e = cl.stack.estimator.estimate
    lat, lon, _ = geo.to_geodetic(20.0, 0.0, 0.0, e.origin_lat_deg, e.origin_lon_deg, e.origin_alt_m)
    store = cl.stack.mission
    store.on_count(1, 0, 0.0)
    item = m.MissionItem(
        0, m.FRAME_GLOBAL_RELATIVE_ALT_INT, m.CMD_WAYPOINT, x=round(lat * 1e7), y=round(lon * 1e7), z=3.0
    )
    assert store.on_item(item, 0, 0.0) == [m.SendAck(m.RESULT_INVALID_PARAM7, 0)]
    assert "tether" in store.last_rejection


def test_offboard_needs_a_stream_and_its_loss_is_a_failsafe():
    cl = hovering(3.0)
    c = cl.stack.commander
    link = cl.stack.link
    link.offboard_age = math.inf
    assert c.set_mode(NavState.OFFBOARD, link).result == TEMPORARILY_REJECTED  # as PX4
    o = cl.stack.navigator.offboard
    o.position = c.home.position + np.array([1.0, 0.0, -3.0])
    o.velocity = np.full(3, math.nan)
    link.offboard_age = 0.05
    assert c.set_mode(NavState.OFFBOARD, link).accepted
    cl.run(5.0)
    assert np.linalg.norm(cl.state.position - (c.home.position + np.array([1.0, 0.0, -3.0]))) < 0.4
    link.offboard_age = 5.0  # the stream stopped
    cl.run(0.1)
    assert c.mode == NavState.POSCTL  # COM_OBL_RC_ACT 0: position hold
    assert any("offboard lost" in t for _, t in c.texts)
    held = cl.state.position.copy()
    cl.run(2.0)
    assert np.linalg.norm(cl.state.position - held) < 0.3


def test_gcs_link_loss_and_over_tension_failsafes():
    cl = hovering(3.0)
    c = cl.stack.commander
    p = cl.stack.params
    assert p.set("NAV_DLL_ACT", 1) is None  # hold
    cl.stack.link.gcs_seen = True
    cl.stack.link.gcs_heartbeat_age = p["COM_DL_LOSS_T"] + 1.0
    cl.run(0.1)
    assert any("GCS link lost" in t for _, t in c.texts) and c.mode == NavState.AUTO_LOITER
    cl.stack.link.gcs_heartbeat_age = 0.1
    cl.run(0.1)
    assert any("GCS link regained" in t for _, t in c.texts)
    assert p.set("TET_TENSION_MAX", 0.5) is None  # below what 3 m of tether weighs
    assert p.set("TET_FAIL_ACT", 3) is None  # land
    cl.run(1.5)
    assert c.mode == NavState.AUTO_LAND
    assert any("tether tension" in t for _, t in c.texts)


def test_estimator_failure_in_flight_lands():
    cl = hovering(3.0)
    c = cl.stack.commander
    original = cl.gps
    cl.gps = lambda: type(original())(time_usec=cl.time_usec)  # no fix from now on
    where = cl.state.position.copy()
    cl.run(2.0)
    assert c.mode == NavState.AUTO_LAND
    assert any("estimator unhealthy" in t for _, t in c.texts)
    assert p_set_low_tension(cl) is None  # a second failsafe must not turn the landing into an RTL
    assert cl.run(30.0, until=lambda l: l.stack.commander.landed_state == LandedState.ON_GROUND)
    assert c.mode == NavState.AUTO_LAND
    assert any("tether tension" in t and t.endswith("AUTO_LAND") for _, t in c.texts)
    assert np.linalg.norm(cl.state.position[:2] - where[:2]) < 1.5  # a level descent, little drift


def p_set_low_tension(cl):
    """TET_FAIL_ACT RTL with the lowest limit, held no time: the tension failsafe fires. (The estimate
    falls from ~0.6 N at 3 m to ~0.2 - 0.5 N while the tether settles on the ground in a landing: held
    1 s, the limit fired or not with a 0.05 N change of the landing's estimate.)"""
    cl.stack.params.set("TET_FAIL_ACT", 2)
    cl.stack.params.set("TET_TENSION_T", 0.0)
    return cl.stack.params.set("TET_TENSION_MAX", 0.5)


def test_offboard_velocity_setpoints_are_followed():
    cl = hovering(3.0)
    c = cl.stack.commander
    o = cl.stack.navigator.offboard
    o.position = np.array([math.nan, math.nan, c.home.position[2] - 3.0])  # hold altitude, fly by velocity
    o.velocity = np.array([0.5, -0.3, math.nan])
    cl.stack.link.offboard_age = 0.05
    assert c.set_mode(NavState.OFFBOARD, cl.stack.link).accepted
    cl.run(3.0)
    np.testing.assert_allclose(cl.state.velocity[:2], [0.5, -0.3], atol=0.1)
    assert abs(cl.state.position[2] - (c.home.position[2] - 3.0)) < 0.3


def test_reposition_five_metres_north_then_land_and_auto_disarm(flight):
    cl = flight
    c = cl.stack.commander
    home = c.home.position.copy()
    lat, lon = global_target(cl, 5.0, 0.0)
    assert c.reposition(lat, lon, 5.0, True, math.nan, math.nan).result == ACCEPTED
    cl.run(10.0)
    target = home + np.array([5.0, 0.0, -5.0])
    assert np.linalg.norm(cl.state.position - target) < 0.5
    assert c.land().accepted
    assert cl.run(30.0, until=lambda l: not l.stack.commander.armed)
    assert c.landed_state == LandedState.ON_GROUND
    assert -cl.state.position[2] < 0.2  # on its gear
    assert np.all(cl.commands == 0.0)
    assert any("Disarmed: landed" in text for _, text in c.texts)


def test_takeoff_beyond_the_tether_is_denied_and_below_the_minimum_uses_the_minimum():
    cl = ClosedLoop()
    c = cl.stack.commander
    assert cl.run(10.0, until=lambda l: l.stack.commander.preflight_failure() is None)
    assert c.arm().accepted
    home_alt = c.home.altitude_m
    for altitude in (home_alt + 9.5, home_alt + 200.0, math.inf):
        assert c.takeoff(altitude).result == DENIED
    assert c.mode == NavState.AUTO_LOITER
    assert c.takeoff(home_alt + 3.0).accepted  # QGC style: AMSL in p7
    assert abs(cl.stack.navigator.takeoff_target[2] - (c.home.position[2] - 3.0)) < 1e-9
    # MAVProxy's `takeoff 5` sends p7 = 5, far below home AMSL: PX4 takes off to MIS_TAKEOFF_ALT.
    c.texts.clear()
    assert c.takeoff(5.0).accepted
    minimum = cl.stack.params["MIS_TAKEOFF_ALT"]
    assert abs(cl.stack.navigator.takeoff_target[2] - (c.home.position[2] - minimum)) < 1e-9
    assert any(t == f"Using minimum takeoff altitude: {minimum:.2f} m" for _, t in c.texts)


def test_armed_on_the_ground_without_a_take_off_disarms_after_com_disarm_prflt():
    """PX4's COM_DISARM_PRFLT: an armed vehicle that never takes off disarms after that long (10 s)."""
    cl = ClosedLoop()
    c = cl.stack.commander
    assert cl.run(10.0, until=lambda l: l.stack.commander.preflight_failure() is None)
    assert c.params["COM_DISARM_PRFLT"] == 10.0
    assert c.arm().accepted
    armed_at = cl.steps
    assert not cl.run(9.5, until=lambda l: not l.stack.commander.armed)  # still armed at 9.5 s
    assert cl.run(1.5, until=lambda l: not l.stack.commander.armed)
    assert 9.5 <= (cl.steps - armed_at) * SENSOR_DT <= 10.6
    assert any("Disarmed: no takeoff" in text for _, text in c.texts)
    assert np.all(cl.commands == 0.0)
