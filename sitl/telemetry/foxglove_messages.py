"""Zenoh telemetry payloads as Foxglove messages: one conversion for MCAP files and the live server.

Pure: a sample's key and decoded JSON payload in, a list of `Outgoing` (topic, schema, message) out.
`sitl/telemetry/foxglove_sink.py` logs them onto Foxglove SDK channels; what it is connected to (an
MCAP writer or the WebSocket server) is its business, not this module's.

Frames. tethersim works in NED (x north, y east, z down) with a body FRD frame; Foxglove's 3D panel is
right-handed and z-up. The 3D messages (FrameTransform, PoseInFrame, SceneUpdate) therefore use
    `world`               ENU: x east, y north, z up, origin at home (ground at z = 0)
    `<vehicle>/base_link` FLU: x forward, y left, z up (ROS REP 103), at the centre of mass
and the plottable JSON channels keep the truth's own NED numbers untouched (`/<vehicle>/truth/state`
is the truth payload verbatim, `/<vehicle>/tether/state` its tether figures in NED and degrees).
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Any

from foxglove.messages import (
    Color,
    CubePrimitive,
    FrameTransform,
    LinePrimitive,
    LinePrimitiveLineType,
    LocationFix,
    LocationFixPositionCovarianceType,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

WORLD_FRAME = "world"
KEY_PREFIX = "tethersim"

# Quaternions as (w, x, y, z). NED -> ENU swaps x and y and flips z: a half turn about (1, 1, 0)/sqrt 2.
# FLU -> FRD flips y and z: a half turn about x.
_ENU_FROM_NED = (0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0)
_FRD_FROM_FLU = (0.0, 1.0, 0.0, 0.0)

TETHER_WIDTH_M = 0.02
NODE_DIAMETER_M = 0.06
ANCHOR_DIAMETER_M = 0.2
VEHICLE_SIZE_M = (0.5, 0.5, 0.15)  # a marker, not the airframe: the truth does not carry its size
TETHER_COLOR = Color(r=1.0, g=0.55, b=0.0, a=1.0)
NODE_COLOR = Color(r=0.9, g=0.9, b=0.9, a=1.0)
ANCHOR_COLOR = Color(r=0.2, g=0.4, b=1.0, a=1.0)
VEHICLE_COLOR = Color(r=0.1, g=0.8, b=0.3, a=0.8)


@dataclass(frozen=True)
class JsonSchema:
    """A JSON channel's schema: its name in Foxglove and the JSON Schema document (bytes, UTF-8)."""

    name: str
    data: bytes


@dataclass(frozen=True)
class Outgoing:
    """One message for one channel. `schema` is None for Foxglove's own types (the message says which),
    a JsonSchema for a JSON message, or `SCHEMALESS` for JSON nobody described."""

    topic: str
    message: Any  # a foxglove.messages object, or a dict for JSON channels
    schema: JsonSchema | None = None


SCHEMALESS = JsonSchema("", b"")


# ---------------------------------------------------------------------------- frames
def quaternion_multiply(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product a * b of (w, x, y, z) quaternions: the rotation b, then a."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def enu_from_ned(v: Sequence[float]) -> tuple[float, float, float]:
    """A NED position or vector in ENU (east, north, up)."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def flu_to_enu_quaternion(frd_to_ned: Sequence[float]) -> tuple[float, float, float, float]:
    """The attitude body FRD -> NED (w, x, y, z) as body FLU -> ENU, the rotation Foxglove draws."""
    q = quaternion_multiply(quaternion_multiply(_ENU_FROM_NED, frd_to_ned), _FRD_FROM_FLU)
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])


def _number(value: Any) -> float:
    """A payload number as a float; null (JSON's stand-in for NaN) as NaN."""
    return math.nan if value is None else float(value)


def _vector(values: Sequence[Any] | None) -> tuple[float, float, float] | None:
    if values is None or len(values) != 3:
        return None
    x, y, z = values
    if x is None or y is None or z is None:
        return None
    return (float(x), float(y), float(z))


def timestamp(stamp_ns: int) -> Timestamp:
    return Timestamp(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)


def base_link(vehicle: str) -> str:
    return f"{vehicle}/base_link"


# ---------------------------------------------------------------------------- schemas
@functools.cache  # read once: asked for every message
def _schema_file(name: str) -> bytes:
    return resources.files("sitl.telemetry.schemas").joinpath(name).read_bytes()


def truth_schema() -> JsonSchema:
    return JsonSchema("tethersim.truth.state", _schema_file("truth_state.json"))


@functools.cache
def mavlink_schema(message_name: str) -> JsonSchema:
    """The message's own schema where the project has one, else the schema every mirrored message obeys."""
    specific = f"mavlink_{message_name}.json"
    if resources.files("sitl.telemetry.schemas").joinpath(specific).is_file():
        return JsonSchema(f"tethersim.mavlink.{message_name}", _schema_file(specific))
    return JsonSchema("tethersim.mavlink", _schema_file("mavlink_message.json"))


_XYZ = {
    "type": "object",
    "properties": {axis: {"type": ["number", "null"]} for axis in ("north", "east", "down")},
}
TETHER_STATE_SCHEMA = JsonSchema(
    "tethersim.tether.state",
    json.dumps(
        {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": "tethersim.tether.state",
            "description": "The tether of one truth sample, for plots: NED, N, degrees. Null: not defined.",
            "type": "object",
            "properties": {
                "time": {"type": ["number", "null"], "description": "simulation time, s"},
                "attached": {"type": "boolean"},
                "links": {"type": ["integer", "null"]},
                "length_m": {"type": ["number", "null"]},
                "tension_at_vehicle": {**_XYZ, "description": "force of the tether on the vehicle, NED, N"},
                "tension_at_vehicle_n": {"type": ["number", "null"], "description": "its magnitude, N"},
                "tension_at_anchor": {**_XYZ, "description": "force of the tether on the anchor, NED, N"},
                "tension_at_anchor_n": {"type": ["number", "null"], "description": "its magnitude, N"},
                "link_angles_deg": {
                    "type": "array",
                    "items": {"type": ["number", "null"]},
                    "description": "each link's polar angle from straight down, deg (link 1 at the vehicle)",
                },
            },
        }
    ).encode(),
)


# ---------------------------------------------------------------------------- topics
def topic_of(key: str) -> str:
    """The Foxglove topic of a Zenoh key: the key without `tethersim/`, as an absolute path."""
    parts = key.split("/")
    if parts[0] == KEY_PREFIX and len(parts) > 1:
        parts = parts[1:]
    return "/" + "/".join(parts)


def split_key(key: str) -> tuple[str, str] | None:
    """(vehicle, rest) of `tethersim/<vehicle>/<rest>`, else None."""
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != KEY_PREFIX or not parts[1]:
        return None
    return parts[1], parts[2]


# ---------------------------------------------------------------------------- truth
def _pose(position_ned: Sequence[float], frd_to_ned: Sequence[float]) -> tuple[Vector3, Quaternion]:
    """The vehicle's position and attitude in `world` (ENU) as Foxglove's FLU body sees it."""
    x, y, z = enu_from_ned(position_ned)
    w, qx, qy, qz = flu_to_enu_quaternion(frd_to_ned)
    return Vector3(x=x, y=y, z=z), Quaternion(x=qx, y=qy, z=qz, w=w)


def _point(ned: Sequence[float]) -> Point3:
    x, y, z = enu_from_ned(ned)
    return Point3(x=x, y=y, z=z)


_UPRIGHT = Quaternion(w=1.0)
_NODE_SIZE = Vector3(x=NODE_DIAMETER_M, y=NODE_DIAMETER_M, z=NODE_DIAMETER_M)


def _sphere(ned: Sequence[float], diameter: float, color: Color) -> SpherePrimitive:
    x, y, z = enu_from_ned(ned)
    # The SDK copies what it is given: one orientation and one node size serve every sphere.
    size = _NODE_SIZE if diameter == NODE_DIAMETER_M else Vector3(x=diameter, y=diameter, z=diameter)
    return SpherePrimitive(pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=_UPRIGHT), size=size,
                           color=color)


def tether_scene(
    vehicle: str, tether: Mapping[str, Any], pose: tuple[Vector3, Quaternion] | None, stamp_ns: int
) -> SceneUpdate:
    """The tether as a line strip through its nodes with a sphere on each, the anchor, and the vehicle."""
    nodes = [n for n in (_vector(v) for v in tether.get("nodes") or []) if n is not None]
    lines = []
    if len(nodes) >= 2:
        lines.append(
            LinePrimitive(
                type=LinePrimitiveLineType.LineStrip,
                pose=Pose(orientation=Quaternion(w=1.0)),
                thickness=TETHER_WIDTH_M,
                points=[_point(n) for n in nodes],
                color=TETHER_COLOR,
            )
        )
    spheres = [_sphere(n, NODE_DIAMETER_M, NODE_COLOR) for n in nodes[1:]]
    anchor = _vector(tether.get("anchor")) if tether.get("anchored") else None
    if anchor is not None:
        spheres.append(_sphere(anchor, ANCHOR_DIAMETER_M, ANCHOR_COLOR))
    stamp = timestamp(stamp_ns)
    entities = [
        SceneEntity(
            timestamp=stamp, frame_id=WORLD_FRAME, id=f"{vehicle}/tether", lines=lines, spheres=spheres
        )
    ]
    if pose is not None:
        sx, sy, sz = VEHICLE_SIZE_M
        cube = CubePrimitive(
            pose=Pose(position=pose[0], orientation=pose[1]),
            size=Vector3(x=sx, y=sy, z=sz),
            color=VEHICLE_COLOR,
        )
        entities.append(
            SceneEntity(timestamp=stamp, frame_id=WORLD_FRAME, id=f"{vehicle}/vehicle", cubes=[cube])
        )
    return SceneUpdate(entities=entities)


def _ned_dict(v: tuple[float, float, float] | None) -> dict[str, float | None]:
    if v is None:
        return {"north": None, "east": None, "down": None}
    return {"north": v[0], "east": v[1], "down": v[2]}


def _norm(v: tuple[float, float, float] | None) -> float | None:
    return None if v is None else math.sqrt(sum(c * c for c in v))


def tether_state(truth: Mapping[str, Any]) -> dict[str, Any]:
    """The tether figures of a truth sample, flat enough for Foxglove's Plot panel (NED kept)."""
    tether = truth.get("tether") or {}
    at_vehicle = _vector(tether.get("tension_at_vehicle"))
    at_anchor = _vector(tether.get("tension_at_anchor"))
    angles = [None if a is None else math.degrees(a) for a in tether.get("link_angles_rad") or []]
    return {
        "time": truth.get("time"),
        "attached": bool(tether.get("attached", False)),
        "links": tether.get("links"),
        "length_m": tether.get("length_m"),
        "tension_at_vehicle": _ned_dict(at_vehicle),
        "tension_at_vehicle_n": _norm(at_vehicle),
        "tension_at_anchor": _ned_dict(at_anchor),
        "tension_at_anchor_n": _norm(at_anchor),
        "link_angles_deg": angles,
    }


def truth_messages(
    vehicle: str, truth: Mapping[str, Any], stamp_ns: int, verbatim: bool = True
) -> list[Outgoing]:
    """Everything Foxglove shows of one truth sample (`tethersim.truth.state/1`).

    `verbatim` adds the payload itself on `/<vehicle>/truth/state`; a caller whose dict holds only
    some of the schema's fields (a scenario's recording) leaves it out.
    """
    base = f"/{vehicle}"
    out = [Outgoing(f"{base}/truth/state", dict(truth), truth_schema())] if verbatim else []
    position = _vector(truth.get("position"))
    attitude = truth.get("attitude_quaternion")
    pose = None
    if position is not None and attitude is not None and len(attitude) == 4 and None not in attitude:
        pose = _pose(position, [float(c) for c in attitude])
        stamp = timestamp(stamp_ns)
        out.append(
            Outgoing(
                f"{base}/tf",
                FrameTransform(
                    timestamp=stamp,
                    parent_frame_id=WORLD_FRAME,
                    child_frame_id=base_link(vehicle),
                    translation=pose[0],
                    rotation=pose[1],
                ),
            )
        )
        out.append(
            Outgoing(
                f"{base}/pose",
                PoseInFrame(
                    timestamp=stamp, frame_id=WORLD_FRAME, pose=Pose(position=pose[0], orientation=pose[1])
                ),
            )
        )
    tether = truth.get("tether")
    if isinstance(tether, Mapping):
        out.append(Outgoing(f"{base}/tether/scene", tether_scene(vehicle, tether, pose, stamp_ns)))
        out.append(Outgoing(f"{base}/tether/state", tether_state(truth), TETHER_STATE_SCHEMA))
    geodetic = truth.get("geodetic") or {}
    if geodetic.get("latitude_deg") is not None and geodetic.get("longitude_deg") is not None:
        out.append(
            Outgoing(
                f"{base}/location/truth",
                LocationFix(
                    timestamp=timestamp(stamp_ns),
                    frame_id=base_link(vehicle),
                    latitude=float(geodetic["latitude_deg"]),
                    longitude=float(geodetic["longitude_deg"]),
                    altitude=_number(geodetic.get("altitude_m")),
                    position_covariance=[0.0] * 9,
                    position_covariance_type=LocationFixPositionCovarianceType.Known,  # exact: the truth
                ),
            )
        )
    return out


# ---------------------------------------------------------------------------- MAVLink
UINT16_UNKNOWN = 65535


def location_from_global_position(
    vehicle: str, fields: Mapping[str, Any], stamp_ns: int
) -> LocationFix | None:
    """The autopilot's estimate (GLOBAL_POSITION_INT: degE7, mm MSL, cdeg) as a LocationFix."""
    lat, lon, alt = fields.get("lat"), fields.get("lon"), fields.get("alt")
    if lat is None or lon is None or alt is None:
        return None
    heading = fields.get("hdg")
    return LocationFix(
        timestamp=timestamp(stamp_ns),
        frame_id=base_link(vehicle),
        latitude=lat * 1e-7,
        longitude=lon * 1e-7,
        altitude=alt * 1e-3,
        position_covariance=[0.0] * 9,
        position_covariance_type=LocationFixPositionCovarianceType.Unknown,
        heading=None if heading is None or heading == UINT16_UNKNOWN else heading * 0.01,
    )


def mavlink_messages(
    vehicle: str, message_name: str, fields: Mapping[str, Any], stamp_ns: int
) -> list[Outgoing]:
    """A mirrored MAVLink message on its own JSON channel (and GLOBAL_POSITION_INT as a LocationFix too)."""
    out = [Outgoing(f"/{vehicle}/mavlink/{message_name}", dict(fields), mavlink_schema(message_name))]
    if message_name == "GLOBAL_POSITION_INT":
        fix = location_from_global_position(vehicle, fields, stamp_ns)
        if fix is not None:
            out.append(Outgoing(f"/{vehicle}/location/estimate", fix))
    return out


# ---------------------------------------------------------------------------- any sample
def sample_messages(key: str, payload: Any, stamp_ns: int) -> list[Outgoing]:
    """The Foxglove messages of one Zenoh sample (its JSON payload decoded); [] for what is not JSON.

    Truth and MAVLink get their typed channels; any other JSON object keeps its key as a schemaless
    JSON channel, so a recording loses nothing the key space carries as JSON.
    """
    if not isinstance(payload, Mapping):
        return []
    where = split_key(key)
    if where is not None:
        vehicle, rest = where
        if rest == "truth/state":
            return truth_messages(vehicle, payload, stamp_ns)
        if rest.startswith("mavlink/") and rest.count("/") == 1:
            return mavlink_messages(vehicle, rest.split("/", 1)[1], payload, stamp_ns)
    return [Outgoing(topic_of(key), dict(payload), SCHEMALESS)]
