"""MAVLink over TCP, as ArduPilot SITL serves its SERIAL0 on 127.0.0.1:5760.

`TcpServer` listens; each accepted client becomes a `TcpLink`, a link like the UDP ones (same
receive/send interface), so `mavproxy.py --master tcp:127.0.0.1:5760` and DroneKit's
`connect('tcp:127.0.0.1:5760')` connect unchanged, several at once. A client that is too slow to
read loses telemetry (its backlog is capped) rather than slowing the control loop; a client that
closes or breaks its connection is dropped.
"""

from __future__ import annotations

import logging
import socket
from types import ModuleType

from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge.socket_link import Framer, SocketLink, robust_parser

log = logging.getLogger(__name__)

MAX_BACKLOG = 256 * 1024  # bytes queued for one client before telemetry is dropped
READ_SIZE = 65536


class TcpLink(SocketLink):
    """One connected client."""

    def __init__(self, sock: socket.socket, address: tuple[str, int], dialect: ModuleType = mavlink,
                 system_id: int = 1, component_id: int = 1) -> None:
        self.name = f"tcp {address[0]}:{address[1]}"
        self.sock = sock
        self.remote = address
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.dialect = dialect
        self.mav = dialect.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._parser = robust_parser(dialect)
        self._framer = Framer(self.mav, dialect)
        self._out = bytearray()
        self._holding = False
        self.closed = False
        self.bad_packets = 0
        self.sent = 0

    def receive(self) -> list[tuple[object, tuple[str, int]]]:
        """Decoded messages from what the client has sent; marks the link closed at end of stream."""
        try:
            data = self.sock.recv(READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:
            log.info("%s: %s", self.name, exc)
            data = b""
        if not data:
            self.closed = True
            return []
        try:
            messages = self._parser.parse_buffer(data) or []
        except Exception:  # a broken stream must not take the link down: start a fresh parser
            self.bad_packets += 1
            self._parser = robust_parser(self.dialect)
            return []
        out = []
        for m in messages:
            if m.get_type() == "BAD_DATA":
                self.bad_packets += 1
            else:
                out.append((m, self.remote))
        return out

    def send(self, msg: object, to: tuple[str, int] | None = None) -> None:
        """Queue one message for the client and write what the socket takes now."""
        if self.closed:
            return
        buf = self._framer.pack(msg)
        self.mav.seq = (self.mav.seq + 1) % 256
        if len(self._out) + len(buf) > MAX_BACKLOG:
            return  # the client does not keep up: drop, never block the loop
        self._out += buf
        self.sent += 1
        if not self._holding:
            self.flush()

    def hold(self) -> None:
        """Queue what is sent until `release`: one write for a sensor step's streams."""
        self._holding = True

    def release(self) -> None:
        self._holding = False
        self.flush()

    def flush(self) -> None:
        while self._out and not self.closed:
            try:
                n = self.sock.send(self._out)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.info("%s: %s", self.name, exc)
                self.closed = True
                return
            del self._out[:n]

    def close(self) -> None:
        self.closed = True
        self.sock.close()


class TcpServer(SocketLink):
    """The listening socket; `accept` hands out new client links."""

    def __init__(self, bind: tuple[str, int], dialect: ModuleType = mavlink, system_id: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(bind)
        self.sock.listen(8)
        self.sock.setblocking(False)
        self.dialect = dialect
        self.system_id = system_id

    def accept(self) -> TcpLink | None:
        try:
            sock, address = self.sock.accept()
        except (BlockingIOError, InterruptedError, OSError):
            return None
        log.info("MAVLink TCP client %s:%d connected", *address)
        return TcpLink(sock, address, self.dialect, self.system_id)

    def close(self) -> None:
        self.sock.close()
