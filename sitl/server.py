"""The physics server's frame loop: model + rotors + sensors + HIL link + pacing + faults + truth.

One thread does everything that touches the simulation, in a fixed order per frame, which is what
makes a lockstep run reproducible: apply queued commands, wait (for the deadline, and in lockstep for
the autopilot's answer), step the physics `steps_per_frame` times with the motor commands held, sample
the sensors, send the frame, publish truth. Zenoh callbacks run on Zenoh's threads and only enqueue.

Phases: `waiting` (no autopilot yet, or paused in lockstep after it left: the world does not move),
`freewheel` (connected, no actuator message yet: frames paced to the wall clock), `lockstep` (a frame
only after the answer to the previous one), `realtime` (paced frames, the latest commands applied; it
continues without an autopilot, the motors stop 0.2 s after the last message), `diverged` (stepping
stopped for good, status still served).
"""

from __future__ import annotations

import dataclasses
import datetime
import gc
import json
import logging
import math
import os
import queue
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mavlink_wire.spin_wait import SpinWait
from sitl import config as config_module
from sitl import faults, ground_winch, json_text, magnetic, sensors, truth, truth_status, utc, world
from sitl.config import SimConfig
from sitl.frame_hold import HoldPort
from sitl.geodesy import Geodetic, LocalFrame
from sitl.hil_link import HilLink, PollResult
from sitl.hil_protocol import (
    ActuatorControls,
    AutopilotHeartbeat,
    HilEncoder,
    MessageIntervalRequest,
    UnsupportedCommand,
)
from sitl.pacing import LockstepGate, Pacer, real_time_factor
from vehicle_model import SimulationDiverged, Wind
from vehicle_model.state import State

log = logging.getLogger("sitl.server")

WAITING = "waiting"
FREEWHEEL = "freewheel"
LOCKSTEP = "lockstep"
REALTIME = "realtime"
DIVERGED = "diverged"

MSG_ID_HIL_STATE_QUATERNION = 115
MSG_ID_HIL_GPS = 113
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED = 0, 2, 3

_IDLE_POLL_S = 0.05
_IDLE_STATUS_PERIOD_S = 0.2  # truth while the world stands still: 5 Hz, so dashboards see why
_STATUS_LOG_PERIOD_S = 10.0


@dataclass
class _RingEntry:
    """One truth sample kept for the divergence log, with what builds the model it belongs to: with the
    winch that is the model of the sample's cut (~50 us at 40 links), so it is built only for a log that
    is written, not at every frame."""

    model: Callable[[], object]
    snapshot: truth.Snapshot
    tether: truth.TetherStatus


class SimulationServer:
    """Build with a configuration, then `run()`; `stop()` (or SIGINT/SIGTERM) ends the loop."""

    def __init__(
        self, config: SimConfig, divergence_log: Path | None = None, summary_path: Path | None = None
    ) -> None:
        self.config = config
        self.model = world.build_model(config)
        # The ground winch (off by default): it owns the tether's variable length and steps the world.
        self.winch = ground_winch.GroundWinch(config, self.model) if config.winch.enabled else None
        self.ground_link = None  # the winch's and the base's MAVLink (open())
        if self.winch is None:
            self.state: State = world.initial_state(self.model, config)
        else:
            self.state = self.winch.initial_state(config, 1.0 / config.rates.physics_hz)
        self.rotors = world.build_rotors(config)
        self.motor_count = self.rotors.frame.count
        self.wind: Wind = self.model.environment.wind
        self.gravity = self.model.environment.gravity

        rates = config.rates
        self.steps = config.steps_per_frame
        self.dt = 1.0 / rates.physics_hz
        self.frame_us = config.frame_us
        self.frame_s = self.frame_us * 1e-6
        self.time_us = 0
        self.gps_interval_us = round(1e6 / rates.gps_hz)
        self.state_interval_us = round(1e6 / rates.state_hz)
        self.heartbeat_interval_us = round(1e6 / rates.heartbeat_hz)
        self.truth_interval_us = round(1e6 / rates.truth_hz)
        self.next_gps_us = self.next_state_us = self.next_heartbeat_us = self.next_truth_us = 0
        # Faster than real time, truth is thinned to the wall-clock limit (90 %: tolerate pacing jitter).
        self._truth_min_wall_s = 0.9 / rates.truth_max_wall_hz if rates.truth_max_wall_hz > 0 else 0.0
        self._last_truth_wall = -math.inf

        home = config.home
        self.local = LocalFrame(Geodetic(home.latitude_deg, home.longitude_deg, home.altitude_m))
        generators = sensors.spawn_generators(config.seed, config.sensors.instance)
        noise_free = config.sensors.noise_free
        self.imu = sensors.Imu(config.sensors.imu, generators["imu"], rates.sensor_hz, noise_free)
        # HIL_GPS.time_usec is UTC (PX4 copies it into its UTC time): the start epoch + simulation time.
        start = config.sensors.gps.utc_start
        self.utc_start = utc.parse_utc(start) if start else datetime.datetime.now(datetime.timezone.utc)
        self.utc_start_usec = utc.epoch_usec(self.utc_start)
        self.mag_config = self._magnetic_field(config)
        self.mag = sensors.Magnetometer(self.mag_config, generators["mag"], noise_free)
        self.baro = sensors.Barometer(config.sensors.baro, generators["baro"], rates.sensor_hz, noise_free)
        self.gps = sensors.Gps(
            config.sensors.gps, generators["gps"], self.local, rates.gps_hz, rates.sensor_hz, noise_free
        )
        self.encoder = HilEncoder(config.link.system_id, config.link.component_id)

        self.commands = np.zeros(self.motor_count)
        self._stopped_motors = np.zeros(self.motor_count)
        self.armed = False
        self.last_actuator_us: int | None = None
        self.actuator_timeout_us = round(config.link.actuator_timeout_s * 1e6)
        self.actuator_messages = 0
        self.last_frame_us = 0
        self.last_frame_wall = 0.0
        self.stalled = False  # the last frame was stepped without the autopilot's answer
        self.unanswered_frames = 0  # lockstep frames stepped on after the timeout, without an answer
        self.unanswered_episodes = 0
        self.autopilot_heartbeats = 0
        self._warned_no_lockstep_flag = False
        self._compute_s = 1e-4  # running mean of the frame's compute time (s)
        self._thrust = 0.0
        self._moment = np.zeros(3)
        self._applied = self._stopped_motors

        self.phase = WAITING
        self.detail = "waiting for an autopilot to connect"
        self.pacer = Pacer(self.frame_s, config.link.speed, rates.late_threshold_ms * 1e-3)
        self.gate = LockstepGate()
        self.answer_wait = SpinWait()  # how an unpaced lockstep frame waits for the autopilot's answer

        self.tether_status = truth.TetherStatus(
            attached=self.model.links > 0, original_links=self.model.links
        )
        self.events: deque[dict] = deque(maxlen=10)
        self.ring: deque[_RingEntry] = deque(maxlen=max(1, round(rates.truth_hz)))
        self.commands_in: queue.SimpleQueue[faults.Command] = queue.SimpleQueue()
        self.diverged_message = ""
        self.divergence_log = divergence_log or (
            Path(config.log.divergence_log)
            if config.log.divergence_log
            else Path(config.log.run_dir) / "divergence.jsonl"
        )
        self.summary_path = summary_path

        self._stop = threading.Event()
        self._rtf_mark = (0.0, 0)
        self.real_time_factor = 0.0
        self._first_frame_wall: float | None = None
        self._first_frame_us = 0
        self._first_frame_cpu = 0.0
        self._last_status_log = 0.0
        self._last_idle_publish = 0.0
        self._running_json = "{}"

        self.link: HilLink | None = None
        self.hold: HoldPort | None = None  # a scenario runner's frame hold (sitl/frame_hold.py)
        self._held_truth: tuple[int, bytes] | None = None  # the truth sent with a held frame
        self.zenoh_session = None
        self.truth_channel = None
        self.command_channel = None

    def _magnetic_field(self, config: SimConfig) -> config_module.MagConfig:
        """The magnetometer's field: the World Magnetic Model at home on the run's date, or as given."""
        mag = config.sensors.mag
        if mag.field_model != "wmm":
            return mag
        home = config.home
        year = utc.decimal_year(self.utc_start)
        try:
            field = magnetic.world_magnetic_model(
                home.latitude_deg, home.longitude_deg, home.altitude_m, year
            )
        except ValueError as exc:
            raise ValueError(
                f"sensors.mag.field_model 'wmm' at the date of sensors.gps.utc_start ({year:.2f}): {exc}; "
                "give a date from 2025 to 2029, or field_model = 'fixed'"
            ) from None
        log.info(
            "magnetic field at home (WMM2025, %.3f): declination %.2f deg, inclination %.2f deg, %.4f gauss",
            field.decimal_year,
            field.declination_deg,
            field.inclination_deg,
            field.intensity_gauss,
        )
        return dataclasses.replace(
            mag,
            declination_deg=field.declination_deg,
            inclination_deg=field.inclination_deg,
            strength_gauss=field.intensity_gauss,
        )

    # ================================================================== lifecycle
    def open(self) -> None:
        """Open the Zenoh session, then the HIL listener (errors propagate with the address in them).

        The "listening for the autopilot" log line comes last: when it is out, everything is up.
        """
        if self.config.zenoh.enabled:
            from sitl import zenoh_link  # imported here: a run without Zenoh never loads it

            self.zenoh_session = zenoh_link.open_session(self.config.zenoh)
            name = self.config.vehicle_name
            self.truth_channel = zenoh_link.TruthChannel(self.zenoh_session, name, self._config_json)
            self.command_channel = zenoh_link.CommandChannel(self.zenoh_session, name, self._on_command)
            where = self.config.zenoh.config_file or ", ".join(self.config.zenoh.listen) or "(no listener)"
            log.info(
                "zenoh %s session up (%s); truth on %s",
                self.config.zenoh.mode,
                where,
                zenoh_link.truth_key(name, "state"),
            )
        self._open_ground_link()
        self._warm_up()
        self._open_link()

    def _open_ground_link(self) -> None:
        """The ground hardware's MAVLink socket, when there is hardware to speak for (sitl.ground_link)."""
        components, names = [], []
        config = self.config
        if self.winch is not None and config.winch.mavlink:
            from sitl.winch_link import WinchComponent

            winch = self.winch
            components.append(WinchComponent(config.winch, config.link.system_id, self._on_winch_command,
                                             lambda: winch.reading(self.state)))
            names.append(f"winch ({config.link.system_id}, 169)")
        base = config.base
        if (self.model.tether.moving_base and base.follow_target != "off") or base.follow_target == "on":
            from sitl.base_link import BaseComponent
            from vehicle_model.base_motion import UniformBase

            motion = self.model.tether.base if self.model.tether.moving_base else UniformBase(
                start=np.array(config.tether.anchor, dtype=float))
            system_id = config_module.base_system_id(config)
            components.append(BaseComponent(base, system_id, motion, self._geodetic_of))
            names.append(f"base ({system_id}, 191) FOLLOW_TARGET at {base.follow_target_hz:g} Hz")
        if not components:
            return
        from sitl.ground_link import GroundLink

        g = config.ground_link
        self.ground_link = GroundLink(g, components)
        log.info("ground link on udp %s:%d: %s; to %s%s", *self.ground_link.address, ", ".join(names),
                 g.gcs_address, f" and the autopilot at {g.autopilot_address}" if g.autopilot_address else "")

    def _geodetic_of(self, north: float, east: float, down: float) -> tuple[float, float, float]:
        g = self.local.to_geodetic(north, east, down)
        return g.latitude_deg, g.longitude_deg, g.altitude_m

    def _open_link(self) -> None:
        link_cfg = self.config.link
        if link_cfg.hold_port:
            self.hold = HoldPort(link_cfg.host, link_cfg.hold_port)
            log.info("frames held for a scenario runner on tcp %s:%d", link_cfg.host, link_cfg.hold_port)
        self.link = HilLink(link_cfg.host, link_cfg.port, self.motor_count, link_cfg.system_id)
        log.info(
            "listening for the autopilot on tcp %s:%d (PX4 simulator protocol, MAVLink 2)", *self.link.address
        )

    def _warm_up(self) -> None:
        """Run every per-frame code path once, so first-call costs do not make the first frames late."""
        s = self.state
        zero = np.zeros(3)
        warm = HilEncoder(self.config.link.system_id, self.config.link.component_id)
        warm.hil_sensor(0, zero, zero, zero, 1000.0, 0.0, 15.0)
        warm.hil_gps(0, 3, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), 1.0, 1.0, 10)
        warm.hil_state_quaternion(0, np.array([1.0, 0, 0, 0]), zero, 0.0, 0.0, 0.0, zero, 0.0, zero)
        warm.heartbeat()
        if self.winch is None:  # the frame step as _advance calls it; the rotors are left as they were
            speeds = self.rotors.speeds
            self.model.step_frame(s, self.dt, self.steps, self.rotors, np.zeros_like(speeds))
            self.rotors.speeds = speeds
        else:
            self.winch.warm_up(s, self.dt)
        json.dumps(
            truth.state_payload(
                self.config.vehicle_name,
                self._truth_model(s),
                self._snapshot(),
                self.tether_status,
                self._run_status(),
                self._geodetic(s),
            )
        )
        # Everything allocated so far (numba, zenoh, pymavlink, the configuration) lives for the whole
        # run: move it out of the collector's reach, so a full collection never has to walk it
        # mid-frame (a walk of that heap costs milliseconds, which is frame lateness at real time).
        gc.collect()
        gc.freeze()

    def close(self) -> None:
        for channel in (self.command_channel, self.truth_channel):
            if channel is not None:
                channel.close()
        if self.zenoh_session is not None:
            try:
                self.zenoh_session.close()
            except Exception:  # pragma: no cover - closing twice
                pass
            self.zenoh_session = None
        if self.link is not None:
            self.link.close()
        if self.hold is not None:
            self.hold.close()
        if self.ground_link is not None:
            self.ground_link.close()

    def stop(self) -> None:
        self._stop.set()

    def install_signal_handlers(self) -> None:
        def handler(signum: int, _frame: object) -> None:
            log.info("signal %d: stopping", signum)
            self.stop()

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def run(self, duration_s: float | None = None) -> int:
        """Serve until stopped (or until `duration_s` of simulation time). 0, or 3 if it diverged."""
        if self.link is None:
            self.open()
        self._raise_priority()
        self._update_running_json()
        end_us = None if duration_s is None else round(duration_s * 1e6)
        try:
            while not self._stop.is_set():
                if end_us is not None and self.time_us >= end_us:
                    break
                self._apply_commands()
                self._serve_once()
        finally:
            self._final_report()
            self.close()
        return 3 if self.phase == DIVERGED else 0

    def _serve_once(self) -> None:
        """One turn of the loop on the PX4 link: a frame when one is due (other protocols override it)."""
        if self.phase in (WAITING, DIVERGED):
            self._idle()
            return
        if self._wait_for_frame():
            self._frame()
        self._status_log()

    def _raise_priority(self) -> None:
        """Opt-in real-time scheduling of this (the frame loop's) thread; Zenoh's threads keep theirs."""
        priority = self.config.rates.realtime_priority
        if priority <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            log.info("frame loop runs with SCHED_FIFO priority %d", priority)
        except (AttributeError, OSError) as exc:
            log.warning(
                "could not get real-time priority %d (%s); pacing may suffer under load", priority, exc
            )

    # ================================================================== waiting and pacing
    def _idle(self) -> None:
        """The world stands still: serve connections, commands and a slow status."""
        phase = self.phase
        self._handle(self.link.poll(_IDLE_POLL_S))
        if self.phase != phase:
            # An autopilot connected in this poll: the idle status would go out as a "running" sample
            # at the current time, before that time's first frame, in some runs and not others.
            return
        if self.ground_link is not None:
            self.ground_link.serve(self.time_us, idle=True)
        now = time.perf_counter()
        if now - self._last_idle_publish >= _IDLE_STATUS_PERIOD_S:
            self._last_idle_publish = now
            self._publish_truth(self._snapshot())

    def _wait_for_frame(self) -> bool:
        """Block until the next frame may be produced; False if the phase changed meanwhile."""
        phase = self.phase
        deadline = self.pacer.deadline()
        if deadline is not None:
            deadline -= min(2e-3, max(3e-4, 3.0 * self._compute_s))  # compute ahead, send on time
        awaiting = False  # an unpaced lockstep frame waits for the answer alone: poll before sleeping
        while not self._stop.is_set():
            now = time.perf_counter()
            need_answer = phase == LOCKSTEP and not self.gate.answered
            if not need_answer and (deadline is None or now >= deadline):
                if awaiting:
                    self.answer_wait.end()
                return True
            if need_answer:
                silent = now - self.last_frame_wall
                step_on_at = self.config.link.lockstep_timeout_s
                if silent >= step_on_at:
                    self._step_on_unanswered(silent)
                    return True
                timeout = min(_IDLE_POLL_S, step_on_at - silent)
                if deadline is None:
                    polling = self.answer_wait.spin() if awaiting else self.answer_wait.begin()
                    awaiting = True
                    if polling:
                        timeout = 0.0
            else:
                timeout = deadline - now
            self._handle(self.link.poll(timeout))
            if self.phase != phase:
                return False
            if not self.commands_in.empty():
                self._apply_commands()
                if self.phase != phase:
                    return False
        return False

    def _step_on_unanswered(self, silent: float) -> None:
        """No answer within the timeout: step on with the last commands, as Gazebo's mavlink_interface
        does after its 1 s poll timeout (PX4 answers only when its outputs update, so an answer can
        go missing). Each such frame is counted; the ESC timeout still stops motors nobody commands."""
        self.unanswered_frames += 1
        if not self.stalled:
            self.stalled = True
            self.unanswered_episodes += 1
            self.detail = (
                f"lockstep: no answer from the autopilot for {silent:.1f} s; stepping on without it "
                f"(one frame per {self.config.link.lockstep_timeout_s:g} s until it answers)"
            )
            log.warning("%s (simulation time %.3f s)", self.detail, self.time_us * 1e-6)
            self._event("autopilot silent in lockstep: stepping on without its answer")

    def _enter(self, phase: str, detail: str) -> None:
        if phase != self.phase:
            log.info("%s -> %s: %s", self.phase, phase, detail)
        self.phase = phase
        self.detail = detail
        speed = self.config.link.speed
        if phase == FREEWHEEL:
            self.pacer.speed = speed if speed > 0 else 1.0  # never race ahead of a booting autopilot
        elif phase == REALTIME:
            self.pacer.speed = speed if speed > 0 else 1.0
        elif phase == LOCKSTEP:
            self.pacer.speed = speed
        self.pacer.restart(time.perf_counter())

    # ================================================================== link events
    def _handle(self, result: PollResult) -> None:
        link = self.link
        for event in result.events:
            if isinstance(event, ActuatorControls):
                self._on_actuators(event)
            elif isinstance(event, MessageIntervalRequest):
                self._on_message_interval(event)
            elif isinstance(event, UnsupportedCommand):
                link.send(
                    self.encoder.command_ack(
                        event.command, MAV_RESULT_UNSUPPORTED, event.source_system, event.source_component
                    )
                )
            elif isinstance(event, AutopilotHeartbeat):
                self.autopilot_heartbeats += 1
        if result.disconnected:
            self._on_disconnect()
        if result.connected:
            self._on_connect()

    def _on_connect(self) -> None:
        self.stalled = False
        self.gate = LockstepGate()
        self._warned_no_lockstep_flag = False
        if self.phase == DIVERGED:
            return
        self.next_heartbeat_us = self.time_us  # greet the new autopilot with the next frame
        self._enter(
            FREEWHEEL,
            f"autopilot connected from {self.link.peer}; freewheeling until its first HIL_ACTUATOR_CONTROLS",
        )
        self._event("autopilot connected")

    def _on_disconnect(self) -> None:
        self._event("autopilot disconnected")
        if self.phase in (DIVERGED, WAITING):
            return
        if self.phase == LOCKSTEP or self.config.link.lockstep == "on":
            self.commands = np.zeros(self.motor_count)
            self._enter(WAITING, "lockstep autopilot disconnected: paused until one connects")
        else:
            self._enter(
                REALTIME,
                "autopilot disconnected: stepping in real time, motors stop after "
                f"{self.config.link.actuator_timeout_s:g} s",
            )

    def _on_actuators(self, event: ActuatorControls) -> None:
        self.commands = event.commands
        self.armed = event.armed
        self.last_actuator_us = self.time_us
        self.actuator_messages += 1
        mode = self.config.link.lockstep
        if self.phase == FREEWHEEL:
            lockstep = mode == "on" or (mode == "auto" and event.lockstep)
            if lockstep:
                self._enter(LOCKSTEP, "lockstep: one frame per answer from the autopilot")
                self.gate.on_actuator(event.time_usec, self.last_frame_us)
            else:
                self._enter(REALTIME, "real time: frames paced to the wall clock, latest commands applied")
        elif self.phase == LOCKSTEP:
            self.gate.on_actuator(event.time_usec, self.last_frame_us)
            if self.stalled and self.gate.answered:
                self.stalled = False
                self.detail = "lockstep: the autopilot answers again"
                log.warning("%s (%d frames stepped without an answer so far)", self.detail,
                            self.unanswered_frames)
                self._event("autopilot answers again")
        if mode == "on" and not event.lockstep and not self._warned_no_lockstep_flag:
            self._warned_no_lockstep_flag = True
            log.warning("lockstep forced on, but the autopilot does not set the lockstep flag")

    def _on_message_interval(self, event: MessageIntervalRequest) -> None:
        defaults = {
            MSG_ID_HIL_STATE_QUATERNION: self.config.rates.state_hz,
            MSG_ID_HIL_GPS: self.config.rates.gps_hz,
        }
        result = MAV_RESULT_UNSUPPORTED
        if event.message_id in defaults:
            interval = event.interval_us
            if interval == 0:
                interval = 1e6 / defaults[event.message_id]
            if interval < 0:
                interval_us = 2**62  # off
                result = MAV_RESULT_ACCEPTED
            elif math.isfinite(interval) and interval > 0:
                interval_us = max(self.frame_us, round(interval))
                result = MAV_RESULT_ACCEPTED
            else:
                result = MAV_RESULT_DENIED
            if result == MAV_RESULT_ACCEPTED:
                if event.message_id == MSG_ID_HIL_STATE_QUATERNION:
                    self.state_interval_us = interval_us
                    self.next_state_us = self.time_us
                else:
                    self.gps_interval_us = interval_us
                    self.next_gps_us = self.time_us
                log.info(
                    "message %d interval set to %s us",
                    event.message_id,
                    "off" if interval < 0 else interval_us,
                )
        self.link.send(
            self.encoder.command_ack(
                MAV_CMD_SET_MESSAGE_INTERVAL, result, event.source_system, event.source_component
            )
        )

    # ================================================================== one frame
    def _frame(self) -> None:
        """Compute the next frame, hold it until its deadline (when paced), send it, publish truth.

        The frame is computed a little ahead of its deadline (`_lead_s`, a few times the measured compute
        time), so what goes out on time is the send, not the physics; the autopilot's answer to the
        previous frame normally arrives well before that and is applied.
        """
        started = time.perf_counter()
        data = self._compute_frame()
        if data is None:
            return
        done = time.perf_counter()
        self._compute_s += 0.05 * ((done - started) - self._compute_s)
        deadline = self.pacer.deadline()
        while deadline is not None and not self._stop.is_set():
            remaining = deadline - time.perf_counter()
            if remaining <= 0.0:
                break
            self._handle(self.link.poll(remaining))
        self._send_frame(data)

    def _advance(self, u: np.ndarray, frame_us: int, steps: int) -> np.ndarray | None:
        """Step the world one frame of `frame_us` in `steps` RK4 steps, the motor commands `u` held.

        The one piece of stepping every protocol shares (PX4's HIL and ArduPilot's JSON). Returns the
        frame's specific force in the body (m/s^2, FRD): the mean acceleration minus gravity, what an
        integrating (delta-velocity) IMU measures; None if the state diverged.
        """
        state = self.state
        velocity_before = state.velocity.copy()
        step = None if self.winch is None else self.winch.step  # the winch steps the tether
        dt = self.dt if (frame_us, steps) == (self.frame_us, self.steps) else frame_us * 1e-6 / steps
        try:
            state, thrust, moment = self.model.step_frame(state, dt, steps, self.rotors, u, step)
        except SimulationDiverged as exc:
            self._diverge(exc)
            return None
        except ValueError as exc:  # the winch reeled the tether in to the drum
            if self.winch is None:
                raise
            self._diverge(SimulationDiverged(str(exc), self.state.time))
            return None
        self.state = state
        self.time_us += frame_us
        self._thrust, self._moment, self._applied = thrust, moment, u
        return sensors.frame_specific_force(
            state.attitude, velocity_before, state.velocity, frame_us * 1e-6, self.gravity
        )

    def _compute_frame(self) -> bytes | None:
        """Step the physics one sensor frame and encode what is due; None if the state diverged."""
        if self.last_actuator_us is None or self.time_us - self.last_actuator_us > self.actuator_timeout_us:
            u = self._stopped_motors  # no autopilot, or ESCs timed out
        else:
            u = self.commands
        specific_force = self._advance(u, self.frame_us, self.steps)
        if specific_force is None:
            return None
        state, rotors, model = self.state, self.rotors, self.model
        t_us = self.time_us
        attitude = state.attitude
        speeds = rotors.speeds
        imu = self.imu.sample(specific_force, state.body_rates, float(speeds @ speeds) / len(speeds))
        mag = self.mag.sample(attitude)
        baro = self.baro.sample(self.config.home.altitude_m - float(state.position[2]))
        enc = self.encoder
        parts = [
            enc.hil_sensor(
                t_us, imu.accel, imu.gyro, mag, baro.pressure_hpa, baro.altitude_m, baro.temperature_c
            )
        ]
        gps = self.gps
        if gps.delay_frames:
            gps.record(state.position, state.velocity)
        if t_us >= self.next_gps_us:
            self.next_gps_us = _next_due(self.next_gps_us, self.gps_interval_us, t_us)
            fix = gps.sample(t_us * 1e-6, state.position, state.velocity)
            parts.append(
                enc.hil_gps(
                    self.utc_start_usec + t_us,
                    fix.fix_type,
                    fix.latitude_deg,
                    fix.longitude_deg,
                    fix.altitude_m,
                    fix.velocity_ned,
                    fix.eph_m,
                    fix.epv_m,
                    fix.satellites,
                )
            )
        if t_us >= self.next_state_us:
            self.next_state_us = _next_due(self.next_state_us, self.state_interval_us, t_us)
            g = self.local.to_geodetic(
                float(state.position[0]), float(state.position[1]), float(state.position[2])
            )
            air = state.velocity - model.wind_at(state.time)
            parts.append(
                enc.hil_state_quaternion(
                    t_us,
                    truth.quaternion_from_rotation(attitude),
                    state.body_rates,
                    g.latitude_deg,
                    g.longitude_deg,
                    g.altitude_m,
                    state.velocity,
                    float(np.linalg.norm(air)),
                    specific_force,
                )
            )
        if t_us >= self.next_heartbeat_us:
            self.next_heartbeat_us = _next_due(self.next_heartbeat_us, self.heartbeat_interval_us, t_us)
            parts.append(enc.heartbeat())
        return b"".join(parts)

    def _send_frame(self, data: bytes) -> None:
        t_us = self.time_us
        if self.hold is not None and t_us >= self.hold.until_us:
            self.hold.hold(t_us, self._truth_of_held_frame(), self._serve_while_held, self._stop.is_set)
        self.link.send(data)
        now = time.perf_counter()
        self.pacer.record(now, count_lateness=self.phase != LOCKSTEP)
        self.gate.frame_sent()
        self.last_frame_us = t_us
        self.last_frame_wall = now
        self._after_frame(now, self.frame_us)

    def _after_frame(self, now: float, frame_us: int) -> None:
        """Bookkeeping every protocol shares once a frame is out: run figures and truth when due."""
        t_us = self.time_us
        if self._first_frame_wall is None:
            self._first_frame_wall, self._first_frame_us = now, t_us - frame_us
            self._first_frame_cpu = time.process_time()
            self._rtf_mark = (now, t_us)
        if t_us >= self.next_truth_us:
            self.next_truth_us = _next_due(self.next_truth_us, self.truth_interval_us, t_us)
            # Thin out only when running faster than real time on purpose; a real-time loop that
            # catches up after a hiccup publishes every sample. A runner holding frames gets them all.
            fast = self.pacer.speed <= 0.0 or self.pacer.speed > 1.0  # unpaced (--speed 0), or sped up
            publish = not fast or now - self._last_truth_wall >= self._truth_min_wall_s
            if publish:
                self._last_truth_wall = now
            held = self._held_truth
            if held is not None and held[0] == t_us:  # taken before the frame was held: as the runner saw it
                if publish:
                    self._publish(held[1])
            else:
                snap = self._snapshot()
                self._keep_in_ring(snap)
                if self.hold is not None:
                    truth_json = self._truth_json(snap)
                    self.hold.send_truth(t_us, truth_json)
                    if publish:
                        self._publish(truth_json)
                elif publish:
                    self._publish_truth(snap)
        if self.ground_link is not None:
            self.ground_link.serve(t_us)

    # ================================================================== truth
    def _keep_in_ring(self, snap: truth.Snapshot) -> None:
        """A truth sample into the last second the divergence log keeps (its model built only then)."""
        self.ring.append(_RingEntry(self._model_builder(snap.state), snap, _copy_tether(self.tether_status)))

    def _truth_model(self, state: State) -> object:
        """The model whose cut matches `state`: with the winch, the present length's."""
        return self.model if self.winch is None else self.winch.model_of(state)

    def _model_builder(self, state: State) -> Callable[[], object]:
        """`_truth_model(state)` for later: what it would build now (the winch's tether of this moment)."""
        if self.winch is None:
            model = self.model
            return lambda: model
        tether = self.winch.tether
        return lambda: tether.model_of(state)

    def _snapshot(self) -> truth.Snapshot:
        rotors = self.rotors
        return truth.Snapshot(
            self.time_us,
            self.state.copy(),
            float(self._thrust),
            np.array(self._moment),
            np.array(self._applied),
            rotors.speeds.copy(),
            rotors.thrusts(),
            rotors.health,
            self.model.wind_at(self.state.time).copy(),
            None if self.winch is None else self.winch.reading(self.state).as_dict(),
        )

    def _run_status(self) -> truth.RunStatus:
        now = time.perf_counter()
        mark_wall, mark_us = self._rtf_mark
        if now - mark_wall >= 1.0 and self._first_frame_wall is not None:
            self.real_time_factor = real_time_factor((self.time_us - mark_us) * 1e-6, now - mark_wall)
            self._rtf_mark = (now, self.time_us)
        pacing = self.pacer.stats.as_dict()
        pacing.update(
            {
                "speed": self.config.link.speed,
                "lockstep": self.phase == LOCKSTEP,
                "real_time_factor": self.real_time_factor,
                "sim_minus_wall_ms": self.pacer.sim_minus_wall_s(now) * 1e3
                if self.phase in (FREEWHEEL, REALTIME)
                else 0.0,
                "stale_answers": self.gate.stale_answers,
                "unanswered_frames": self.unanswered_frames,
            }
        )
        link = self.link
        if link is None:
            return truth.RunStatus(self.phase, self.detail, "none", pacing, {}, {}, [])
        link_status = {
            "connected": link.connected,
            "connections": link.connections,
            "armed": self.armed,
            "actuator_messages": self.actuator_messages,
            "autopilot_heartbeats": self.autopilot_heartbeats,
            "dropped_frames": link.dropped_messages,
            "refused_connections": link.refused_connections,
            "issues": link.issues,
            "stalled": self.stalled,
        }
        gps_out = self.gps.in_outage(self.time_us * 1e-6)
        fault_status = {
            "motor_health": [float(h) for h in self.rotors.health],
            "gps_outage": gps_out,
            "tether": (
                "broken"
                if not self.tether_status.attached and self.tether_status.original_links
                else "snagged"
                if self.tether_status.snagged
                else "attached"
                if self.tether_status.attached
                else "none"
            ),
        }
        status = {
            WAITING: "waiting",
            FREEWHEEL: "running",
            LOCKSTEP: "running",
            REALTIME: "running",
            DIVERGED: "diverged",
        }[self.phase]
        if self.phase == WAITING and self.time_us > 0:
            status = "paused"
        mode = {WAITING: "none", DIVERGED: "none"}.get(self.phase, self.phase)
        return truth.RunStatus(
            status, self.detail, mode, pacing, link_status, fault_status, list(self.events)
        )

    def _geodetic(self, state: State) -> tuple[float, float, float]:
        g = self.local.to_geodetic(
            float(state.position[0]), float(state.position[1]), float(state.position[2])
        )
        return g.latitude_deg, g.longitude_deg, g.altitude_m

    def _publish_truth(self, snap: truth.Snapshot) -> None:
        if self.truth_channel is not None:
            self._publish(lambda: self._truth_json(snap))  # built only if a subscriber takes it

    def _truth_json(self, snap: truth.Snapshot) -> bytes:
        payload = truth.state_payload(
            self.config.vehicle_name,
            self._truth_model(snap.state),
            snap,
            self.tether_status,
            self._run_status(),
            self._geodetic(snap.state),
        )
        return json_text.encode(payload)  # strict JSON: a NaN would go out as null

    def _publish(self, truth_json: bytes | Callable[[], bytes]) -> None:
        """A truth sample out (the bytes, or what builds them), and beside it the run status when due
        (sitl/truth_status.py)."""
        if self.truth_channel is None:
            return
        name, time_s = self.config.vehicle_name, self.time_us * 1e-6
        try:
            self.truth_channel.publish(
                truth_json, (self.phase, self.detail),
                lambda rate: truth_status.status_payload(name, time_s, self._run_status(), rate),
            )
        except Exception as exc:  # pragma: no cover - a Zenoh hiccup must not stop the physics
            log.warning("truth publish failed: %s", exc)

    # ================================================================== the frame hold
    def _truth_of_held_frame(self) -> bytes:
        """The truth of the frame about to be held, for the runner. When the frame is due a sample, this
        is that sample (its ring entry taken now); `_after_frame` then publishes the same bytes."""
        t_us = self.time_us
        snap = self._snapshot()
        if t_us >= self.next_truth_us:
            self._keep_in_ring(snap)
        payload = self._truth_json(snap)
        self._held_truth = (t_us, payload)
        return payload

    def _serve_while_held(self) -> None:
        """What the lockstep wait serves while a runner acts on a held frame: the autopilot link, and the
        faults it queued (applied after the frame's physics, before the next frame's: as before the hold)."""
        self._handle(self.link.poll(0.0))
        if not self.commands_in.empty():
            self._apply_commands()

    # ================================================================== divergence
    def _diverge(self, exc: SimulationDiverged) -> None:
        self.diverged_message = str(exc)
        path = self._write_divergence_log()
        self._enter(
            DIVERGED, f"{exc}; stepping stopped" + (f"; last second of truth in {path}" if path else "")
        )
        log.error(
            "simulation diverged: %s. Stepping stopped; the server keeps serving status.%s",
            exc,
            f" The last second of truth is in {path}" if path else "",
        )
        self._event(f"diverged: {exc}")
        status = self._truth_json(self._snapshot())
        self._publish(status)
        if self.hold is not None:  # the samples up to here, and the status that says why it stopped
            self.hold.send_truth(self.time_us, status)
            self.hold.flush()

    def _write_divergence_log(self) -> Path | None:
        path = self.divergence_log
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            status = truth.RunStatus("diverged", self.diverged_message, "none")
            with open(path, "w", encoding="utf-8") as handle:
                for entry in self.ring:
                    payload = truth.state_payload(
                        self.config.vehicle_name,
                        entry.model(),
                        entry.snapshot,
                        entry.tether,
                        status,
                        self._geodetic(entry.snapshot.state),
                    )
                    handle.write(json.dumps(payload) + "\n")
        except OSError as exc:
            log.error("could not write the divergence log %s: %s", path, exc)
            return None
        return path

    # ================================================================== commands and faults
    def _on_command(self, leaf: str, payload: bytes) -> tuple[bool, str]:
        """Zenoh thread: check and enqueue."""
        if leaf not in ("fault", "wind"):
            return False, f"unknown command key '{leaf}': expected 'fault' or 'wind'"
        try:
            command = faults.parse(payload, default_kind="wind" if leaf == "wind" else None)
        except ValueError as exc:
            return False, str(exc)
        self.commands_in.put(command)
        return True, f"queued {faults.to_json(command)}"

    def inject(self, command: faults.Command) -> None:
        """Queue a command from this process (tests, scripts)."""
        self.commands_in.put(command)

    def _apply_commands(self) -> None:
        while True:
            try:
                command = self.commands_in.get_nowait()
            except queue.Empty:
                return
            try:
                text = self._apply(command)
                log.warning("fault/command applied at t = %.3f s: %s", self.time_us * 1e-6, text)
                self._event(text)
            except ValueError as exc:
                log.warning("command %s not applied: %s", faults.to_json(command), exc)
                self._event(f"rejected {faults.NAMES[type(command)]}: {exc}")
            self._update_running_json()

    def _apply(self, command: faults.Command) -> str:
        now_s = self.time_us * 1e-6
        if isinstance(command, faults.MotorFailure):
            if command.motor > self.motor_count:
                raise ValueError(f"motor must be 1..{self.motor_count}, got {command.motor}")
            self.rotors.set_health(command.motor - 1, command.factor)
            return f"motor {command.motor} thrust x {command.factor:g}"
        if isinstance(command, faults.GpsLoss):
            self.gps.forced_outage_until = (
                math.inf if command.duration_s is None else now_s + command.duration_s
            )
            return "GPS lost" + (f" for {command.duration_s:g} s" if command.duration_s is not None else "")
        if isinstance(command, faults.GpsRestore):
            self.gps.forced_outage_until = None
            return "GPS restored"
        if isinstance(command, (faults.WindChange, faults.WindGust)):
            self.wind = world.wind_after(self.wind, command, self.state.time)
            self.model = world.with_wind(self.model, self.wind)
            if self.winch is not None:
                self.winch.with_wind(self.wind)
            if isinstance(command, faults.WindChange):
                return f"wind mean now {list(command.mean)} m/s"
            return f"gust {list(command.amplitude)} m/s over {command.duration_s:g} s"
        if isinstance(command, (faults.TetherSnag, faults.TetherBreak)) and self.winch is not None:
            raise ValueError("tether snag and break are not simulated with the winch (winch.enabled)")
        if isinstance(command, faults.TetherSnag):
            if not self.tether_status.attached or self.model.links == 0:
                raise ValueError("no attached tether to snag")
            self.model, self.state = world.snag(self.model, self.state, command.node)
            self.tether_status.snagged = True
            self.tether_status.snag_node = self.model.links
            anchor = self.model.tether.anchor.round(3).tolist()
            return f"tether snagged at node {self.model.links}, anchored at {anchor}"
        if isinstance(command, faults.TetherBreak):
            if not self.tether_status.attached or self.model.links == 0:
                raise ValueError("no attached tether to break")
            self.model, self.state = world.detach(self.model, self.state)
            self.tether_status.attached = False
            return "tether broke at the vehicle"
        raise ValueError(f"unsupported command {command!r}")  # pragma: no cover

    def _on_winch_command(self, instance: float, action: float, length: float, rate: float) -> str:
        """MAV_CMD_DO_WINCH from the winch's link (main thread): the new command, or WinchRefused."""
        text = self.winch.do_winch(self.state, instance, action, length, rate)
        log.info("winch command at t = %.3f s: %s", self.time_us * 1e-6, text)
        self._event(text)
        return text

    def _event(self, text: str) -> None:
        self.events.append({"time": self.time_us * 1e-6, "text": text})

    # ================================================================== config query and reports
    def _update_running_json(self) -> None:
        """The config query's answer, rebuilt on the main thread whenever the world changes."""
        data = {
            "schema": "tethersim.truth.config/1",
            "vehicle": self.config.vehicle_name,
            "config": config_module.to_dict(self.config),
            "running": {
                "wind_mean": self.wind.mean.tolist(),
                "gust": None
                if self.wind.gust is None
                else {
                    "start": self.wind.gust.start,
                    "duration": self.wind.gust.duration,
                    "amplitude": self.wind.gust.amplitude.tolist(),
                },
                "tether_links": self._truth_model(self.state).links,
                "tether_attached": self.tether_status.attached,
                "tether_snagged": self.tether_status.snagged,
                "anchor": None
                if self.model.tether.anchor is None or not self.model.links
                else self.model.anchor_at(self.state.time)[0].tolist(),
                "motor_health": self.rotors.health.tolist(),
                "motor_count": self.motor_count,
                "utc_start": self.utc_start.isoformat(),
                "magnetic_field": {
                    "model": self.config.sensors.mag.field_model,
                    "declination_deg": self.mag_config.declination_deg,
                    "inclination_deg": self.mag_config.inclination_deg,
                    "intensity_gauss": self.mag_config.strength_gauss,
                },
            },
        }
        self._running_json = json.dumps(data)

    def _config_json(self) -> str:
        return self._running_json  # one atomic reference read: safe from the Zenoh thread

    def summary(self) -> dict:
        wall = (self.last_frame_wall - self._first_frame_wall) if self._first_frame_wall is not None else 0.0
        sim = (self.time_us - self._first_frame_us) * 1e-6 if self._first_frame_wall is not None else 0.0
        return {
            "phase": self.phase,
            "simulation_time_s": self.time_us * 1e-6,
            "real_time_factor_overall": real_time_factor(sim, wall),
            "wall_time_s": wall,
            # CPU seconds of this process (all threads, user + system) since the first frame: what the
            # server costs, independent of what else runs on the machine.
            "cpu_time_s": time.process_time() - self._first_frame_cpu if self._first_frame_wall else 0.0,
            "frames": self.pacer.stats.frames,
            "pacing": self.pacer.stats.as_dict(),
            "actuator_messages": self.actuator_messages,
            "stale_answers": self.gate.stale_answers,
            "unanswered_frames": self.unanswered_frames,
            "unanswered_episodes": self.unanswered_episodes,
            # unpaced lockstep: answers caught while polling, and waits that slept (mavlink_wire.spin_wait)
            "answer_waits": {"polled": self.answer_wait.spun, "slept": self.answer_wait.slept},
            "link_issues": self.link.issues if self.link else {},
            "connections": self.link.connections if self.link else 0,
            # a scenario runner's frame hold: frames held for it, and the wall time they waited for it
            "frame_hold": None if self.hold is None else {"holds": self.hold.holds,
                                                          "held_s": round(self.hold.held_s, 3)},
            "diverged": self.diverged_message or None,
        }

    def _status_log(self) -> None:
        now = time.perf_counter()
        if now - self._last_status_log < _STATUS_LOG_PERIOD_S:
            return
        self._last_status_log = now
        stats = self.pacer.stats
        log.info(
            "t = %.1f s, %s, rtf %.2f, frames %d, late %d, worst lateness %.2f ms, issues %s",
            self.time_us * 1e-6,
            self.phase,
            self._run_status().pacing["real_time_factor"],
            stats.frames,
            stats.late_frames,
            stats.worst_lateness_s * 1e3,
            self.link.issues,
        )

    def _final_report(self) -> None:
        summary = self.summary()
        log.info("stopped: %s", json.dumps(summary))
        if self.summary_path is not None:
            try:
                self.summary_path.parent.mkdir(parents=True, exist_ok=True)
                self.summary_path.write_text(json.dumps(summary, indent=1), encoding="utf-8")
            except OSError as exc:
                log.error("could not write the summary %s: %s", self.summary_path, exc)


def _next_due(due_us: int, interval_us: int, now_us: int) -> int:
    """The next due time after `now_us`, on the interval grid unless it fell behind."""
    due_us += interval_us
    return due_us if due_us > now_us else now_us + interval_us


def _copy_tether(status: truth.TetherStatus) -> truth.TetherStatus:
    return truth.TetherStatus(status.attached, status.snagged, status.snag_node, status.original_links)
