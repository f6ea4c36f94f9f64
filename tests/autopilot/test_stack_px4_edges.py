"""PX4's edge cases, MAVLink FTP and what QGroundControl's source expects, against the real stack
(`tethersim sim` + `tethersim autopilot` on free ports, lockstep), from pymavlink ground stations.

The FTP test times how long each answer takes and prints it, but asserts the answer itself (the
right ACK or NAK), never a duration: the machine is shared and loaded.
"""

import math
import struct
import time

import pytest
from stack_procs import Gcs, Stack, mavutil

from autopilot_bridge import geo

pytestmark = pytest.mark.integration
M = mavutil.mavlink
HEADER = struct.Struct("<HBBBBBBI")  # the MAVLink FTP payload header (mavlink.io/en/services/ftp.html)
OPEN_RO, READ, LIST, TERMINATE, BURST, WRITE, CREATE = 4, 5, 3, 1, 15, 7, 6
ACK, NAK = 128, 129
ERR_INVALID_SESSION, ERR_EOF, ERR_UNKNOWN_COMMAND, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 4, 6, 7, 9, 10


@pytest.fixture
def stack(tmp_path):
    s = Stack(tmp_path)
    gcs = Gcs(s.gcs_remote)
    yield s, gcs
    gcs.close()
    s.stop()


class FtpClient:
    """A minimal MAVLink FTP client on top of a pymavlink connection: one request, its replies."""

    def __init__(self, gcs: Gcs) -> None:
        self.gcs = gcs
        self.seq = 10
        self.timings: list[float] = []

    def request(self, opcode, data=b"", session=0, offset=0, size=None, seq=None, replies=1):
        self.seq = self.seq + 1 if seq is None else seq
        size = len(data) if size is None else size
        payload = (HEADER.pack(self.seq, session, opcode, size, 0, 0, 0, offset) + data).ljust(251, b"\x00")
        start = time.monotonic()
        self.gcs.mav.file_transfer_protocol_send(0, 1, 1, list(payload))
        out = []
        while len(out) < replies:
            msg = self.gcs.wait(lambda m: True, ("FILE_TRANSFER_PROTOCOL",), 10.0, f"FTP reply to {opcode}")
            raw = bytes(msg.payload)
            seq, sess, op, size_, req_op, burst, _, off = HEADER.unpack_from(raw)
            out.append((seq, sess, op, size_, req_op, burst, off, raw[12 : 12 + size_]))
            if op == NAK or burst:
                break
        self.timings.append(time.monotonic() - start)
        return out if replies > 1 else out[0]


def test_ftp_answers_at_once_with_px4s_acks_and_naks(stack):
    _, gcs = stack
    gcs.connect()
    ftp = FtpClient(gcs)
    # What MAVProxy asks first (mavproxy_param.py: ftp_start): PX4 has no such file, NAK at once.
    seq, _, op, _, req, _, _, data = ftp.request(OPEN_RO, b"@PARAM/param.pck?withdefaults=1", seq=40)
    assert (seq, op, req, data) == (41, NAK, OPEN_RO, bytes([ERR_FILE_NOT_FOUND]))
    # The same request again (our reply "lost"): the same reply is sent again.
    assert ftp.request(OPEN_RO, b"@PARAM/param.pck?withdefaults=1", seq=40)[:3] == (41, 0, NAK)

    root = ftp.request(LIST, b"")
    assert root[2] == ACK and root[7].split(b"\x00")[0] == b"Dtethersim"
    listing = ftp.request(LIST, b"tethersim")
    name, size_text = listing[7].split(b"\x00")[0][1:].split(b"\t")
    assert listing[7][:1] == b"F" and name == b"params.txt"
    assert ftp.request(LIST, b"tethersim", offset=1)[2:][0] == NAK  # past the last entry: EOF

    opened = ftp.request(OPEN_RO, b"tethersim/params.txt")
    assert opened[2] == ACK and struct.unpack("<I", opened[7])[0] == int(size_text)
    first = ftp.request(READ, offset=0, size=239)
    assert first[2] == ACK and first[7].startswith(b"VEH_MASS\t2.132\n")
    content = b""
    offset = 0
    while True:
        chunks = ftp.request(BURST, offset=offset, size=239, replies=100)
        for chunk in chunks:
            if chunk[2] == ACK:
                assert chunk[6] == len(content)  # consecutive offsets
                content += chunk[7]
        if chunks[-1][2] == NAK:
            assert chunks[-1][7] == bytes([ERR_EOF])
            break
        offset = len(content)
    assert len(content) == int(size_text)
    assert b"TET_ANCHOR_N\t0\n" in content and b"SYS_AUTOSTART\t4001\n" in content
    assert ftp.request(TERMINATE)[2] == ACK
    assert ftp.request(READ, offset=0, size=239)[2:][0] == NAK  # the session is closed

    assert ftp.request(99)[7] == bytes([ERR_UNKNOWN_COMMAND])
    assert ftp.request(CREATE, b"tethersim/new.txt")[7] == bytes([ERR_FILE_PROTECTED])
    assert ftp.request(WRITE, b"abc")[7] == bytes([ERR_FILE_PROTECTED])
    print("FTP answer times (s):", " ".join(f"{t:.3f}" for t in ftp.timings))


def decode_protocol_version(msg):
    """PROTOCOL_VERSION (300) decoded by hand: pymavlink 2.4.50 has no definition of it. The CRC is
    checked with the CRC extra that pymavlink's generator derives from the XML definition."""
    from pymavlink.generator import mavcrc, mavparse

    raw = bytes(msg.get_msgbuf())
    assert raw[0] == 0xFD
    length = raw[1]
    msgid = raw[7] | raw[8] << 8 | raw[9] << 16
    assert msgid == 300
    xml = (
        '<?xml version="1.0"?><mavlink><version>3</version><messages>'
        '<message id="300" name="PROTOCOL_VERSION"><description>x</description>'
        '<field type="uint16_t" name="version">x</field><field type="uint16_t" name="min_version">x</field>'
        '<field type="uint16_t" name="max_version">x</field>'
        '<field type="uint8_t[8]" name="spec_version_hash">x</field>'
        '<field type="uint8_t[8]" name="library_version_hash">x</field></message></messages></mavlink>'
    )
    import tempfile

    with tempfile.NamedTemporaryFile("w", suffix=".xml") as f:
        f.write(xml)
        f.flush()
        crc_extra = mavparse.MAVXML(f.name, "2.0").message[0].crc_extra
    crc = mavcrc.x25crc(raw[1 : 10 + length])
    crc.accumulate(bytes([crc_extra]))
    assert struct.unpack("<H", raw[10 + length : 12 + length])[0] == crc.crc
    payload = raw[10 : 10 + length].ljust(22, b"\x00")  # MAVLink 2 trims trailing zeros
    return struct.unpack("<HHH", payload[:6])


def test_qgroundcontrol_finds_a_px4_it_accepts(stack):
    _, gcs = stack
    gcs.connect()
    lat0, lon0, alt0 = (lambda m: (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3))(
        gcs.wait(lambda m: True, ("HOME_POSITION",), 30.0, "home")
    )
    # PROTOCOL_VERSION on REQUEST_MESSAGE, as PX4 answers it (else QGC drops to MAVLink 1).
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 300).result == M.MAV_RESULT_ACCEPTED
    reply = gcs.wait(lambda m: True, ("UNKNOWN_300",), 5.0, "PROTOCOL_VERSION")
    assert decode_protocol_version(reply) == (200, 100, 200)
    # A PX4 flight software version (QGC warns below 1.4.1), ours in the custom version.
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
    version = gcs.wait(lambda m: True, ("AUTOPILOT_VERSION",), 5.0, "AUTOPILOT_VERSION")
    major, minor, patch = (
        version.flight_sw_version >> 24,
        (version.flight_sw_version >> 16) & 255,
        (version.flight_sw_version >> 8) & 255,
    )
    assert (major, minor, patch) >= (1, 4, 1) and version.flight_sw_version & 255 == 255
    assert bytes(version.flight_custom_version).rstrip(b"\x00").startswith(b"ts")
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP
    # The parameters QGC's setup pages check: present and non-zero.
    for name in ("SYS_AUTOSTART", "CAL_GYRO0_ID", "CAL_ACC0_ID", "CAL_MAG0_ID"):
        gcs.mav.param_request_read_send(1, 1, name.encode(), -1)
        value = gcs.wait(lambda m, n=name: m.param_id == n, ("PARAM_VALUE",), 10.0, name)
        assert value.param_type == M.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", value.param_value))[0] != 0

    # Prearm refusals worded as PX4's: arming in LAND is refused ("Preflight Fail: ...").
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 6).result == M.MAV_RESULT_ACCEPTED  # LAND, on the ground
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_DENIED
    gcs.wait(lambda m: m.text.startswith("Preflight Fail: "), ("STATUSTEXT",), 5.0, "Preflight Fail")
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == M.MAV_RESULT_ACCEPTED  # back to hold

    # QGC sends the takeoff before the arm command; then Pause and a heading change.
    gcs.take_off(alt0 + 3.0)
    assert (
        gcs.command_int(
            M.MAV_CMD_DO_REPOSITION,
            M.MAV_FRAME_GLOBAL_INT,
            -1,
            1,
            0,
            math.nan,
            2**31 - 1,
            2**31 - 1,
            math.nan,
        ).result
        == M.MAV_RESULT_ACCEPTED
    )  # Pause: every field NaN (lat/lon INT32_MAX), hold here
    # QGC's own form (PX4FirmwarePlugin::pauseVehicle): COMMAND_LONG, p1 -1, p2 CHANGE_MODE, p3 0, NaN.
    pause = gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, math.nan, math.nan, math.nan)
    assert pause.result == M.MAV_RESULT_ACCEPTED
    here = gcs.position()
    assert (
        gcs.command_int(
            M.MAV_CMD_DO_REPOSITION,
            M.MAV_FRAME_GLOBAL_INT,
            -1,
            1,
            0,
            math.radians(90.0),
            2**31 - 1,
            2**31 - 1,
            math.nan,
        ).result
        == M.MAV_RESULT_ACCEPTED
    )  # only the yaw: turn in place
    gcs.wait(lambda m: abs(m.hdg * 0.01 - 90.0) < 6.0, ("GLOBAL_POSITION_INT",), 30.0, "heading 90 deg")
    now = gcs.position()
    n, e, _ = geo.to_local(now.lat * 1e-7, now.lon * 1e-7, 0.0, here.lat * 1e-7, here.lon * 1e-7, 0.0)
    assert math.hypot(n, e) < 0.6
    gcs.wait(gcs.mode_is(4, 3), ("HEARTBEAT",), 5.0, "still AUTO.LOITER")

    # The tuning pages' streams, on request.
    for message_id in (M.MAVLINK_MSG_ID_ATTITUDE_TARGET, M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT):
        assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 100_000).result == 0
    target = gcs.wait(lambda m: True, ("ATTITUDE_TARGET",), 10.0, "ATTITUDE_TARGET")
    assert 0.2 < target.thrust < 0.9 and abs(sum(q * q for q in target.q) - 1.0) < 1e-3
    nav = gcs.wait(lambda m: True, ("NAV_CONTROLLER_OUTPUT",), 10.0, "NAV_CONTROLLER_OUTPUT")
    assert abs(nav.nav_bearing - 90) <= 1 and nav.wp_dist < 2

    # A mission item beyond the tether: refused, and a STATUSTEXT says why.
    far_lat, far_lon, _ = geo.to_geodetic(30.0, 0.0, 0.0, lat0, lon0, alt0)
    gcs.mav.mission_count_send(1, 1, 1, M.MAV_MISSION_TYPE_MISSION)
    gcs.wait(lambda m: m.seq == 0, ("MISSION_REQUEST_INT", "MISSION_REQUEST"), 10.0, "item request")
    gcs.mav.mission_item_int_send(
        1,
        1,
        0,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        M.MAV_CMD_NAV_WAYPOINT,
        0,
        1,
        0,
        0,
        0,
        math.nan,
        round(far_lat * 1e7),
        round(far_lon * 1e7),
        3.0,
        M.MAV_MISSION_TYPE_MISSION,
    )
    ack = gcs.wait(lambda m: True, ("MISSION_ACK",), 10.0, "MISSION_ACK")
    assert ack.type != M.MAV_MISSION_ACCEPTED
    gcs.wait(lambda m: "tether anchor" in "".join(gcs.texts), ("STATUSTEXT",), 5.0, "the reason")
    assert "Mission rejected: item 0: " in "".join(gcs.texts)

    # Unknown commands and modes: refused with a COMMAND_ACK, the hover goes on.
    assert gcs.command(31999).result == M.MAV_RESULT_UNSUPPORTED
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 9, 0).result == M.MAV_RESULT_DENIED
    gcs.wait(gcs.mode_is(4, 3), ("HEARTBEAT",), 5.0, "still AUTO.LOITER")


def test_takeoff_5_as_mavproxy_sends_it_lifts_off_to_the_minimum(stack):
    """MAVProxy's `takeoff 5` is NAV_TAKEOFF p7 = 5, read by PX4 as AMSL: far below home."""
    _, gcs = stack
    gcs.connect()
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    ack = gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED, gcs.texts
    gcs.wait(gcs.mode_is(4, 3), ("HEARTBEAT",), 60.0, "AUTO.LOITER after takeoff")
    alt = gcs.position().relative_alt * 1e-3
    assert abs(alt - 2.5) < 0.35  # MIS_TAKEOFF_ALT
    assert any(t.startswith("Using minimum takeoff altitude: 2.50 m") for t in gcs.texts), gcs.texts
    print("texts:", gcs.texts)
