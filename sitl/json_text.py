"""The JSON of the telemetry hot paths (truth, mirrored MAVLink, flight.mcap, the runner's truth feed).

orjson instead of the standard library: a truth sample (3.7 kB) encodes in 7 us instead of 133 and
decodes in 13 instead of 83 (benchmarks/README.md, "Fifth session"), and the server writes one every
other sensor frame for a scenario's runner, which reads it on the lockstep's path. Both ends stay strict,
standard JSON: what goes out never holds NaN or infinities (a non-finite number goes out as null, as
orjson writes it), and what comes in is read by orjson unless it is not strict JSON, when the
standard library reads it (it accepts the NaN literals other publishers may write) or says why not.
"""

from __future__ import annotations

import json
from typing import Any

import orjson

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY  # numpy scalars and arrays as numbers and lists


def encode(value: Any) -> bytes:
    """Compact UTF-8 JSON of `value`; TypeError (orjson.JSONEncodeError) for what JSON cannot hold."""
    return orjson.dumps(value, option=_OPTIONS)


def decode(data: bytes | bytearray | memoryview | str) -> Any:
    """The value of a JSON document; json.JSONDecodeError (a ValueError) for one that is not JSON."""
    try:
        return orjson.loads(data)
    except orjson.JSONDecodeError:
        return json.loads(bytes(data) if isinstance(data, memoryview) else data)
