"""The lockstep gate: a byte-for-byte relay on the PX4 simulator link that holds each sensor frame
until the runner has acted on it.

Why: in lockstep the physics server steps only when the autopilot answers a frame, but a ground
station's commands arrive whenever the network delivers them, so their effect would land on a
frame that depends on the machine's timing and two runs would differ. The gate sits between the
server and the autopilot (the autopilot connects to the gate, the gate to the server) and, before
passing on the HIL_SENSOR of time t, lets the runner look at the truth of time t (when the timeline
needs it) and send what the timeline asks for (a command, waiting for its acknowledgement; a fault,
waiting for the server to queue it). Commands thus act between two known frames, whatever the
timing. Nothing is changed on the wire; HIL_ACTUATOR_CONTROLS are read on the way back for the armed
flag.

The gate is on the lockstep's serial path (server -> gate -> autopilot and back), so it frames the
hot messages with mavlink_wire's HotParser, as the autopilot does (the same messages and bytes as
pymavlink's parser, a fraction of its time), and passes on what one read brought in one send,
flushed before the runner acts on a frame, so that the autopilot receives everything in the order
and at the moments it did message by message.
"""

from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from mavlink_wire import HotParser

ARMED_FLAG = 128  # MAV_MODE_FLAG_SAFETY_ARMED in HIL_ACTUATOR_CONTROLS.mode


@dataclass
class ActuatorState:
    time_usec: int = -1
    armed: bool = False
    controls: tuple[float, ...] = ()


class HilGate:
    def __init__(self, listen_port: int, sim_port: int) -> None:
        self.sim_port = sim_port
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", listen_port))
        self.listener.listen(1)
        self.autopilot: socket.socket | None = None
        self.sim: socket.socket | None = None
        self._from_sim = _parser(mavlink.MAVLink_hil_sensor_message, mavlink.MAVLink_hil_gps_message,
                                 mavlink.MAVLink_hil_state_quaternion_message)
        self._from_autopilot = _parser(mavlink.MAVLink_hil_actuator_controls_message)
        self._to_autopilot: list[bytes] = []  # passed on, not sent yet (see flush_to_autopilot)
        self.actuators = ActuatorState()
        self.first_frame_usec: int | None = None
        self.frames = 0

    @property
    def connected(self) -> bool:
        return self.autopilot is not None and self.sim is not None

    def accept(self) -> None:
        """The autopilot connected to the gate: connect onward to the physics server."""
        conn, _ = self.listener.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sim = _connect(self.sim_port, timeout=10.0)
        sim.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sim.settimeout(None)
        self.autopilot, self.sim = conn, sim

    def read_sim(self) -> list | None:
        """Messages the server sent (parsed, not yet passed on); None when the server closed the link."""
        assert self.sim is not None
        data = self.sim.recv(65536)
        if not data:
            return None
        return [m for m in self._from_sim.parse_buffer(data) if m.get_type() != "BAD_DATA"]

    def pass_to_autopilot(self, message) -> None:
        """Queue a message for the autopilot; flush_to_autopilot sends the queue."""
        if message.get_type() == "HIL_SENSOR":
            self.frames += 1
            if self.first_frame_usec is None:
                self.first_frame_usec = int(message.time_usec)
        self._to_autopilot.append(message.get_msgbuf())

    def flush_to_autopilot(self) -> None:
        """Send what was passed on, in one system call."""
        assert self.autopilot is not None
        if self._to_autopilot:
            self.autopilot.sendall(b"".join(self._to_autopilot))
            self._to_autopilot.clear()

    def relay_autopilot(self) -> bool:
        """Pass what the autopilot sent straight to the server; False when the autopilot closed the link."""
        assert self.autopilot is not None and self.sim is not None
        data = self.autopilot.recv(65536)
        if not data:
            return False
        self.sim.sendall(data)
        for m in self._from_autopilot.parse_buffer(data):
            if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                self.actuators = ActuatorState(int(m.time_usec), bool(m.mode & ARMED_FLAG), tuple(m.controls))
        return True

    def close(self) -> None:
        for s in (self.autopilot, self.sim, self.listener):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self.autopilot = self.sim = None


def _parser(*hot: type) -> HotParser:
    """One direction's framing: the `hot` messages by HotParser, the rest by a robust pymavlink parser."""
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    return HotParser(mav, hot)


def _connect(port: int, timeout: float) -> socket.socket:
    """Connect to the server, retrying while it is not listening yet."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return socket.create_connection(("127.0.0.1", port), timeout=timeout)
        except ConnectionRefusedError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
