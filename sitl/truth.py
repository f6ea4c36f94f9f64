"""The ground-truth payload of `tethersim/<vehicle>/truth/state`: plain data from the simulation state.

Pure: the server hands in a snapshot, this returns a dict (JSON-ready lists and numbers). The schema
is `sitl/telemetry/schemas/truth_state.json` and docs/telemetry.md; bump SCHEMA when a field changes meaning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vehicle_model import State, TetheredMulticopter

SCHEMA = "tethersim.truth.state/1"


def quaternion_from_rotation(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (body FRD to NED), by Shepperd's method.

    Plain floats inside: this runs at the ground-truth message rate, where numpy scalar indexing would
    dominate.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    trace = r00 + r11 + r22
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s]
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = [(r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s]
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = [(r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = [(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s]
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = -1.0 if q[0] < 0.0 else 1.0
    return np.array([sign * x / norm for x in q])


def euler_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad), Z-Y-X aerospace convention."""
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


@dataclass
class Snapshot:
    """Everything the payload needs from one instant of the simulation (copies, safe to keep)."""

    time_usec: int
    state: State
    thrust: float
    moment: np.ndarray
    motor_commands: np.ndarray
    rotor_speeds: np.ndarray
    rotor_thrusts: np.ndarray
    motor_health: np.ndarray
    wind: np.ndarray
    winch: dict | None = None  # sitl.ground_winch.WinchReading.as_dict(), when the winch is simulated


@dataclass
class TetherStatus:
    """What has happened to the tether (the model alone cannot say it was snagged or broken)."""

    attached: bool = True
    snagged: bool = False
    snag_node: int | None = None
    original_links: int = 0


@dataclass
class RunStatus:
    """The server's side of the payload: what it is doing, its pacing and link counters."""

    status: str = "waiting"  # waiting | running | paused | diverged
    detail: str = ""
    mode: str = "none"  # none | freewheel | lockstep | realtime
    pacing: dict = field(default_factory=dict)
    link: dict = field(default_factory=dict)
    faults: dict = field(default_factory=dict)
    events: list = field(default_factory=list)


def _vec(a: np.ndarray) -> list[float]:
    """A vector as Python floats, converted in C (a truth sample has a dozen: a third of its build)."""
    return np.asarray(a, dtype=float).tolist()


BASE_KINDS = {"Truck": "truck", "Ship": "ship", "UniformBase": "uniform"}


def base_payload(model: TetheredMulticopter, time: float) -> dict | None:
    """The moving base the anchor rides, at `time`: None on fixed ground (sitl [base] kind 'fixed')."""
    if not model.tether.moving_base or model.tether.anchor is None:
        return None
    sample = model.tether.base.sample(time)
    return {
        "kind": BASE_KINDS.get(type(model.tether.base).__name__, "moving"),
        "anchor_position": _vec(sample.position),
        "anchor_velocity": _vec(sample.velocity),
        "attitude_deg": [math.degrees(float(a)) for a in sample.attitude],
    }


def state_payload(
    vehicle: str,
    model: TetheredMulticopter,
    snap: Snapshot,
    tether: TetherStatus,
    run: RunStatus,
    geodetic: tuple[float, float, float],
) -> dict:
    """The truth/state message as a dict; see sitl/telemetry/schemas/truth_state.json."""
    s = snap.state
    roll, pitch, yaw = euler_from_rotation(s.attitude)
    nodes, angles, tension_vehicle, on_last_node = model.tether_observables(s, snap.thrust, snap.moment)
    link_angles = angles.tolist()  # [] and zero forces without a tether
    anchor = model.anchor_at(s.time)[0] if model.tether.anchor is not None else None
    return {
        "schema": SCHEMA,
        "vehicle": vehicle,
        "time": snap.time_usec * 1e-6,
        "time_usec": int(snap.time_usec),
        "status": run.status,
        "status_detail": run.detail,
        "mode": run.mode,
        "position": _vec(s.position),
        "velocity": _vec(s.velocity),
        "attitude_quaternion": quaternion_from_rotation(s.attitude).tolist(),
        "euler_deg": [math.degrees(roll), math.degrees(pitch), math.degrees(yaw)],
        "body_rates": _vec(s.body_rates),
        "geodetic": {"latitude_deg": geodetic[0], "longitude_deg": geodetic[1], "altitude_m": geodetic[2]},
        "wind": _vec(snap.wind),
        "thrust": float(snap.thrust),
        "moment": _vec(snap.moment),
        "motors": {
            "commands": _vec(snap.motor_commands),
            "speeds": _vec(snap.rotor_speeds),
            "thrusts": _vec(snap.rotor_thrusts),
            "health": _vec(snap.motor_health),
        },
        "tether": {
            "attached": tether.attached,
            "links": model.links,
            "length_m": model.tether.length if model.links else 0.0,
            "anchored": anchor is not None and model.links > 0,
            "anchor": _vec(anchor) if anchor is not None and model.links > 0 else None,
            "snagged": tether.snagged,
            "snag_node": tether.snag_node,
            "nodes": nodes.tolist(),
            "link_angles_rad": link_angles,
            "tension_at_vehicle": _vec(tension_vehicle),
            "tension_at_anchor": _vec(-on_last_node),
            "winch": snap.winch,
        },
        "base": base_payload(model, s.time),
        "pacing": run.pacing,
        "link": run.link,
        "faults": run.faults,
        "events": run.events,
    }
