"""The flight log on disk: one ULog per armed period in PX4's layout, and the directory of past logs.

`FlightLog` opens `DIR/YYYY-MM-DD/HH_MM_SS.ulg` (UTC) when the vehicle arms and closes it when it
disarms, as PX4's logger does with SDLOG_MODE 0 (`src/modules/logger/logger.cpp`). The control loop
only appends bytes to a buffer; a writer thread does every mkdir, open and write in blocks
(PX4's `log_writer_file.cpp` does the same with its own thread), so a slow or full disk never stalls
a sensor step. A failure (unwritable directory, full disk) is reported once per log as a STATUSTEXT
warning and a log line, and the flight goes on without the log. `LogDirectory` lists, reads and
erases the logs for the MAVLink log protocol, the same way across restarts.
"""

from __future__ import annotations

import datetime as dt
import logging
import queue
import re
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from autopilot_bridge import ulog
from autopilot_bridge.flight_recorder import FlightRecorder
from autopilot_bridge.flight_stack import FlightStack
from autopilot_bridge.topics import ImuSample

log = logging.getLogger(__name__)

BLOCK_BYTES = 16 * 1024  # hand the writer thread blocks of about this size
QUEUE_BLOCKS = 512  # 8 MB in flight before blocks are dropped (and a dropout is logged)
WARNING = 4  # MAV_SEVERITY_WARNING
GPS_UTC_MIN_USEC = 1_500_000_000 * 10**6  # a GPS time after 2017 is a UTC time, not a simulator clock
NAME = re.compile(r"^(\d{4}-\d{2}-\d{2})/(\d{2}_\d{2}_\d{2})(?:_\d+)?\.ulg$")

Opener = Callable[[Path], BinaryIO]


def _exclusive(path: Path) -> BinaryIO:
    return open(path, "xb")  # the writer thread owns and closes it


class LogWriter(threading.Thread):
    """Owns the open log file; takes ("open", path) / ("write", bytes) / ("close", None) commands."""

    def __init__(self, opener: Opener = _exclusive) -> None:
        super().__init__(name="ulog-writer", daemon=True)
        self.commands: queue.Queue = queue.Queue(maxsize=QUEUE_BLOCKS)
        self.errors: queue.SimpleQueue = queue.SimpleQueue()  # (path, reason) for the control loop
        self.opener = opener
        self._file: BinaryIO | None = None
        self._path: Path | None = None
        self._failed = False
        self.lock = threading.Lock()
        self.current: Path | None = None  # the file being written, for LOG_ERASE to spare

    def run(self) -> None:
        while True:
            kind, arg = self.commands.get()
            if kind == "stop":
                self._close()
                return
            try:
                if kind == "open":
                    self._open(arg)
                elif kind == "write" and self._file is not None and not self._failed:
                    self._file.write(arg)
                elif kind == "flush" and self._file is not None and not self._failed:
                    self._file.flush()
                elif kind == "close":
                    self._close()
            except OSError as exc:
                self._fail(exc)

    def _open(self, path: Path) -> None:
        self._close()
        self._failed = False
        path.parent.mkdir(parents=True, exist_ok=True)
        candidate, n = path, 1
        while True:
            try:
                self._file = self.opener(candidate)
                break
            except FileExistsError:  # armed twice within a second
                n += 1
                candidate = path.with_name(f"{path.stem}_{n}{path.suffix}")
        self._path = candidate
        with self.lock:
            self.current = candidate

    def _fail(self, exc: OSError) -> None:
        if not self._failed:
            self.errors.put((self._path, exc.strerror or str(exc)))
        self._failed = True
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass
            self._file = None

    def _close(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except OSError as exc:
                self._fail(exc)
        self._file = None
        with self.lock:
            self.current = None

    def submit(self, kind: str, arg: object = None) -> bool:
        """Queue a command without blocking; False if the queue is full (the block is lost)."""
        try:
            self.commands.put_nowait((kind, arg))
            return True
        except queue.Full:
            return False

    def stop(self, timeout: float = 5.0) -> None:
        self.commands.put(("stop", None), timeout=timeout)
        self.join(timeout)


class FlightLog:
    """Starts and ends the ULog with the armed state; the control loop's side of the logger."""

    def __init__(
        self,
        root: Path,
        stack: FlightStack,
        opener: Opener = _exclusive,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.root = root
        self.stack = stack
        self.clock = wall_clock
        self.writer = LogWriter(opener)
        self.writer.start()
        self.recorder: FlightRecorder | None = None
        self.buffer = bytearray()
        self.lost_blocks = 0
        self.lost_since_us = -1
        self.path: Path | None = None  # the file asked for (the writer may add a suffix)
        self.failed_while_armed = False  # an internal error ended this armed period's log

    @property
    def recording(self) -> bool:
        return self.recorder is not None

    def current_file(self) -> Path | None:
        with self.writer.lock:
            return self.writer.current

    def start_time_utc(self) -> dt.datetime:
        """The GPS's UTC time if the GPS gives one, else the wall clock (PX4 falls back the same way)."""
        gps = self.stack.last_gps
        if gps is not None and gps.time_usec >= GPS_UTC_MIN_USEC:
            return dt.datetime.fromtimestamp(gps.time_usec * 1e-6, dt.timezone.utc)
        return dt.datetime.fromtimestamp(self.clock(), dt.timezone.utc)

    def _open(self) -> None:
        utc = self.start_time_utc()
        self.path = self.root / utc.strftime("%Y-%m-%d") / utc.strftime("%H_%M_%S.ulg")
        self.recorder = FlightRecorder(self.stack)
        self.buffer = bytearray(self.recorder.start(self.stack.boot_usec, utc.isoformat()))
        self.writer.submit("open", self.path)
        log.info("logging to %s", self.path)

    def _close(self) -> None:
        self._flush()
        self.writer.submit("close")
        self.recorder = None

    def _flush(self) -> None:
        if not self.buffer:
            return
        if self.writer.submit("write", bytes(self.buffer)):
            self.buffer.clear()
            if self.lost_blocks:
                duration_ms = (self.stack.boot_usec - self.lost_since_us) // 1000
                self.buffer += ulog.dropout(duration_ms)
                self.lost_blocks = 0
        else:  # the disk cannot keep up: drop this block, record how long the gap was
            if not self.lost_blocks:
                self.lost_since_us = self.stack.boot_usec
            self.lost_blocks += 1
            self.buffer.clear()

    def on_step(self, imu: ImuSample) -> None:
        """Once per sensor sample, after the flight stack ran and its texts went out. Never raises: a
        fault in the logger ends this log with a warning, the flight goes on."""
        try:
            self._step(imu)
        except Exception as exc:
            self._abandon(exc)

    def _abandon(self, exc: Exception) -> None:
        log.exception("flight log: internal error; this armed period is not logged further")
        if self.recorder is not None:  # keep what was recorded, and say in the log why it ends here
            self.buffer += ulog.logged_string(3, self.stack.boot_usec, f"Logging stopped: {exc!r}")
            self._flush()
            self.writer.submit("close")
        self.recorder = None
        self.buffer.clear()
        self.stack.commander.say(WARNING, f"Logging failed: {type(exc).__name__}"[:50])
        self.failed_while_armed = True

    def _step(self, imu: ImuSample) -> None:
        armed = self.stack.commander.armed
        if not armed:
            self.failed_while_armed = False
        if armed and self.recorder is None and not self.failed_while_armed:
            self._open()
        if self.recorder is not None:
            self.buffer += self.recorder.step(imu, self.stack.boot_usec)
            if not armed:
                self._close()
            elif len(self.buffer) >= BLOCK_BYTES:
                self._flush()
        self._report_errors()

    def on_text(self, severity: int, text: str) -> None:
        """Every STATUSTEXT the autopilot sends; logged while armed (the 'Armed' text included)."""
        try:
            if self.stack.commander.armed and self.recorder is None and not self.failed_while_armed:
                self._open()
            if self.recorder is not None:
                self.buffer += self.recorder.text(severity, text, self.stack.boot_usec)
        except Exception as exc:
            self._abandon(exc)

    def _report_errors(self) -> None:
        errors = self.writer.errors
        while not errors.empty():  # SimpleQueue: a plain check, where get_nowait raises on every step
            try:
                path, reason = errors.get_nowait()
            except queue.Empty:
                return
            where = path if path is not None else self.path
            log.warning("flight log %s: %s; flying on without a log", where, reason)
            self.stack.commander.say(WARNING, f"Logging failed: {reason}"[:50])

    def close(self) -> None:
        """At exit: finish the current log and stop the writer."""
        if self.recorder is not None:
            self._close()
        self._flush()
        try:
            self.writer.stop()
        except queue.Full:
            log.warning("flight log writer did not finish in time")
        self._report_errors()


@dataclass(frozen=True)
class LogEntry:
    path: Path
    size: int
    time_utc: int  # seconds since 1970, UTC


class LogDirectory:
    """The logs under DIR, oldest first: ids 0..n-1 in the order LOG_ENTRY lists them."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._open: tuple[Path, BinaryIO] | None = None

    def entries(self) -> list[LogEntry]:
        out = []
        try:
            days = sorted(p for p in self.root.iterdir() if p.is_dir())
        except OSError:
            return []
        for day in days:
            try:
                files = sorted(p for p in day.iterdir() if p.suffix == ".ulg" and p.is_file())
            except OSError:
                continue
            for path in files:
                try:
                    st = path.stat()
                except OSError:
                    continue
                out.append(LogEntry(path, st.st_size, _start_time(path, self.root, st.st_mtime)))
        return out

    def read(self, path: Path, offset: int, size: int) -> bytes:
        """Up to `size` bytes at `offset`; keeps the file open between calls of one download."""
        if self._open is None or self._open[0] != path:
            self.release()
            self._open = (path, open(path, "rb"))  # closed in release()
        f = self._open[1]
        f.seek(offset)
        return f.read(size)

    def release(self) -> None:
        if self._open is not None:
            self._open[1].close()
            self._open = None

    def erase(self, keep: Path | None = None) -> int:
        """Delete every log (and emptied day directory) but `keep`, the one being written; the count."""
        self.release()
        count = 0
        for entry in self.entries():
            if keep is not None and entry.path == keep:
                continue
            try:
                entry.path.unlink()
                count += 1
            except OSError as exc:
                log.warning("cannot erase %s: %s", entry.path, exc)
        for day in (p for p in self.root.iterdir() if p.is_dir()) if self.root.is_dir() else ():
            if not any(day.iterdir()):
                shutil.rmtree(day, ignore_errors=True)
        return count


def _start_time(path: Path, root: Path, mtime: float) -> int:
    """The UTC start time written in the file's name; the modification time if the name has none."""
    match = NAME.match(path.relative_to(root).as_posix())
    if match:
        stamp = dt.datetime.strptime(f"{match[1]} {match[2]}", "%Y-%m-%d %H_%M_%S")
        return int(stamp.replace(tzinfo=dt.timezone.utc).timestamp())
    return int(mtime)
