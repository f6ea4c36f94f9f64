"""What the ground-station links (UDP and TCP) share: a non-blocking socket and forgiving parsers."""

from __future__ import annotations

import socket
from types import ModuleType

from mavlink_wire import HotEncoder, record_class

# the telemetry streamed at tens of hertz (numbers and number arrays only): framed by mavlink_wire's
# precompiled structs, the same bytes as pymavlink's pack at a third of its cost
HOT_STREAMS = ("ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "VFR_HUD",
               "GPS_RAW_INT", "POSITION_TARGET_LOCAL_NED", "SYS_STATUS", "EXTENDED_SYS_STATE")


def robust_parser(dialect: ModuleType):
    """A MAVLink parser that returns BAD_DATA for garbage instead of raising, so a link survives it."""
    parser = dialect.MAVLink(None)
    parser.robust_parsing = True
    return parser


class Framer:
    """The bytes of one message for a link's MAVLink object `mav`: the hot streams (as pymavlink
    objects or as their records, mavlink_wire.record_class) framed by mavlink_wire, anything else by
    pymavlink. Signing, when `mav` signs, is pymavlink's either way."""

    def __init__(self, mav, dialect: ModuleType) -> None:
        self.mav = mav
        hot = [getattr(dialect, f"MAVLink_{name.lower()}_message", None) for name in HOT_STREAMS]
        classes = [cls for cls in hot if cls is not None]
        self._classes = frozenset(classes)
        self._by_record = {record_class(cls): cls for cls in classes}
        self._hot = HotEncoder(mav, classes)

    def pack(self, msg: object) -> bytes:
        cls = type(msg)
        msg_class = self._by_record.get(cls)
        if msg_class is not None:
            return self._hot.pack(msg_class, *msg)  # type: ignore[misc]
        if cls in self._classes:
            return self._hot.pack(cls, *[getattr(msg, name) for name in msg.fieldnames])  # type: ignore[attr-defined]
        return msg.pack(self.mav)  # type: ignore[attr-defined]


class SocketLink:
    """A socket as the select loop (fileno) and the logs (local_port) see it: links and the TCP server."""

    sock: socket.socket

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()
