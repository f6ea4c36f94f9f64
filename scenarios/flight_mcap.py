"""A run's recording as Foxglove messages, for the `flight.mcap` beside `timeseries.csv`. Pure.

Both runners (direct and sitl) end with a `Recording`; each of its rows is put in the shape of the
physics server's truth payload (the fields the Foxglove conversion reads) and handed to the same
conversion the live tools use (`sitl/telemetry/foxglove_messages.py`), so a scenario's file shows
the same 3D tether, pose and plots as a live recording. Every row also goes out whole, NED and
degrees as in the CSV, on `/<vehicle>/timeseries`. In sitl mode the autopilot's MAVLink, as the
runner's ground station received it, goes on `/<vehicle>/mavlink/<MSG>` as a mirror would publish it,
put on the simulated clock by its time_boot_ms (scenarios/gcs.py). Log times are simulation time.
"""

from __future__ import annotations

import heapq
import json
import math
from collections.abc import Iterable, Iterator, Mapping

from pymavlink.dialects.v20 import common as mavlink

from scenarios.recording import Recording
from sitl.geodesy import LocalFrame
from sitl.telemetry.foxglove_messages import JsonSchema, Outgoing, mavlink_messages, truth_messages
from sitl.telemetry.mavlink_json import message_payload


def timeseries_schema(rec: Recording) -> JsonSchema:
    """The JSON Schema of a `/<vehicle>/timeseries` row: every CSV column (null: NaN in the CSV)."""
    properties: dict = {name: {"type": ["number", "null"]} for name in rec.names}
    properties["mode"] = {"type": "string"}
    document = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "tethersim.scenario.timeseries",
        "description": "One row of a scenario's timeseries.csv (docs/scenarios.md): NED, SI, angles in deg.",
        "type": "object",
        "required": [*rec.names, "mode"],
        "properties": properties,
    }
    return JsonSchema("tethersim.scenario.timeseries", json.dumps(document).encode())


def truth_view(
    column: Mapping[str, float],
    nodes: list[list[float]],
    theta_deg: list[float],
    frame: LocalFrame,
    vehicle: str,
) -> dict:
    """One recording row (its columns by name; its nodes and link angles, NaN where the tether is
    shorter) in the fields of `tethersim.truth.state/1` that the Foxglove conversion reads."""
    present = [p for p in nodes if p[0] == p[0] and p[1] == p[1] and p[2] == p[2]]  # NaN != NaN
    angles = [math.radians(a) for a in theta_deg if math.isfinite(a)]
    position = [column["north"], column["east"], column["down"]]
    where = frame.to_geodetic(*position)
    return {
        "vehicle": vehicle,
        "time": column["time"],
        "position": position,
        "attitude_quaternion": [column["q_w"], column["q_x"], column["q_y"], column["q_z"]],
        "geodetic": {
            "latitude_deg": where.latitude_deg,
            "longitude_deg": where.longitude_deg,
            "altitude_m": where.altitude_m,
        },
        "tether": {
            "attached": len(angles) > 0,
            "links": len(angles),
            "nodes": present,
            "link_angles_rad": angles,
            "tension_at_vehicle": [column["tension_north"], column["tension_east"], column["tension_down"]],
            "anchored": False,
        },
    }


def flight_messages(
    rec: Recording, frame: LocalFrame, vehicle: str, mavlink: Iterable[tuple[int, float, bytes]] = ()
) -> Iterator[tuple[int, list[Outgoing]]]:
    """(log time ns, messages) of every row and of every MAVLink packet the ground station kept
    (simulated time us, receive time, packet: sitl mode), merged in time order."""
    return heapq.merge(
        _row_messages(rec, frame, vehicle), _mavlink_messages(mavlink, vehicle), key=lambda batch: batch[0]
    )


def _mavlink_messages(
    packets: Iterable[tuple[int, float, bytes]], vehicle: str
) -> Iterator[tuple[int, list[Outgoing]]]:
    parser = mavlink.MAVLink(None)
    for usec, received, packet in packets:
        try:
            msg = parser.decode(bytearray(packet))
        except mavlink.MAVError:  # it parsed once; a packet that does not now is left out, not fatal
            continue
        payload = message_payload(msg.to_dict(), received, msg.get_srcSystem(), msg.get_srcComponent())
        yield usec * 1000, mavlink_messages(vehicle, msg.get_type(), payload, usec * 1000)


def _row_messages(rec: Recording, frame: LocalFrame, vehicle: str) -> Iterator[tuple[int, list[Outgoing]]]:
    schema = timeseries_schema(rec)
    names, modes = rec.names, rec.modes
    # Python floats, each array converted once (they are copies): the same values as indexing numpy,
    # without a numpy scalar per field.
    nodes, theta = rec.nodes.tolist(), rec.theta.tolist()
    for index, values in enumerate(rec.array.tolist()):
        column = dict(zip(names, values, strict=True))
        stamp_ns = round(values[0] * 1e9)
        truth = truth_view(column, nodes[index], theta[index], frame, vehicle)
        messages = truth_messages(vehicle, truth, stamp_ns, verbatim=False)
        row: dict = {name: v if math.isfinite(v) else None for name, v in column.items()}
        row["mode"] = modes[index]
        messages.append(Outgoing(f"/{vehicle}/timeseries", row, schema))
        yield stamp_ns, messages
