"""What the dashboard shows at one instant, computed from the latest truth and MAVLink payloads.

No I/O: the dashboard server hands in parsed payloads and their arrival times; this returns one
small JSON-ready "frame" per tick, so the page only draws and the arithmetic is testable here.
Frames use NED metres and degrees; the page turns NED into east/north/up for the 3D view.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from sitl.telemetry.mavlink_json import flight_mode_name, is_armed

FRAME_SCHEMA = "tethersim.dashboard.frame/1"
# POSITION_TARGET_LOCAL_NED type_mask bits that say "ignore x / y / z".
IGNORE_POSITION_BITS = (1, 2, 4)
RTF_WINDOW_S = 2.0
# Older samples than this are not shown as current: a gap in a chart says "nothing arrived", where a
# flat line would pretend the last value still held. Truth streams at >= 100 Hz, MAVLink at >= 1 Hz.
TRUTH_STALE_S = 1.0
MAVLINK_STALE_S = 3.0


def _finite(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    return float(x) if math.isfinite(x) else None


def _vector(v: Any, size: int = 3) -> list[float] | None:
    if not isinstance(v, Sequence) or len(v) != size:
        return None
    out = [_finite(x) for x in v]
    return None if any(x is None for x in out) else out  # type: ignore[return-value]


def _norm(v: Sequence[float] | None) -> float | None:
    return None if v is None else math.sqrt(sum(x * x for x in v))


def _base_kind(base: Any) -> str | None:
    """The moving base's kind ('truck', 'ship'), None on fixed ground (the anchor itself is `anchor`)."""
    kind = base.get("kind") if isinstance(base, Mapping) else None
    return kind if isinstance(kind, str) else None


def _winch(winch: Any) -> dict[str, Any]:
    """The ground winch's numbers for the page (all None without a winch)."""
    w = winch if isinstance(winch, Mapping) else {}
    mode = w.get("mode")
    return {"winch_length": _finite(w.get("deployed_length_m")), "winch_speed": _finite(w.get("speed_m_s")),
            "winch_tension": _finite(w.get("tension_n")),
            "winch_mode": mode if isinstance(mode, str) else None}


def rotation_from_quaternion(q: Sequence[float]) -> list[list[float]]:
    """Rotation matrix body FRD -> NED of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def setpoint_position(target: Mapping[str, Any] | None) -> list[float | None] | None:
    """The position setpoint of POSITION_TARGET_LOCAL_NED (NED, m); an axis its type_mask ignores is None."""
    if target is None:
        return None
    mask = int(target.get("type_mask") or 0)
    values = [_finite(target.get(axis)) for axis in ("x", "y", "z")]
    out = [None if mask & bit else value for bit, value in zip(IGNORE_POSITION_BITS, values, strict=True)]
    return None if all(v is None for v in out) else out


@dataclass
class FrameBuilder:
    """Turns the latest payloads of one vehicle into frames; keeps only what a real-time factor needs."""

    vehicle: str
    _sim_clock: deque[tuple[float, float]] = field(default_factory=deque)  # (receive time, sim time)

    def _real_time_factor(self, truth: Mapping[str, Any], received: float) -> float | None:
        pacing = truth.get("pacing")
        published = _finite(pacing.get("real_time_factor")) if isinstance(pacing, Mapping) else None
        sim_time = _finite(truth.get("time"))
        if sim_time is not None:
            if self._sim_clock and (sim_time < self._sim_clock[-1][1] or received < self._sim_clock[-1][0]):
                self._sim_clock.clear()  # the simulator restarted: its clock began again
            if not self._sim_clock or received > self._sim_clock[-1][0]:
                self._sim_clock.append((received, sim_time))
            while self._sim_clock and received - self._sim_clock[0][0] > RTF_WINDOW_S:
                self._sim_clock.popleft()
        if published is not None and published > 0:
            return published
        if len(self._sim_clock) >= 2:
            (w0, s0), (w1, s1) = self._sim_clock[0], self._sim_clock[-1]
            if w1 - w0 >= 0.5:
                return (s1 - s0) / (w1 - w0)
        return None

    def build(self, now: float, truth: Mapping[str, Any] | None, truth_received: float | None,
              mavlink: Mapping[str, Mapping[str, Any]],
              mavlink_received: Mapping[str, float]) -> dict[str, Any]:
        """One frame at wall time `now` from the latest payloads and when each arrived (same clock)."""
        last_mavlink = max(mavlink_received.values(), default=None)
        frame: dict[str, Any] = {
            "schema": FRAME_SCHEMA, "vehicle": self.vehicle, "t": now,
            "truth_age": None if truth_received is None else max(0.0, now - truth_received),
            "mavlink_age": None if last_mavlink is None else max(0.0, now - last_mavlink),
        }
        if truth_received is not None and now - truth_received <= TRUTH_STALE_S:
            frame.update(self._from_truth(truth, truth_received))
        fresh = {name: payload for name, payload in mavlink.items()
                 if now - mavlink_received.get(name, -math.inf) <= MAVLINK_STALE_S}
        frame.update(self._from_mavlink(fresh, frame.get("position")))
        return frame

    def _from_truth(self, truth: Mapping[str, Any] | None, received: float | None) -> dict[str, Any]:
        if truth is None or received is None:
            return {}
        position = _vector(truth.get("position"))
        tether = truth.get("tether") if isinstance(truth.get("tether"), Mapping) else {}
        nodes = tether.get("nodes")
        nodes = [v for v in (_vector(n) for n in nodes) if v is not None] if isinstance(nodes, list) else []
        quaternion = _vector(truth.get("attitude_quaternion"), 4)
        forward = None
        if quaternion is not None and position is not None:
            R = rotation_from_quaternion(quaternion)
            forward = [R[0][0], R[1][0], R[2][0]]  # body x axis in NED
        euler = _vector(truth.get("euler_deg"))
        raw_angles = tether.get("link_angles_rad")
        angles = [math.degrees(a) for a in raw_angles if _finite(a) is not None] \
            if isinstance(raw_angles, list) else []
        motors = truth.get("motors") if isinstance(truth.get("motors"), Mapping) else {}
        commands = motors.get("commands")
        commands = [_finite(c) for c in commands] if isinstance(commands, list) else []
        return {
            "sim_time": _finite(truth.get("time")),
            "sim_status": truth.get("status") if isinstance(truth.get("status"), str) else None,
            "position": position,
            "altitude": None if position is None else -position[2],
            "attitude": euler,
            "forward": forward,
            "nodes": nodes,
            "anchor": _vector(tether.get("anchor")),
            "link_angles": angles,
            "tension_vehicle": _norm(_vector(tether.get("tension_at_vehicle"))),
            "tension_anchor": _norm(_vector(tether.get("tension_at_anchor"))),
            **_winch(tether.get("winch")),
            "base_kind": _base_kind(truth.get("base")),
            "motors": commands,
            "rtf": self._real_time_factor(truth, received),
        }

    def _from_mavlink(self, mavlink: Mapping[str, Mapping[str, Any]],
                      position: list[float] | None) -> dict[str, Any]:
        out: dict[str, Any] = {"mode": None, "armed": None}
        heartbeat = mavlink.get("HEARTBEAT")
        if heartbeat is not None:
            base = int(heartbeat.get("base_mode") or 0)
            out["mode"] = flight_mode_name(int(heartbeat.get("autopilot") or 0), base,
                                           int(heartbeat.get("custom_mode") or 0))
            out["armed"] = is_armed(base)
        estimate = mavlink.get("LOCAL_POSITION_NED")
        if estimate is not None and _finite(estimate.get("z")) is not None:
            out["altitude_estimate"] = -float(estimate["z"])
        attitude = mavlink.get("ATTITUDE")
        if attitude is not None:
            angles = [_finite(attitude.get(k)) for k in ("roll", "pitch", "yaw")]
            out["attitude_estimate"] = None if None in angles else [math.degrees(a) for a in angles]
        setpoint = setpoint_position(mavlink.get("POSITION_TARGET_LOCAL_NED"))
        if setpoint is not None:
            out["setpoint"] = setpoint
            if setpoint[2] is not None:
                out["altitude_setpoint"] = -setpoint[2]
            if position is not None:
                error = [None if s is None else p - s for p, s in zip(position, setpoint, strict=True)]
                out["position_error"] = error
                out["position_error_norm"] = math.sqrt(sum(e * e for e in error if e is not None))
        return out
