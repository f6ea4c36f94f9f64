"""mavlink_wire against pymavlink: the same bytes out, the same messages in, for the hot messages of
the simulator link; everything else is still pymavlink's (bad bytes, partial frames, other messages)."""

from __future__ import annotations

import math
import os
import random

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from mavlink_wire import HotEncoder, HotParser

HOT = (
    mavlink.MAVLink_hil_sensor_message,
    mavlink.MAVLink_hil_gps_message,
    mavlink.MAVLink_hil_state_quaternion_message,
    mavlink.MAVLink_hil_actuator_controls_message,
)


def random_fields(cls: type, rng: random.Random, zeros: bool = False) -> list:
    """Constructor arguments of `cls` in range for their wire types (some all zero: truncation)."""
    fields = []
    for name, fmt, length in zip(cls.fieldnames, [cls.fieldtypes[i] for i in range(len(cls.fieldnames))],
                                 [cls.array_lengths[cls.orders[i]] for i in range(len(cls.fieldnames))],
                                 strict=True):
        def one(fmt: str = fmt) -> object:
            if zeros:
                return 0.0 if fmt in ("float", "double") else 0
            if fmt == "float":
                return rng.choice([rng.uniform(-1e4, 1e4), 0.0, math.inf, -0.0, 1e-40])
            if fmt == "double":
                return rng.uniform(-1e9, 1e9)
            bits = int("".join(c for c in fmt if c.isdigit()) or 8)
            if fmt.startswith("u"):
                return rng.randrange(0, 2**bits)
            return rng.randrange(-(2 ** (bits - 1)), 2 ** (bits - 1))

        fields.append([one() for _ in range(length)] if length else one())
        del name
    return fields


def test_hot_encoder_bytes_equal_pymavlink() -> None:
    rng = random.Random(13)
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=51)
    enc = HotEncoder(mav, HOT)
    for cls in HOT:
        for trial in range(300):
            fields = random_fields(cls, rng, zeros=trial == 0)
            mav.seq = rng.randrange(256)
            assert enc.pack(cls, *fields) == cls(*fields).pack(mav), (cls.msgname, fields)


def stream(rng: random.Random, count: int) -> tuple[bytes, list]:
    """Hot messages with a few others (HEARTBEAT, COMMAND_LONG) between them, as pymavlink packs them."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    data, sent = b"", []
    for _ in range(count):
        if rng.random() < 0.2:
            msg = mav.heartbeat_encode(2, 12, 0, 0, 4)
        elif rng.random() < 0.1:
            msg = mav.command_long_encode(1, 1, 511, 0, 105, 4000, 0, 0, 0, 0, 0)
        else:
            cls = rng.choice(HOT)
            msg = cls(*random_fields(cls, rng))
        data += msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        sent.append(msg)
    return data, sent


def same(a, b) -> bool:
    da, db = a.to_dict(), b.to_dict()
    return a.get_type() == b.get_type() and a.get_srcSystem() == b.get_srcSystem() and \
        a.get_seq() == b.get_seq() and all(
            (x != x and y != y) or x == y for x, y in zip(da.values(), db.values(), strict=True))


def parse_both(chunks: list[bytes], records: bool = False) -> tuple[list, list, HotParser]:
    """pymavlink's messages and the HotParser's (its records if `records`) for the same chunks."""
    reference = mavlink.MAVLink(None)
    reference.robust_parsing = True
    mine_mav = mavlink.MAVLink(None)
    mine_mav.robust_parsing = True
    parser = HotParser(mine_mav, HOT)
    want, got = [], []
    for chunk in chunks:
        want += reference.parse_buffer(chunk) or []
        got += parser.parse_records(chunk) if records else parser.parse_buffer(chunk)
    return want, got, parser


def test_hot_parser_returns_what_pymavlink_returns_for_whole_frames() -> None:
    data, sent = stream(random.Random(5), 400)
    want, got, parser = parse_both([data])
    assert len(got) == len(want) == len(sent)
    assert all(same(a, b) for a, b in zip(want, got, strict=True))
    assert parser.fast_messages > 250  # the hot ones were not left to pymavlink


def test_hot_parser_any_chunking_and_bad_bytes_agree_with_pymavlink() -> None:
    rng = random.Random(9)
    data, _ = stream(rng, 300)
    noisy = bytearray(data)
    for _ in range(20):  # flipped bytes (bad CRCs) and junk between frames
        noisy[rng.randrange(len(noisy))] ^= 0x5A
    noisy[100:100] = b"\x01\x02\xfd\x03junk"
    cuts = sorted(rng.sample(range(1, len(noisy)), 80))
    chunks = [bytes(noisy[a:b]) for a, b in zip([0, *cuts], [*cuts, len(noisy)], strict=True)]
    want, got, _ = parse_both(chunks)
    kinds = [m.get_type() for m in want]
    assert "BAD_DATA" in kinds
    assert [m.get_type() for m in got] == kinds
    assert all(same(a, b) for a, b in zip(want, got, strict=True) if a.get_type() != "BAD_DATA")


def test_records_carry_the_fields_pymavlink_parses_under_any_chunking() -> None:
    """parse_records: the hot messages as records with pymavlink's field values (the ones pymavlink's
    own parser read when a frame was cut, too), everything else as pymavlink's message objects."""
    rng = random.Random(11)
    data, _ = stream(rng, 300)
    noisy = bytearray(data)
    for _ in range(10):
        noisy[rng.randrange(len(noisy))] ^= 0x5A
    cuts = sorted(rng.sample(range(1, len(noisy)), 60))
    whole, _ = stream(rng, 100)  # read by the fast path, before the cut frames leave bytes pending
    chunks = [whole] + [bytes(noisy[a:b]) for a, b in zip([0, *cuts], [*cuts, len(noisy)], strict=True)]
    want, got, parser = parse_both(chunks, records=True)
    assert [m.get_type() for m in got] == [m.get_type() for m in want]
    records = 0
    for a, b in zip(want, got, strict=True):
        if type(a) in HOT:
            assert type(b) is not type(a) and isinstance(b, tuple)
            values = [getattr(a, n) for n in a.fieldnames]
            assert all((x != x and y != y) or x == y for x, y in zip(values, b, strict=True))
            assert b._fields == tuple(a.fieldnames)
            records += 1
        elif a.get_type() != "BAD_DATA":
            assert same(a, b)
    assert records > 200 and 50 < parser.fast_messages < records - 50  # cut frames went through pymavlink
