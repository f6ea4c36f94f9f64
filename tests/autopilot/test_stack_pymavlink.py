"""The whole stack from a pymavlink ground station: real `tethersim sim` and `tethersim autopilot`
processes, lockstep as fast as possible, MAVLink 2 over UDP on free ports.

Tolerances (on the autopilot's own estimate, which is what a ground station sees): hover altitude
within 0.35 m of the target, reposition within 0.6 m of 5 m north, the hover drifting less than
0.5 m through a flood of garbage.
"""

import math
import os
import random

import pytest
from stack_procs import Gcs, Stack, mavutil

from autopilot_bridge import geo

pytestmark = pytest.mark.integration
M = mavutil.mavlink
EXPECTED_STREAMS = {
    "HEARTBEAT",
    "SYS_STATUS",
    "EXTENDED_SYS_STATE",
    "ATTITUDE",
    "ATTITUDE_QUATERNION",
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
    "GPS_RAW_INT",
    "VFR_HUD",
    "BATTERY_STATUS",
    "HOME_POSITION",
    "SYSTEM_TIME",
    "NAMED_VALUE_FLOAT",
}


# ArduPilot's names for the parameters these tests set (the same values: docs/autopilot.md).
NAMES = {
    "px4": {"MPC_XY_P": "MPC_XY_P", "MIS_TAKEOFF_ALT": "MIS_TAKEOFF_ALT", "COM_DL_LOSS_T": "COM_DL_LOSS_T",
            "NAV_DLL_ACT": "NAV_DLL_ACT"},
    "ardupilot": {"MPC_XY_P": "PSC_POSXY_P", "MIS_TAKEOFF_ALT": "PILOT_TKOFF_ALT",
                  "COM_DL_LOSS_T": "FS_GCS_TIMEOUT", "NAV_DLL_ACT": "FS_GCS_ENABLE"},
}
REFUSED = (M.MAV_RESULT_DENIED, M.MAV_RESULT_FAILED)  # PX4 denies; ArduPilot mostly fails


def _stack_and_gcs(tmp_path, personality: str, autopilot_args: tuple[str, ...] = ()):
    s = Stack(tmp_path, personality=personality, autopilot_args=autopilot_args)
    gcs = Gcs.of(s)
    yield s, gcs
    gcs.close()
    s.stop()


@pytest.fixture(params=["px4", "ardupilot"])
def stack(tmp_path, request):
    yield from _stack_and_gcs(tmp_path, request.param)


@pytest.fixture(params=["px4", "ardupilot"])
def patient_stack(tmp_path, request):
    """A stack whose autopilot waits 60 s (its longest) before it disarms an armed vehicle that has not
    taken off (COM_DISARM_PRFLT, 10 s by default): a test that sends refused commands between arming and
    taking off spends round trips of wall time there, and at the tests' paced 8x a loaded machine's
    1.25 s of wall is the whole default (a clean-clone run disarmed before its valid take-off)."""
    yield from _stack_and_gcs(tmp_path, request.param, ("--param", "COM_DISARM_PRFLT=60"))


def home_of(gcs):
    msg = gcs.wait(lambda m: True, ("HOME_POSITION",), 30.0, "HOME_POSITION")
    return msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3


def hold_stats(gcs, seconds_of_sim: float):
    """(min, max) relative altitude and the horizontal positions over a span of simulated time."""
    first = gcs.position()
    alts, points = [], []
    while True:
        msg = gcs.position()
        alts.append(msg.relative_alt * 1e-3)
        points.append((msg.lat * 1e-7, msg.lon * 1e-7))
        if (msg.time_boot_ms - first.time_boot_ms) * 1e-3 >= seconds_of_sim:
            return alts, points


def test_params_takeoff_hold_reposition_land_autodisarm(stack):
    s, gcs = stack
    names = NAMES[s.personality]
    gcs.connect()
    # The whole parameter table: constant count, every index once.
    gcs.mav.param_request_list_send(1, 1)
    seen = {}
    first = gcs.wait(lambda m: True, ("PARAM_VALUE",), 10.0, "first PARAM_VALUE")
    seen[first.param_index] = first
    while len(seen) < first.param_count:
        msg = gcs.wait(lambda m: True, ("PARAM_VALUE",), 10.0, f"PARAM_VALUE ({len(seen)} so far)")
        assert msg.param_count == first.param_count
        seen[msg.param_index] = msg
    assert sorted(seen) == list(range(first.param_count))
    wanted = {names[n] for n in ("MPC_XY_P", "MIS_TAKEOFF_ALT", "COM_DL_LOSS_T")}
    assert wanted | {"MC_ROLLRATE_P", "TET_TENSION_MAX"} <= {m.param_id for m in seen.values()}
    scale = 100.0 if gcs.ardupilot else 1.0  # PILOT_TKOFF_ALT is in cm
    echo = gcs.set_param(names["MIS_TAKEOFF_ALT"], 4.0 * scale)
    assert echo.param_value == pytest.approx(4.0 * scale)

    # Every stream a ground station needs, and AUTOPILOT_VERSION on request.
    names = set()
    # ArduPilot streams ATTITUDE_QUATERNION only when asked for it by SET_MESSAGE_INTERVAL
    expected = EXPECTED_STREAMS - ({"ATTITUDE_QUATERNION"} if gcs.ardupilot else set())
    for _ in range(400):
        msg = gcs.recv(timeout=2.0)
        if msg is not None:
            names.add(msg.get_type())
        if expected <= names:
            break
    assert expected <= names
    assert (
        gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result
        == M.MAV_RESULT_ACCEPTED
    )
    version = gcs.wait(lambda m: True, ("AUTOPILOT_VERSION",), 5.0, "AUTOPILOT_VERSION")
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP  # a read-only subset, as PX4 has FTP
    battery = gcs.wait(lambda m: True, ("BATTERY_STATUS",), 10.0, "BATTERY_STATUS")
    assert battery.voltages[0] == 24000 and battery.battery_remaining == 100

    lat0, lon0, alt0 = home_of(gcs)
    gcs.take_off(alt0 + 4.0 if gcs.ardupilot else math.nan)  # ArduPilot's take-off always names it
    alts, _ = hold_stats(gcs, 3.0)
    assert min(alts) > 4.0 - 0.35 and max(alts) < 4.0 + 0.35
    tension = gcs.wait(
        lambda m: m.name == "TET_TENS" and math.isfinite(m.value),
        ("NAMED_VALUE_FLOAT",),
        10.0,
        "tether tension",
    )
    assert 0.3 < tension.value < 5.0

    # Reposition 5 m north, COMMAND_INT in the global frame (AMSL altitude), as MAVSDK's goto does.
    lat, lon, _ = geo.to_geodetic(5.0, 0.0, 0.0, lat0, lon0, alt0)
    ack = gcs.command_int(
        M.MAV_CMD_DO_REPOSITION,
        M.MAV_FRAME_GLOBAL_INT,
        -1,
        1,
        0,
        math.nan,
        round(lat * 1e7),
        round(lon * 1e7),
        alt0 + 4.0,
    )
    assert ack.result == M.MAV_RESULT_ACCEPTED

    def arrived(m):
        n, e, _ = geo.to_local(m.lat * 1e-7, m.lon * 1e-7, 0.0, lat0, lon0, 0.0)
        return math.hypot(n - 5.0, e) < 0.6 and abs(m.relative_alt * 1e-3 - 4.0) < 0.35

    gcs.wait(arrived, ("GLOBAL_POSITION_INT",), 60.0, "arrival 5 m north")
    _, points = hold_stats(gcs, 3.0)
    for plat, plon in points:
        n, e, _ = geo.to_local(plat, plon, 0.0, lat0, lon0, 0.0)
        assert math.hypot(n - 5.0, e) < 0.6

    assert gcs.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
    gcs.wait_landed(60.0)
    gcs.wait_disarmed(30.0)
    assert any("Disarmed" in t for t in gcs.texts)


def test_bad_input_is_refused_and_the_hover_holds(patient_stack):
    s, gcs = patient_stack
    gcs.connect()
    lat0, lon0, alt0 = home_of(gcs)
    names = NAMES[s.personality]

    def takeoff(amsl):  # PX4: p7 above mean sea level; ArduPilot: p7 above home
        p7 = amsl - alt0 if gcs.ardupilot else amsl
        return gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, p7).result

    if gcs.ardupilot:
        assert gcs.set_mode("hold").result == M.MAV_RESULT_ACCEPTED  # GUIDED
    arm = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert arm.result == M.MAV_RESULT_ACCEPTED
    for altitude in (alt0 + 20.0, math.inf):  # beyond the 10 m tether, not a number
        assert takeoff(altitude) in REFUSED
    assert takeoff(alt0 + 3.0) == M.MAV_RESULT_ACCEPTED
    gcs.wait(lambda m: abs(m.relative_alt * 1e-3 - 3.0) < 0.3, ("GLOBAL_POSITION_INT",), 60.0, "3 m up")
    gcs.wait(gcs.in_mode("hold"), ("HEARTBEAT",), 60.0, "hover")
    before = gcs.position()

    denied = M.MAV_RESULT_DENIED
    assert takeoff(math.inf) in REFUSED
    assert (
        gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, math.nan, math.nan, math.nan).result
        == M.MAV_RESULT_ACCEPTED
    )  # every field NaN: hold here, as PX4's navigator does
    assert (
        gcs.command_int(
            M.MAV_CMD_DO_REPOSITION,
            M.MAV_FRAME_GLOBAL_INT,
            -1,
            1,
            0,
            math.nan,
            950_000_000,
            round(lon0 * 1e7),
            alt0 + 3.0,
        ).result
        == denied
    )
    far_lat, far_lon, _ = geo.to_geodetic(100.0, 0.0, 0.0, lat0, lon0, alt0)
    assert (
        gcs.command_int(
            M.MAV_CMD_DO_REPOSITION,
            M.MAV_FRAME_GLOBAL_INT,
            -1,
            1,
            0,
            math.nan,
            round(far_lat * 1e7),
            round(far_lon * 1e7),
            alt0 + 3.0,
        ).result
        == denied
    )
    assert (
        gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat0, lon0, math.nan).result
        == M.MAV_RESULT_ACCEPTED
    )  # here, at the current altitude: valid
    assert gcs.command(31999).result == M.MAV_RESULT_UNSUPPORTED
    # PX4 main mode 1 (MANUAL) / ArduCopter mode 1 (ACRO): not without sticks
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 1, 0).result in REFUSED
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 77, 0).result in REFUSED  # no such mode
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result in REFUSED  # disarm in the air
    old = gcs.set_param(names["MPC_XY_P"], 50.0)
    assert old.param_value == pytest.approx(0.95)
    old = gcs.set_param(names["NAV_DLL_ACT"], 9, int32=True)
    assert old.param_type == M.MAV_PARAM_TYPE_INT32
    import struct

    value = old.param_value if gcs.ardupilot else struct.unpack("<i", struct.pack("<f", old.param_value))[0]
    assert value == 0

    # A flood of garbage on both ports the autopilot listens on, with broken MAVLink among it.
    rng = random.Random(7)
    sock = __import__("socket").socket(2, 2)
    valid = gcs.mav.command_long_encode(1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs.mav)
    for i in range(3000):
        if i % 3 == 0:
            data = bytes([0xFD]) + valid[1 : rng.randrange(2, len(valid) - 1)]  # truncated
        elif i % 3 == 1:
            data = bytearray(valid)
            data[rng.randrange(10, len(data))] ^= 0xFF  # bad checksum: must not land the vehicle
            data = bytes(data)
        else:
            data = os.urandom(rng.randrange(1, 280))
        sock.sendto(data, ("127.0.0.1", s.gcs_port if i % 2 else s.api_port))
    sock.close()
    alts, points = hold_stats(gcs, 3.0)
    assert min(alts) > 3.0 - 0.35 and max(alts) < 3.0 + 0.35
    n0, e0, _ = geo.to_local(before.lat * 1e-7, before.lon * 1e-7, 0.0, lat0, lon0, 0.0)
    for plat, plon in points:
        n, e, _ = geo.to_local(plat, plon, 0.0, lat0, lon0, 0.0)
        assert math.hypot(n - n0, e - e0) < 0.5
    gcs.wait(gcs.in_mode("hold"), ("HEARTBEAT",), 5.0, "still holding")
    assert (
        gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION).result == M.MAV_RESULT_ACCEPTED
    )


def test_message_interval_changes_a_stream(stack):
    _, gcs = stack
    gcs.connect()
    ack = gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, 500_000)  # 2 Hz
    assert ack.result == M.MAV_RESULT_ACCEPTED
    first = gcs.wait(lambda m: True, ("VFR_HUD",), 5.0, "VFR_HUD")
    start = gcs.wait(lambda m: True, ("SYSTEM_TIME",), 5.0, "SYSTEM_TIME").time_boot_ms
    count = 0
    while True:
        msg = gcs.recv(("VFR_HUD", "SYSTEM_TIME"), timeout=5.0)
        assert msg is not None and first is not None
        if msg.get_type() == "VFR_HUD":
            count += 1
        elif msg.time_boot_ms - start >= 5000:
            break
    assert 8 <= count <= 12  # 2 Hz over 5 s of simulated time (default would be 20)
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 42424, 1000).result == M.MAV_RESULT_DENIED


def test_gcs_heartbeat_loss_returns_home_and_lands(stack):
    s, gcs = stack
    gcs.connect()
    lat0, lon0, alt0 = home_of(gcs)
    names = NAMES[s.personality]
    rtl = 1 if gcs.ardupilot else 2  # FS_GCS_ENABLE 1 / NAV_DLL_ACT 2
    assert gcs.set_param(names["NAV_DLL_ACT"], rtl, int32=True).param_value != 0.0
    assert gcs.set_param(names["COM_DL_LOSS_T"], 3.0).param_value == pytest.approx(3.0)
    gcs.take_off(alt0 + 3.0)
    lat, lon, _ = geo.to_geodetic(3.0, 0.0, 0.0, lat0, lon0, alt0)
    ack = gcs.command_int(
        M.MAV_CMD_DO_REPOSITION,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        -1,
        1,
        0,
        math.nan,
        round(lat * 1e7),
        round(lon * 1e7),
        3.0,
    )
    assert ack.result == M.MAV_RESULT_ACCEPTED
    gcs.wait(lambda m: abs(m.lat * 1e-7 - lat) < 5e-6, ("GLOBAL_POSITION_INT",), 30.0, "3 m north")
    gcs.heartbeats = False  # the ground station goes silent
    gcs.wait(gcs.in_mode("rtl"), ("HEARTBEAT",), 30.0, "RTL")
    assert any("GCS link lost" in t for t in gcs.texts)
    gcs.wait_landed(60.0)
    final = gcs.position()
    n, e, _ = geo.to_local(final.lat * 1e-7, final.lon * 1e-7, 0.0, lat0, lon0, 0.0)
    assert math.hypot(n, e) < 0.7  # back at home
