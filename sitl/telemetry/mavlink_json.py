"""MAVLink messages as JSON payloads for `tethersim/<vehicle>/mavlink/<MESSAGE_NAME>`.

Pure: a decoded message's fields in, a JSON-ready dict out. The field names are those of the MAVLink
definition (pymavlink's `to_dict()`), so anyone who knows MAVLink can read the payload without a
tethersim-specific table; the schema is docs/telemetry.md and sitl/telemetry/schemas/mavlink_*.json.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

SCHEMA = "tethersim.mavlink/1"
STATUS_SCHEMA = "tethersim.status/1"
KEY_PREFIX = "tethersim"


def mavlink_key(vehicle: str, message_name: str) -> str:
    return f"{KEY_PREFIX}/{vehicle}/mavlink/{message_name}"


def status_key(vehicle: str) -> str:
    return f"{KEY_PREFIX}/{vehicle}/status"


def json_value(value: Any) -> Any:
    """A field value JSON can carry: NaN and infinities become null (JSON has no NaN), bytes become text."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (bytes, bytearray)):
        return bytes(value).rstrip(b"\x00").decode("utf-8", errors="replace")
    if isinstance(value, str):
        return value.rstrip("\x00")
    if isinstance(value, (list, tuple)):
        return [json_value(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): json_value(v) for k, v in value.items()}
    return value


def message_payload(fields: Mapping[str, Any], receive_time: float, source_system: int,
                    source_component: int) -> dict[str, Any]:
    """The payload of one message: its MAVLink fields, then when and from whom it was received.

    `fields` is pymavlink's `msg.to_dict()`; its `mavpackettype` is dropped because the key already
    names the message.
    """
    payload = {name: json_value(value) for name, value in fields.items() if name != "mavpackettype"}
    payload["receive_time"] = receive_time
    payload["source_system"] = source_system
    payload["source_component"] = source_component
    payload["schema"] = SCHEMA
    return payload


# PX4's custom_mode: main mode in bits 16..23, sub mode in bits 24..31 (AUTO's sub modes named).
PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                  8: "RATTITUDE"}
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW",
                      9: "PRECLAND"}
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1


def flight_mode_name(autopilot: int, base_mode: int, custom_mode: int) -> str:
    """A HEARTBEAT's mode as a ground station shows it (PX4 names; the raw number for other autopilots)."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"base {base_mode}"
    if autopilot != MAV_AUTOPILOT_PX4:
        return f"custom {custom_mode}"
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = PX4_MAIN_MODES.get(main, f"main {main}")
    if main == 4:
        return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, str(sub))}"
    return name


def is_armed(base_mode: int) -> bool:
    return bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
