"""Fault and wind commands: what they are, how they look on the wire (JSON), and how to check them.

Commands reach the server on Zenoh key `tethersim/<vehicle>/command/fault` (or `.../command/wind`),
either as a put or as a query whose payload is the command (the reply says whether it was accepted).
Pure: parsing and checking only; the server applies them at the next frame.

    {"fault": "motor", "motor": 1, "factor": 0.0}        motor 1..k (PX4 numbering), thrust x factor
    {"fault": "gps_loss", "duration_s": 10}              no fix for 10 s (omit duration: until restored)
    {"fault": "gps_restore"}
    {"fault": "wind", "mean": [3, 0, 0]}                 new constant wind, NED m/s (air moving to)
    {"fault": "gust", "amplitude": [4, 0, 0], "duration_s": 2}   1-cosine gust starting now
    {"fault": "tether_snag", "node": 12}                 node 1..n anchored where it is (default n)
    {"fault": "tether_break"}                            the tether parts at the vehicle
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class MotorFailure:
    motor: int  # 1..k, PX4 motor numbering
    factor: float  # 0 failed .. 1 healthy


@dataclass(frozen=True)
class GpsLoss:
    duration_s: float | None  # None: until a gps_restore


@dataclass(frozen=True)
class GpsRestore:
    pass


@dataclass(frozen=True)
class WindChange:
    mean: tuple[float, float, float]  # m/s NED


@dataclass(frozen=True)
class WindGust:
    amplitude: tuple[float, float, float]  # m/s NED, peak
    duration_s: float


@dataclass(frozen=True)
class TetherSnag:
    node: int | None  # 1..n; None: the far end


@dataclass(frozen=True)
class TetherBreak:
    pass


Command = MotorFailure | GpsLoss | GpsRestore | WindChange | WindGust | TetherSnag | TetherBreak

KINDS = {
    "motor": MotorFailure,
    "gps_loss": GpsLoss,
    "gps_restore": GpsRestore,
    "wind": WindChange,
    "gust": WindGust,
    "tether_snag": TetherSnag,
    "tether_break": TetherBreak,
}
NAMES = {cls: name for name, cls in KINDS.items()}


def _number(data: dict, key: str, low: float = -math.inf, high: float = math.inf) -> float:
    value = data.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"'{key}' must be a finite number, got {value!r}")
    if not low <= value <= high:
        raise ValueError(f"'{key}' must be in [{low}, {high}], got {value!r}")
    return float(value)


def _vector(data: dict, key: str, limit: float = 50.0) -> tuple[float, float, float]:
    value = data.get(key)
    if not isinstance(value, list) or len(value) != 3:
        raise ValueError(f"'{key}' must be a list of 3 numbers (NED, m/s), got {value!r}")
    out = []
    for item in value:
        if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(item):
            raise ValueError(f"'{key}' must hold finite numbers, got {value!r}")
        if abs(item) > limit:
            raise ValueError(f"'{key}' components must be within +-{limit} m/s, got {value!r}")
        out.append(float(item))
    return out[0], out[1], out[2]


def parse(payload: bytes | str, default_kind: str | None = None) -> Command:
    """The command in a JSON payload; ValueError says what is wrong with it."""
    try:
        data = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"command is not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"command must be a JSON object, got {type(data).__name__}")
    kind = data.get("fault", default_kind)
    if kind not in KINDS:
        raise ValueError(f"'fault' must be one of {sorted(KINDS)}, got {kind!r}")
    allowed = {"fault"} | {
        "motor": {"motor", "factor"},
        "gps_loss": {"duration_s"},
        "wind": {"mean"},
        "gust": {"amplitude", "duration_s"},
        "tether_snag": {"node"},
    }.get(kind, set())
    extra = sorted(set(data) - allowed)
    if extra:
        raise ValueError(f"unknown keys for '{kind}': {extra}; expected {sorted(allowed - {'fault'})}")
    if kind == "motor":
        motor = data.get("motor")
        if isinstance(motor, bool) or not isinstance(motor, int) or motor < 1:
            raise ValueError(f"'motor' must be an integer >= 1 (PX4 numbering), got {motor!r}")
        return MotorFailure(motor, _number(data, "factor", 0.0, 1.0) if "factor" in data else 0.0)
    if kind == "gps_loss":
        return GpsLoss(_number(data, "duration_s", 0.0) if "duration_s" in data else None)
    if kind == "gps_restore":
        return GpsRestore()
    if kind == "wind":
        return WindChange(_vector(data, "mean"))
    if kind == "gust":
        duration = _number(data, "duration_s", 1e-3, 3600.0) if "duration_s" in data else 2.0
        return WindGust(_vector(data, "amplitude"), duration)
    if kind == "tether_snag":
        node = data.get("node")
        if node is not None and (isinstance(node, bool) or not isinstance(node, int) or node < 1):
            raise ValueError(f"'node' must be an integer >= 1, got {node!r}")
        return TetherSnag(node)
    return TetherBreak()


def to_json(command: Command) -> str:
    """The wire form of a command (what `parse` reads back)."""
    data = {"fault": NAMES[type(command)]}
    data.update(
        {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(command).items() if v is not None}
    )
    return json.dumps(data)
