"""What the ground-station links (UDP and TCP) share: a non-blocking socket and forgiving parsers."""

from __future__ import annotations

import socket
from types import ModuleType


def robust_parser(dialect: ModuleType):
    """A MAVLink parser that returns BAD_DATA for garbage instead of raising, so a link survives it."""
    parser = dialect.MAVLink(None)
    parser.robust_parsing = True
    return parser


class SocketLink:
    """A socket as the select loop (fileno) and the logs (local_port) see it: links and the TCP server."""

    sock: socket.socket

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()
