"""One ground-station UDP link, as PX4 SITL has them: bind a local port, send to a configured remote.

Like PX4, the link also answers whoever talks to it: every address that sends a valid MAVLink
packet becomes a peer and receives the telemetry too, until it has been silent for PEER_TIMEOUT_S.
Garbage never stops the link: the parser is in robust mode, and each call reads a bounded number of
datagrams so that a flood cannot starve the control loop.

What one sensor step sends goes to each address in one datagram (`hold` ... `release`), as
ArduPilot's UDP links pack theirs, where PX4 sends one message a datagram: every MAVLink parser reads
a datagram as a stream of frames (MAVSDK's `MavlinkReceiver::parse_message`, pymavlink's `parse_char`
buffer), and a send to a port costs more than framing the message (docs/autopilot.md, "The
ground-station side").
"""

from __future__ import annotations

import logging
import socket
import time
from types import ModuleType

from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge.socket_link import Framer, SocketLink, robust_parser

log = logging.getLogger(__name__)

PEER_TIMEOUT_S = 10.0
MAX_DATAGRAMS_PER_READ = 64
SOCKET_BUFFER = 1 << 20
MAX_DATAGRAM = 1400  # bytes of held messages sent as one datagram: under an Ethernet MTU's payload

class UdpLink(SocketLink):
    def __init__(
        self,
        name: str,
        bind: tuple[str, int],
        remote: tuple[str, int],
        system_id: int = 1,
        component_id: int = 1,
        dialect: ModuleType = mavlink,
    ) -> None:
        self.name = name
        self.remote = remote
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_BUFFER)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_BUFFER)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.dialect = dialect
        self.mav = dialect.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self._framer = Framer(self.mav, dialect)
        self._parsers: dict[tuple[str, int], mavlink.MAVLink] = {}
        self.peers: dict[tuple[str, int], float] = {}  # address -> wall time last heard
        self.bad_packets = 0
        self.sent = 0  # messages handed to the socket, one per address
        self.datagrams = 0
        self._held: dict[tuple[str, int], tuple[bytearray, int]] | None = None

    def receive(self) -> list[tuple[object, tuple[str, int]]]:
        """Decoded messages with their sender, from the datagrams waiting now."""
        out: list[tuple[object, tuple[str, int]]] = []
        now = time.monotonic()
        for _ in range(MAX_DATAGRAMS_PER_READ):
            try:
                data, address = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP port unreachable reported on a later call
                log.debug("%s link: %s", self.name, exc)
                continue
            parser = self._parsers.get(address)
            if parser is None:
                if len(self._parsers) > 64:
                    self._parsers.clear()
                parser = robust_parser(self.dialect)
                self._parsers[address] = parser
            try:
                messages = parser.parse_buffer(data) or []
            except Exception:  # a broken packet must never take the link down: start a fresh parser
                self.bad_packets += 1
                del self._parsers[address]
                continue
            for m in messages:
                if m.get_type() == "BAD_DATA":
                    self.bad_packets += 1
                    continue
                self.peers[address] = now
                out.append((m, address))
        return out

    def destinations(self) -> list[tuple[str, int]]:
        now = time.monotonic()
        for address in [a for a, seen in self.peers.items() if now - seen > PEER_TIMEOUT_S]:
            del self.peers[address]
        dests = list(self.peers)
        if self.remote not in self.peers:
            dests.append(self.remote)
        return dests

    def send(self, msg: object, to: tuple[str, int] | None = None) -> None:
        """Send one message to one address, or to the remote and every live peer (held: queue it)."""
        buf = self._framer.pack(msg)
        self.mav.seq = (self.mav.seq + 1) % 256
        held = self._held
        for address in [to] if to is not None else self.destinations():
            if held is None:
                self._send_datagram(buf, address, 1)
                continue
            queued, count = held.get(address) or (bytearray(), 0)
            if count and len(queued) + len(buf) > MAX_DATAGRAM:
                self._send_datagram(queued, address, count)
                queued, count = bytearray(), 0
            queued += buf
            held[address] = (queued, count + 1)

    def hold(self) -> None:
        """Queue what is sent from now until `release`, per address."""
        if self._held is None:
            self._held = {}

    def release(self) -> None:
        """Send what was held: one datagram per address (more if it exceeds MAX_DATAGRAM), in order."""
        held, self._held = self._held, None
        for address, (queued, count) in (held or {}).items():
            self._send_datagram(queued, address, count)

    def _send_datagram(self, data: bytes | bytearray, address: tuple[str, int], messages: int) -> None:
        try:
            self.sock.sendto(data, address)
        except OSError:  # nobody listening, or the buffer is full: UDP may drop
            return
        self.sent += messages
        self.datagrams += 1

    def close(self) -> None:
        self.sock.close()
