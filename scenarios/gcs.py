"""The runner's ground station: MAVLink over UDP with pymavlink, as a scripted QGroundControl would.

It listens where the autopilot's GCS link sends, heartbeats as a GCS (type 6), sends commands
(COMMAND_LONG / COMMAND_INT, PARAM_SET) and waits for their COMMAND_ACK / PARAM_VALUE, and writes
every message in both directions to a telemetry log in MAVProxy's .tlog format (each message
preceded by a big-endian 64-bit microsecond wall-clock timestamp, as pymavlink's `mavfile.recv_msg`
logs them; garbage is not logged), which pymavlink's mavlogdump.py and MAVExplorer read.

Mode changes are put on the simulation's clock: the autopilot stamps most telemetry with
time_boot_ms (simulated time since its first sensor frame) and sends it in a fixed order on that
clock, so a HEARTBEAT carries the time of the last stamped message before it, the same in every run.
"""

from __future__ import annotations

import math
import os
import select
import socket
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge.face_ardupilot import MODE_NAMES as ARDUCOPTER_MODES
from mavlink_wire import HotParser

AUTOPILOT = (1, 1)  # system, component
_STREAMED = (
    mavlink.MAVLink_global_position_int_message,
    mavlink.MAVLink_attitude_message,
    mavlink.MAVLink_attitude_quaternion_message,
    mavlink.MAVLink_heartbeat_message,
)
RECEIVE_BUFFER_BYTES = 4 << 20
GCS_SYSTEM, GCS_COMPONENT = 255, 190
MODE_NAMES = {
    (1, 0): "MANUAL",
    (2, 0): "ALTCTL",
    (3, 0): "POSCTL",
    (4, 2): "TAKEOFF",
    (4, 3): "HOLD",
    (4, 4): "MISSION",
    (4, 5): "RTL",
    (4, 6): "LAND",
    (4, 8): "FOLLOW_TARGET",
    (6, 0): "OFFBOARD",
}
RESULT_NAMES = {
    0: "accepted",
    1: "temporarily rejected",
    2: "denied",
    3: "unsupported",
    4: "failed",
    5: "in progress",
    6: "cancelled",
}


@dataclass
class ModeChange:
    time_usec: int  # simulated time the autopilot was in this mode (see the module docstring)
    mode: str
    armed: bool


@dataclass
class GroundStation:
    local_port: int
    autopilot_port: int
    tlog_path: Path
    first_frame_usec: int = 0  # set by the runner: the simulated time of the autopilot's first frame
    modes: list[ModeChange] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    homes: list[float] = field(default_factory=list)  # HOME_POSITION altitudes (m AMSL), in arrival order
    received: int = 0
    system_id: int = 1  # the autopilot's MAV_SYS_ID (a fleet's vehicle i has i + 1)
    c_cast: bool = False  # ArduPilot's parameter encoding: the float carries integers' values too

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # Room for a second or so of the autopilot's telemetry at a fast lockstep: the runner drains
        # the socket every few milliseconds rather than waking for every datagram (the kernel clamps
        # the request to net.core.rmem_max).
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        except OSError:
            pass
        self.sock.bind(("127.0.0.1", self.local_port))
        self.sock.setblocking(False)
        self.remote = ("127.0.0.1", self.autopilot_port)
        self.autopilot = (self.system_id, AUTOPILOT[1])
        self.mav = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
        pymavlink_parser = mavlink.MAVLink(None)
        pymavlink_parser.robust_parsing = True
        # GLOBAL_POSITION_INT comes every frame (the runner asks for it): framed by mavlink_wire, the
        # same messages and bytes as pymavlink's parser gives (8 in 10 of a hover's messages)
        self.parser = HotParser(pymavlink_parser, _STREAMED)
        self.tlog = open(self.tlog_path, "wb")
        self.last_heartbeat_wall = -math.inf
        self.last_stamp_usec = 0
        self.acks: list[tuple[int, int]] = []
        self.param_values: dict[str, float] = {}
        self.seen_autopilot = False
        self.keepalives = 0
        self._stamp_at_last_heartbeat = -1
        self.estimate_usec = -1  # stamp of the latest GLOBAL_POSITION_INT
        # its latitude, longitude (deg), altitude (m AMSL) and altitude above the autopilot's home (m)
        self.estimate = (math.nan, math.nan, math.nan, math.nan)
        # (simulated time us, receive time, packet) of every autopilot message, for flight.mcap: the
        # packet, not the decoded message, so a long run keeps megabytes, not hundreds
        self.stamped: list[tuple[int, float, bytes]] = []

    # ---- raw traffic --------------------------------------------------------------------
    def _log(self, packet: bytes) -> None:
        self.tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + packet)

    def send(self, message) -> None:
        packet = message.pack(self.mav)
        self._log(packet)
        try:
            self.sock.sendto(packet, self.remote)
        except OSError:
            pass  # the autopilot is not there (yet): a GCS keeps going

    def heartbeat(self) -> None:
        now = time.monotonic()
        if now - self.last_heartbeat_wall >= 1.0:
            self.last_heartbeat_wall = now
            self.send(
                self.mav.heartbeat_encode(
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
                )
            )

    def poll(self, timeout: float = 0.0) -> int:
        """Read what has arrived (waiting up to `timeout` for the first datagram); the number of messages."""
        count = 0
        if timeout > 0.0:
            select.select([self.sock], [], [], timeout)
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return count
            except OSError:
                return count
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA":
                    # a record per message, as pymavlink's mavfile logs them: a datagram may hold several
                    packet = bytes(msg.get_msgbuf())
                    self._log(packet)
                    self._handle(msg, packet)
                    count += 1

    def _handle(self, msg, packet: bytes) -> None:
        self.received += 1
        kind = msg.get_type()
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self.autopilot:
            return
        self.seen_autopilot = True
        stamp = getattr(msg, "time_boot_ms", None)
        if stamp is not None:
            self.last_stamp_usec = self.first_frame_usec + int(stamp) * 1000
        self.stamped.append((self.last_stamp_usec, time.time(), packet))
        if kind == "HEARTBEAT":
            if stamp is None and self.last_stamp_usec == self._stamp_at_last_heartbeat:
                self.keepalives += 1  # no stamped message since the last heartbeat: a wall-clock keep-alive
            self._stamp_at_last_heartbeat = self.last_stamp_usec
            main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
            mode = MODE_NAMES.get((main, sub), f"{main}/{sub}")
            if msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
                mode = ARDUCOPTER_MODES.get(msg.custom_mode, str(msg.custom_mode))
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if not self.modes or (self.modes[-1].mode, self.modes[-1].armed) != (mode, armed):
                self.modes.append(ModeChange(self.last_stamp_usec, mode, armed))
        elif kind == "GLOBAL_POSITION_INT":
            self.estimate_usec = self.last_stamp_usec
            self.estimate = (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, msg.relative_alt * 1e-3)
        elif kind == "COMMAND_ACK":
            self.acks.append((int(msg.command), int(msg.result)))
        elif kind == "PARAM_VALUE":
            name = msg.param_id.decode() if isinstance(msg.param_id, bytes) else str(msg.param_id)
            name = name.rstrip("\x00")
            value = float(msg.param_value)
            if msg.param_type == mavlink.MAV_PARAM_TYPE_INT32 and not self.c_cast:
                value = float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
            self.param_values[name] = value
        elif kind == "HOME_POSITION":
            self.homes.append(msg.altitude * 1e-3)
        elif kind == "STATUSTEXT":
            text = msg.text.decode() if isinstance(msg.text, bytes) else str(msg.text)
            self.texts.append(text.rstrip("\x00"))

    def mode_at(self, time_usec: int) -> str:
        """The autopilot's mode at a simulated time (as its heartbeats reported it)."""
        mode = "-"
        for change in self.modes:
            if change.time_usec > time_usec:
                break
            mode = change.mode
        return mode

    # ---- requests that wait for their answer --------------------------------------------
    def wait(self, done, timeout: float):
        deadline = time.monotonic() + timeout
        while True:
            answer = done()
            if answer is not None:
                return answer
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self.heartbeat()
            self.poll(min(remaining, 0.05))

    def command(
        self, command: int, params: tuple[float, ...], timeout: float = 5.0, frame: int | None = None
    ) -> int | None:
        """COMMAND_LONG (or COMMAND_INT with `frame`); the MAV_RESULT of its COMMAND_ACK, None on timeout."""
        start = len(self.acks)
        p = list(params) + [math.nan] * (7 - len(params))
        if frame is None:
            self.send(self.mav.command_long_encode(*self.autopilot, command, 0, *p))
        else:
            self.send(
                self.mav.command_int_encode(
                    *self.autopilot,
                    frame,
                    command,
                    0,
                    0,
                    p[0],
                    p[1],
                    p[2],
                    p[3],
                    int(p[4]),
                    int(p[5]),
                    float(p[6]),
                )
            )

        def answer():
            for cmd, result in self.acks[start:]:
                if cmd == command:
                    return result
            return None

        return self.wait(answer, timeout)

    def set_param(self, name: str, value: float, integer: bool, timeout: float = 5.0) -> float | None:
        """PARAM_SET; the value the autopilot echoes back (its old value if it refused), None on timeout."""
        self.param_values.pop(name, None)
        if integer and not self.c_cast:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            kind = mavlink.MAV_PARAM_TYPE_INT32
        else:
            wire, kind = float(value), mavlink.MAV_PARAM_TYPE_REAL32
        self.send(self.mav.param_set_encode(*self.autopilot, name.encode(), wire, kind))
        return self.wait(lambda: self.param_values.get(name), timeout)

    def close(self) -> None:
        try:
            self.sock.close()
        finally:
            self.tlog.close()
