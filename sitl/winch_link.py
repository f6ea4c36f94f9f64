"""The winch's own MAVLink link: component MAV_COMP_ID_WINCH (169) of the vehicle's system, on UDP.

A real tether winch is ground hardware with its own controller; here the physics server is that
hardware, so it speaks for it, from its own UDP socket, the way a MAVLink peripheral on its own link
does: HEARTBEAT (MAV_TYPE_WINCH) at 1 Hz and WINCH_STATUS at `winch.status_hz` to the ground-station
port (14550 by default, where the autopilot's GCS link also sends), on simulation time like the
autopilot's streams; MAV_CMD_DO_WINCH (COMMAND_LONG or COMMAND_INT) addressed to component 169 (or to
every component) is answered with COMMAND_ACK, a refusal's reason as STATUSTEXT. Replies go to the
address the command came from, so any GCS socket reaches it. docs/sitl.md says why this process.
"""

from __future__ import annotations

import logging
import math
import socket
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl.config import WinchConfig
from sitl.ground_winch import WinchReading, WinchRefused

log = logging.getLogger("sitl.winch")

COMPONENT_ID = mavlink.MAV_COMP_ID_WINCH  # 169
MAV_TYPE_WINCH = 42  # common.xml MAV_TYPE_WINCH
NEWTONS_PER_KG = 9.80665  # WINCH_STATUS.tension is in kg (force / standard gravity)
_HEARTBEAT_US = 1_000_000
_IDLE_PERIOD_S = 1.0  # while the world stands still: status and heartbeat on the wall clock

# Called with (instance, action, length, rate); returns what the winch now does, raises WinchRefused.
Handler = Callable[[float, float, float, float], str]


def status_flags(reading: WinchReading) -> int:
    """MAV_WINCH_STATUS_FLAG bits: healthy, fully retracted, moving, and the brake (clutch engaged)."""
    flags = mavlink.MAV_WINCH_STATUS_HEALTHY
    if reading.at_min:
        flags |= mavlink.MAV_WINCH_STATUS_FULLY_RETRACTED
    if abs(reading.speed) > 0.01:
        flags |= mavlink.MAV_WINCH_STATUS_MOVING
    if reading.braking:
        flags |= mavlink.MAV_WINCH_STATUS_CLUTCH_ENGAGED
    return flags


def motor_current(reading: WinchReading, voltage: float, drum_radius: float) -> float:
    """A (lossless) motor's current from its mechanical power: |torque x omega| / voltage; 0 on the brake."""
    if reading.braking:
        return 0.0
    return abs(reading.torque * reading.speed / drum_radius) / voltage


class WinchLink:
    """The winch's UDP socket: `serve()` from the server's thread sends what is due and answers commands."""

    VOLTAGE = 48.0  # V, the winch's supply (a tethered drone's ground power unit bus)

    def __init__(self, config: WinchConfig, system_id: int, handler: Handler) -> None:
        self.config = config
        self.handler = handler
        host, _, port = config.gcs_address.rpartition(":")
        self.gcs = (host, int(port))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((config.mavlink_host, config.mavlink_port))
        except OSError as exc:
            self.sock.close()
            raise OSError(f"winch MAVLink socket: cannot bind udp {config.mavlink_host}:"
                          f"{config.mavlink_port}: {exc}") from None
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=COMPONENT_ID)
        self.mav.robust_parsing = True
        self.system_id = system_id
        self.interval_us = round(1e6 / config.status_hz)
        self.next_status_us = 0
        self.next_heartbeat_us = 0
        self.last_idle_wall = -math.inf
        self.peers: set[tuple[str, int]] = set()
        self.status_sent = 0
        self.commands = 0
        self.text_id = 0

    def close(self) -> None:
        self.sock.close()

    def serve(self, time_us: int, reading: WinchReading, idle: bool = False) -> None:
        """Answer what arrived; send HEARTBEAT and WINCH_STATUS when due (`idle`: the wall clock's turn)."""
        self._receive(reading)
        if idle:
            now = time.monotonic()
            if now - self.last_idle_wall >= _IDLE_PERIOD_S:
                self.last_idle_wall = now
                self._send(self._heartbeat())
                self._send(self._status(time_us, reading))
            return
        if time_us >= self.next_heartbeat_us:
            self.next_heartbeat_us = time_us + _HEARTBEAT_US
            self._send(self._heartbeat())
        if time_us >= self.next_status_us:
            self.next_status_us = max(self.next_status_us + self.interval_us, time_us)
            self._send(self._status(time_us, reading))

    # ---------------------------------------------------------------- encoding
    def _heartbeat(self) -> mavlink.MAVLink_message:
        return self.mav.heartbeat_encode(MAV_TYPE_WINCH, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE)

    def _status(self, time_us: int, reading: WinchReading) -> mavlink.MAVLink_message:
        self.status_sent += 1
        current = motor_current(reading, self.VOLTAGE, self.config.radius)
        return self.mav.winch_status_encode(
            time_us, reading.deployed, reading.speed, reading.tension / NEWTONS_PER_KG, self.VOLTAGE,
            current, 32767, status_flags(reading))  # INT16_MAX: temperature unknown (not simulated)

    def _send(self, message: mavlink.MAVLink_message, to: tuple[str, int] | None = None) -> None:
        data = message.pack(self.mav)
        for address in [to] if to is not None else [self.gcs, *self.peers]:
            try:
                self.sock.sendto(data, address)
            except OSError as exc:  # nobody listening: a GCS may come later
                log.debug("winch: send to %s failed: %s", address, exc)

    # ---------------------------------------------------------------- commands
    def _receive(self, reading: WinchReading) -> None:
        while True:
            try:
                data, sender = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. ICMP port unreachable from an earlier send
                log.debug("winch: receive failed: %s", exc)
                continue
            try:
                messages = self.mav.parse_buffer(data) or []
            except mavlink.MAVError as exc:  # malformed: dropped, nothing else changes
                log.warning("winch: malformed MAVLink from %s dropped: %s", sender, exc)
                continue
            for message in messages:
                self._dispatch(message, sender)

    def _dispatch(self, message: mavlink.MAVLink_message, sender: tuple[str, int]) -> None:
        kind = message.get_type()
        if kind not in ("COMMAND_LONG", "COMMAND_INT"):
            return
        if message.target_system not in (0, self.system_id):
            return
        if message.target_component not in (0, COMPONENT_ID):
            return
        if sender != self.gcs:
            self.peers.add(sender)  # a GCS that talks to the winch gets its status too
        if message.command != mavlink.MAV_CMD_DO_WINCH:
            if message.target_component == COMPONENT_ID:
                self._ack(message, mavlink.MAV_RESULT_UNSUPPORTED, sender)
            return
        self.commands += 1
        try:
            self.handler(message.param1, message.param2, message.param3, message.param4)
        except WinchRefused as exc:
            result = mavlink.MAV_RESULT_UNSUPPORTED if exc.unsupported else mavlink.MAV_RESULT_DENIED
            log.warning("winch: DO_WINCH refused: %s", exc)
            self._ack(message, result, sender)
            self._statustext(f"winch: {exc}", sender)
            return
        self._ack(message, mavlink.MAV_RESULT_ACCEPTED, sender)

    def _statustext(self, text: str, to: tuple[str, int]) -> None:
        """The text in 50-byte chunks of one STATUSTEXT id (MAVLink 2's long statustext)."""
        self.text_id = self.text_id % 65535 + 1
        data = text.encode()
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)] or [b""]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # a full last chunk needs an empty one to end the text
        for seq, chunk in enumerate(chunks):
            self._send(self.mav.statustext_encode(mavlink.MAV_SEVERITY_WARNING, chunk, self.text_id, seq), to)

    def _ack(self, message: mavlink.MAVLink_message, result: int, sender: tuple[str, int]) -> None:
        self._send(self.mav.command_ack_encode(message.command, result, 0, 0, message.get_srcSystem(),
                                               message.get_srcComponent()), sender)
