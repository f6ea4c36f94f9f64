"""The ArduCopter personality on the real stack, from a pymavlink ground station on its TCP port (as
MAVProxy and DroneKit connect to ArduPilot SITL's 5760): heartbeat and mode numbers, refusals,
REQUEST_DATA_STREAM, ArduPilot parameter names, GUIDED take-off, a guided goto by MISSION_ITEM_INT
current = 2, CONDITION_YAW, a body-frame offset target, RTL to RTL_ALT, DISARM_DELAY, and a mission
whose item 0 is home. One stack for the module; each test starts and ends landed and disarmed."""

import math

import pytest
from stack_procs import Gcs, Stack, mavutil

from autopilot_bridge import geo

pytestmark = pytest.mark.integration
M = mavutil.mavlink
GUIDED, LOITER, RTL, LAND, AUTO = 4, 5, 6, 9, 3
CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


@pytest.fixture(scope="module")
def ardu(tmp_path_factory):
    s = Stack(tmp_path_factory.mktemp("ardupilot"), personality="ardupilot")
    gcs = Gcs.of(s)
    gcs.connect()
    yield s, gcs
    gcs.close()
    s.stop()


def mode_is(number):
    return lambda m: m.get_srcComponent() == 1 and m.custom_mode == number


def param(gcs, name):
    gcs.mav.param_request_read_send(1, 1, name.encode(), -1)
    return gcs.wait(lambda m: True, ("PARAM_VALUE",), 10.0, f"PARAM_VALUE for {name}")


def set_param(gcs, name, value):
    """C-cast, as ArduPilot's clients send every type."""
    gcs.mav.param_set_send(1, 1, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
    return gcs.wait(lambda m: m.param_id == name, ("PARAM_VALUE",), 10.0, f"PARAM_VALUE {name}")


def sim_seconds(gcs):
    return gcs.wait(lambda m: True, ("GLOBAL_POSITION_INT",), 10.0, "position").time_boot_ms * 1e-3


def count(gcs, kind, seconds):
    """Messages of `kind` over `seconds` of simulated time (clocked by GLOBAL_POSITION_INT)."""
    start, n = None, 0
    while True:
        msg = gcs.recv((kind, "GLOBAL_POSITION_INT"), timeout=10.0)
        assert msg is not None, f"no {kind} / GLOBAL_POSITION_INT"
        if msg.get_type() == "GLOBAL_POSITION_INT":
            start = msg.time_boot_ms if start is None else start
            if msg.time_boot_ms - start >= seconds * 1000:
                return n
        elif start is not None:
            n += 1


def test_heartbeat_modes_streams_params_and_refusals(ardu):
    _, gcs = ardu
    hb = gcs.wait(lambda m: m.get_srcComponent() == 1, ("HEARTBEAT",), 10.0, "heartbeat")
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.base_mode & CUSTOM and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == LOITER
    assert gcs.conn.flightmode == "LOITER"  # pymavlink's own ArduCopter mode table agrees

    # DroneKit's is_armable reads EKF_STATUS_REPORT.
    ekf = gcs.wait(lambda m: m.flags & M.EKF_PRED_POS_HORIZ_ABS, ("EKF_STATUS_REPORT",), 30.0, "EKF ok")
    assert ekf.flags & M.EKF_POS_HORIZ_ABS and not ekf.flags & M.EKF_CONST_POS_MODE

    ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    version = gcs.wait(lambda m: True, ("AUTOPILOT_VERSION",), 5.0, "AUTOPILOT_VERSION")
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert not version.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert version.flight_sw_version >> 24 == 4

    # REQUEST_DATA_STREAM: EXTRA2 (VFR_HUD) at 10 Hz, then stopped; simulated time, not wall time.
    gcs.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTRA2, 10, 1)
    assert 35 <= count(gcs, "VFR_HUD", 4.0) <= 45
    assert param(gcs, "SR0_EXTRA2").param_value == 10.0  # the request set this link's SR0_
    gcs.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTRA2, 10, 0)
    count(gcs, "VFR_HUD", 0.5)  # whatever was in flight
    assert count(gcs, "VFR_HUD", 3.0) == 0
    gcs.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1)
    assert 10 <= count(gcs, "VFR_HUD", 4.0) <= 20

    # Modes a pilot's sticks fly are refused, and say so as ArduPilot does.
    for number, name in ((0, "STABILIZE"), (1, "ACRO"), (2, "ALT_HOLD")):
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, number).result == M.MAV_RESULT_FAILED
        gcs.wait(lambda m, n=name: f"Mode change to {n} failed" in m.text, ("STATUSTEXT",), 5.0, name)
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, 99).result == M.MAV_RESULT_FAILED
    gcs.wait(lambda m: "No such mode 99" in m.text, ("STATUSTEXT",), 5.0, "no such mode")
    gcs.mav.set_mode_send(1, CUSTOM, 0)  # the SET_MODE message, acknowledged as DO_SET_MODE
    ack = gcs.wait(lambda m: m.command == M.MAV_CMD_DO_SET_MODE, ("COMMAND_ACK",), 5.0, "SET_MODE ack")
    assert ack.result == M.MAV_RESULT_FAILED
    assert gcs.command(31999).result == M.MAV_RESULT_UNSUPPORTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0).result == M.MAV_RESULT_FAILED
    gcs.wait(lambda m: "not armed" in m.text, ("STATUSTEXT",), 5.0, "takeoff refusal")
    gcs.wait(mode_is(LOITER), ("HEARTBEAT",), 5.0, "still LOITER")
    gcs.mav.set_mode_send(1, CUSTOM, GUIDED)
    ack = gcs.wait(lambda m: m.command == M.MAV_CMD_DO_SET_MODE, ("COMMAND_ACK",), 5.0, "SET_MODE ack")
    assert ack.result == M.MAV_RESULT_ACCEPTED
    gcs.wait(mode_is(GUIDED), ("HEARTBEAT",), 5.0, "GUIDED")

    # ArduPilot's names for the same controller values, C-cast encoded; the tether keeps its name.
    assert param(gcs, "WPNAV_SPEED").param_value == pytest.approx(200.0)  # cm/s = MPC_XY_CRUISE 2 m/s
    assert set_param(gcs, "WPNAV_SPEED", 300.0).param_value == pytest.approx(300.0)
    by_px4_name = param(gcs, "MPC_XY_CRUISE")  # one value, two names
    assert (by_px4_name.param_id, by_px4_name.param_value) == ("WPNAV_SPEED", pytest.approx(300.0))
    delay = param(gcs, "DISARM_DELAY")
    assert delay.param_type == M.MAV_PARAM_TYPE_INT32 and delay.param_value == 2.0  # a plain float
    assert set_param(gcs, "FS_GCS_ENABLE", 5).param_value == 5.0  # land
    assert set_param(gcs, "FS_GCS_ENABLE", 2).param_value == 5.0  # not a choice here: refused, unchanged
    assert set_param(gcs, "RTL_ALT", 20000).param_value == pytest.approx(300.0)  # beyond 100 m: refused
    assert set_param(gcs, "FS_GCS_ENABLE", 0).param_value == 0.0
    assert param(gcs, "TET_LENGTH").param_value == pytest.approx(10.0)
    gcs.mav.param_request_list_send(1, 1)
    names, total = set(), None
    while total is None or len(names) < total:
        msg = gcs.wait(lambda m: True, ("PARAM_VALUE",), 10.0, f"parameter list ({len(names)} so far)")
        total = msg.param_count
        names.add(msg.param_id)
    expected = {"WPNAV_SPEED_UP", "LAND_SPEED", "ANGLE_MAX", "SR0_EXTRA3", "SR2_POSITION", "TET_TENSION_MAX"}
    assert expected <= names
    assert "MPC_XY_CRUISE" not in names


def test_guided_takeoff_goto_yaw_body_offset_rtl_and_disarm_delay(ardu):
    _, gcs = ardu
    home = gcs.wait(lambda m: True, ("HOME_POSITION",), 30.0, "home")
    lat0, lon0, alt0 = home.latitude * 1e-7, home.longitude * 1e-7, home.altitude * 1e-3
    assert set_param(gcs, "RTL_ALT", 600).param_value == pytest.approx(600.0)
    assert set_param(gcs, "DISARM_DELAY", 4).param_value == 4.0
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED).result == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0).result == M.MAV_RESULT_ACCEPTED
    gcs.wait(lambda m: abs(m.relative_alt * 1e-3 - 3.0) < 0.3, ("GLOBAL_POSITION_INT",), 60.0, "3 m up")
    gcs.wait(mode_is(GUIDED), ("HEARTBEAT",), 5.0, "still GUIDED after take-off")
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4.0).result == M.MAV_RESULT_FAILED

    def near(north, east, alt, tol=0.6):
        def check(m):
            n, e, _ = geo.to_local(m.lat * 1e-7, m.lon * 1e-7, 0.0, lat0, lon0, 0.0)
            return math.hypot(n - north, e - east) < tol and abs(m.relative_alt * 1e-3 - alt) < 0.4

        return check

    # DroneKit's simple_goto / MAVProxy's guided: a MISSION_ITEM_INT with current = 2.
    lat, lon, _ = geo.to_geodetic(3.0, 0.0, 0.0, lat0, lon0, alt0)
    gcs.mav.mission_item_int_send(
        1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0,
        round(lat * 1e7), round(lon * 1e7), 3.0,
    )
    assert gcs.wait(lambda m: True, ("MISSION_ACK",), 10.0, "goto ack").type == M.MAV_MISSION_ACCEPTED
    gcs.wait(near(3.0, 0.0, 3.0), ("GLOBAL_POSITION_INT",), 60.0, "3 m north")
    gcs.wait(mode_is(GUIDED), ("HEARTBEAT",), 5.0, "GUIDED during the goto")
    far_lat, far_lon, _ = geo.to_geodetic(50.0, 0.0, 0.0, lat0, lon0, alt0)
    gcs.mav.mission_item_int_send(
        1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0,
        round(far_lat * 1e7), round(far_lon * 1e7), 3.0,
    )
    assert gcs.wait(lambda m: True, ("MISSION_ACK",), 10.0, "refused goto").type == M.MAV_MISSION_ERROR

    # Face east, then 2 m "forward" in the body frame is 2 m east.
    assert gcs.command(M.MAV_CMD_CONDITION_YAW, 90, 30, 1, 0).result == M.MAV_RESULT_ACCEPTED
    gcs.wait(lambda m: abs(math.degrees(m.yaw) - 90.0) < 5.0, ("ATTITUDE",), 30.0, "heading east")
    gcs.mav.set_position_target_local_ned_send(
        0, 1, 1, M.MAV_FRAME_BODY_OFFSET_NED, 0b0000_1111_1111_1000, 2.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    gcs.wait(near(3.0, 2.0, 3.0), ("GLOBAL_POSITION_INT",), 60.0, "2 m forward = east")

    # A global target above terrain (flat here: above home), then a velocity stream: GUIDED throughout,
    # and when the stream stops the vehicle holds (ArduCopter's guided timeout).
    lat, lon, _ = geo.to_geodetic(3.0, 0.0, 0.0, lat0, lon0, alt0)
    gcs.mav.set_position_target_global_int_send(
        0, 1, 1, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, 0b0000_1111_1111_1000, round(lat * 1e7),
        round(lon * 1e7), 3.5, 0, 0, 0, 0, 0, 0, 0, 0,
    )
    gcs.wait(near(3.0, 0.0, 3.5), ("GLOBAL_POSITION_INT",), 60.0, "back to 3 m north, 3.5 m up")
    start = sim_seconds(gcs)
    while sim_seconds(gcs) - start < 2.0:  # 0.5 m/s south for 2 s of simulated time
        gcs.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b0000_1111_1100_0111, 0, 0, 0, -0.5, 0, 0, 0, 0, 0, 0, 0
        )
    stopped = len(gcs.texts)  # the failsafe's text may come while the next wait reads heartbeats
    gcs.wait(mode_is(GUIDED), ("HEARTBEAT",), 5.0, "GUIDED while following velocities")
    gcs.wait_text("offboard lost", 30.0, "the stream stopping", since=stopped)
    gcs.wait(mode_is(GUIDED), ("HEARTBEAT",), 5.0, "GUIDED, holding, after the stream")
    first = gcs.position()
    n_stop, _ = geo.to_local(first.lat * 1e-7, first.lon * 1e-7, 0.0, lat0, lon0, 0.0)[:2]
    assert n_stop < 2.8  # it moved south
    start = sim_seconds(gcs)
    while sim_seconds(gcs) - start < 3.0:
        held = gcs.position()
        n, _ = geo.to_local(held.lat * 1e-7, held.lon * 1e-7, 0.0, lat0, lon0, 0.0)[:2]
        assert abs(n - n_stop) < 0.6  # and holds

    # RTL: up to RTL_ALT (6 m), home, down, and disarmed DISARM_DELAY (simulated) seconds after touchdown.
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, RTL).result == M.MAV_RESULT_ACCEPTED
    gcs.wait(mode_is(RTL), ("HEARTBEAT",), 5.0, "RTL")
    gcs.wait(lambda m: m.relative_alt * 1e-3 > 5.7, ("GLOBAL_POSITION_INT",), 60.0, "climb to RTL_ALT")
    highest = 0.0
    while True:
        msg = gcs.wait(lambda m: True, ("GLOBAL_POSITION_INT", "STATUSTEXT"), 90.0, "landing")
        if msg.get_type() == "STATUSTEXT":
            if "Landing detected" in msg.text:
                break
            continue
        highest = max(highest, msg.relative_alt * 1e-3)
    assert highest < 6.4
    landed_at = sim_seconds(gcs)
    final = gcs.position()
    n, e, _ = geo.to_local(final.lat * 1e-7, final.lon * 1e-7, 0.0, lat0, lon0, 0.0)
    assert math.hypot(n, e) < 0.7
    gcs.wait_disarmed(60.0)
    waited = sim_seconds(gcs) - landed_at
    assert 3.5 <= waited <= 6.0
    assert set_param(gcs, "DISARM_DELAY", 2).param_value == 2.0


def test_mission_with_home_as_item_zero(ardu):
    """As MAVProxy's `wp load` and DroneKit's commands.upload send it: item 0 is home, then the mission."""
    _, gcs = ardu
    home = gcs.wait(lambda m: True, ("HOME_POSITION",), 30.0, "home")
    lat0, lon0, alt0 = home.latitude * 1e-7, home.longitude * 1e-7, home.altitude * 1e-3
    REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    plan = [
        (M.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, M.MAV_FRAME_GLOBAL_INT),  # home: ignored on upload
        (M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 3.0, REL),
        (M.MAV_CMD_NAV_WAYPOINT, 3.0, 0.0, 3.0, REL),
        (M.MAV_CMD_NAV_LAND, 3.0, 0.0, 0.0, REL),
    ]
    items = []
    for seq, (command, north, east, alt, frame) in enumerate(plan):
        lat, lon, _ = geo.to_geodetic(north, east, 0.0, lat0, lon0, alt0)
        x, y = (0, 0) if command == M.MAV_CMD_NAV_TAKEOFF else (round(lat * 1e7), round(lon * 1e7))
        items.append(gcs.mav.mission_item_int_encode(1, 1, seq, frame, command, 0, 1, 0, 0, 0, 0, x, y, alt))
    gcs.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
    while True:
        msg = gcs.wait(lambda m: True, ("MISSION_REQUEST_INT", "MISSION_ACK"), 10.0, "mission request")
        if msg.get_type() == "MISSION_ACK":
            assert msg.type == M.MAV_MISSION_ACCEPTED, gcs.texts
            break
        gcs.mav.send(items[msg.seq])
    gcs.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    assert gcs.wait(lambda m: True, ("MISSION_COUNT",), 10.0, "count").count == len(items)
    gcs.mav.mission_request_int_send(1, 1, 0, M.MAV_MISSION_TYPE_MISSION)
    item0 = gcs.wait(lambda m: m.seq == 0, ("MISSION_ITEM_INT",), 10.0, "item 0")
    assert (item0.x, item0.y) == (home.latitude, home.longitude)  # DroneKit's home_location
    assert item0.z == pytest.approx(alt0, abs=0.01)
    gcs.mav.mission_request_int_send(1, 1, 2, M.MAV_MISSION_TYPE_MISSION)
    item2 = gcs.wait(lambda m: m.seq == 2, ("MISSION_ITEM_INT",), 10.0, "item 2")
    assert (item2.command, item2.x, item2.y) == (items[2].command, items[2].x, items[2].y)

    assert gcs.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, AUTO).result == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_FAILED  # AUTO: not armable
    gcs.wait(lambda m: "Arm: AUTO mode not armable" in m.text, ("STATUSTEXT",), 5.0, "not armable")
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED).result == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, AUTO).result == M.MAV_RESULT_ACCEPTED
    reached = []
    while len(reached) < 3:
        msg = gcs.wait(lambda m: True, ("MISSION_ITEM_REACHED",), 60.0, f"reached after {reached}")
        if msg.seq not in reached:
            reached.append(msg.seq)
    assert reached == [1, 2, 3]
    gcs.wait_landed(60.0)
    gcs.wait_disarmed(30.0)
    final = gcs.position()
    n, e, _ = geo.to_local(final.lat * 1e-7, final.lon * 1e-7, 0.0, lat0, lon0, 0.0)
    assert abs(n - 3.0) < 0.7 and abs(e) < 0.7


def test_tcp_clients_come_and_go_and_garbage_changes_nothing(ardu):
    s, gcs = ardu
    import os
    import random
    import socket

    rng = random.Random(3)
    valid = gcs.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    packet = valid.pack(gcs.mav)
    for _ in range(5):  # garbage, truncated and corrupted packets, then a hang-up mid-packet
        with socket.create_connection(("127.0.0.1", s.tcp_port), timeout=5.0) as raw:
            for i in range(200):
                if i % 3 == 0:
                    raw.sendall(os.urandom(rng.randrange(1, 300)))
                elif i % 3 == 1:
                    broken = bytearray(packet)
                    broken[rng.randrange(10, len(broken))] ^= 0xFF  # a bad checksum must not arm
                    raw.sendall(bytes(broken))
                else:
                    raw.sendall(packet[: rng.randrange(1, len(packet) - 1)])
    armed = M.MAV_MODE_FLAG_SAFETY_ARMED
    for _ in range(3):
        hb = gcs.wait(lambda m: m.get_srcComponent() == 1, ("HEARTBEAT",), 10.0, "heartbeat")
        assert not hb.base_mode & armed
    assert gcs.command(31999).result == M.MAV_RESULT_UNSUPPORTED  # the first client still served
    other = Gcs(url=f"tcp:127.0.0.1:{s.tcp_port}", personality="ardupilot")  # and a new one too
    try:
        other.wait(lambda m: m.get_srcComponent() == 1, ("HEARTBEAT",), 10.0, "heartbeat on a new client")
        assert other.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
    finally:
        other.close()
