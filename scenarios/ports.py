"""Free loopback ports for child processes, chosen where no other socket is given them meanwhile.

A port found by binding to port 0 comes from the kernel's ephemeral range, the range every outgoing
socket (a ground station's `udpout`, a Zenoh peer's connection, an HTTP client) is given its port
from. Between asking and the child's own bind (a second or more while it imports), a client socket
of another process can take it: "Address already in use" at the autopilot's start, seen once in a
parallel test run. Below the ephemeral range the kernel hands a port to nobody who did not ask for
it, so ports are drawn at random there (and checked free) when the system says where the range
starts; Linux says it in /proc, elsewhere IANA's 49152 is assumed.
"""

from __future__ import annotations

import random
import socket
from collections.abc import Iterator
from pathlib import Path

EPHEMERAL_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")
IANA_EPHEMERAL_START = 49152
LOWEST = 20000  # above the well-known defaults (4560, 5760, 7447, 8765, 14540, 14550, 18570)
ATTEMPTS = 200


def _ephemeral_start() -> int:
    try:
        return int(EPHEMERAL_RANGE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return IANA_EPHEMERAL_START


def is_free(port: int, kind: int) -> bool:
    """Whether a loopback socket of this kind (TCP or UDP) could bind `port` now."""
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _candidates(count: int) -> Iterator[int]:
    """Base ports to try for `count` consecutive ports: below the ephemeral range when there is room."""
    top = _ephemeral_start() - count
    if top - LOWEST < 1000:  # a system whose ephemeral range starts low: let the kernel choose
        return
    for _ in range(ATTEMPTS):
        yield random.randrange(LOWEST, top)


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A loopback port of this kind (TCP or UDP) that nobody holds now, for a child to bind."""
    return free_port_block(1, kind)


def free_port_block(count: int, kind: int = socket.SOCK_STREAM) -> int:
    """A base port with `count` consecutive free ports from it (a fleet's instance i takes base + i)."""
    for base in _candidates(count):
        if all(is_free(base + i, kind) for i in range(count)):
            return base
    for _ in range(ATTEMPTS):  # the kernel's choice, as before
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + count < 65536 and all(is_free(base + i, kind) for i in range(count)):
            return base
    raise RuntimeError(f"no block of {count} free loopback ports")
