"""The ground hardware's MAVLink link: one UDP socket for the winch and the moving base behind it.

A real tethered system's ground hardware (the winch, the truck's or ship's position source) reports on
a link of its own; here the physics server is that hardware. One socket serves every ground
component: each `Component` says what is due on simulation time and answers the commands addressed to
it. Everything goes to the ground station's port, to the autopilot's GCS link when configured (the
flight controller reads WINCH_STATUS and FOLLOW_TARGET there), and to every peer that sent a command.

The autopilot's UDP link treats every sender as a ground station and streams its telemetry back
(autopilot_bridge/udp_link.py); only COMMAND_LONG and COMMAND_INT concern the ground hardware, so each
datagram's frames are sorted by their header's message id and only those two are decoded
(`command_frames`): the stream costs a receive call per datagram, no parsing.
"""

from __future__ import annotations

import logging
import math
import socket
import time
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

from sitl.config import GroundLinkConfig

log = logging.getLogger("sitl.ground_link")

COMMAND_IDS = (mavlink.MAVLINK_MSG_ID_COMMAND_INT, mavlink.MAVLINK_MSG_ID_COMMAND_LONG)  # 75, 76
_V2, _V1 = 0xFD, 0xFE
_SIGNED = 0x01  # MAVLink 2 incompat flag: a 13-byte signature follows the checksum
_MAX_DATAGRAMS = 256  # per serve: a flood cannot hold the frame loop


def parse_address(address: str) -> tuple[str, int]:
    host, _, port = address.rpartition(":")
    return host, int(port)


def command_frames(data: bytes) -> bytes:
    """The COMMAND_LONG and COMMAND_INT frames of a datagram (MAVLink 1 or 2), the others skipped by
    their header alone; bytes that start no frame are passed over to the next start marker."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == _V2 and i + 10 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & _SIGNED else 0)
            message_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        elif magic == _V1 and i + 6 <= n:
            size = 8 + data[i + 1]
            message_id = data[i + 5]
        else:
            starts = [p for p in (data.find(b"\xfd", i + 1), data.find(b"\xfe", i + 1)) if p >= 0]
            if not starts:
                break
            i = min(starts)
            continue
        if message_id in COMMAND_IDS:
            out += data[i:i + size]
        i += size
    return bytes(out)


class Cadence:
    """When a ground component's HEARTBEAT (1 Hz) and its report (every `interval_us`) are due: on
    simulation time while the world steps, once a wall-clock second while it stands still."""

    HEARTBEAT_US = 1_000_000
    IDLE_PERIOD_S = 1.0

    def __init__(self, interval_us: int) -> None:
        self.interval_us = interval_us
        self.next_report_us = 0
        self.next_heartbeat_us = 0
        self.last_idle_wall = -math.inf

    def due(self, time_us: int, idle: bool) -> tuple[bool, bool]:
        """(heartbeat due, report due) now."""
        if idle:
            now = time.monotonic()
            if now - self.last_idle_wall < self.IDLE_PERIOD_S:
                return False, False
            self.last_idle_wall = now
            return True, True
        heartbeat = time_us >= self.next_heartbeat_us
        if heartbeat:
            self.next_heartbeat_us = time_us + self.HEARTBEAT_US
        report = time_us >= self.next_report_us
        if report:
            self.next_report_us = max(self.next_report_us + self.interval_us, time_us)
        return heartbeat, report


class Component(Protocol):
    """One piece of ground hardware behind the link."""

    def due(self, time_us: int, idle: bool) -> list[bytes]:
        """Packed messages to send now (`idle`: the world stands still, the wall clock's turn)."""
        ...

    def handle(self, message: mavlink.MAVLink_message, sender: tuple[str, int], link: GroundLink) -> bool:
        """Answer a command addressed to this component; True if it was (the sender becomes a peer)."""
        ...


class GroundLink:
    """The UDP socket; `serve()` from the server's thread answers commands and sends what is due."""

    def __init__(self, config: GroundLinkConfig, components: list[Component]) -> None:
        self.config = config
        self.components = components
        self.gcs = parse_address(config.gcs_address)
        self.autopilot = parse_address(config.autopilot_address) if config.autopilot_address else None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((config.host, config.port))
        except OSError as exc:
            self.sock.close()
            raise OSError(f"ground link MAVLink socket: cannot bind udp {config.host}:{config.port}: "
                          f"{exc}") from None
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.peers: set[tuple[str, int]] = set()
        self.datagrams = 0  # received, commands or not
        self.skipped_bytes = 0  # received and not decoded (the autopilot's telemetry)

    @property
    def destinations(self) -> list[tuple[str, int]]:
        fixed = [self.gcs] if self.autopilot is None else [self.gcs, self.autopilot]
        return fixed + [p for p in self.peers if p not in fixed]

    def close(self) -> None:
        self.sock.close()

    def serve(self, time_us: int, idle: bool = False) -> None:
        self._receive()
        for component in self.components:
            for data in component.due(time_us, idle):
                self.send(data)

    def send(self, data: bytes, to: tuple[str, int] | None = None) -> None:
        for address in [to] if to is not None else self.destinations:
            try:
                self.sock.sendto(data, address)
            except OSError as exc:  # nobody listening: a GCS may come later
                log.debug("ground link: send to %s failed: %s", address, exc)

    def _receive(self) -> None:
        for _ in range(_MAX_DATAGRAMS):
            try:
                data, sender = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. ICMP port unreachable from an earlier send
                log.debug("ground link: receive failed: %s", exc)
                continue
            self.datagrams += 1
            commands = command_frames(data)
            self.skipped_bytes += len(data) - len(commands)
            if not commands:
                continue
            try:
                messages = self.parser.parse_buffer(commands) or []
            except mavlink.MAVError as exc:  # malformed: dropped, nothing else changes
                log.warning("ground link: malformed MAVLink from %s dropped: %s", sender, exc)
                continue
            for message in messages:
                for component in self.components:
                    if component.handle(message, sender, self):
                        if sender not in (self.gcs, self.autopilot):
                            self.peers.add(sender)  # a GCS that talks to the hardware hears it too
                        break
