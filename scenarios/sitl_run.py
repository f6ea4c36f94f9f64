"""Sitl mode: the whole stack in lockstep, the runner as a scripted ground station over real MAVLink.

The physics server and the autopilot run as child processes (scenarios/stack.py); the autopilot
reaches the server through the runner's lockstep gate (scenarios/hil_gate.py). At every frame that
carries a truth sample the runner waits for that sample (Zenoh), evaluates the timeline on it and
sends what it asks for over MAVLink (scenarios/gcs.py) or Zenoh (faults), then releases the frame.
Decisions therefore depend only on simulated time and state: with the same seed two runs give the
same time series, byte for byte. The time series is the server's truth; the mode column comes from
the autopilot's heartbeats, put on the simulated clock.
"""

from __future__ import annotations

import logging
import math
import selectors
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenarios import stack as stack_module
from scenarios.gcs import RESULT_NAMES, GroundStation
from scenarios.hil_gate import HilGate
from scenarios.recording import Recording, Sample, on_ground
from scenarios.spec import PARAM_SPECS, Scenario
from scenarios.timeline import Timeline
from scenarios.truth_feed import TruthFeed
from sitl import faults, ground_winch
from sitl.geodesy import Geodetic, LocalFrame

log = logging.getLogger("scenarios.sitl")
TRUTH_WAIT_S = 10.0  # wall seconds to wait for the truth of a frame before counting it missing
MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_NAV_TAKEOFF, MAV_CMD_DO_SET_MODE = 400, 22, 176
MAV_CMD_DO_REPOSITION, MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE = 192, 511, 512
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
HOME_POSITION_ID, HEARTBEAT_ID, GLOBAL_POSITION_INT_ID = 242, 0, 33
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

    def __init__(self, gcs: GroundStation, feed: TruthFeed, frame: LocalFrame, home_down: float) -> None:
        self.gcs, self.feed, self.frame, self.home_down = gcs, feed, frame, home_down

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
        amsl = home + (self.home_down - float(target[2]))
        return self._result("takeoff", self.gcs.command(MAV_CMD_NAV_TAKEOFF, (math.nan,) * 6 + (amsl,)))

    def _home_altitude(self) -> float | None:
        gcs = self.gcs
        start = len(gcs.homes)
        if gcs.command(MAV_CMD_REQUEST_MESSAGE, (HOME_POSITION_ID,)) != 0:
            return None
        gcs.wait(lambda: gcs.homes[-1] if len(gcs.homes) > start else None, 5.0)
        return gcs.homes[-1] if len(gcs.homes) > start else None

    def hold(self, target: np.ndarray) -> str | None:
        return self._result("hold", self.gcs.command(MAV_CMD_DO_SET_MODE, (1.0, 4.0, 3.0)))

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

    def land(self) -> str | None:
        return self._result("land", self.gcs.command(MAV_CMD_DO_SET_MODE, (1.0, 4.0, 6.0)))

    def inject(self, command: faults.Command) -> str | None:
        return self.feed.inject(faults.to_json(command))

    def set_param(self, name: str, value: float) -> str | None:
        spec = PARAM_SPECS[name]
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


def run_sitl(
    scenario: Scenario,
    out_dir: Path,
    speed: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> SitlRun:
    """Fly the scenario on the real stack; the recording is built from the server's truth."""
    config = scenario.sim_config()
    params = scenario.autopilot_params()
    gear_height = float(np.max(np.array(config.vehicle.gear_points)[:, 2]))
    stack = stack_module.Stack(config, params, out_dir, speed, scenario.output.sample_hz)
    server = stack.config
    frame = LocalFrame(Geodetic(config.home.latitude_deg, config.home.longitude_deg, config.home.altitude_m))
    home = np.array([config.start.north_m, config.start.east_m, -gear_height])
    timeline = Timeline(
        scenario.steps, home=home.copy(), acceptance=(params["NAV_ACC_RAD"], params["NAV_MC_ALT_RAD"])
    )
    links = ground_winch.most_links(config)  # a winch's tether grows links as it pays out
    recording = Recording(links=links, motors=4)
    interval_us = round(1e6 / server.rates.truth_hz)
    end_s = scenario.duration
    limit_s = scenario.time_limit if end_s is None else min(end_s, scenario.time_limit)
    wall_deadline = time.monotonic() + stack_module.wall_limit(limit_s)
    truths: dict[int, dict] = {}
    targets: list[tuple[int, np.ndarray]] = [(0, timeline.target.copy())]
    error = ""
    missing = 0
    gcs = GroundStation(stack.ports.gcs, stack.ports.autopilot_gcs, out_dir / "flight.tlog")
    gate = HilGate(stack.ports.gate, stack.ports.sim)
    feed: TruthFeed | None = None
    selector = selectors.DefaultSelector()
    codes: dict = {}
    state = {"due": 0, "latest": None, "frames": 0, "no_estimate": 0, "missing_times": []}

    def take_truth(until_usec: int, wait: float) -> None:
        """Queue truth samples until one of time >= until_usec has arrived (or `wait` wall seconds)."""
        deadline = time.monotonic() + wait
        while True:
            latest = state["latest"]
            if latest is not None and latest["time_usec"] >= until_usec:
                return
            remaining = deadline - time.monotonic()
            sample = feed.take(max(0.0, min(remaining, 0.2)))
            if sample is None:
                if remaining <= 0:
                    return
                continue
            t = int(sample["time_usec"])
            if t not in truths and sample.get("status") != "waiting":
                truths[t] = sample
                if latest is None or t >= latest["time_usec"]:
                    state["latest"] = sample

    def on_frame(t_usec: int) -> None:
        nonlocal missing
        state["frames"] += 1
        if state["frames"] == 1:
            gcs.first_frame_usec = t_usec
            # The autopilot's estimate every frame (it decides when a target is reached, and its
            # stamps put the heartbeats' mode changes on the simulated clock); heartbeats at 10 Hz.
            gcs.command(MAV_CMD_SET_MESSAGE_INTERVAL, (GLOBAL_POSITION_INT_ID, float(server.frame_us)))
            gcs.command(MAV_CMD_SET_MESSAGE_INTERVAL, (HEARTBEAT_ID, 100_000.0))
        gcs.heartbeat()
        gcs.poll()
        if t_usec < state["due"]:
            take_truth(t_usec, 0.0)
            return
        state["due"] = next_due(state["due"], interval_us, t_usec)
        take_truth(t_usec, TRUTH_WAIT_S)
        latest = state["latest"]
        if latest is None or latest["time_usec"] != t_usec:
            missing += 1
            state["missing_times"].append(t_usec)
            log.warning(
                "no truth sample for t = %d us (latest: %s)",
                t_usec,
                None if latest is None else latest["time_usec"],
            )
            return
        now = t_usec * 1e-6
        observation, position = _observation(latest, timeline, gear_height)
        believed = position
        if not np.all(np.isnan(timeline.target)):
            # What the autopilot believed one frame ago: the estimate it sent after answering it.
            wanted = t_usec - server.frame_us
            gcs.wait(lambda: True if gcs.estimate_usec >= wanted else None, ESTIMATE_WAIT_S)
            if gcs.estimate_usec >= wanted:
                # Horizontal from its latitude and longitude; vertical from its altitude above its
                # home, the reference take-off and go-to altitudes are sent in.
                latitude, longitude, amsl, relative = gcs.estimate
                north, east, _ = frame.to_ned(latitude, longitude, amsl)
                believed = np.array([north, east, home[2] - relative])
                observation["reached"] = timeline.reached(believed)
            else:
                state["no_estimate"] += 1
        before = timeline.target.copy()
        timeline.update(now, observation, position, pilot, believed)
        if not np.array_equal(before, timeline.target, equal_nan=True):
            targets.append((t_usec, timeline.target.copy()))
        if progress is not None:
            progress(now)
        if latest.get("status") == "diverged":
            raise _Finished(f"the physics diverged: {latest.get('status_detail', '')}")
        if (end_s is None and timeline.done) or now >= limit_s - 1e-9:
            raise _Finished(
                ""
                if timeline.done or end_s is not None
                else f"time limit of {scenario.time_limit:g} s reached"
            )

    try:
        stack.start_server()
        stack.wait_for_server()
        feed = TruthFeed(stack.ports.zenoh_endpoint, server.vehicle_name)
        if not feed.wait_for_server(30.0):
            raise RuntimeError("no answer from the physics server on Zenoh")
        pilot = SitlPilot(gcs, feed, frame, float(home[2]))
        stack.start_autopilot()
        selector.register(gate.listener, selectors.EVENT_READ, "accept")
        selector.register(gcs.sock, selectors.EVENT_READ, "gcs")
        last_check = 0.0
        while True:
            now_wall = time.monotonic()
            if now_wall > wall_deadline:
                raise _Finished(f"stopped after {stack_module.wall_limit(limit_s):.0f} s of wall time")
            if now_wall - last_check > 0.5:
                last_check = now_wall
                stack.check_alive()
                gcs.heartbeat()
            for key, _ in selector.select(timeout=0.1):
                if key.data == "accept":
                    gate.accept()
                    selector.register(gate.sim, selectors.EVENT_READ, "sim")
                    selector.register(gate.autopilot, selectors.EVENT_READ, "autopilot")
                elif key.data == "gcs":
                    gcs.poll()
                elif key.data == "autopilot":
                    if not gate.relay_autopilot():
                        raise _Finished("the autopilot closed the simulator link")
                elif key.data == "sim":
                    messages = gate.read_sim()
                    if messages is None:
                        raise _Finished("the physics server closed the simulator link")
                    for message in messages:
                        if message.get_type() == "HIL_SENSOR":
                            on_frame(int(message.time_usec))
                        gate.pass_to_autopilot(message)
    except _Finished as done:
        error = str(done)
    except (RuntimeError, OSError) as exc:
        error = str(exc)
    finally:
        codes = stack.stop()
        gcs.poll()
        gate.close()
        gcs.close()
        if feed is not None:
            feed.close()
        selector.close()
    final = state["latest"]["time_usec"] if state["latest"] is not None else 0
    target_index = 0
    for t in sorted(k for k in truths if k <= final):
        while target_index + 1 < len(targets) and targets[target_index + 1][0] <= t:
            target_index += 1
        recording.add(_sample(truths[t], targets[target_index][1], gcs.mode_at(t), gear_height))
    extra = {
        "sitl": {
            "ports": vars(stack.ports),
            "exit_codes": codes,
            "frames": gate.frames,
            "missing_truth_frames": missing,
            "missing_estimates": state["no_estimate"],
            "missing_truth_times_us": state["missing_times"][:20],
            "keepalive_heartbeats": gcs.keepalives,
            "truth_hz": server.rates.truth_hz,
            "gcs_messages": gcs.received,
            "statustexts": gcs.texts[-50:],
            "logs": {name: str(stack.dir / f"{name}.log") for name in ("sim", "autopilot")},
        }
    }
    paths = {
        "tlog": out_dir / "flight.tlog",
        "sim_config": stack.sim_file,
        "autopilot_params": stack.params_file,
    }
    if missing:
        log.warning("%d truth samples did not arrive: the time series has gaps", missing)
    return SitlRun(
        recording, timeline, error, server.rates.truth_hz, list(timeline.events), extra, paths, gcs.stamped
    )
