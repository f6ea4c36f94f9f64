"""The log protocol's answers, unit level: real log files in a temporary directory, real MAVLink
messages packed and parsed by pymavlink, a link that records what it would send (no socket), a
fake clock for the pacing. The same answers on the real stack: test_stack_logs.py."""

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge.flight_log import LogDirectory
from autopilot_bridge.log_transfer import CHUNK, RATE_CHUNKED, RATE_OPEN_ENDED, LogTransfer

ADDRESS = ("127.0.0.1", 14550)


class RecordingLink:
    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.sent: list = []

    def send(self, msg, to=None) -> None:
        assert to == ADDRESS  # answers go to the requester only
        self.sent.extend(self.parser.parse_buffer(msg.pack(self.mav)))

    def take(self, kind: str) -> list:
        out = [m for m in self.sent if m.get_type() == kind]
        self.sent = [m for m in self.sent if m.get_type() != kind]
        return out


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def make_logs(root, sizes):
    paths = []
    for i, size in enumerate(sizes):
        day = root / f"2026-12-{10 + i:02d}"
        day.mkdir(parents=True)
        path = day / "10_00_00.ulg"
        path.write_bytes(bytes((i * 7 + k) % 251 for k in range(size)))
        paths.append(path)
    return paths


def request(kind: str, **fields):
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = getattr(mav, f"{kind.lower()}_encode")(target_system=1, target_component=1, **fields)
    return mavlink.MAVLink(None).parse_buffer(msg.pack(mav))[0]


def drain(transfer, clock, link, kind="LOG_DATA", turns=10_000):
    got = []
    for _ in range(turns):
        clock.now += 0.01
        transfer.poll()
        got += link.take(kind)
        if not transfer.active:
            break
    return got


def setup(tmp_path, sizes):
    paths = make_logs(tmp_path, sizes)
    clock = Clock()
    return paths, clock, LogTransfer(LogDirectory(tmp_path), clock=clock), RecordingLink()


def test_listing_ids_sizes_and_times(tmp_path):
    _, clock, t, link = setup(tmp_path, [100, 2000, 90])
    t.handle(link, request("LOG_REQUEST_LIST", start=0, end=0xFFFF), ADDRESS)
    entries = drain(t, clock, link, "LOG_ENTRY")
    assert [e.id for e in entries] == [0, 1, 2]
    assert [e.size for e in entries] == [100, 2000, 90]
    assert {e.num_logs for e in entries} == {3} and {e.last_log_num for e in entries} == {2}
    assert entries[0].time_utc == 1_796_896_800  # 2026-12-10 10:00:00 UTC, from the file's name
    t.handle(link, request("LOG_REQUEST_LIST", start=1, end=1), ADDRESS)  # QGC's re-request of one
    assert [e.id for e in drain(t, clock, link, "LOG_ENTRY")] == [1]


def test_empty_directory_lists_no_logs(tmp_path):
    _, _, t, link = setup(tmp_path, [])
    t.handle(link, request("LOG_REQUEST_LIST", start=0, end=0xFFFF), ADDRESS)
    (entry,) = link.take("LOG_ENTRY")
    assert entry.num_logs == 0
    assert not t.active


def test_data_in_order_in_90_byte_chunks(tmp_path):
    paths, clock, t, link = setup(tmp_path, [100, 2000])
    t.handle(link, request("LOG_REQUEST_DATA", id=1, ofs=0, count=0xFFFFFFFF), ADDRESS)
    data = drain(t, clock, link)
    assert [m.ofs for m in data] == list(range(0, 2000, CHUNK))
    assert all(m.count == CHUNK for m in data[:-1]) and data[-1].count == 2000 % CHUNK
    assert b"".join(bytes(m.data[: m.count]) for m in data) == paths[1].read_bytes()


def test_a_range_and_re_requests_are_answered(tmp_path):
    size = 20_000
    paths, clock, t, link = setup(tmp_path, [size])
    content = paths[0].read_bytes()
    t.handle(link, request("LOG_REQUEST_DATA", id=0, ofs=900, count=270), ADDRESS)
    assert [m.ofs for m in drain(t, clock, link)] == [900, 990, 1080]
    t.handle(link, request("LOG_REQUEST_DATA", id=0, ofs=0, count=0xFFFFFFFF), ADDRESS)
    clock.now += 0.01
    t.poll()
    ahead = t.sending.offset
    assert 180 < ahead < size - 2000
    # MAVProxy's batch of gap requests arrives while the stream runs: every gap gets answered
    for ofs in (180, ahead + 900, ahead + 1800):
        t.handle(link, request("LOG_REQUEST_DATA", id=0, ofs=ofs, count=CHUNK), ADDRESS)
    data = link.take("LOG_DATA") + drain(t, clock, link)
    offsets = [m.ofs for m in data]
    assert offsets.count(180) == 2  # behind the stream: re-sent after it
    assert offsets.count(ahead + 900) == 1 == offsets.count(ahead + 1800)  # ahead: the stream brings them
    assert set(offsets) == set(range(0, size, CHUNK))
    for m in data:
        assert bytes(m.data[: m.count]) == content[m.ofs : m.ofs + m.count]


def test_missing_log_is_ignored_and_offset_past_end_is_an_empty_chunk(tmp_path):
    _, clock, t, link = setup(tmp_path, [180])
    t.handle(link, request("LOG_REQUEST_LIST", start=0, end=0xFFFF), ADDRESS)
    drain(t, clock, link, "LOG_ENTRY")
    t.handle(link, request("LOG_REQUEST_DATA", id=3, ofs=0, count=90), ADDRESS)
    assert drain(t, clock, link) == [] and not t.active
    for ofs in (180, 10_000):
        t.handle(link, request("LOG_REQUEST_DATA", id=0, ofs=ofs, count=0xFFFFFFFF), ADDRESS)
        (m,) = drain(t, clock, link)
        assert (m.id, m.ofs, m.count) == (0, ofs, 0)


def test_end_stops_and_erase_spares_the_log_being_written(tmp_path):
    paths, clock, t, link = setup(tmp_path, [50_000, 300])
    t.busy = lambda: paths[1]
    t.handle(link, request("LOG_REQUEST_DATA", id=0, ofs=0, count=0xFFFFFFFF), ADDRESS)
    clock.now += 0.01
    t.poll()
    t.handle(link, request("LOG_REQUEST_END"), ADDRESS)
    assert not t.active
    t.handle(link, request("LOG_REQUEST_DATA", id=0, ofs=0, count=0xFFFFFFFF), ADDRESS)
    clock.now += 0.01
    t.poll()
    t.handle(link, request("LOG_ERASE"), ADDRESS)
    assert not t.active
    assert not paths[0].exists() and not paths[0].parent.exists()
    assert paths[1].exists()
    link.take("LOG_DATA")
    t.handle(link, request("LOG_REQUEST_LIST", start=0, end=0xFFFF), ADDRESS)
    assert [(e.id, e.size, e.num_logs) for e in drain(t, clock, link, "LOG_ENTRY")] == [(0, 300, 1)]


def sent_in(t, clock, link, seconds: float) -> int:
    for _ in range(round(seconds / 0.01)):  # 10 ms loop turns
        clock.now += 0.01
        t.poll()
    return sum(m.count for m in link.take("LOG_DATA"))


def test_pacing_follows_the_wall_clock_and_adapts_to_losses(tmp_path):
    _, clock, t, link = setup(tmp_path, [3_000_000])
    t.handle(link, request("LOG_REQUEST_DATA", id=0, ofs=0, count=0xFFFFFFFF), ADDRESS)
    rate = t.bytes_per_s  # everything at once (MAVProxy): the cautious pace
    assert rate == RATE_OPEN_ENDED
    assert 0.9 * rate <= sent_in(t, clock, link, 0.95) <= 1.0 * rate
    # the client asks again for something already sent (it lost it): half the pace, once per 0.5 s
    for ofs in (0, 900, 1800):
        t.handle(link, request("LOG_REQUEST_DATA", id=0, ofs=ofs, count=CHUNK), ADDRESS)
    assert t.bytes_per_s == pytest.approx(rate / 2)
    assert 0.9 * rate / 2 <= sent_in(t, clock, link, 0.9) / 0.9 <= rate / 2
    sent_in(t, clock, link, 0.2)  # a second without a re-request: a quarter faster, up to the start
    assert t.bytes_per_s == pytest.approx(1.25 * rate / 2)
    sent_in(t, clock, link, 3.0)
    assert t.bytes_per_s == pytest.approx(rate)
    # a request at the furthest offset sent (QGC's next chunk) is not a loss
    t.handle(link, request("LOG_REQUEST_DATA", id=0, ofs=t.high_water, count=46_080), ADDRESS)
    assert t.bytes_per_s == pytest.approx(rate)


def test_a_chunked_client_gets_the_faster_pace(tmp_path):
    _, clock, t, link = setup(tmp_path, [3_000_000])
    t.handle(link, request("LOG_REQUEST_DATA", id=0, ofs=0, count=46_080), ADDRESS)
    assert t.bytes_per_s == RATE_CHUNKED
    assert sent_in(t, clock, link, 0.2) == 46_080
