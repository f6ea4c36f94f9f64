"""The frame hold: a scenario runner stops the physics server before the sensor frames it acts on.

Why: a scripted run in lockstep must send its commands between two known frames, whatever the
machine's timing, or two runs of one seed would differ. The runner used to relay every byte of the
PX4 simulator link to hold each frame (a third process on the lockstep's serial path, two more
wake-ups a frame); with the hold the autopilot talks to the server directly, and the server stops
only where the runner asked: before sending the first frame of time >= the release horizon, it
sends the runner that frame's time and truth and waits for a new horizon. A timeline that time
alone decides (a 30 s hold) releases its whole length at once. Every truth sample of the run
reaches the runner on the same connection, in order, batched (Zenoh carries them to everyone else
at its configured rate): the runner's recording needs all of them, and one sample a frame on Zenoh
to a subscriber cost the lockstep more than the physics did.

The wire (TCP on loopback, one runner, little-endian):

    runner -> server   b"R" + int64 until_us                      frames before until_us may go
    server -> runner   b"T" + int64 t_us + uint32 n + n bytes     a truth sample (JSON, as on Zenoh)
                       b"H" + int64 t_us + uint32 n + n bytes     held before the frame of t_us, with
                                                                   its truth; every "T" before it first

Until the first release the horizon is 0: the first frame is held. The runner acts on a held frame
(commands, waiting for their acknowledgements; faults, waiting until the server queued them) and then
releases; the server applies queued faults before it computes the next frame (while it holds, or
after the send), so a fault acts from the next frame's physics on, as it did when the runner relayed.
"""

from __future__ import annotations

import logging
import select
import socket
import struct
import time
from collections.abc import Callable

log = logging.getLogger("sitl.frame_hold")

_RELEASE = struct.Struct("<cq")
_HELD = struct.Struct("<cqI")  # the truth sample's header too
RELEASE, HELD, TRUTH = b"R", b"H", b"T"
NEVER_US = 2**62  # a horizon no run reaches: stop holding (the runner went away)
BATCH = 64  # truth samples sent together while frames run through (half a second of simulated time)


def release_message(until_us: int) -> bytes:
    return _RELEASE.pack(RELEASE, until_us)


def held_message(t_us: int, truth_json: bytes) -> bytes:
    return _HELD.pack(HELD, t_us, len(truth_json)) + truth_json


def truth_message(t_us: int, truth_json: bytes) -> bytes:
    return _HELD.pack(TRUTH, t_us, len(truth_json)) + truth_json


class HoldReader:
    """Splits a byte stream into messages of either direction; a byte it does not know is an error."""

    def __init__(self) -> None:
        self._buffer = b""

    def feed(self, data: bytes) -> list[tuple[bytes, int, bytes]]:
        """(kind, time in us, payload) of every whole message now in the buffer."""
        buffer = self._buffer + data
        out: list[tuple[bytes, int, bytes]] = []
        while buffer:
            kind = buffer[:1]
            if kind == RELEASE:
                if len(buffer) < _RELEASE.size:
                    break
                _, until = _RELEASE.unpack_from(buffer)
                out.append((RELEASE, until, b""))
                buffer = buffer[_RELEASE.size :]
            elif kind in (HELD, TRUTH):
                if len(buffer) < _HELD.size:
                    break
                _, t_us, size = _HELD.unpack_from(buffer)
                if len(buffer) < _HELD.size + size:
                    break
                out.append((kind, t_us, buffer[_HELD.size : _HELD.size + size]))
                buffer = buffer[_HELD.size + size :]
            else:
                raise ValueError(f"frame hold: unknown message kind {kind!r}")
        self._buffer = buffer
        return out


class HoldPort:
    """The server's side: listens for one runner, holds frames at and after the horizon it sets."""

    def __init__(self, host: str, port: int) -> None:
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((host, port))
        self.listener.listen(1)
        self.runner: socket.socket | None = None
        self.until_us = 0
        self.holds = 0
        self.held_s = 0.0  # wall time spent held (the runner's share of the run)
        self._reader = HoldReader()
        self._pending: list[bytes] = []  # truth samples not sent yet

    def send_truth(self, t_us: int, truth_json: bytes) -> None:
        """A truth sample for the runner: sent with the next few, or with the next held frame."""
        if self.until_us == NEVER_US:  # the runner went away
            return
        self._pending.append(truth_message(t_us, truth_json))
        if len(self._pending) >= BATCH:
            self.flush()

    def flush(self) -> None:
        """Send the samples not sent yet (at the end of a run, or before it stops stepping)."""
        if self.runner is None or not self._pending:
            return
        data = b"".join(self._pending)
        self._pending.clear()
        try:
            self.runner.sendall(data)
        except OSError as exc:
            self._gone(exc)

    def _gone(self, why: Exception) -> None:
        """The runner closed the connection or broke the protocol: say so once, and stop holding."""
        log.warning("frame hold: %s; frames are no longer held", why)
        self.until_us = NEVER_US
        self._pending.clear()

    def hold(
        self, t_us: int, truth_json: bytes, serve: Callable[[], None], stopped: Callable[[], bool]
    ) -> None:
        """Tell the runner the frame of `t_us` is held and wait for its release, calling `serve()`
        (the autopilot link, queued faults) every few milliseconds meanwhile."""
        started = time.perf_counter()
        while self.runner is None:
            if stopped():
                return
            ready, _, _ = select.select([self.listener], [], [], 0.01)
            if ready:
                conn, _ = self.listener.accept()
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.runner = conn
            else:
                serve()
        self.holds += 1
        self._pending.append(held_message(t_us, truth_json))  # after every sample before it
        self.flush()
        try:
            while self.until_us <= t_us and not stopped():
                ready, _, _ = select.select([self.runner], [], [], 0.005)
                if not ready:
                    serve()
                    continue
                data = self.runner.recv(65536)
                if not data:
                    raise ConnectionError("the runner closed the frame hold")
                for kind, until, _ in self._reader.feed(data):
                    if kind == RELEASE:
                        self.until_us = max(self.until_us, until)
        except (OSError, ValueError) as exc:
            self._gone(exc)
        finally:
            self.held_s += time.perf_counter() - started

    def close(self) -> None:
        self.flush()
        for sock in (self.runner, self.listener):
            if sock is not None:
                try:
                    sock.close()
                except OSError:
                    pass
        self.runner = None
