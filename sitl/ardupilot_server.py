"""`tethersim sim --protocol ardupilot-json`: the physics server as a backend of ArduPilot's JSON SITL.

The world, its stepping, faults, wind, the tether and the Zenoh truth are the PX4 server's
(`sitl.server.SimulationServer`, whose `_advance` steps both protocols); only the link differs.
ArduPilot sends a servo packet over UDP to port 9002 and waits for the answer (it is the lockstep
master, `JSON::recv_fdm` blocks), so frames follow its packets, by frame_count:

- a new count steps the world 1 / frame_rate and answers;
- the same count again (ArduPilot re-sends when an answer went missing) answers again, unchanged;
- a smaller count (ArduPilot restarted) restarts the world from its initial state, then steps.

Malformed packets (wrong magic, wrong length, frame_rate 0, absurd motor PWM) are counted by kind
and ignored with a log line; the answer always goes to the packet's sender.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections import Counter

import numpy as np

from sitl import ardupilot_json as protocol
from sitl import truth, world
from sitl.config import SimConfig
from sitl.server import DIVERGED, LOCKSTEP, WAITING, SimulationServer

log = logging.getLogger("sitl.ardupilot")

_IDLE_POLL_S = 0.05
_IDLE_STATUS_PERIOD_S = 0.2
_SILENT_AFTER_S = 2.0  # no packet for this long: ArduPilot is considered gone (for the status only)
_RPM_PER_RAD_S = 60.0 / (2.0 * np.pi)


class JsonLink:
    """The UDP socket: packets in from whoever sends, answers back to the sender."""

    def __init__(self, host: str, port: int) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            message = f"cannot listen on udp {host}:{port} for ArduPilot: {exc.strerror}"
            raise OSError(exc.errno, message) from None
        self._sock.setblocking(False)
        self.address = self._sock.getsockname()
        self.peer: tuple[str, int] | None = None
        self.connections = 0  # distinct senders seen, one after the other
        self.last_receive = 0.0
        self.dropped_messages = 0
        self.refused_connections = 0
        self.issues: Counter[str] = Counter()

    @property
    def connected(self) -> bool:
        return self.peer is not None and time.perf_counter() - self.last_receive < _SILENT_AFTER_S

    def receive(self, timeout: float) -> list[tuple[bytes, tuple[str, int]]]:
        """The next datagram (in lockstep there is one at a time; a backlog is read one per call)."""
        ready, _, _ = select.select([self._sock], [], [], max(0.0, timeout))
        if not ready:
            return []
        try:
            data, sender = self._sock.recvfrom(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:  # e.g. ICMP port unreachable from an earlier answer: not fatal
            log.debug("udp receive: %s", exc)
            return []
        self.last_receive = time.perf_counter()
        return [(data, sender)]

    def send(self, data: bytes, to: tuple[str, int]) -> None:
        try:
            self._sock.sendto(data, to)
        except OSError as exc:
            self.dropped_messages += 1
            log.debug("udp send to %s: %s", to, exc)

    def close(self) -> None:
        self._sock.close()


class ArduPilotJsonServer(SimulationServer):
    """The same world as the PX4 server, served to ArduPilot's JSON SITL."""

    def __init__(self, config: SimConfig, **kwargs) -> None:
        super().__init__(config, **kwargs)
        self.motor_map = protocol.motor_map(self.rotors.frame)
        self.decoder = protocol.ServoDecoder(len(self.motor_map))
        self._initial_state = self.state.copy()
        self.last_frame_count: int | None = None
        self.repeated_frames = 0
        self.lost_frames = 0
        self.world_resets = 0
        self._answer = b""
        self.pacer.speed = 0.0  # ArduPilot paces itself (SIM_SPEEDUP); we answer as fast as we can
        self._logged_issues: Counter[str] = Counter()

    # ------------------------------------------------------------------ link
    def _open_link(self) -> None:
        link_cfg = self.config.link
        self.link = JsonLink(link_cfg.host, link_cfg.port)
        log.info(
            "listening for the autopilot on udp %s:%d (ArduPilot JSON SITL: servo packets in, JSON out)",
            *self.link.address,
        )

    def _serve_once(self) -> None:
        """Answer the servo packets that arrived; the loop around it is the PX4 server's."""
        packets = self.link.receive(_IDLE_POLL_S)
        for data, sender in packets:
            self._on_packet(data, sender)
        if not packets:
            self._idle_status()
        self._status_log()

    def _idle_status(self) -> None:
        now = time.perf_counter()
        if self.phase == LOCKSTEP and not self.link.connected:
            self._enter(WAITING, "ArduPilot silent: waiting for its next servo packet")
        if now - self._last_idle_publish >= _IDLE_STATUS_PERIOD_S:
            self._last_idle_publish = now
            self._publish_truth(self._snapshot())

    # ------------------------------------------------------------------ frames
    def _on_packet(self, data: bytes, sender: tuple[str, int]) -> None:
        packet, why = self.decoder.decode(data)
        self.link.issues = dict(self.decoder.issues)
        if packet is None:
            self._log_bad(why, sender)
            return
        if sender != self.link.peer:
            self.link.peer = sender
            self.link.connections += 1
            self._event(f"ArduPilot at {sender[0]}:{sender[1]}")
            log.info("servo packets from %s:%d (%d-channel packets)", *sender, len(packet.pwm))
        if self.phase == WAITING:
            self._enter(LOCKSTEP, "ArduPilot JSON lockstep: one frame per new frame_count")
            self.pacer.speed = 0.0
        self.actuator_messages += 1
        count = packet.frame_count
        last = self.last_frame_count
        if last is not None and count == last and self._answer:
            self.repeated_frames += 1  # ArduPilot missed our answer and asks again: same frame
            self.link.send(self._answer, sender)
            return
        if last is not None and count < last:
            self._reset_world(last, count)
        elif last is not None and count > last + 1:
            self.lost_frames += count - last - 1
        self.last_frame_count = count
        if self.phase == DIVERGED:
            if self._answer:
                self.link.send(self._answer, sender)  # the last state, so ArduPilot does not hang
            return
        commands = protocol.motor_commands(packet, self.motor_map)
        self.commands = commands
        self.armed = bool(np.any(commands > 0.0))
        frame_us = max(1, round(1e6 / packet.frame_rate))
        steps = max(1, round(frame_us * self.config.rates.physics_hz / 1e6))
        specific_force = self._advance(commands, frame_us, steps)
        if specific_force is None:
            return
        self._answer = self._encode(specific_force)
        self.link.send(self._answer, sender)
        now = time.perf_counter()
        self.pacer.record(now, count_lateness=False)
        self.last_frame_us = self.time_us
        self.last_frame_wall = now
        self._after_frame(now, frame_us)

    def _encode(self, specific_force: np.ndarray) -> bytes:
        state = self.state
        attitude = state.attitude
        height = -float(state.position[2])
        return protocol.encode_state(
            self.time_us * 1e-6,
            state.body_rates,
            specific_force,
            state.position,
            state.velocity,
            truth.quaternion_from_rotation(attitude),
            rangefinder_m=protocol.downward_range(attitude, height),
            apparent_wind=protocol.apparent_wind(attitude, state.velocity, self.model.wind_at(state.time)),
            rpm=self.rotors.speeds * self.config.rotors.max_speed_rad_s * _RPM_PER_RAD_S,
        )

    def _reset_world(self, last: int, count: int) -> None:
        """ArduPilot restarted (frame_count went back): the world starts again from its initial state."""
        config = self.config
        self.model = world.build_model(config)
        self.state = self._initial_state.copy()
        self.rotors = world.build_rotors(config)
        self.wind = self.model.environment.wind
        self.tether_status = truth.TetherStatus(
            attached=self.model.links > 0, original_links=self.model.links
        )
        self.time_us = 0
        self.next_truth_us = 0
        self.world_resets += 1
        self._answer = b""
        text = f"frame_count went back from {last} to {count}: ArduPilot restarted, world reset"
        log.warning("%s", text)
        self._event(text)
        self._update_running_json()

    def _log_bad(self, why: str, sender: tuple[str, int]) -> None:
        """One line per kind, then one every 100: bad input must be visible but cannot flood the log."""
        n = self.decoder.issues[self.decoder.last_issue]
        if n == 1 or n % 100 == 0:
            log.warning(
                "servo packet from %s:%d ignored (%s: %s); %d of this kind so far",
                *sender, self.decoder.last_issue, why, n,
            )

    def summary(self) -> dict:
        data = super().summary()
        data.update(
            {
                "protocol": "ardupilot-json",
                "servo_packets": self.actuator_messages,
                "repeated_frames": self.repeated_frames,
                "lost_frames": self.lost_frames,
                "world_resets": self.world_resets,
                "bad_packets": dict(self.decoder.issues),
            }
        )
        return data
