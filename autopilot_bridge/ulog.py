"""The ULog file format, encoded: pure functions from values to bytes, no files.

Written from PX4's specification (PX4-Autopilot `docs/en/dev_log/ulog_file_format.md`): a 16-byte
header, then messages of `uint16 size, uint8 type, payload` (size excludes the 3-byte header),
little endian, packed. The definitions section (flag bits, formats, info, initial parameters)
comes first; the data section (subscriptions, data, logged strings, parameter changes, sync)
follows. pyulog, PX4's own reader, is what the tests read these bytes with.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
SYNC_MAGIC = bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12))

# C type name -> struct code, as the specification lists the types.
TYPE_CODES = {
    "int8_t": "b",
    "uint8_t": "B",
    "int16_t": "h",
    "uint16_t": "H",
    "int32_t": "i",
    "uint32_t": "I",
    "int64_t": "q",
    "uint64_t": "Q",
    "float": "f",
    "double": "d",
    "bool": "?",
    "char": "c",
}

# Linux kernel log levels as ASCII digits, the `log_level` byte of a logged string; MAVLink's
# MAV_SEVERITY uses the same numbering (0 emergency ... 7 debug).
LEVEL_BASE = ord("0")


def _split(type_text: str) -> tuple[str, int]:
    """ "float[3]" -> ("float", 3); "float" -> ("float", 1)."""
    base, _, rest = type_text.partition("[")
    if base not in TYPE_CODES:
        raise ValueError(f"unknown ULog type {type_text!r}")
    return base, int(rest.rstrip("]")) if rest else 1


@dataclass(frozen=True)
class Topic:
    """One logged message format: a name and its (type, field name) list, `timestamp` first."""

    name: str
    fields: tuple[tuple[str, str], ...]
    _struct: struct.Struct = field(init=False, repr=False, compare=False)
    _arrays: tuple[int, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.fields or self.fields[0] != ("uint64_t", "timestamp"):
            raise ValueError(f"{self.name}: the first field must be uint64_t timestamp")
        codes, arrays = "<", []
        for type_text, _ in self.fields:
            base, count = _split(type_text)
            codes += f"{count}{TYPE_CODES[base]}" if count > 1 else TYPE_CODES[base]
            arrays.append(count if "[" in type_text else 0)
        object.__setattr__(self, "_struct", struct.Struct(codes))
        object.__setattr__(self, "_arrays", tuple(arrays))

    @property
    def size(self) -> int:
        return self._struct.size

    @property
    def field_names(self) -> tuple[str, ...]:
        return tuple(name for _, name in self.fields)

    def format_text(self) -> str:
        return f"{self.name}:" + "".join(f"{t} {n};" for t, n in self.fields)

    def pack(self, values: Sequence) -> bytes:
        """The packed record of one sample; array fields take a sequence of their length."""
        flat = []
        for value, count in zip(values, self._arrays, strict=True):
            if count:
                items = list(value)
                if len(items) != count:
                    raise ValueError(f"{self.name}: array of {count} expected, got {len(items)}")
                flat.extend(items)
            else:
                flat.append(value)
        return self._struct.pack(*flat)


def _message(kind: str, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"ULog '{kind}' message of {len(payload)} bytes is too long")
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def header(timestamp_us: int) -> bytes:
    """The file header: magic, version, and when logging started (microseconds since boot)."""
    return MAGIC + bytes((VERSION,)) + struct.pack("<Q", timestamp_us)


def flag_bits() -> bytes:
    """The 'B' message, first after the header: no compatible or incompatible flags, no appended data."""
    return _message("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))


def format_definition(topic: Topic) -> bytes:
    return _message("F", topic.format_text().encode("ascii"))


def _key_value(kind: str, type_text: str, key: str, value: bytes) -> bytes:
    key_text = f"{type_text} {key}".encode("ascii")
    if len(key_text) > 255:
        raise ValueError(f"ULog key {key!r} is too long")
    return _message(kind, bytes((len(key_text),)) + key_text + value)


def info(key: str, value: str | int | float) -> bytes:
    """An 'I' message: a string becomes char[len], an int int32_t, a float float."""
    if isinstance(value, str):
        data = value.encode("utf-8")
        return _key_value("I", f"char[{len(data)}]", key, data)
    if isinstance(value, bool) or isinstance(value, int):
        return _key_value("I", "int32_t", key, struct.pack("<i", int(value)))
    return _key_value("I", "float", key, struct.pack("<f", float(value)))


def parameter(name: str, value: float, is_int: bool) -> bytes:
    """A 'P' message: in the definitions section the value at start, in the data section a change."""
    if is_int:
        return _key_value("P", "int32_t", name, struct.pack("<i", int(value)))
    return _key_value("P", "float", name, struct.pack("<f", float(value)))


def subscription(msg_id: int, topic: Topic, multi_id: int = 0) -> bytes:
    """An 'A' message: `msg_id` now stands for instance `multi_id` of `topic` in the data messages."""
    return _message("A", struct.pack("<BH", multi_id, msg_id) + topic.name.encode("ascii"))


def data(msg_id: int, topic: Topic, values: Sequence) -> bytes:
    return _message("D", struct.pack("<H", msg_id) + topic.pack(values))


def logged_string(severity: int, timestamp_us: int, text: str) -> bytes:
    """An 'L' message: one printf-style line (here: one STATUSTEXT) with its level."""
    level = LEVEL_BASE + max(0, min(7, int(severity)))
    return _message("L", struct.pack("<BQ", level, timestamp_us) + text.encode("utf-8"))


def sync() -> bytes:
    """An 'S' message: a known byte pattern a reader can resynchronise on after corruption."""
    return _message("S", SYNC_MAGIC)


def dropout(duration_ms: int) -> bytes:
    """An 'O' message: this much logging was lost (the writer could not keep up)."""
    return _message("O", struct.pack("<H", max(0, min(0xFFFF, int(duration_ms)))))
