"""The runner's end of the frame hold (sitl/frame_hold.py): held frames in, release horizons out."""

from __future__ import annotations

import socket
import time

from sitl.frame_hold import HELD, HoldReader, release_message


class HoldClient:
    def __init__(self, port: int) -> None:
        self.port = port
        self.sock: socket.socket | None = None
        self._reader = HoldReader()

    def connect(self, timeout: float = 10.0) -> None:
        """Connect to the server's hold port, retrying while it is not listening yet."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                sock = socket.create_connection(("127.0.0.1", self.port), timeout=timeout)
                break
            except ConnectionRefusedError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(None)
        self.sock = sock

    def read(self) -> list[tuple[int, bytes]] | None:
        """The frames held since the last read, (time in us, truth JSON); None once the server closed."""
        assert self.sock is not None
        data = self.sock.recv(65536)
        if not data:
            return None
        return [(t_us, payload) for kind, t_us, payload in self._reader.feed(data) if kind == HELD]

    def release(self, until_us: int) -> None:
        """Let the server send every frame before `until_us`; it holds the first one at or after it."""
        assert self.sock is not None
        self.sock.sendall(release_message(until_us))

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            except OSError:
                pass
            self.sock = None
