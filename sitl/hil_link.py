"""The TCP side of the PX4 simulator link: listen, accept one autopilot, move bytes, never block.

The server listens (127.0.0.1:4560 by default) and the autopilot connects, as PX4 does. One
connection at a time: a second one is refused while the first is alive and talking, and replaces it
when the first has gone quiet (a hung autopilot must not lock the simulator out). Sends never block
the frame loop: what the socket does not take is queued, and if the autopilot stops reading, whole
messages are dropped and counted. A reset or vanished peer is a disconnect, never an exception.
"""

from __future__ import annotations

import errno
import logging
import select
import socket
import time
from collections import Counter, deque
from dataclasses import dataclass

from sitl.hil_protocol import HilDecoder

log = logging.getLogger("sitl.hil_link")

_MAX_QUEUED_BYTES = 256 * 1024  # what an autopilot that stopped reading may owe us before we drop frames
_RECV_SIZE = 65536


@dataclass
class PollResult:
    """What one poll saw, in this order: messages from the current connection, its end, a new one."""

    events: list[object]
    disconnected: bool
    connected: bool


class HilLink:
    """Listening socket plus at most one autopilot connection."""

    def __init__(
        self, host: str, port: int, motor_count: int, system_id: int, quiet_after_s: float = 0.5
    ) -> None:
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
        except OSError as exc:
            self._listener.close()
            raise OSError(
                exc.errno, f"cannot listen on {host}:{port} for the autopilot: {exc.strerror}"
            ) from None
        self._listener.listen(4)
        self._listener.setblocking(False)
        self.address = self._listener.getsockname()
        self._motor_count = motor_count
        self._system_id = system_id
        self._quiet_after_s = quiet_after_s
        self._client: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._queue: deque[memoryview] = deque()
        self._queued = 0
        self.decoder = HilDecoder(motor_count, system_id)
        self._past_issues: Counter[str] = Counter()  # bad input of the connections before this one
        self._logged_kinds: set[str] = set()
        self.last_receive = 0.0  # wall clock (perf_counter) of the last bytes received
        self.connections = 0
        self.dropped_messages = 0
        self.refused_connections = 0
        self._warned_backlog = False
        self._lost = False  # a connection ended since the last poll

    # ------------------------------------------------------------------ state
    @property
    def connected(self) -> bool:
        return self._client is not None

    @property
    def peer(self) -> tuple[str, int] | None:
        return self._peer

    @property
    def issues(self) -> dict[str, int]:
        """Bad input discarded or clamped, by kind, over every connection so far."""
        return dict(self._past_issues + self.decoder.issues)

    def close(self) -> None:
        self.disconnect("server stopping")
        self._listener.close()

    def disconnect(self, reason: str) -> None:
        if self._client is None:
            return
        self._lost = True
        log.warning("autopilot %s disconnected: %s", self._peer, reason)
        try:
            self._client.close()
        except OSError:  # pragma: no cover - closing a dead socket
            pass
        self._client = None
        self._peer = None
        self._queue.clear()
        self._queued = 0

    # ------------------------------------------------------------------ receiving
    def poll(self, timeout: float) -> PollResult:
        """Wait up to `timeout` s for bytes or a connection; report what happened, in order.

        The current connection is read first, so a peer that died just before a new one arrived is
        seen to go (and its last messages delivered) before the new one is accepted.
        """
        readable = [self._listener] if self._client is None else [self._listener, self._client]
        writable = [self._client] if self._client is not None and self._queue else []
        try:
            ready, can_write, _ = select.select(readable, writable, [], max(0.0, timeout))
        except (OSError, ValueError):  # a socket closed under select
            ready, can_write = [], []
        events: list[object] = []
        if self._client is not None and can_write:
            self._flush()
        if self._client is not None and self._client in ready:
            events = self._receive()
        connected = self._listener in ready and self._accept()  # may replace (disconnect) a silent one
        disconnected, self._lost = self._lost, False
        return PollResult(events, disconnected, connected)

    def _accept(self) -> bool:
        try:
            conn, peer = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return False
        except OSError as exc:  # pragma: no cover - e.g. EMFILE
            log.error("accept failed: %s", exc)
            return False
        if self._client is not None and self._peer_gone():
            self.disconnect("connection closed by the autopilot")
        if self._client is not None:
            quiet = time.perf_counter() - self.last_receive
            if quiet < self._quiet_after_s:
                log.warning(
                    "refusing a second autopilot connection from %s: %s is connected", peer, self._peer
                )
                self.refused_connections += 1
                conn.close()
                return False
            self.disconnect(f"replaced by a new connection from {peer} after {quiet:.1f} s of silence")
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = conn
        self._peer = peer
        self._past_issues += self.decoder.issues
        self.decoder = HilDecoder(self._motor_count, self._system_id)  # a fresh parser per connection
        self.last_receive = time.perf_counter()
        self.connections += 1
        self._warned_backlog = False
        log.info("autopilot connected from %s:%d", peer[0], peer[1])
        return True

    def _peer_gone(self) -> bool:
        """True when the current connection has been closed or reset by the other end."""
        try:
            return self._client.recv(1, socket.MSG_PEEK) == b""
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            return True

    def _receive(self) -> list[object]:
        events: list[object] = []
        while self._client is not None:
            try:
                data = self._client.recv(_RECV_SIZE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self.disconnect(f"receive failed: {exc}")
                break
            if not data:
                self.disconnect("connection closed by the autopilot")
                break
            self.last_receive = time.perf_counter()
            events.extend(self.decoder.feed(data))
            for kind, detail in self.decoder.take_new_issues():
                if kind not in self._logged_kinds:
                    self._logged_kinds.add(kind)
                    log.warning(
                        "discarding bad input from the autopilot (%s, logged once per kind): %s", kind, detail
                    )
            if len(data) < _RECV_SIZE:
                break
        return events

    # ------------------------------------------------------------------ sending
    def send(self, data: bytes) -> None:
        """Queue `data` (whole MAVLink messages) and push as much as the socket takes now."""
        if self._client is None:
            return
        if self._queued > _MAX_QUEUED_BYTES:
            self.dropped_messages += 1
            if not self._warned_backlog:
                log.warning("the autopilot is not reading; dropping frames (%d bytes queued)", self._queued)
                self._warned_backlog = True
            return
        if not self._queue:
            try:
                sent = self._client.send(data)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError as exc:
                self._send_failed(exc)
                return
            if sent == len(data):
                return
            data = data[sent:]
        self._queue.append(memoryview(data))
        self._queued += len(data)
        self._flush()

    def _flush(self) -> None:
        while self._client is not None and self._queue:
            chunk = self._queue[0]
            try:
                sent = self._client.send(chunk)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._send_failed(exc)
                return
            self._queued -= sent
            if sent == len(chunk):
                self._queue.popleft()
            else:
                self._queue[0] = chunk[sent:]
                return

    def _send_failed(self, exc: OSError) -> None:
        reason = (
            "connection reset by the autopilot" if exc.errno in (errno.ECONNRESET, errno.EPIPE) else str(exc)
        )
        self.disconnect(reason)
