"""The MAVLink log protocol, answered as PX4's `src/modules/mavlink/mavlink_log_handler.cpp` does.

LOG_REQUEST_LIST starts a listing: one LOG_ENTRY per log in the requested id range (ids 0..n-1,
`num_logs` n, `last_log_num` the last id sent). LOG_REQUEST_DATA starts streaming LOG_DATA in order
from `ofs`, 90 bytes each, until `count` bytes or the end of the file; a new request replaces the
running one, which is how re-requests of lost chunks (MAVProxy, QGroundControl) are answered.
LOG_REQUEST_END stops, LOG_ERASE deletes every log but the one being written.

Answers to bad requests, as PX4 gives them: a LOG_REQUEST_DATA for an id that does not exist is
ignored (PX4: "Requested log %u but we only have %u"); one at or past the end of the file gets a
single LOG_DATA with count 0 at that offset (PX4 up to v1.14, `_log_send_data`; also ArduPilot),
which is what tells MAVProxy a log whose size is a multiple of 90 is complete. With no logs, the
listing is one LOG_ENTRY with num_logs 0 (PX4 up to v1.14, and what QGC and MAVProxy read as "no logs").

Streaming is paced by `poll` on the wall clock (at most BURST messages per call), to the requester
only, at a pace that suits the client's request pattern and backs off when it loses data (see
RATE_OPEN_ENDED).
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge.flight_log import LogDirectory, LogEntry

log = logging.getLogger(__name__)

CHUNK = 90  # LOG_DATA payload
BURST = 48  # LOG_DATA per poll at most: about 4 kB, a fraction of a millisecond of the loop
# LOG_DATA pace, payload bytes per wall second (PX4 paces by its link's configured data rate). A
# client that asks for everything at once (MAVProxy: ofs 0, count 0xFFFFFFFF) learns of losses only
# when the stream ends, so it gets what MAVProxy 1.8.75 keeps up with on a loaded machine; a client
# that asks chunk by chunk (QGroundControl 46 kB, MAVSDK) paces itself, so it gets more. Within a
# download the pace halves when the client asks again for data already sent (it lost some) and
# climbs back by a quarter per second without, up to where it started.
RATE_OPEN_ENDED = 80_000
RATE_CHUNKED = 1_000_000
RATE_MIN = 20_000
MAX_PENDING = 64
LIST_BURST = 32
MESSAGES = ("LOG_REQUEST_LIST", "LOG_REQUEST_DATA", "LOG_REQUEST_END", "LOG_ERASE")


@dataclass
class _Listing:
    link: object
    address: tuple[str, int]
    next_id: int
    last_id: int


@dataclass
class _Sending:
    link: object
    address: tuple[str, int]
    log_id: int
    entry: LogEntry
    offset: int
    end: int


class LogTransfer:
    def __init__(
        self,
        directory: LogDirectory,
        busy: Callable[[], Path | None] = lambda: None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.directory = directory
        self.busy = busy  # the log being written now, which LOG_ERASE must spare
        self.entries: list[LogEntry] | None = None  # the snapshot the last listing numbered
        self.listing: _Listing | None = None
        self.sending: _Sending | None = None
        self.pending: deque[tuple[int, int]] = deque(maxlen=MAX_PENDING)  # more ranges of the same log
        self.mav = mavlink.MAVLink(None)
        self.clock = clock
        self.bytes_per_s = float(RATE_OPEN_ENDED)
        self.ceiling = float(RATE_OPEN_ENDED)  # the pace this download started at
        self.budget = 0.0  # bytes that may go out now (token bucket, refilled by the wall clock)
        self.last_refill = clock()
        self.session: tuple[int, tuple[str, int]] | None = None  # (log id, requester) of the download
        self.high_water = 0  # the furthest offset sent in this download
        self.last_change = clock()  # when the pace last went up or down

    @property
    def active(self) -> bool:
        return self.listing is not None or self.sending is not None

    def handle(self, link, msg, address: tuple[str, int]) -> None:
        kind = msg.get_type()
        if kind == "LOG_REQUEST_LIST":
            self._request_list(link, address, int(msg.start), int(msg.end))
        elif kind == "LOG_REQUEST_DATA":
            self._request_data(link, address, int(msg.id), int(msg.ofs), int(msg.count))
        elif kind == "LOG_REQUEST_END":
            self._stop()
        elif kind == "LOG_ERASE":
            self._stop()
            count = self.directory.erase(keep=self.busy())
            self.entries = None
            log.info("LOG_ERASE: %d logs erased", count)

    def _stop(self) -> None:
        self.listing = None
        self.sending = None
        self.session = None
        self.pending.clear()
        self.directory.release()

    def _request_list(self, link, address, start: int, end: int) -> None:
        self.entries = self.directory.entries()
        n = len(self.entries)
        self.sending = None
        self.session = None
        if n == 0:
            self.listing = None
            link.send(self.mav.log_entry_encode(0, 0, 0, 0, 0), address)
            return
        first, last = min(start, n - 1), min(end, n - 1)
        self.listing = _Listing(link, address, first, max(first, last))

    def _request_data(self, link, address, log_id: int, offset: int, count: int) -> None:
        if self.entries is None:  # PX4 wants a listing first; answering anyway costs nothing
            self.entries = self.directory.entries()
        if log_id >= len(self.entries):
            log.warning("Requested log %d but we only have %d", log_id, len(self.entries))
            return
        self.listing = None
        entry = self.entries[log_id]
        try:
            size = entry.path.stat().st_size  # the log being written grows after the listing
        except OSError:
            log.warning("log %d (%s) is gone", log_id, entry.path)
            return
        entry = LogEntry(entry.path, size, entry.time_utc)
        if offset >= size:
            link.send(self._data(log_id, offset, b""), address)
            return
        end = size if count >= size - offset else offset + count
        if self.session != (log_id, address):  # a new download: its first request sets the pace
            self.session, self.high_water = (log_id, address), offset
            self.ceiling = float(RATE_OPEN_ENDED if end == size else RATE_CHUNKED)
            self.bytes_per_s = self.ceiling
            self.last_change = self.clock()
        elif offset < self.high_water:
            self._slow_down()
        s = self.sending
        if s is not None and s.log_id == log_id and s.address == address:
            # A re-request while streaming the same log: queue it rather than cut the stream off, so
            # MAVProxy's batch of gap requests is answered in one pass (PX4 keeps only the last one).
            if not (s.offset <= offset and end <= s.end) and (offset, end) not in self.pending:
                self.pending.append((offset, end))
            return
        self.pending.clear()
        if s is None:
            self.budget = min(self.budget, BURST * CHUNK)
        self.sending = _Sending(link, address, log_id, entry, offset, end)

    def _slow_down(self) -> None:
        """The client asks again for data already sent: it is losing some. Once per half second."""
        now = self.clock()
        if now - self.last_change >= 0.5:
            self.bytes_per_s = max(RATE_MIN, self.bytes_per_s / 2)
            self.last_change = now

    def _data(self, log_id: int, offset: int, chunk: bytes):
        return self.mav.log_data_encode(log_id, offset, len(chunk), chunk.ljust(CHUNK, b"\0"))

    def poll(self) -> None:
        """Send the next burst of whatever is running."""
        if self.listing is not None:
            ls = self.listing
            n = len(self.entries or [])
            for _ in range(LIST_BURST):
                e = self.entries[ls.next_id]
                msg = self.mav.log_entry_encode(ls.next_id, n, ls.last_id, e.time_utc, e.size)
                ls.link.send(msg, ls.address)
                if ls.next_id >= ls.last_id:
                    self.listing = None
                    break
                ls.next_id += 1
        s = self.sending
        if s is None:
            return
        now = self.clock()
        if now - self.last_change >= 1.0:
            self.bytes_per_s = min(self.ceiling, self.bytes_per_s * 1.25)
            self.last_change = now
        self.budget = min(self.budget + (now - self.last_refill) * self.bytes_per_s, BURST * CHUNK)
        self.last_refill = now
        want = min(int(self.budget) // CHUNK * CHUNK, s.end - s.offset)
        if want <= 0:
            return
        self.budget -= want
        try:
            block = self.directory.read(s.entry.path, s.offset, want)
        except OSError as exc:
            log.warning("cannot read log %d: %s", s.log_id, exc)
            self._stop()
            return
        for start in range(0, len(block), CHUNK):
            chunk = block[start : start + CHUNK]
            s.link.send(self._data(s.log_id, s.offset, chunk), s.address)
            s.offset += len(chunk)
        self.high_water = max(self.high_water, s.offset)
        if len(block) < want or s.offset >= s.end:
            self.sending = None
            if self.pending:
                offset, end = self.pending.popleft()
                self.sending = _Sending(s.link, s.address, s.log_id, s.entry, offset, min(end, s.entry.size))
