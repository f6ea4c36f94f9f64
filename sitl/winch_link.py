"""The winch on the ground link: component MAV_COMP_ID_WINCH (169) of the vehicle's system.

A real tether winch is ground hardware with its own controller; here the physics server is that
hardware, so it speaks for it on the ground hardware's link (sitl.ground_link), the way a MAVLink
peripheral on its own link does: HEARTBEAT (MAV_TYPE_WINCH) at 1 Hz and WINCH_STATUS at
`winch.status_hz` to the ground-station port (14550 by default) and the autopilot's GCS link when
configured, on simulation time like the autopilot's streams; MAV_CMD_DO_WINCH (COMMAND_LONG or
COMMAND_INT) addressed to component 169 (or to every component) is answered with COMMAND_ACK, a
refusal's reason as STATUSTEXT. Replies go to the address the command came from, so any GCS socket
reaches it. docs/sitl.md says why this process.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl.config import WinchConfig
from sitl.ground_link import Cadence, GroundLink
from sitl.ground_winch import WinchReading, WinchRefused

log = logging.getLogger("sitl.winch")

COMPONENT_ID = mavlink.MAV_COMP_ID_WINCH  # 169
MAV_TYPE_WINCH = 42  # common.xml MAV_TYPE_WINCH
NEWTONS_PER_KG = 9.80665  # WINCH_STATUS.tension is in kg (force / standard gravity)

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


class WinchComponent:
    """The winch behind the ground link: what is due from `reading()`, DO_WINCH through `handler`."""

    VOLTAGE = 48.0  # V, the winch's supply (a tethered drone's ground power unit bus)

    def __init__(self, config: WinchConfig, system_id: int, handler: Handler,
                 reading: Callable[[], WinchReading]) -> None:
        self.config = config
        self.handler = handler
        self.reading = reading
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=COMPONENT_ID)
        self.system_id = system_id
        self.cadence = Cadence(round(1e6 / config.status_hz))
        self.status_sent = 0
        self.commands = 0
        self.text_id = 0

    def due(self, time_us: int, idle: bool) -> list[bytes]:
        """HEARTBEAT and WINCH_STATUS when due (`idle`: once a wall-clock second)."""
        heartbeat, status = self.cadence.due(time_us, idle)
        return [self._heartbeat()] * heartbeat + ([self._status(time_us, self.reading())] if status else [])

    # ---------------------------------------------------------------- encoding
    def _heartbeat(self) -> bytes:
        return self.mav.heartbeat_encode(MAV_TYPE_WINCH, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE).pack(self.mav)

    def _status(self, time_us: int, reading: WinchReading) -> bytes:
        self.status_sent += 1
        current = motor_current(reading, self.VOLTAGE, self.config.radius)
        return self.mav.winch_status_encode(
            time_us, reading.deployed, reading.speed, reading.tension / NEWTONS_PER_KG, self.VOLTAGE,
            current, 32767, status_flags(reading)).pack(self.mav)  # INT16_MAX: temperature not simulated

    # ---------------------------------------------------------------- commands
    def handle(self, message: mavlink.MAVLink_message, sender: tuple[str, int], link: GroundLink) -> bool:
        if message.get_type() not in ("COMMAND_LONG", "COMMAND_INT"):
            return False
        if message.target_system not in (0, self.system_id):
            return False
        if message.target_component not in (0, COMPONENT_ID):
            return False
        if message.command != mavlink.MAV_CMD_DO_WINCH:
            if message.target_component != COMPONENT_ID:
                return False
            self._ack(link, message, mavlink.MAV_RESULT_UNSUPPORTED, sender)
            return True
        self.commands += 1
        try:
            self.handler(message.param1, message.param2, message.param3, message.param4)
        except WinchRefused as exc:
            result = mavlink.MAV_RESULT_UNSUPPORTED if exc.unsupported else mavlink.MAV_RESULT_DENIED
            log.warning("winch: DO_WINCH refused: %s", exc)
            self._ack(link, message, result, sender)
            self._statustext(link, f"winch: {exc}", sender)
            return True
        self._ack(link, message, mavlink.MAV_RESULT_ACCEPTED, sender)
        return True

    def _statustext(self, link: GroundLink, text: str, to: tuple[str, int]) -> None:
        """The text in 50-byte chunks of one STATUSTEXT id (MAVLink 2's long statustext)."""
        self.text_id = self.text_id % 65535 + 1
        data = text.encode()
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)] or [b""]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # a full last chunk needs an empty one to end the text
        for seq, chunk in enumerate(chunks):
            link.send(self.mav.statustext_encode(mavlink.MAV_SEVERITY_WARNING, chunk, self.text_id,
                                                 seq).pack(self.mav), to)

    def _ack(self, link: GroundLink, message: mavlink.MAVLink_message, result: int,
             sender: tuple[str, int]) -> None:
        link.send(self.mav.command_ack_encode(message.command, result, 0, 0, message.get_srcSystem(),
                                              message.get_srcComponent()).pack(self.mav), sender)
