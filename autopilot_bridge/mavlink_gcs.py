"""The ground-station side of MAVLink: telemetry streams, commands, params, missions.

The machinery both personalities share; what is PX4's or ArduCopter's own it asks of the face
(`face.py`, `face_px4.py`, `face_ardupilot.py`), and where the face says nothing it answers as PX4.

Two links, as PX4 SITL has: the GCS link (PX4's "normal" stream set, to UDP 14550) and the API
link (PX4's "onboard" set, to 14540, where MAVSDK listens). Streams are scheduled on simulator
time, as PX4 does in lockstep, and can be changed per link with SET_MESSAGE_INTERVAL; when the
simulator is not running a wall-clock keep-alive still sends HEARTBEAT and SYS_STATUS once a second
so a ground station sees the vehicle (unhealthy) instead of losing it. This module translates
between MAVLink and the flight stack; the sockets live in udp_link.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge import geo, mavlink_ftp, mavlink_signing, px4_identity, winch_status
from autopilot_bridge.commander import (
    ACCEPTED,
    DENIED,
    UNSUPPORTED,
    CommandResult,
)
from autopilot_bridge.face import Face, make_face
from autopilot_bridge.flight_stack import FlightStack
from autopilot_bridge.log_transfer import MESSAGES as LOG_MESSAGES
from autopilot_bridge.log_transfer import LogTransfer
from autopilot_bridge.mission import (
    MissionItem,
    SendAck,
    SendCount,
    SendItem,
    SendRequest,
)
from autopilot_bridge.navigator import OffboardSetpoint
from autopilot_bridge.params import INT32
from autopilot_bridge.rotation import to_euler, to_quaternion
from autopilot_bridge.topics import NavState
from autopilot_bridge.udp_link import UdpLink
from mavlink_wire import record_class

log = logging.getLogger(__name__)

SYSTEM_ID = 1
COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
FORCE_MAGIC = 21196
INT32_MAX = 2**31 - 1
KEEPALIVE_S = 1.0  # wall seconds without simulator time before the keep-alive heartbeat starts
PARAMS_PER_POLL = 25
VERSION = px4_identity.TETHERSIM_VERSION

# PX4's default stream rates (Hz): "normal" for the GCS link, "onboard" for the API link.
NORMAL_RATES = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "ATTITUDE": 15.0,
    "ATTITUDE_QUATERNION": 10.0,
    "LOCAL_POSITION_NED": 1.0,
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_RAW_INT": 5.0,
    "VFR_HUD": 4.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "SYSTEM_TIME": 1.0,
    "NAMED_VALUE_FLOAT": 1.0,
    "POSITION_TARGET_LOCAL_NED": 1.5,
    "MISSION_CURRENT": 1.0,
    "ATTITUDE_TARGET": 0.0,  # off until SET_MESSAGE_INTERVAL asks (QGC's tuning pages)
    "NAV_CONTROLLER_OUTPUT": 0.0,
}
ONBOARD_RATES = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 50.0,
    "GPS_RAW_INT": 10.0,
    "VFR_HUD": 10.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "SYSTEM_TIME": 1.0,
    "NAMED_VALUE_FLOAT": 10.0,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "MISSION_CURRENT": 1.0,
    "ATTITUDE_TARGET": 0.0,
    "NAV_CONTROLLER_OUTPUT": 0.0,
}
# Messages a client may ask for once with REQUEST_MESSAGE (beyond the streams).
ON_REQUEST_ONLY = ("AUTOPILOT_VERSION",)
# Commands other components carry out: sent to every component (0) they are theirs to answer, as PX4's
# Commander ignores "commands that are handled by other parts of the system" (Commander::handle_command).
OTHER_COMPONENTS_COMMANDS = (mavlink.MAV_CMD_DO_WINCH,)
# The tether telemetry, NAMED_VALUE_FLOAT names (at most 10 characters).
TETHER_VALUES = ("TET_TENS", "TET_ANG", "TET_AZ")


SENSORS_PRESENT = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
IMU_BITS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
)
CONTROL_BITS = (
    mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
POSITION_BITS = (
    mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
)

ATTITUDE = record_class(mavlink.MAVLink_attitude_message)
ATTITUDE_QUATERNION = record_class(mavlink.MAVLink_attitude_quaternion_message)
LOCAL_POSITION_NED = record_class(mavlink.MAVLink_local_position_ned_message)
GLOBAL_POSITION_INT = record_class(mavlink.MAVLink_global_position_int_message)
MSG_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (*NORMAL_RATES, *ON_REQUEST_ONLY)}
MSG_IDS["PROTOCOL_VERSION"] = px4_identity.PROTOCOL_VERSION_ID  # on request only; not in pymavlink
MSG_NAMES = {v: k for k, v in MSG_IDS.items()}

# SET_POSITION_TARGET type_mask bits: a set bit means "ignore this field".
IGNORE_X, IGNORE_Y, IGNORE_Z, IGNORE_VX, IGNORE_VY, IGNORE_VZ = 1, 2, 4, 8, 16, 32
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048


def _text(value: object) -> str:
    if isinstance(value, bytes):
        return value.decode("ascii", "replace").rstrip("\x00")
    return str(value).rstrip("\x00")


@dataclass
class Stream:
    interval_us: int  # <= 0: off
    default_us: int
    next_us: int = -1


@dataclass
class LinkState:
    """Per-link state: its socket, its stream table, the parameter list still to send."""

    link: UdpLink
    streams: dict[str, Stream]
    kind: str = "gcs"  # "gcs", "api" or "tcp": which default stream set (and, for ArduPilot, SRn_)
    param_queue: deque = field(default_factory=deque)  # (index, address)
    ftp: mavlink_ftp.FtpServer = field(default_factory=mavlink_ftp.FtpServer)
    next_due_us: int = -1  # the earliest stream deadline: most sensor ticks stop at this comparison


def next_send_us(next_us: int, interval_us: int, now_us: int) -> int | None:
    """When a stream due at `next_us` sends next if it sends at `now_us`; None if it is not due yet.

    As PX4's `MavlinkStream::update` (src/modules/mavlink/mavlink_stream.cpp): a send less than half an
    interval late keeps the cadence (next = due + interval), so a 100 Hz stream on 250 Hz sensor
    frames averages 100 Hz, not the 83 Hz of next = now + interval (12 ms between sends); a longer gap
    restarts it from now rather than catching up in a burst. A first send, or a clock that went back
    (a restarted simulator), starts it from now.
    """
    if next_us < 0 or now_us < next_us - 10 * interval_us:
        return now_us + interval_us
    if now_us < next_us:
        return None
    late = now_us - next_us
    return next_us + interval_us if 2 * late < interval_us else now_us + interval_us


def _streams(rates: dict[str, float]) -> dict[str, Stream]:
    out = {}
    for name, hz in rates.items():
        us = round(1e6 / hz) if hz > 0 else 0
        out[name] = Stream(us, us)
    return out


class MavlinkGcs:
    def __init__(
        self,
        stack: FlightStack,
        gcs_link: UdpLink,
        api_link: UdpLink,
        wall_clock: Callable[[], float] = time.monotonic,
        signing_key: bytes | None = None,
        face: Face | None = None,
    ) -> None:
        self.stack = stack
        self.face = face if face is not None else make_face("px4")
        self.face.attach(self)
        self.msg_names = {**MSG_NAMES, **self.face.extra_message_ids}
        self.links = [
            LinkState(gcs_link, _streams(self.face.stream_rates("gcs") or NORMAL_RATES), "gcs"),
            LinkState(api_link, _streams(self.face.stream_rates("api") or ONBOARD_RATES), "api"),
        ]
        self.clock = wall_clock
        self.last_gcs_heartbeat = -math.inf
        self.last_sim_wall = -math.inf
        self.last_keepalive = -math.inf
        self.offboard = stack.navigator.offboard
        self.load_permille = 0
        self._bad_setpoint_text_wall = -math.inf
        self._after_ack: list[tuple[LinkState, str, tuple[str, int] | None]] = []
        self.log_transfer: LogTransfer | None = None  # the MAVLink log protocol (log_transfer.py)
        self.text_listeners: list[Callable[[int, str], None]] = []  # e.g. the flight log
        self.signing: mavlink_signing.SignatureCheck | None = None
        self._text_id = 0
        self._ignored_logged: dict[tuple[str, int], float] = {}
        self.winch_peer: tuple[LinkState, tuple[str, int]] | None = None  # where WINCH_STATUS came from
        self._use_key(signing_key)
        for ls in self.links:
            ls.ftp.files = self._ftp_files()

    def _use_key(self, key: bytes | None) -> None:
        """Sign everything sent (link ids 0, 1 ...) and accept only what is signed with `key`."""
        self.signing = mavlink_signing.SignatureCheck(key) if key is not None else None
        for link_id, ls in enumerate(self.links):
            mavlink_signing.sign_outgoing(ls.link.mav, key, link_id)

    def _ftp_files(self) -> mavlink_ftp.Files:
        """The read-only files MAVLink FTP serves: the parameter table as text."""

        def params_text() -> bytes:
            t = self.stack.params
            return "".join(f"{s.name}\t{t[s.name]:g}\n" for s in t.specs).encode()

        return {"tethersim/params.txt": params_text}

    def add_link(self, link, kind: str) -> LinkState:
        """A link that came up while running (a TCP client): it gets the default streams of `kind`."""
        ls = LinkState(link, _streams(self.face.stream_rates(kind) or NORMAL_RATES), kind)
        ls.ftp.files = self._ftp_files()
        if self.signing is not None:  # a TCP client signs and is checked like the UDP links
            mavlink_signing.sign_outgoing(link.mav, self.signing.key, len(self.links))
        self.links.append(ls)
        return ls

    def remove_link(self, ls: LinkState) -> None:
        if ls in self.links[2:]:
            self.links.remove(ls)

    # ---- the clock ticks ----------------------------------------------------------------
    def tick(self, now_us: int) -> None:
        """Called once per sensor sample: status texts, navigator events, due streams, all of them in
        one datagram (one write on TCP) per address."""
        wall = self.clock()
        self.last_sim_wall = wall
        self._update_link_status(wall)
        links = self.links
        for ls in links:
            ls.link.hold()
        try:
            self._flush_texts_and_events()
            self._send_winch_requests()
            for ls in links:
                if 0 <= ls.next_due_us <= now_us + 10_000_000 and now_us < ls.next_due_us:
                    continue
                earliest = -1
                for name, stream in ls.streams.items():
                    if stream.interval_us <= 0:
                        continue
                    following = next_send_us(stream.next_us, stream.interval_us, now_us)
                    if following is not None:
                        stream.next_us = following
                        self._send_stream(ls, name)
                    earliest = stream.next_us if earliest < 0 else min(earliest, stream.next_us)
                ls.next_due_us = earliest
        finally:
            for ls in links:
                ls.link.release()

    def poll(self) -> None:
        """Called every loop turn: wall-clock work (keep-alive, parameter lists, mission retries)."""
        wall = self.clock()
        self._update_link_status(wall)
        if wall - self.last_sim_wall > KEEPALIVE_S and wall - self.last_keepalive >= 1.0:
            self.last_keepalive = wall
            for ls in self.links:
                self._send_stream(ls, "HEARTBEAT")
                self._send_stream(ls, "SYS_STATUS")
            self._flush_texts_and_events()
        for ls in self.links:
            for _ in range(min(PARAMS_PER_POLL, len(ls.param_queue))):
                index, address = ls.param_queue.popleft()
                ls.link.send(self._param_value(index), address)
        for reply in self.stack.mission.poll(wall):
            for ls in self.links:
                self._mission_reply(ls, reply, None, (0, 0))
        if self.log_transfer is not None:
            self.log_transfer.poll()

    def _update_link_status(self, wall: float) -> None:
        status = self.stack.link
        status.gcs_seen = math.isfinite(self.last_gcs_heartbeat)
        status.gcs_heartbeat_age = wall - self.last_gcs_heartbeat
        status.offboard_age = wall - self.offboard.received_wall

    def _flush_texts_and_events(self) -> None:
        cmd = self.stack.commander
        texts, cmd.texts = cmd.texts, []
        for severity, text in texts:
            text = self.face.text(text)
            log.info("statustext: %s", text)
            for listener in self.text_listeners:
                listener(severity, text)
            self._statustext(severity, text)
        events, cmd.events_out = cmd.events_out, []
        for event in events:
            if event[0] == "reached":
                self.broadcast(self._mav().mission_item_reached_encode(self.face.mission_seq_out(event[1])))
            elif event[0] == "current":
                for ls in self.links:
                    self._send_stream(ls, "MISSION_CURRENT")

    def _statustext(self, severity: int, text: str) -> None:
        """One STATUSTEXT, or MAVLink 2 chunks of 50 bytes sharing an id (QGC joins them) when longer."""
        raw = text.encode()
        if len(raw) <= 50:
            self.broadcast(self._mav().statustext_encode(severity, raw))
            return
        self._text_id = self._text_id % 65535 + 1
        chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # a chunk shorter than 50 bytes ends the text
        for seq, chunk in enumerate(chunks):
            self.broadcast(self._mav().statustext_encode(severity, chunk, self._text_id, seq))

    def _mav(self) -> mavlink.MAVLink:
        return self.links[0].link.mav

    def broadcast(self, msg: object) -> None:
        for ls in self.links:
            ls.link.send(msg)

    # ---- incoming -----------------------------------------------------------------------
    def receive(self, ls: LinkState) -> None:
        for msg, address in ls.link.receive():
            try:
                self.handle(ls, msg, address)
            except Exception:  # a message we mis-handle must never stop the autopilot
                log.exception("error handling %s from %s", msg.get_type(), address)

    def handle(self, ls: LinkState, msg, address: tuple[str, int]) -> None:
        kind = msg.get_type()
        system_id = self._mav().srcSystem  # MAV_SYS_ID, fixed when the links were opened
        if msg.get_srcSystem() == system_id and msg.get_srcComponent() == COMPONENT_ID:
            return  # our own echo
        if self.signing is not None and not self.signing.accept(
            msg.get_msgbuf(), msg.get_srcSystem(), msg.get_srcComponent()
        ):
            self._note_ignored(kind, address)
            return  # unsigned, signed with another key, or a replay: ignored, as the signing spec says
        if getattr(msg, "target_system", 0) not in (0, system_id):
            return
        if getattr(msg, "target_component", 0) not in (0, COMPONENT_ID):
            return  # addressed to another component of this system (a camera, a gimbal)
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind in LOG_MESSAGES:
            if self.log_transfer is not None:
                self.log_transfer.handle(ls.link, msg, address)
            return
        handler = self.face.handler(kind.lower()) or getattr(self, f"_on_{kind.lower()}", None)
        if handler is not None:
            self._update_link_status(self.clock())  # a setpoint and a mode switch may share one read
            handler(ls, msg, address, sender)

    def _note_ignored(self, kind: str, address: tuple[str, int]) -> None:
        """Log what signing made us ignore, at most every 5 s per sender (a flood must not flood the log)."""
        wall = self.clock()
        if wall - self._ignored_logged.get(address, -math.inf) >= 5.0:
            if len(self._ignored_logged) > 256:
                self._ignored_logged.clear()
            self._ignored_logged[address] = wall
            assert self.signing is not None
            log.info("signing: ignored %s from %s (%s)", kind, address, self.signing.last_reason)

    def _on_setup_signing(self, ls, msg, address, sender) -> None:
        """A new key from a link that is already signed (an all-zero key turns signing off)."""
        if self.signing is None:
            self.stack.commander.say(4, "SETUP_SIGNING ignored: signing is not enabled")
            return
        key = bytes(msg.secret_key)
        self._use_key(None if not any(key) else key)
        self.stack.commander.say(6, "Signing key replaced" if any(key) else "Signing disabled")

    def _on_file_transfer_protocol(self, ls, msg, address, sender) -> None:
        for reply in ls.ftp.handle(msg.payload):
            ls.link.send(
                self._mav().file_transfer_protocol_encode(0, sender[0], sender[1], reply.encode()), address
            )

    def _on_heartbeat(self, ls, msg, address, sender) -> None:
        """Only a ground station's heartbeat keeps the data link alive (not a status display's)."""
        if msg.type == mavlink.MAV_TYPE_GCS:
            self.last_gcs_heartbeat = self.clock()

    def _ack(self, ls, address, sender, command: int, result: CommandResult) -> None:
        """COMMAND_ACK first, then whatever the command asked for (REQUEST_MESSAGE and the like)."""
        ls.link.send(
            self._mav().command_ack_encode(command, result.result, 0, 0, sender[0], sender[1]), address
        )
        replies, self._after_ack = self._after_ack, []
        for link_state, name, to in replies:
            self._send_stream(link_state, name, to)

    def _on_command_long(self, ls, msg, address, sender) -> None:
        if msg.command in OTHER_COMPONENTS_COMMANDS and msg.target_component != COMPONENT_ID:
            return  # the component that carries it out answers (one ACK, not two)
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        result = self.command(ls, address, sender, int(msg.command), p, None)
        self._ack(ls, address, sender, msg.command, result)

    def _on_command_int(self, ls, msg, address, sender) -> None:
        if msg.command in OTHER_COMPONENTS_COMMANDS and msg.target_component != COMPONENT_ID:
            return
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
        result = self.command(ls, address, sender, int(msg.command), p, int(msg.frame))
        self._ack(ls, address, sender, msg.command, result)

    def command(
        self, ls: LinkState, address, sender, command: int, p: list[float], frame: int | None
    ) -> CommandResult:
        """Carry out one COMMAND_LONG / COMMAND_INT (frame None for COMMAND_LONG)."""
        cmd = self.stack.commander
        m = mavlink
        answer = self.face.command(ls, address, sender, command, p, frame)
        if answer is not None:
            return answer
        if command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - FORCE_MAGIC) < 0.5
            if p[0] == 1.0:
                return cmd.arm(force)
            if p[0] == 0.0:
                return cmd.disarm(force)
            return CommandResult(DENIED, "param1 must be 0 or 1")
        if command == m.MAV_CMD_NAV_TAKEOFF:
            altitude = float(p[6])
            return cmd.takeoff(altitude)
        if command == m.MAV_CMD_NAV_LAND:
            return cmd.land()
        if command == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return cmd.return_to_launch()
        if command == m.MAV_CMD_NAV_LOITER_UNLIM:
            return cmd.set_mode(NavState.AUTO_LOITER, self.stack.link)
        if command == m.MAV_CMD_DO_REPOSITION:
            return self._reposition(p, frame)
        if command == m.MAV_CMD_DO_CHANGE_SPEED:
            if not math.isfinite(p[0]):
                return cmd.deny("Change speed: type is not a number")
            return cmd.change_speed(int(p[0]), float(p[1]))
        if command == m.MAV_CMD_MISSION_START:
            first = int(p[0]) if math.isfinite(p[0]) else -1
            return cmd.start_mission(first, self.stack.link)
        if command == m.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not (math.isfinite(p[0]) and self.stack.mission.set_current(int(p[0]))):
                return cmd.deny("No such mission item")
            self.stack.navigator.mission_version = -1
            for link_state in self.links:
                self._send_stream(link_state, "MISSION_CURRENT")
            return CommandResult(ACCEPTED)
        if command == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(ls, p[0], p[1])
        if command == m.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = self.msg_names.get(int(p[0])) if math.isfinite(p[0]) else None
            if name is None or name not in ls.streams:
                return CommandResult(DENIED, "unknown message")
            self._after_ack.append((ls, f"MESSAGE_INTERVAL:{int(p[0])}", address))
            return CommandResult(ACCEPTED)
        if command == m.MAV_CMD_REQUEST_MESSAGE:
            name = self.msg_names.get(int(p[0])) if math.isfinite(p[0]) else None
            if name is None:
                return CommandResult(DENIED, "message not available")
            if name == "HOME_POSITION" and not cmd.home.valid:
                return CommandResult(DENIED, "no home position")
            self._after_ack.append((ls, name, address))
            return CommandResult(ACCEPTED)
        if command == m.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            self._after_ack.append((ls, "PROTOCOL_VERSION", address))
            return CommandResult(ACCEPTED)
        if command == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._after_ack.append((ls, "AUTOPILOT_VERSION", address))
            return CommandResult(ACCEPTED)
        if command == m.MAV_CMD_GET_HOME_POSITION:
            if not cmd.home.valid:
                return CommandResult(DENIED, "no home position")
            self._after_ack.append((ls, "HOME_POSITION", address))
            return CommandResult(ACCEPTED)
        if command == m.MAV_CMD_DO_WINCH:  # addressed to the autopilot itself
            return cmd.deny("DO_WINCH: the winch is component 169, not the autopilot", UNSUPPORTED)
        return CommandResult(UNSUPPORTED, f"command {command} not supported")

    def _reposition(self, p: list[float], frame: int | None) -> CommandResult:
        """DO_REPOSITION: p1 speed, p4 yaw (rad), then lat, lon, alt (COMMAND_INT: degE7 and frame)."""
        cmd = self.stack.commander
        if frame is None:  # COMMAND_LONG: degrees as floats, altitude AMSL
            lat, lon, alt, relative = float(p[4]), float(p[5]), float(p[6]), False
        else:
            if frame not in (
                mavlink.MAV_FRAME_GLOBAL,
                mavlink.MAV_FRAME_GLOBAL_INT,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            ):
                return cmd.deny(f"Reposition denied: frame {frame} not supported")
            lat = math.nan if int(p[4]) == INT32_MAX else int(p[4]) * 1e-7
            lon = math.nan if int(p[5]) == INT32_MAX else int(p[5]) * 1e-7
            alt = float(p[6])
            relative = frame in (
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            )
        speed = float(p[0]) if math.isfinite(p[0]) else math.nan
        return cmd.reposition(lat, lon, alt, relative, float(p[3]), speed)

    def _set_interval(self, ls: LinkState, message_id: float, interval: float) -> CommandResult:
        if not (math.isfinite(message_id) and math.isfinite(interval)):
            return CommandResult(DENIED, "parameters must be numbers")
        name = self.msg_names.get(int(message_id))
        if name is None or name not in ls.streams:
            return CommandResult(DENIED, f"message {int(message_id)} cannot be streamed")
        stream = ls.streams[name]
        if interval == 0:
            stream.interval_us = stream.default_us
        elif interval < 0:
            stream.interval_us = 0
        else:
            stream.interval_us = max(int(interval), 1000)  # at most 1 kHz of simulated time
        stream.next_us = -1
        ls.next_due_us = -1
        return CommandResult(ACCEPTED)

    # ---- parameters -----------------------------------------------------------------------
    def _param_value(self, index: int):
        table = self.face.params(self.stack.params)
        spec = table.specs[index]
        kind = mavlink.MAV_PARAM_TYPE_INT32 if spec.kind == INT32 else mavlink.MAV_PARAM_TYPE_REAL32
        return self._mav().param_value_encode(
            spec.name.encode(), table.wire_value(index), kind, len(table), index
        )

    def _on_param_request_list(self, ls, msg, address, sender) -> None:
        ls.param_queue.extend((i, address) for i in range(len(self.face.params(self.stack.params))))

    def _on_param_request_read(self, ls, msg, address, sender) -> None:
        table = self.face.params(self.stack.params)
        index = msg.param_index if msg.param_index >= 0 else table.index(_text(msg.param_id))
        if 0 <= index < len(table):
            ls.link.send(self._param_value(index), address)

    def _on_param_set(self, ls, msg, address, sender) -> None:
        table = self.stack.params
        name = _text(msg.param_id)
        index = table.index(name)
        if index < 0:
            self.stack.commander.say(4, f"Unknown parameter {name}")
            return
        if msg.param_type == mavlink.MAV_PARAM_TYPE_REAL32:
            value = float(msg.param_value)
        else:
            value = float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
        reason = table.set(name, value)
        if reason:
            self.stack.commander.say(4, f"Param rejected: {reason}")
        self.broadcast(self._param_value(index))

    # ---- missions -----------------------------------------------------------------------
    def _mission_reply(self, ls: LinkState, reply, address, sender) -> None:
        mav = self._mav()
        reply = self.face.mission_reply(reply)
        if isinstance(reply, SendRequest):
            msg = mav.mission_request_int_encode(sender[0], sender[1], reply.seq, reply.mission_type)
        elif isinstance(reply, SendAck):
            msg = mav.mission_ack_encode(sender[0], sender[1], reply.result, reply.mission_type)
        elif isinstance(reply, SendCount):
            msg = mav.mission_count_encode(sender[0], sender[1], reply.count, reply.mission_type)
        elif isinstance(reply, SendItem):
            it = reply.item
            current = 1 if it.seq == self.face.mission_seq_out(self.stack.mission.current) else 0
            msg = mav.mission_item_int_encode(
                sender[0],
                sender[1],
                it.seq,
                it.frame,
                it.command,
                current,
                it.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
                reply.mission_type,
            )
        else:
            return
        ls.link.send(msg, address)

    def _replies(self, ls, replies, address, sender) -> None:
        for reply in replies:
            self._mission_reply(ls, reply, address, sender)
        if self.stack.mission.last_rejection:
            self.stack.commander.say(4, f"Mission rejected: {self.stack.mission.last_rejection}")
            self.stack.mission.last_rejection = ""

    def _on_mission_count(self, ls, msg, address, sender) -> None:
        self._replies(
            ls, self.stack.mission.on_count(msg.count, msg.mission_type, self.clock()), address, sender
        )

    def _on_mission_item_int(self, ls, msg, address, sender) -> None:
        self._upload_item(ls, msg, msg.x, msg.y, address, sender)

    def _on_mission_item(self, ls, msg, address, sender) -> None:
        """Legacy float items: converted to the INT form (coordinates in degE7)."""
        ok = math.isfinite(msg.x) and math.isfinite(msg.y)
        x, y = (round(msg.x * 1e7), round(msg.y * 1e7)) if ok else (INT32_MAX, INT32_MAX)
        self._upload_item(ls, msg, x, y, address, sender)

    def _upload_item(self, ls, msg, x: int, y: int, address, sender) -> None:
        item = MissionItem(
            seq=msg.seq,
            frame=msg.frame,
            command=msg.command,
            param1=msg.param1,
            param2=msg.param2,
            param3=msg.param3,
            param4=msg.param4,
            x=x,
            y=y,
            z=msg.z,
            autocontinue=msg.autocontinue,
        )
        self._replies(ls, self.stack.mission.on_item(item, msg.mission_type, self.clock()), address, sender)

    def _on_mission_request_list(self, ls, msg, address, sender) -> None:
        self._replies(ls, self.stack.mission.on_request_list(msg.mission_type), address, sender)

    def _on_mission_request_int(self, ls, msg, address, sender) -> None:
        self._replies(ls, self.stack.mission.on_request(msg.seq, msg.mission_type), address, sender)

    _on_mission_request = _on_mission_request_int

    def _on_mission_clear_all(self, ls, msg, address, sender) -> None:
        self._replies(ls, self.stack.mission.on_clear(msg.mission_type), address, sender)

    def _on_mission_set_current(self, ls, msg, address, sender) -> None:
        if self.stack.mission.set_current(msg.seq):
            self.stack.navigator.mission_version = -1
        else:
            self.stack.commander.say(4, f"No mission item {msg.seq}")
        for link_state in self.links:
            self._send_stream(link_state, "MISSION_CURRENT")

    # ---- offboard -----------------------------------------------------------------------
    def _accept_setpoint(
        self, position: np.ndarray, velocity: np.ndarray, yaw: float, yaw_rate: float
    ) -> None:
        values = np.concatenate([position, velocity])
        used = values[~np.isnan(values)]
        if (used.size == 0 and math.isnan(yaw) and math.isnan(yaw_rate)) or not np.all(np.isfinite(used)):
            return self._bad_setpoint("Offboard setpoint ignored: no usable value")
        cmd = self.stack.commander
        if np.any(np.isfinite(position)) and cmd.home.valid:
            check = np.where(np.isnan(position), self.stack.estimator.estimate.position, position)
            reason = cmd.reach_problem(check)
            if reason and cmd.flying:
                return self._bad_setpoint(f"Offboard setpoint ignored: {reason}")
        o: OffboardSetpoint = self.offboard
        o.position, o.velocity, o.yaw, o.yaw_rate = position, velocity, yaw, yaw_rate
        o.received_wall = self.clock()
        return None

    def _bad_setpoint(self, text: str) -> None:
        wall = self.clock()
        if wall - self._bad_setpoint_text_wall > 2.0:
            self._bad_setpoint_text_wall = wall
            self.stack.commander.say(4, text)

    @staticmethod
    def _masked(mask: int, bits: tuple[int, int, int], values: tuple[float, float, float]) -> np.ndarray:
        return np.array([math.nan if mask & b else float(v) for b, v in zip(bits, values, strict=True)])

    def _on_set_position_target_local_ned(self, ls, msg, address, sender) -> None:
        mask = msg.type_mask
        position = self._masked(mask, (IGNORE_X, IGNORE_Y, IGNORE_Z), (msg.x, msg.y, msg.z))
        velocity = self._masked(mask, (IGNORE_VX, IGNORE_VY, IGNORE_VZ), (msg.vx, msg.vy, msg.vz))
        yaw = math.nan if mask & IGNORE_YAW else float(msg.yaw)
        yaw_rate = math.nan if mask & IGNORE_YAW_RATE else float(msg.yaw_rate)
        if msg.coordinate_frame == mavlink.MAV_FRAME_BODY_NED:
            if np.any(np.isfinite(position)):
                return self._bad_setpoint("Offboard: body-frame positions not supported")
            heading = to_euler(self.stack.estimator.estimate.attitude)[2]
            c, s = math.cos(heading), math.sin(heading)
            velocity = np.array(
                [c * velocity[0] - s * velocity[1], s * velocity[0] + c * velocity[1], velocity[2]]
            )
        elif msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return self._bad_setpoint(f"Offboard: frame {msg.coordinate_frame} not supported")
        return self._accept_setpoint(position, velocity, yaw, yaw_rate)

    def _on_set_position_target_global_int(self, ls, msg, address, sender) -> None:
        est = self.stack.estimator.estimate
        home = self.stack.commander.home
        mask = msg.type_mask
        position = np.full(3, math.nan)
        if not mask & (IGNORE_X | IGNORE_Y):
            lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
            if not (geo.valid_coordinates(lat, lon) and est.origin_valid):
                return self._bad_setpoint("Offboard setpoint ignored: invalid coordinates")
            n, e, _ = geo.to_local(lat, lon, 0.0, est.origin_lat_deg, est.origin_lon_deg, 0.0)
            position[:2] = n, e
        if not mask & IGNORE_Z:
            if msg.coordinate_frame in (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL):
                position[2] = est.origin_alt_m - msg.alt
            elif (
                msg.coordinate_frame
                in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)
                and home.valid
            ):
                position[2] = home.position[2] - msg.alt
            else:
                return self._bad_setpoint(f"Offboard: frame {msg.coordinate_frame} not supported")
        velocity = self._masked(mask, (IGNORE_VX, IGNORE_VY, IGNORE_VZ), (msg.vx, msg.vy, msg.vz))
        yaw = math.nan if mask & IGNORE_YAW else float(msg.yaw)
        yaw_rate = math.nan if mask & IGNORE_YAW_RATE else float(msg.yaw_rate)
        return self._accept_setpoint(position, velocity, yaw, yaw_rate)

    # ---- the winch and the follow target (ground hardware on the GCS link) -------------------
    def _on_winch_status(self, ls, msg, address, sender) -> None:
        """This vehicle's winch (component 169): the flight software reads it (winch_status.py)."""
        if sender != (self._mav().srcSystem, winch_status.WINCH_COMPONENT):
            return
        self.winch_peer = (ls, address)
        self.stack.winch.on_status(self.stack.now_s, msg.line_length, msg.speed, msg.tension, msg.status)

    def _send_winch_requests(self) -> None:
        """The DO_WINCH commands the flight software asked for, to where the winch speaks from."""
        winch = self.stack.winch
        requests, winch.requests = winch.requests, []
        if self.winch_peer is None:
            return
        ls, address = self.winch_peer
        for r in requests:
            log.info("DO_WINCH action %d rate %.2f: %s", r.action, r.rate, r.why)
            ls.link.send(
                self._mav().command_long_encode(
                    self._mav().srcSystem, winch_status.WINCH_COMPONENT, mavlink.MAV_CMD_DO_WINCH, 0,
                    1, r.action, r.length, r.rate, 0, 0, 0,
                ),
                address,
            )

    def _on_command_ack(self, ls, msg, address, sender) -> None:
        if sender[1] == winch_status.WINCH_COMPONENT and msg.result != ACCEPTED:
            self.stack.commander.say(4, f"Winch refused DO_WINCH (result {msg.result})")

    def _on_follow_target(self, ls, msg, address, sender) -> None:
        """FOLLOW_TARGET, in the local frame: lat/lon degE7, alt AMSL m, vel NED m/s when flagged (bit 1)."""
        est = self.stack.estimator.estimate
        if not est.origin_valid or (msg.lat == 0 and msg.lon == 0):
            return
        lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
        if not (geo.valid_coordinates(lat, lon) and math.isfinite(msg.alt)):
            return
        position = np.array(geo.to_local(lat, lon, msg.alt, est.origin_lat_deg, est.origin_lon_deg,
                                         est.origin_alt_m))
        velocity = np.array(msg.vel, dtype=float) if msg.est_capabilities & 2 else None
        self.stack.follow.on_message(self.stack.now_s, sender[0], position, velocity)

    def _on_timesync(self, ls, msg, address, sender) -> None:
        if msg.tc1 == 0:
            now_ns = self.stack.boot_usec * 1000
            ls.link.send(self._mav().timesync_encode(now_ns, msg.ts1), address)

    # ---- telemetry ------------------------------------------------------------------------
    def _send_stream(self, ls: LinkState, name: str, address=None) -> None:
        if name.startswith("MESSAGE_INTERVAL:"):
            message_id = int(name.split(":")[1])
            stream = ls.streams[self.msg_names[message_id]]
            interval = stream.interval_us if stream.interval_us > 0 else -1
            ls.link.send(self._mav().message_interval_encode(message_id, interval), address)
            return
        builder = self.face.builder(name.lower()) or getattr(self, f"_build_{name.lower()}")
        for msg in builder():
            ls.link.send(msg, address)

    def _boot_ms(self) -> int:
        return int(self.stack.boot_usec // 1000) & 0xFFFFFFFF

    def _sim_alive(self) -> bool:
        return self.clock() - self.last_sim_wall < KEEPALIVE_S

    def _build_sys_status(self):
        health = self.stack.estimator.health() if self._sim_alive() else {}
        cmd = self.stack.commander
        bits = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        if self._sim_alive():
            bits |= IMU_BITS | CONTROL_BITS
        if health.get("gps"):
            bits |= mavlink.MAV_SYS_STATUS_SENSOR_GPS
        if health.get("attitude"):
            bits |= mavlink.MAV_SYS_STATUS_AHRS
        if health.get("position"):
            bits |= POSITION_BITS
        if self._sim_alive() and cmd.preflight_failure() is None:
            bits |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        volts = int(self.stack.params["TET_SUPPLY_V"] * 1000)
        yield self._mav().sys_status_encode(
            SENSORS_PRESENT, SENSORS_PRESENT, bits, self.load_permille, volts, -1, 100, 0, 0, 0, 0, 0, 0
        )

    def _build_extended_sys_state(self):
        yield self._mav().extended_sys_state_encode(
            mavlink.MAV_VTOL_STATE_UNDEFINED, int(self.stack.commander.landed_state)
        )

    # The highest-rate streams are built as records (mavlink_wire.record_class: the message's fields,
    # without a pymavlink object), which the links frame directly.
    def _build_attitude(self):
        e = self.stack.estimator.estimate
        roll, pitch, yaw = to_euler(e.attitude)
        yield ATTITUDE(self._boot_ms(), roll, pitch, yaw, *e.body_rates.tolist())

    def _build_attitude_quaternion(self):
        e = self.stack.estimator.estimate
        q = to_quaternion(e.attitude)
        yield ATTITUDE_QUATERNION(self._boot_ms(), *q.tolist(), *e.body_rates.tolist(), [0.0, 0.0, 0.0, 0.0])

    def _build_local_position_ned(self):
        e = self.stack.estimator.estimate
        if e.origin_valid:
            yield LOCAL_POSITION_NED(self._boot_ms(), *e.position.tolist(), *e.velocity.tolist())

    def _geodetic(self):
        e = self.stack.estimator.estimate
        north, east, down = e.position.tolist()  # Python floats: numpy scalars cost 5x
        return geo.to_geodetic(north, east, down, e.origin_lat_deg, e.origin_lon_deg, e.origin_alt_m)

    def _build_global_position_int(self):
        e = self.stack.estimator.estimate
        if not e.origin_valid:
            return
        lat, lon, alt = self._geodetic()
        home = self.stack.commander.home
        down = float(e.position[2])
        relative = (float(home.position[2]) - down) if home.valid else -down
        heading = math.degrees(to_euler(e.attitude)[2]) % 360.0
        vn, ve, vd = e.velocity.tolist()
        yield GLOBAL_POSITION_INT(
            self._boot_ms(),
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000),
            round(relative * 1000),
            _cm(vn),
            _cm(ve),
            _cm(vd),
            round(heading * 100) % 36000,
        )

    def _build_gps_raw_int(self):
        g = self.stack.last_gps
        if g is None:
            yield self._mav().gps_raw_int_encode(0, 0, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
            return
        ok = g.fix_type >= 2
        yield self._mav().gps_raw_int_encode(
            g.time_usec,
            g.fix_type,
            round(g.latitude_deg * 1e7) if ok else 0,
            round(g.longitude_deg * 1e7) if ok else 0,
            round(g.altitude_m * 1000) if ok else 0,
            _u16(g.eph_m * 100),
            _u16(g.epv_m * 100),
            _u16(g.ground_speed * 100),
            _u16(g.course_deg * 100),
            g.satellites,
        )

    def _build_vfr_hud(self):
        e = self.stack.estimator.estimate
        speed = math.hypot(e.velocity[0], e.velocity[1])
        heading = round(math.degrees(to_euler(e.attitude)[2])) % 360
        total = 4.0 * self.stack.params["MOT_THRUST_MAX"]
        throttle = round(100.0 * min(self.stack.output.collective_thrust / total, 1.0))
        alt = self._geodetic()[2] if e.origin_valid else 0.0
        yield self._mav().vfr_hud_encode(speed, speed, heading, throttle, alt, -float(e.velocity[2]))

    def _build_battery_status(self):
        """A tethered vehicle runs on a ground supply: steady voltage, never depleted."""
        volts = int(self.stack.params["TET_SUPPLY_V"] * 1000)
        cells = [volts] + [65535] * 9
        yield self._mav().battery_status_encode(
            0,
            mavlink.MAV_BATTERY_FUNCTION_ALL,
            mavlink.MAV_BATTERY_TYPE_UNKNOWN,
            32767,
            cells,
            -1,
            -1,
            -1,
            100,
            0,
            mavlink.MAV_BATTERY_CHARGE_STATE_OK,
        )

    def _build_home_position(self):
        home = self.stack.commander.home
        if home.valid:
            yield self._mav().home_position_encode(
                round(home.latitude_deg * 1e7),
                round(home.longitude_deg * 1e7),
                round(home.altitude_m * 1000),
                *map(float, home.position),
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                self.stack.boot_usec,
            )

    def _build_system_time(self):
        yield self._mav().system_time_encode(int(time.time() * 1e6), self._boot_ms())

    def _build_named_value_float(self):
        t = self.stack.tether.out
        values = (t.tension, t.angle_from_down_deg, t.azimuth_deg) if t.valid else (math.nan,) * 3
        for name, value in zip(TETHER_VALUES, values, strict=True):
            yield self._mav().named_value_float_encode(self._boot_ms(), name.encode(), float(value))

    def _build_position_target_local_ned(self):
        sp = self.stack.setpoint
        pos = sp.position
        mask = (
            (IGNORE_X if math.isnan(pos[0]) else 0)
            | (IGNORE_Y if math.isnan(pos[1]) else 0)
            | (IGNORE_Z if math.isnan(pos[2]) else 0)
            | 64
            | 128
            | 256
            | IGNORE_YAW_RATE
        )
        v = self.stack.velocity_setpoint
        yield self._mav().position_target_local_ned_encode(
            self._boot_ms(),
            mavlink.MAV_FRAME_LOCAL_NED,
            mask,
            *map(float, np.nan_to_num(pos)),
            *map(float, v),
            0.0,
            0.0,
            0.0,
            float(sp.yaw) if math.isfinite(sp.yaw) else 0.0,
            0.0,
        )

    def _build_mission_current(self):
        store = self.stack.mission
        if not store.items:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif self.stack.commander.mode != NavState.AUTO_MISSION:
            state = (
                mavlink.MISSION_STATE_NOT_STARTED
                if self.stack.navigator.mission_phase == "start"
                else mavlink.MISSION_STATE_PAUSED
            )
        else:
            state = (
                mavlink.MISSION_STATE_COMPLETE
                if self.stack.navigator.mission_phase == "done"
                else mavlink.MISSION_STATE_ACTIVE
            )
        yield self._mav().mission_current_encode(store.current, len(store.items), state)

    def _build_protocol_version(self):
        yield px4_identity.protocol_version()

    def _build_attitude_target(self):
        """The attitude and collective thrust the position controller asks for (thrust 0..1)."""
        out = self.stack.output
        q = to_quaternion(out.attitude_setpoint)
        total = 4.0 * self.stack.params["MOT_THRUST_MAX"]
        thrust = float(np.linalg.norm(out.thrust_vector)) / total if total > 0 else 0.0
        yield self._mav().attitude_target_encode(
            self._boot_ms(), 0b0000_0111, [float(v) for v in q], 0.0, 0.0, 0.0, min(thrust, 1.0)
        )

    def _build_nav_controller_output(self):
        """Desired roll and pitch, the bearing and distance to the position setpoint, the altitude error."""
        e = self.stack.estimator.estimate
        roll, pitch, _ = to_euler(self.stack.output.attitude_setpoint)
        target = self.stack.setpoint.position
        delta = np.nan_to_num(target - e.position)
        bearing = round(math.degrees(math.atan2(delta[1], delta[0]))) % 360
        heading = self.stack.setpoint.yaw if math.isfinite(self.stack.setpoint.yaw) else 0.0
        yaw = round(math.degrees(heading)) % 360
        distance = min(round(math.hypot(delta[0], delta[1])), 65535)
        yield self._mav().nav_controller_output_encode(
            math.degrees(roll), math.degrees(pitch), _wrap_deg(yaw), _wrap_deg(bearing), distance,
            float(-delta[2]), 0.0, 0.0,
        )


def _wrap_deg(value: int) -> int:
    return value - 360 if value > 180 else value


def _cm(value: float) -> int:
    return max(-32768, min(32767, round(value * 100)))


def _u16(value: float) -> int:
    return 65535 if not math.isfinite(value) else max(0, min(65534, round(value)))
