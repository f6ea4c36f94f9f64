"""Sitl mode: the whole stack in lockstep, the runner as a scripted ground station over real MAVLink.

The physics server and the autopilot run as child processes (scenarios/stack.py) and talk directly;
the server holds its frames for the runner (sitl/frame_hold.py). At every frame that carries a truth
sample the runner evaluates the timeline on that frame's truth, which comes with the held frame,
sends what it asks for over MAVLink (scenarios/gcs.py) or Zenoh (faults), then releases the frames
up to the next one the timeline may act on: where time alone decides (a hold running, an `at` not
come: Timeline.needs_observation) the server runs through without stopping. Decisions therefore
depend only on simulated time and state: with the same seed two runs give the same time series,
byte for byte. The time series is the server's truth (every sample, over the hold); the mode column
comes from the autopilot's heartbeats, put on the simulated clock.
"""

from __future__ import annotations

import logging
import math
import selectors
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot_bridge.face_ardupilot import ALIASES as ARDUPILOT_ALIASES
from scenarios import stack as stack_module
from scenarios.gcs import RESULT_NAMES, GroundStation
from scenarios.hold_client import HoldClient
from scenarios.recording import Recording, Sample, on_ground
from scenarios.server_channel import ServerChannel
from scenarios.spec import PARAM_SPECS, Scenario
from scenarios.timeline import Timeline
from sitl import faults, json_text
from sitl.frame_hold import HELD, TRUTH
from sitl.geodesy import Geodetic, LocalFrame

log = logging.getLogger("scenarios.sitl")
MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_NAV_TAKEOFF, MAV_CMD_DO_SET_MODE = 400, 22, 176
MAV_CMD_DO_REPOSITION, MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE = 192, 511, 512
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
HOME_POSITION_ID, HEARTBEAT_ID, GLOBAL_POSITION_INT_ID = 242, 0, 33
DRAIN_S = 0.01  # the longest the runner's loop sleeps: how often it reads telemetry while frames run through
ESTIMATE_WAIT_S = 5.0  # wall seconds to wait for the autopilot's position estimate of the last frame
FORCE_MAGIC = 21196


@dataclass
class SitlRun:
    recording: Recording
    timeline: Timeline
    error: str = ""
    sample_hz: float = 0.0
    events: list[tuple[float, str]] = field(default_factory=list)
    extra: dict = field(default_factory=dict)
    paths: dict[str, Path] = field(default_factory=dict)
    mavlink: list[tuple[int, float, bytes]] = field(default_factory=list)  # GroundStation.stamped


def next_due(due_us: int, interval_us: int, now_us: int) -> int:
    """The physics server's truth schedule (sitl/server.py): on the interval grid unless it fell behind."""
    due_us += interval_us
    return due_us if due_us > now_us else now_us + interval_us


class SitlPilot:
    """The timeline's Pilot in sitl mode: MAVLink commands to the autopilot, faults to the server."""

    def __init__(
        self,
        gcs: GroundStation,
        server: ServerChannel,
        frame: LocalFrame,
        home_down: float,
        personality: str = "px4",
    ) -> None:
        self.gcs, self.server, self.frame, self.home_down = gcs, server, frame, home_down
        self.ardupilot = personality == "ardupilot"

    def _result(self, what: str, result: int | None) -> str | None:
        if result == 0:
            return None
        self.gcs.poll()
        text = self.gcs.texts[-1] if self.gcs.texts else ""
        name = "no answer" if result is None else RESULT_NAMES.get(result, str(result))
        return f"{what} {name}" + (f" ({text})" if text else "")

    def arm(self) -> str | None:
        return self._result("arm", self.gcs.command(MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0)))

    def disarm(self, force: bool) -> str | None:
        return self._result(
            "disarm", self.gcs.command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0, FORCE_MAGIC if force else 0.0))
        )

    def takeoff(self, target: np.ndarray) -> str | None:
        """As QGroundControl does it: the altitude above the autopilot's home, sent as AMSL (p7)."""
        home = self._home_altitude()
        if home is None:
            return "takeoff: the autopilot sent no HOME_POSITION"
        relative = self.home_down - float(target[2])
        if self.ardupilot:  # ArduCopter: in GUIDED, p7 above home
            failed = self._result("guided", self.gcs.command(MAV_CMD_DO_SET_MODE, (1.0, 4.0)))
            answer = self.gcs.command(MAV_CMD_NAV_TAKEOFF, (0.0,) * 6 + (relative,))
            return failed or self._result("takeoff", answer)
        amsl = home + relative
        return self._result("takeoff", self.gcs.command(MAV_CMD_NAV_TAKEOFF, (math.nan,) * 6 + (amsl,)))

    def _home_altitude(self) -> float | None:
        gcs = self.gcs
        start = len(gcs.homes)
        if gcs.command(MAV_CMD_REQUEST_MESSAGE, (HOME_POSITION_ID,)) != 0:
            return None
        gcs.wait(lambda: gcs.homes[-1] if len(gcs.homes) > start else None, 5.0)
        return gcs.homes[-1] if len(gcs.homes) > start else None

    def hold(self, target: np.ndarray) -> str | None:
        mode = (1.0, 5.0) if self.ardupilot else (1.0, 4.0, 3.0)  # LOITER / AUTO.LOITER
        return self._result("hold", self.gcs.command(MAV_CMD_DO_SET_MODE, mode))

    def goto(self, target: np.ndarray, speed: float | None) -> str | None:
        """DO_REPOSITION to the target's latitude and longitude, at its height above home (as QGC does)."""
        g = self.frame.to_geodetic(float(target[0]), float(target[1]), float(target[2]))
        relative = self.home_down - float(target[2])
        params = (
            -1.0 if speed is None else float(speed),
            0.0,
            0.0,
            math.nan,
            round(g.latitude_deg * 1e7),
            round(g.longitude_deg * 1e7),
            relative,
        )
        return self._result(
            "goto", self.gcs.command(MAV_CMD_DO_REPOSITION, params, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        )

    def follow(self, offset: np.ndarray) -> str | None:
        """The autopilot's follow mode at `offset` (NED, m) from the base's FOLLOW_TARGET (the anchor).

        ArduCopter's FOLLOW takes the offset as it is (FOLL_OFS_TYPE 0: north-east-down). PX4's
        AUTO.FOLLOW_TARGET places the vehicle FLW_TGT_DST from the target at FLW_TGT_FA from its
        course, FLW_TGT_HT above it (FLW_TGT_ALT_M 2): north and east here are along and across the
        course, which is north and east for a base heading north.
        """
        north, east, down = (float(x) for x in offset)
        if self.ardupilot:
            params = {"FOLL_ENABLE": 1.0, "FOLL_OFS_TYPE": 0.0, "FOLL_OFS_X": north, "FOLL_OFS_Y": east,
                      "FOLL_OFS_Z": down}
            mode = (1.0, 23.0)  # FOLLOW
        else:
            params = {"FLW_TGT_ALT_M": 2.0, "FLW_TGT_HT": -down, "FLW_TGT_DST": math.hypot(north, east),
                      "FLW_TGT_FA": math.degrees(math.atan2(east, north)) if north or east else 0.0}
            mode = (1.0, 4.0, 8.0)  # AUTO.FOLLOW_TARGET
        for name, value in params.items():
            refused = self.set_param(name, value)
            if refused is not None:
                return refused
        return self._result("follow", self.gcs.command(MAV_CMD_DO_SET_MODE, mode))

    def land(self) -> str | None:
        mode = (1.0, 9.0) if self.ardupilot else (1.0, 4.0, 6.0)  # LAND / AUTO.LAND
        return self._result("land", self.gcs.command(MAV_CMD_DO_SET_MODE, mode))

    def inject(self, command: faults.Command) -> str | None:
        return self.server.inject(faults.to_json(command))

    def set_param(self, name: str, value: float) -> str | None:
        spec = PARAM_SPECS[name]
        if self.ardupilot:  # the ArduPilot name and unit of the same value, when it has one
            alias = next((a for a in ARDUPILOT_ALIASES if a.target == name), None)
            if alias is not None and alias.choices:
                theirs = [face for face, ours in alias.choices if ours == int(value)]
                if not theirs:
                    return f"PARAM_SET {name} {value:g}: no {alias.name} value means this"
                name, value = alias.name, float(theirs[0])
            elif alias is not None:
                name, value = alias.name, value * alias.scale
        echoed = self.gcs.set_param(name, value, spec.kind == "INT32")
        if echoed is None:
            return f"PARAM_SET {name}: no PARAM_VALUE in answer"
        if abs(echoed - value) > 1e-6 * max(1.0, abs(value)):
            self.gcs.poll()
            return f"PARAM_SET {name} {value:g} refused, still {echoed:g}" + (
                f" ({self.gcs.texts[-1]})" if self.gcs.texts else ""
            )
        return None


def _observation(truth: dict, timeline: Timeline, gear_height: float) -> tuple[dict, np.ndarray]:
    position = np.array(truth["position"], dtype=float)
    velocity = np.array(truth["velocity"], dtype=float)
    angles = truth["tether"]["link_angles_rad"]
    tension = float(np.linalg.norm(truth["tether"]["tension_at_vehicle"]))
    roll, pitch = math.radians(truth["euler_deg"][0]), math.radians(truth["euler_deg"][1])
    landed = on_ground(position, velocity, gear_height)
    armed = bool(truth.get("link", {}).get("armed", False))
    target = timeline.target
    given = ~np.isnan(target)
    error = float(np.linalg.norm((position - target)[given])) if np.any(given) else math.nan
    held = truth["tether"].get("anchor")
    anchor = [float(x) for x in held] if held else [math.nan] * 3  # a follow step's base
    return {
        "time": truth["time_usec"] * 1e-6,
        "altitude": -position[2],
        "north": position[0],
        "east": position[1],
        "down": position[2],
        "speed": float(np.linalg.norm(velocity)),
        "climb_rate": -velocity[2],
        "position_error": error,
        "tension": tension,
        "tilt_deg": math.degrees(math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch))))),
        "theta_max_deg": math.degrees(max(angles)) if angles else 0.0,
        "landed": landed,
        "in_air": not landed,
        "armed": armed,
        "disarmed": not armed,
        "reached": timeline.reached(position),
        **dict(zip(("base_north", "base_east", "base_down"), anchor, strict=True)),
    }, position


def _sample(truth: dict, target: np.ndarray, mode: str, gear_height: float) -> Sample:
    tether = truth["tether"]
    nodes = np.array(tether["nodes"], dtype=float).reshape(-1, 3)
    steps = np.diff(nodes, axis=0)
    position = np.array(truth["position"], dtype=float)
    velocity = np.array(truth["velocity"], dtype=float)
    return Sample(
        time=truth["time_usec"] * 1e-6,
        position=position,
        velocity=velocity,
        euler=np.radians(truth["euler_deg"]),
        quaternion=np.array(truth["attitude_quaternion"], dtype=float),
        body_rates=np.array(truth["body_rates"], dtype=float),
        target=target,
        link_angles=np.array(tether["link_angles_rad"], dtype=float),
        link_azimuths=np.arctan2(steps[:, 1], steps[:, 0]) if len(steps) else np.zeros(0),
        tension=np.array(tether["tension_at_vehicle"], dtype=float),
        motors=np.array(truth["motors"]["commands"], dtype=float),
        thrust=float(truth["thrust"]),
        wind=np.array(truth["wind"], dtype=float),
        armed=bool(truth.get("link", {}).get("armed", False)),
        landed=on_ground(position, velocity, gear_height),
        mode=mode,
        nodes=nodes,
        tether_length=float(tether["length_m"]),
        winch_speed=float(tether["winch"]["speed_m_s"]) if tether.get("winch") else math.nan,
        winch_tension=float(tether["winch"]["tension_n"]) if tether.get("winch") else math.nan,
        anchor=np.array(tether["anchor"] if tether.get("anchor") else [math.nan] * 3, dtype=float),
    )


class _Finished(Exception):
    """The timeline is done (or the run must stop): leave the frame loop."""


class _Unobserved(Mapping):
    """The observation of a frame whose truth the runner did not wait for: reading it is a bug."""

    def __getitem__(self, key: str) -> float | bool:
        raise RuntimeError(f"the timeline read '{key}' at a frame it said time alone decides")

    def __iter__(self) -> Iterator[str]:
        return iter(())

    def __len__(self) -> int:
        return 0


_UNOBSERVED = _Unobserved()
_UNKNOWN_POSITION = np.full(3, math.nan)


class VehicleRun:
    """One vehicle's run on the real stack: its server, autopilot, frame hold, ground station, timeline.

    `start()` brings the stack up; `handle(tag)` serves one ready socket of it (the caller's selector
    holds every vehicle's sockets, tagged `(self, what)`); once `done`, `finish()` stops the stack and
    builds the recording from the server's truth. A fleet runs several at once, each on its own
    simulated clock (their lockstep links are independent), so each is as deterministic as one alone.
    """

    def __init__(
        self,
        scenario: Scenario,
        out_dir: Path,
        speed: float | None,
        progress: Callable[[float], None] | None = None,
        zenoh_connect: tuple[str, ...] = (),
    ) -> None:
        self.scenario, self.out_dir, self.progress = scenario, out_dir, progress
        self.config = config = scenario.sim_config()
        self.params = params = scenario.autopilot_params()
        self.gear_height = float(np.max(np.array(config.vehicle.gear_points)[:, 2]))
        self.stack = stack_module.Stack(
            config, params, out_dir, speed, scenario.output.sample_hz, zenoh_connect,
            personality=scenario.personality,
        )
        self.server = self.stack.config
        self.frame = LocalFrame(
            Geodetic(config.home.latitude_deg, config.home.longitude_deg, config.home.altitude_m)
        )
        self.home = np.array([config.start.north_m, config.start.east_m, -self.gear_height])
        self.timeline = Timeline(
            scenario.steps,
            home=self.home.copy(),
            acceptance=(params["NAV_ACC_RAD"], params["NAV_MC_ALT_RAD"]),
        )
        self.interval_us = round(1e6 / self.server.rates.truth_hz)
        self.end_s = scenario.duration
        self.limit_s = scenario.time_limit if self.end_s is None else min(self.end_s, scenario.time_limit)
        self.wall_deadline = math.inf
        self.truths: dict[int, dict] = {}
        self.targets: list[tuple[int, np.ndarray]] = [(0, self.timeline.target.copy())]
        self.error = ""
        self.done = False
        self.missing = 0
        ports = self.stack.ports
        self.gcs = GroundStation(ports.gcs, ports.autopilot_gcs, out_dir / "flight.tlog",
                                 system_id=params.get_int("MAV_SYS_ID"))
        self.gcs.c_cast = scenario.personality == "ardupilot"
        self.hold = HoldClient(self.stack.ports.hold)
        self.channel: ServerChannel | None = None
        self.pilot: SitlPilot | None = None
        self.selector: selectors.BaseSelector | None = None
        self.codes: dict = {}
        self.state = {"due": 0, "latest": None, "holds": 0, "no_estimate": 0, "missing_times": []}
        self.unawaited: list[int] = []  # due frames released without being held: their truth came alone
        self.diverged = ""  # why the server stopped stepping, when it says so
        self.last_check = 0.0

    # ---- start-up -------------------------------------------------------------------------------
    def start_processes(self) -> None:
        """The server and the autopilot at once: the autopilot's start (imports, its compiled kernels)
        overlaps the server's, and it connects once the server listens. No frame is stepped before
        `start()` has connected the runner's hold: the server holds the first one until then."""
        self.stack.start_server()
        self.stack.start_autopilot()

    def start(self, selector: selectors.BaseSelector) -> None:
        """After start_processes(): wait for the server, meet it on Zenoh, connect the frame hold and
        register our sockets."""
        self.stack.wait_for_server()
        self.channel = ServerChannel(self.stack.ports.zenoh_endpoint, self.server.vehicle_name)
        if not self.channel.wait_for_server(30.0):
            raise RuntimeError("no answer from the physics server on Zenoh")
        self.pilot = SitlPilot(
            self.gcs, self.channel, self.frame, float(self.home[2]), self.scenario.personality
        )
        self.hold.connect()  # the first frame has been waiting for it
        self.selector = selector
        # Only the hold wakes the runner: the ground station's socket (the autopilot's telemetry, a
        # datagram or two a frame) is drained every turn of the loop, at least every DRAIN_S, instead
        # of waking the runner for each datagram, which took cores from the lockstep.
        selector.register(self.hold.sock, selectors.EVENT_READ, (self, "hold"))
        self.wall_deadline = time.monotonic() + stack_module.wall_limit(self.limit_s)

    # ---- the loop -------------------------------------------------------------------------------
    def stop_with(self, error: str) -> None:
        """End this vehicle's run (an empty error: it ended as it should); its processes stop now, so a
        fleet's vehicles still flying get the machine."""
        if not self.done:
            self.done, self.error = True, error
            self._unregister()
            self.codes = self.stack.stop()

    def tick(self) -> None:
        """Once per turn of the caller's loop: truth that came, progress, and the wall-clock watchdogs."""
        if self.done:
            return
        self.gcs.poll()
        if self.diverged:  # the server stopped stepping: no frame will be held
            self.stop_with(f"the physics diverged: {self.diverged}")
            return
        latest = self.state["latest"]
        if latest is not None and self.progress is not None:
            self.progress(latest["time_usec"] * 1e-6)
        now_wall = time.monotonic()
        if now_wall > self.wall_deadline:
            self.stop_with(f"stopped after {stack_module.wall_limit(self.limit_s):.0f} s of wall time")
        elif now_wall - self.last_check > 0.5:
            self.last_check = now_wall
            try:
                self.stack.check_alive()
            except RuntimeError as exc:
                self.stop_with(str(exc))
                return
            self.gcs.heartbeat()

    def handle(self, what: str) -> None:
        """Serve one ready socket of this vehicle; a reason to stop ends its run."""
        try:
            self._handle(what)
        except _Finished as finished:
            self.stop_with(str(finished))
        except (RuntimeError, OSError, ValueError) as exc:
            self.stop_with(str(exc))

    def _handle(self, what: str) -> None:
        if what == "hold":
            messages = self.hold.read()
            if messages is None:
                raise _Finished("the physics server closed the frame hold")
            for kind, t_usec, truth_json in messages:
                if kind == HELD:
                    self.hold.release(self.on_frame(t_usec, truth_json))
                else:
                    self._keep(json_text.decode(truth_json))

    def _unregister(self) -> None:
        if self.selector is None or self.hold.sock is None:
            return
        try:
            self.selector.unregister(self.hold.sock)  # the one socket registered (see start)
        except (KeyError, ValueError):
            pass

    def _keep(self, sample: dict) -> None:
        """One truth sample from the hold link (a held frame's, or one of the frames that ran through)."""
        if sample.get("status") == "diverged":
            self.diverged = str(sample.get("status_detail", "")) or "the server stopped stepping"
        t = int(sample["time_usec"])
        if t not in self.truths and sample.get("status") != "waiting":
            self.truths[t] = sample
            latest = self.state["latest"]
            if latest is None or t >= latest["time_usec"]:
                self.state["latest"] = sample

    def _read_what_came(self) -> None:
        """At the end: the truth samples the server sent before it stopped (a run cut short, or one
        that diverged), not read yet. A held frame nobody acted on adds nothing."""
        for kind, _, truth_json in self.hold.read_pending():
            if kind == TRUTH:
                self._keep(json_text.decode(truth_json))

    def _collect_unawaited(self) -> None:
        """Count the frames released without a hold whose truth never came. The hold link delivers
        them in order before the next held frame, so only a run cut short can miss any."""
        latest = self.state["latest"]
        final = latest["time_usec"] if latest is not None else 0
        lost = [t for t in self.unawaited if t <= final and t not in self.truths]
        if lost:
            self.missing += len(lost)
            self.state["missing_times"] = sorted(self.state["missing_times"] + lost)
        self.unawaited.clear()

    def _estimate(self, t_usec: int) -> np.ndarray | None:
        """What the autopilot believed one frame ago (NED): the estimate it sent after answering that
        frame; None if it did not come within ESTIMATE_WAIT_S (counted)."""
        gcs = self.gcs
        wanted = t_usec - self.server.frame_us
        gcs.wait(lambda: True if gcs.estimate_usec >= wanted else None, ESTIMATE_WAIT_S)
        if gcs.estimate_usec < wanted:
            self.state["no_estimate"] += 1
            return None
        # Horizontal from its latitude and longitude; vertical from its altitude above its home, the
        # reference take-off and go-to altitudes are sent in.
        latitude, longitude, amsl, relative = gcs.estimate
        north, east, _ = self.frame.to_ned(latitude, longitude, amsl)
        return np.array([north, east, self.home[2] - relative])

    def on_frame(self, t_usec: int, truth_json: bytes) -> int:
        """The runner's turn at a held frame (always one that carries a truth sample): act on it, and
        return the horizon to release the frames to."""
        state, gcs, server, timeline = self.state, self.gcs, self.server, self.timeline
        state["holds"] += 1
        if state["holds"] == 1:
            gcs.first_frame_usec = t_usec
            # The autopilot's estimate every frame (it decides when a target is reached, and its
            # stamps put the heartbeats' mode changes on the simulated clock); heartbeats at 10 Hz.
            gcs.command(MAV_CMD_SET_MESSAGE_INTERVAL, (GLOBAL_POSITION_INT_ID, float(server.frame_us)))
            gcs.command(MAV_CMD_SET_MESSAGE_INTERVAL, (HEARTBEAT_ID, 100_000.0))
        gcs.heartbeat()
        gcs.poll()
        truth = json_text.decode(truth_json)
        self._keep(truth)
        if t_usec < state["due"]:  # not a frame the schedule samples: nothing to decide
            return state["due"]
        state["due"] = next_due(state["due"], self.interval_us, t_usec)
        now = t_usec * 1e-6
        ending = now >= self.limit_s - 1e-9
        needs_truth = ending or timeline.needs_observation(now)
        estimate = None
        if needs_truth and not np.all(np.isnan(timeline.target)):
            estimate = self._estimate(t_usec)
            needs_truth = ending or timeline.needs_observation(now, estimate)
        if not needs_truth:  # time and the estimate alone decide: the observation must not be read
            believed = _UNKNOWN_POSITION if estimate is None else estimate
            timeline.update(now, _UNOBSERVED, _UNKNOWN_POSITION, self.pilot, believed)
            self._after_update(now, truth)
            return self._horizon(t_usec)
        observation, position = _observation(truth, timeline, self.gear_height)
        believed = position
        if estimate is not None:
            believed = estimate
            observation["reached"] = timeline.reached(believed)
        before = timeline.target.copy()
        timeline.update(now, observation, position, self.pilot, believed)
        if not np.array_equal(before, timeline.target, equal_nan=True):
            self.targets.append((t_usec, timeline.target.copy()))
        self._after_update(now, truth)
        return self._horizon(t_usec)

    def _horizon(self, t_usec: int) -> int:
        """The next frame to hold: the next sampled one, or past every sampled frame whose step time
        alone decides (Timeline.needs_observation without an estimate: a hold or wait running, an `at`
        not come, a retry not due), where updating the timeline would do nothing. Those frames run
        through without stopping; their truth comes over the hold. Never past the run's time limit."""
        state, frame_us = self.state, self.server.frame_us
        due = state["due"]
        while True:
            frame = max(-(-due // frame_us) * frame_us, t_usec + frame_us)  # the first frame at or after
            now = frame * 1e-6
            if now >= self.limit_s - 1e-9 or self.timeline.needs_observation(now):
                break
            self.unawaited.append(frame)
            due = next_due(due, self.interval_us, frame)
        state["due"] = due
        return due

    def _after_update(self, now: float, latest: dict | None) -> None:
        """What follows the timeline at every frame it saw: progress, and whether the run ends."""
        timeline = self.timeline
        if self.progress is not None:
            self.progress(now)
        if latest is not None and latest.get("status") == "diverged":
            raise _Finished(f"the physics diverged: {latest.get('status_detail', '')}")
        if (self.end_s is None and timeline.done) or now >= self.limit_s - 1e-9:
            raise _Finished(
                ""
                if timeline.done or self.end_s is not None
                else f"time limit of {self.scenario.time_limit:g} s reached"
            )

    # ---- the end --------------------------------------------------------------------------------
    def finish(self) -> SitlRun:
        """Stop the stack and build the recording from the server's truth."""
        self._unregister()
        if not self.done:
            self.codes = self.stack.stop()
        gcs = self.gcs
        gcs.poll()
        self._read_what_came()
        self._collect_unawaited()
        self.hold.close()
        gcs.close()
        if self.channel is not None:
            self.channel.close()
        recording = Recording(links=self.config.most_links, motors=4)  # a winch grows links
        final = self.state["latest"]["time_usec"] if self.state["latest"] is not None else 0
        target_index, targets = 0, self.targets
        for t in sorted(k for k in self.truths if k <= final):
            while target_index + 1 < len(targets) and targets[target_index + 1][0] <= t:
                target_index += 1
            recording.add(_sample(self.truths[t], targets[target_index][1], gcs.mode_at(t), self.gear_height))
        stack, server = self.stack, self.server
        extra = {
            "sitl": {
                "ports": vars(stack.ports),
                "exit_codes": self.codes,
                # sent to the autopilot: the run ends on a held frame, which is never released
                "frames": (final - gcs.first_frame_usec) // server.frame_us if self.state["holds"] else 0,
                "held_frames": self.state["holds"],
                "missing_truth_frames": self.missing,
                "missing_estimates": self.state["no_estimate"],
                "missing_truth_times_us": self.state["missing_times"][:20],
                "keepalive_heartbeats": gcs.keepalives,
                "truth_hz": server.rates.truth_hz,
                "gcs_messages": gcs.received,
                "statustexts": gcs.texts[-50:],
                "logs": {name: str(stack.dir / f"{name}.log") for name in ("sim", "autopilot")},
            }
        }
        paths = {
            "tlog": self.out_dir / "flight.tlog",
            "sim_config": stack.sim_file,
            "autopilot_params": stack.params_file,
        }
        if self.missing:
            log.warning("%d truth samples did not arrive: the time series has gaps", self.missing)
        events = list(self.timeline.events)
        return SitlRun(
            recording, self.timeline, self.error, server.rates.truth_hz, events, extra, paths, gcs.stamped
        )


def run_sitl(
    scenario: Scenario,
    out_dir: Path,
    speed: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> SitlRun:
    """Fly the scenario on the real stack; the recording is built from the server's truth."""
    return run_fleet([(scenario, out_dir)], speed, progress)[0]


def run_fleet(
    vehicles: list[tuple[Scenario, Path]],
    speed: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> list[SitlRun]:
    """Fly several vehicles at once, each its own scenario into its own directory, on one Zenoh network.

    The first vehicle's server listens on its own endpoint and the others connect to it, as
    `tethersim up --vehicles` does. `progress` follows the first vehicle's clock.
    """
    runs: list[VehicleRun] = []
    selector = selectors.DefaultSelector()
    try:
        for i, (scenario, out_dir) in enumerate(vehicles):
            connect = (runs[0].stack.ports.zenoh_endpoint,) if runs else ()
            runs.append(VehicleRun(scenario, out_dir, speed, progress if i == 0 else None, connect))
        for run in runs:
            run.start_processes()  # all at once: they compile and settle in parallel
        for run in runs:
            try:
                run.start(selector)
            except (RuntimeError, OSError) as exc:
                run.stop_with(str(exc))
        while not all(run.done for run in runs):
            for run in runs:
                run.tick()
            for key, _ in selector.select(timeout=DRAIN_S):
                run, what = key.data
                if not run.done:
                    run.handle(what)
        return [run.finish() for run in runs]
    finally:
        for run in runs:
            if run.stack.processes and any(p.poll() is None for _, p in run.stack.processes):
                run.stack.stop()
        selector.close()
