"""MAVLink 2 framing for the few messages sent every sensor frame, without pymavlink's per-message Python.

pymavlink builds a message object, a header object and a CRC object for every message it packs, and
parses a stream byte-run by byte-run; on the simulator link (HIL_SENSOR, HIL_STATE_QUATERNION and
HIL_ACTUATOR_CONTROLS 250 times a simulated second, HIL_GPS) that is most of a frame's Python. This
module does the same framing with one precompiled `struct.Struct` per message, built from pymavlink's
own tables (field order on the wire, array lengths, CRC extra), so no layout is written by hand:

- `HotEncoder.pack(msg_class, *fields)`: the bytes `msg_class(*fields).pack(mav)` gives (same sequence
  number, trailing-zero truncation and CRC; signing falls back to pymavlink).
- `HotParser.parse_buffer(data)`: what `mav.parse_buffer(data)` returns for a stream of whole, unsigned
  MAVLink 2 frames of the hot messages (pymavlink message objects); anything else (a partial frame,
  bad bytes, a signed or unknown message, MAVLink 1) goes to pymavlink's own parser, in order.
- `HotParser.parse_records(data)`: the same, but every hot message as a record (a named tuple of its
  fields, with `get_type()`): the two ends of the simulator link read fields only, and building a
  pymavlink message object, its header and its buffer copy was half of a frame's parse. The
  autopilot's streamed telemetry is built as records too, and `HotEncoder.pack(cls, *record)` frames
  one.

tests/sitl/test_mavlink_wire.py checks both against pymavlink byte for byte and field for field.

The package is what the simulator link's two ends share: this framing, how each waits for the other
(`spin_wait`), and what numba loads when either process starts (`numba_start`).
"""

from __future__ import annotations

import struct
from collections import namedtuple
from collections.abc import Iterable

from pymavlink.dialects.v20 import common as mavlink

try:  # what pymavlink itself uses for the X.25 CRC when it is installed
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - pymavlink's pure-Python CRC
    _mcrf4xx = None

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_MAGIC_V2 = 253
_HEADER_LEN = 10
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED


def _crc(data: bytes) -> int:
    if _mcrf4xx is not None:
        return _mcrf4xx(data, 0xFFFF)
    return mavlink.x25crc(data).crc  # pragma: no cover


class _Layout:
    """One message's wire layout, from pymavlink's class attributes."""

    def __init__(self, msg_class: type) -> None:
        self.msg_class = msg_class
        self.msg_id = msg_class.id
        self.crc_extra = bytes([msg_class.crc_extra])
        self.unpacker: struct.Struct = msg_class.unpacker
        lengths = msg_class.lengths  # per wire field
        orders = msg_class.orders  # constructor argument i is wire field orders[i]
        self.arrays = any(n > 1 for n in lengths)
        starts = [sum(lengths[:j]) for j in range(len(lengths))]
        # (start in the unpacked tuple, length or 0 for a scalar), in constructor order
        self.slices = [(starts[orders[i]], lengths[orders[i]] if msg_class.array_lengths[orders[i]] else 0)
                       for i in range(len(orders))]
        # constructor index of each wire field, and whether it is an array
        self.wire = [(orders.index(j), msg_class.array_lengths[j] > 0) for j in range(len(lengths))]
        self.identity = not self.arrays and list(orders) == list(range(len(orders)))
        self.record = record_class(msg_class)

    def payload(self, fields: tuple) -> bytes:
        if self.identity:
            return self.unpacker.pack(*fields)
        values: list = []
        for i, is_array in self.wire:
            if is_array:
                values.extend(fields[i])
            else:
                values.append(fields[i])
        return self.unpacker.pack(*values)

    def arguments(self, t: tuple) -> list:
        if self.identity:
            return list(t)
        return [t[s] if n == 0 else list(t[s:s + n]) for s, n in self.slices]


_RECORDS: dict[tuple[str, tuple[str, ...]], type] = {}


def record_class(msg_class: type) -> type:
    """A named tuple of `msg_class`'s fields in its constructor's order (arrays as lists, as pymavlink
    gives them), with the message's `get_type()`: what a reader of fields needs, at a tuple's cost.
    One class per message, whichever dialect's class asks (the common messages are the same in all),
    so that a record built by one module is known by the encoder of another."""
    kind = msg_class.msgname
    key = (kind, tuple(msg_class.fieldnames))
    record = _RECORDS.get(key)
    if record is None:
        base = namedtuple(kind.title().replace("_", ""), msg_class.fieldnames)
        methods = {"__slots__": (), "get_type": lambda self: kind}
        record = _RECORDS[key] = type(base.__name__, (base,), methods)
    return record


class HotEncoder:
    """Packs the given message classes as `mav` would (its system, component and sequence number)."""

    def __init__(self, mav: mavlink.MAVLink, message_classes: Iterable[type]) -> None:
        self.mav = mav
        self._layouts = {cls: _Layout(cls) for cls in message_classes}

    def pack(self, msg_class: type, *fields: object) -> bytes:
        """The bytes of `msg_class(*fields).pack(mav)`; fields in the constructor's order."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return msg_class(*fields).pack(mav)
        layout = self._layouts[msg_class]
        payload = layout.payload(fields)
        stripped = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2 drops trailing zeros, keeps one byte
        msg_id = layout.msg_id
        header = _HEADER.pack(_MAGIC_V2, len(stripped), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                              msg_id & 0xFFFF, msg_id >> 16)
        body = header + stripped
        return body + _CRC.pack(_crc(body[1:] + layout.crc_extra))


class HotParser:
    """Parses a byte stream: hot messages here, everything else by pymavlink's parser `mav`."""

    def __init__(self, mav: mavlink.MAVLink, message_classes: Iterable[type]) -> None:
        self.mav = mav
        self._layouts = {cls.id: _Layout(cls) for cls in message_classes}
        self._by_class = {layout.msg_class: layout for layout in self._layouts.values()}
        self.fast_messages = 0  # decoded here (the rest went to pymavlink)

    def _pymavlink_pending(self) -> bool:
        mav = self.mav
        return len(mav.buf) - mav.buf_index > 0

    def parse_buffer(self, data: bytes) -> list:
        """The messages in `data`, in order, as pymavlink's `parse_buffer` would return them."""
        return self._parse(data, False)

    def parse_records(self, data: bytes) -> list:
        """As `parse_buffer`, but each hot message as its record (`record_class`), whoever parsed it."""
        return self._parse(data, True)

    def _pymavlink(self, data: bytes, records: bool) -> list:
        messages = self.mav.parse_buffer(data) or []
        if not records:
            return messages
        by_class = self._by_class
        out = []
        for m in messages:
            layout = by_class.get(type(m))
            out.append(m if layout is None else layout.record._make([getattr(m, n) for n in m.fieldnames]))
        return out

    def _parse(self, data: bytes, records: bool) -> list:
        if self._pymavlink_pending() or self.mav.signing.secret_key is not None:
            return self._pymavlink(data, records)
        out = []
        layouts = self._layouts
        size = len(data)
        i = 0
        while i < size:
            if data[i] != _MAGIC_V2 or i + _HEADER_LEN > size:
                break
            _, mlen, incompat, compat, seq, system, component, low, high = _HEADER.unpack_from(data, i)
            end = i + _HEADER_LEN + mlen + 2
            if end > size or incompat & _SIGNED:
                break
            layout = layouts.get(low | (high << 16))
            crc = _CRC.unpack_from(data, end - 2)[0]
            if layout is None or _crc(data[i + 1:end - 2] + layout.crc_extra) != crc:
                # not ours, or damaged: pymavlink parses (and counts) it; if the frame was not whole
                # after all, the rest of the stream is pymavlink's too
                out.extend(self._pymavlink(data[i:end], records))
                i = end
                if self._pymavlink_pending():
                    break
                continue
            payload = data[i + _HEADER_LEN:end - 2]
            csize = layout.unpacker.size
            if len(payload) < csize:
                payload = payload + bytes(csize - len(payload))  # the zeros MAVLink 2 stripped
            fields = layout.arguments(layout.unpacker.unpack(payload[:csize]))
            if records:
                out.append(layout.record._make(fields))
            else:
                msg = layout.msg_class(*fields)
                msg._msgbuf = bytearray(data[i:end])
                msg._payload = payload
                msg._crc = crc
                msg._header = mavlink.MAVLink_header(
                    layout.msg_id, incompat, compat, mlen, seq, system, component
                )
                out.append(msg)
            self.fast_messages += 1
            i = end
        if i < size:
            out.extend(self._pymavlink(data[i:], records))
        return out
