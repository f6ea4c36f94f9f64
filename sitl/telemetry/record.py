"""The recording format of `tethersim telemetry record`: JSON Lines, one sample a line.

    {"t": 1718000000.123456, "key": "tethersim/drone1/truth/state", "payload": {...}}

Why JSON Lines: every payload on the key space is already JSON, so a line keeps it verbatim and
readable; a recording cut short by a crash loses at most its last line; `pandas.read_json(path,
lines=True)` loads it as is (and `pandas.json_normalize` flattens the payloads); `grep`, `jq` and
`tail -f` work on it; and replay needs nothing but the three fields. Pure: no file access here.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from typing import Any


class RecordError(ValueError):
    """A line that is not a sample of this format (the message says what is wrong)."""


@dataclass(frozen=True)
class RecordedSample:
    t: float  # receive time, unix seconds
    key: str
    payload: bytes  # exactly what a publisher would put


def decode_payload(payload: bytes) -> tuple[str, Any]:
    """The field name and value a payload is stored under: JSON as JSON, other text as text, else base64."""
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError:
        return "payload_base64", base64.b64encode(payload).decode("ascii")
    try:
        return "payload", json.loads(text)
    except ValueError:
        return "payload_text", text


def record_line(t: float, key: str, payload: bytes) -> str:
    """One line of the file (no newline)."""
    field, value = decode_payload(payload)
    return json.dumps({"t": t, "key": key, field: value}, separators=(",", ":"))


def parse_line(line: str) -> RecordedSample:
    try:
        obj = json.loads(line)
    except ValueError as exc:
        raise RecordError(f"not JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise RecordError("not a JSON object")
    t, key = obj.get("t"), obj.get("key")
    if not isinstance(t, (int, float)) or isinstance(t, bool):
        raise RecordError("'t' must be a number (unix seconds)")
    if not isinstance(key, str) or not key:
        raise RecordError("'key' must be a non-empty string")
    if "payload" in obj:
        payload = json.dumps(obj["payload"], separators=(",", ":")).encode()
    elif "payload_text" in obj:
        payload = str(obj["payload_text"]).encode()
    elif "payload_base64" in obj:
        try:
            payload = base64.b64decode(obj["payload_base64"], validate=True)
        except ValueError as exc:
            raise RecordError(f"'payload_base64' is not base64 ({exc})") from None
    else:
        raise RecordError("no 'payload', 'payload_text' or 'payload_base64'")
    return RecordedSample(float(t), key, payload)


def rename_vehicle(key: str, vehicle: str | None) -> str:
    """`tethersim/<old>/rest` as `tethersim/<vehicle>/rest`, so a replay can run beside the live vehicle."""
    if not vehicle:
        return key
    parts = key.split("/")
    if len(parts) >= 2 and parts[0] == "tethersim":
        parts[1] = vehicle
    return "/".join(parts)
