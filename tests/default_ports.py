"""The machine-wide lock of the tests that run `tethersim up` (or a ground station) on the default ports.

The README tells a user to fly on the defaults (QGroundControl's 14550, the simulator's 4560, Zenoh's
7447, Foxglove's 8765, ...), so some tests must use them as written. Two such tests at once (the two
xdist workers, or another checkout's suite on the same machine) would meet each other's processes;
each holds this `flock` for as long as it uses the ports. And the lock's previous holder may have
stopped its stack while a child of it still served a port (its Ctrl-C reached the launcher, a
grandchild takes a moment more): a client would meet that stale server instead of ours (a Foxglove
run once saw its scene advertised and no message of it in 30 s). So taking the lock also waits
until no process serves a default port any more.
"""

from __future__ import annotations

import fcntl
import socket
import time
from types import TracebackType

from scenarios import ports

LOCK = "/tmp/tethersim-default-ports.lock"
# What `tethersim up` listens on by default (scenarios/launcher.py): the simulators of two vehicles,
# the ardupilot personality's MAVLink TCP, Zenoh, the dashboard, Foxglove ...
DEFAULT_TCP_PORTS = (4560, 4561, 5760, 7447, 8050, 8765)
# ... and the UDP ports its autopilots bind (GCS and API links of two vehicles). A ground station's
# 14550 is not among them: a test binds it itself, and a stale one fails that bind with a clear error.
DEFAULT_UDP_PORTS = (18570, 18571, 14580, 14581)


def _tcp_served(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
    except OSError:
        return False
    return True


def busy_ports() -> list[str]:
    """The default ports some process serves or holds now, as `tcp/4560`, `udp/18570`."""
    return [f"tcp/{p}" for p in DEFAULT_TCP_PORTS if _tcp_served(p)] + [
        f"udp/{p}" for p in DEFAULT_UDP_PORTS if not ports.is_free(p, socket.SOCK_DGRAM)
    ]


class DefaultPorts:
    """`with DefaultPorts():` (or `acquire()` ... `release()`): the lock, then the ports free.

    A port still taken after `timeout` seconds is an error naming it: some process outside the lock (a
    stack an earlier test or a user left running) holds it, and the test would meet that process."""

    def __init__(self, timeout: float = 30.0) -> None:
        self.timeout = timeout
        self._handle = None

    def acquire(self) -> None:
        self._handle = open(LOCK, "a")  # held until release()
        fcntl.flock(self._handle, fcntl.LOCK_EX)
        deadline = time.monotonic() + self.timeout
        while busy := busy_ports():
            if time.monotonic() > deadline:
                self.release()
                raise RuntimeError(
                    f"default ports still taken {self.timeout:g} s after the lock was ours: "
                    f"{', '.join(busy)} "
                    "(a tethersim stack outside the lock? `ss -ltnup` names its process)"
                )
            time.sleep(0.2)

    def release(self) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None

    def __enter__(self) -> DefaultPorts:
        self.acquire()
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.release()
