"""The MAVLink-to-Zenoh mirror: a ground-station client that republishes what the vehicle streams.

It sits outside the autopilot on purpose: it talks to the vehicle only over MAVLink (a HEARTBEAT at
1 Hz, as an onboard computer rather than a GCS, so the vehicle streams to it without the mirror
counting as a ground station), so the same mirror works in front of real flight hardware on a radio
or serial link. Each received message goes to
`tethersim/<vehicle>/mavlink/<MESSAGE_NAME>`; `tethersim/<vehicle>/status` answers with the link's
health and the physics server's pacing (heard from `truth/status`, sitl/truth_status.py).

It never gives up on the vehicle: a silent or restarted autopilot only makes the link read unhealthy
until messages come back; the heartbeats keep going out all the while.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # the vehicle speaks MAVLink 2; must be set before mavutil loads

import zenoh
from pymavlink import mavutil

from sitl import json_text
from sitl.rates import RateTable
from sitl.telemetry.mavlink_json import mavlink_key, message_payload, status_key
from sitl.telemetry.status import LINK_TIMEOUT_S, LinkCounters, PhysicsView, status_payload
from sitl.zenoh_link import truth_key

log = logging.getLogger("sitl.telemetry.mirror")

# The mirror announces itself as an onboard computer, not a GCS: the vehicle streams to any peer it
# hears, and a GCS-type heartbeat would keep the autopilot's datalink-loss failsafe from ever firing.
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_COMP_ID_ONBOARD_COMPUTER = 191
RECONNECT_S = 1.0  # between attempts to open a link that cannot be opened (tcp refused, serial absent)


@dataclass(frozen=True)
class MirrorOptions:
    """How the mirror reaches the vehicle and what it calls it on Zenoh."""

    mavlink: str  # pymavlink connection string: udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, /dev/tty..
    vehicle: str | None = None  # the <vehicle> of the keys; None: the MAVLink system id of each source
    system_id: int | None = None  # mirror only this source system (None: every system but our own)
    heartbeat_hz: float = 1.0
    own_system_id: int = 255
    own_component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER
    baud: int = 57600  # serial links only


@dataclass
class _VehicleChannel:
    """The Zenoh side of one vehicle: its publishers, status queryable and what it has been heard saying."""

    name: str
    counters: LinkCounters
    rates: RateTable = field(default_factory=RateTable)
    publishers: dict[str, zenoh.Publisher] = field(default_factory=dict)
    heartbeat: dict[str, Any] | None = None
    physics: PhysicsView = field(default_factory=PhysicsView)
    physics_raw: bytes | None = None  # the latest truth/status, parsed only when someone asks for ours
    entities: list[Any] = field(default_factory=list)
    link_was_up: bool = False


class Mirror:
    """Owns one MAVLink connection and republishes it on an open Zenoh session (which it does not close)."""

    def __init__(self, session: zenoh.Session, options: MirrorOptions,
                 clock: Callable[[], float] = time.time) -> None:
        self.session = session
        self.options = options
        self.clock = clock
        self.started_at = clock()
        self.connection: Any = None
        self._lock = threading.Lock()  # channels are read by Zenoh threads (status queries, truth samples)
        self._channels: dict[str, _VehicleChannel] = {}
        self._next_heartbeat = 0.0
        self._next_open = 0.0
        self._unencodable: set[str] = set()
        if options.vehicle:
            self._channel(options.vehicle)

    # ------------------------------------------------------------------ Zenoh side
    def _channel(self, name: str) -> _VehicleChannel:
        with self._lock:
            channel = self._channels.get(name)
            if channel is not None:
                return channel
            channel = _VehicleChannel(name, LinkCounters(self.options.mavlink, self.started_at))
            self._channels[name] = channel
        channel.entities.append(self.session.declare_queryable(
            status_key(name), lambda query, c=channel: self._answer_status(query, c)))
        # The physics server's status, not its truth: truth/state would bring every sample over the
        # network for a status asked once in a while (sitl/truth_status.py says what that cost).
        channel.entities.append(self.session.declare_subscriber(
            truth_key(name, "status"), lambda sample, c=channel: self._on_physics_status(sample, c)))
        log.info("mirroring vehicle %r on tethersim/%s/mavlink/*", name, name)
        return channel

    def _on_physics_status(self, sample: zenoh.Sample, channel: _VehicleChannel) -> None:
        now = self.clock()
        raw = sample.payload.to_bytes()
        with self._lock:
            channel.physics.last_heard = now
            channel.physics_raw = raw

    def status(self, name: str) -> dict[str, Any]:
        """The status answer for one vehicle (also what the queryable replies)."""
        channel = self._channels[name]
        now = self.clock()
        self._check_silence(now)  # so that "up: false" and its link_losses count always agree
        with self._lock:
            channel.counters.rates_hz = channel.rates.rates(now)
            if channel.physics_raw is not None:
                try:
                    latest = json_text.decode(channel.physics_raw)
                except ValueError:
                    latest = None
                channel.physics.latest = latest if isinstance(latest, dict) else None
                channel.physics_raw = None
            return status_payload(name, now, os.getpid(), channel.counters, channel.heartbeat,
                                  channel.physics)

    def _answer_status(self, query: zenoh.Query, channel: _VehicleChannel) -> None:
        try:
            query.reply(status_key(channel.name), json.dumps(self.status(channel.name)),
                        encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as exc:  # an asker that went away must not stop the mirror
            log.warning("could not answer a status query: %s", exc)

    def _publish(self, channel: _VehicleChannel, name: str, payload: dict[str, Any]) -> None:
        publisher = channel.publishers.get(name)
        if publisher is None:
            publisher = self.session.declare_publisher(mavlink_key(channel.name, name),
                                                       encoding=zenoh.Encoding.APPLICATION_JSON,
                                                       congestion_control=zenoh.CongestionControl.DROP)
            channel.publishers[name] = publisher
        try:
            text = json_text.encode(payload)  # strict JSON (the payload's NaNs are null already)
        except TypeError as exc:  # orjson.JSONEncodeError: a field decoded into what JSON cannot hold
            if name not in self._unencodable:
                self._unencodable.add(name)
                log.warning("cannot publish %s as JSON (%s); skipping it (logged once)", name, exc)
            return
        publisher.put(text)

    # ------------------------------------------------------------------ MAVLink side
    def _open(self, now: float) -> None:
        if now < self._next_open:
            return
        self._next_open = now + RECONNECT_S
        try:
            self.connection = mavutil.mavlink_connection(
                self.options.mavlink, baud=self.options.baud, source_system=self.options.own_system_id,
                source_component=self.options.own_component_id, dialect="common", autoreconnect=True,
                robust_parsing=True)
            log.info("MAVLink link open: %s", self.options.mavlink)
        except Exception as exc:  # tcp refused, serial port absent: try again shortly
            log.warning("cannot open %s yet (%s); retrying", self.options.mavlink, exc)
            self.connection = None

    def _send_heartbeat(self, now: float) -> None:
        if now < self._next_heartbeat:
            return
        self._next_heartbeat = now + 1.0 / self.options.heartbeat_hz
        try:
            self.connection.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0,
                                               MAV_STATE_ACTIVE)
        except OSError as exc:  # nobody listening yet; the vehicle will hear the next one
            log.debug("heartbeat not sent: %s", exc)
            return
        with self._lock:
            for channel in self._channels.values():
                channel.counters.heartbeats_sent += 1

    def _vehicle_name(self, system_id: int) -> str:
        return self.options.vehicle or str(system_id)

    def handle(self, msg: Any, now: float) -> None:
        """Publish one received message (a pymavlink message object)."""
        name = msg.get_type()
        if name == "BAD_DATA":
            with self._lock:
                for channel in self._channels.values():
                    channel.counters.bad_data += 1
            return
        source_system, source_component = msg.get_srcSystem(), msg.get_srcComponent()
        if source_system == self.options.own_system_id and source_component == self.options.own_component_id:
            return  # our own heartbeat echoed by a broadcast or router link
        if self.options.system_id is not None and source_system != self.options.system_id:
            return
        channel = self._channel(self._vehicle_name(source_system))
        payload = message_payload(msg.to_dict(), now, source_system, source_component)
        with self._lock:
            channel.rates.add(name, now)
            channel.counters.messages += 1
            channel.counters.last_heard = now
            if name == "HEARTBEAT" and payload.get("autopilot") != MAV_AUTOPILOT_INVALID:
                channel.heartbeat = payload  # the flight controller's, not a camera's or another GCS's
            if not channel.link_was_up:
                channel.link_was_up = True
                log.info("vehicle %r heard%s (system %d)", channel.name,
                         " again" if channel.counters.link_losses else "", source_system)
        self._publish(channel, name, payload)

    def _check_silence(self, now: float) -> None:
        with self._lock:
            for channel in self._channels.values():
                last = channel.counters.last_heard
                if channel.link_was_up and last is not None and now - last >= LINK_TIMEOUT_S:
                    channel.link_was_up = False
                    channel.counters.link_losses += 1
                    log.warning("vehicle %r silent for %.1f s; still sending heartbeats", channel.name,
                                now - last)

    def poll(self, timeout: float = 0.1) -> int:
        """One turn of the loop: heartbeat when due, then the messages arriving within `timeout` s."""
        now = self.clock()
        if self.connection is None:
            self._open(now)
            if self.connection is None:
                time.sleep(min(timeout, RECONNECT_S))
                return 0
        self._send_heartbeat(now)
        handled = 0
        deadline = time.monotonic() + timeout
        while True:
            try:
                msg = self.connection.recv_msg()
            except OSError as exc:  # a serial device unplugged, a reset tcp peer
                log.warning("MAVLink link error: %s; reopening", exc)
                self._close_connection()
                return handled
            if msg is not None:
                self.handle(msg, self.clock())
                handled += 1
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            self.connection.select(min(remaining, 0.05))
        self._check_silence(self.clock())
        return handled

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.poll(0.1)

    def _close_connection(self) -> None:
        if self.connection is not None:
            try:
                self.connection.close()
            except Exception:  # pragma: no cover - closing a broken link
                pass
        self.connection = None

    def close(self) -> None:
        self._close_connection()
        with self._lock:
            channels = list(self._channels.values())
        for channel in channels:
            for entity in [*channel.entities, *channel.publishers.values()]:
                try:
                    entity.undeclare()
                except Exception:  # pragma: no cover - already gone with the session
                    pass
