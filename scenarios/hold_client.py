"""The runner's end of the frame hold (sitl/frame_hold.py): held frames in, release horizons out."""

from __future__ import annotations

import socket
import time

from sitl.frame_hold import HoldReader, release_message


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

    def read(self) -> list[tuple[bytes, int, bytes]] | None:
        """What one read brought, in order: (HELD or TRUTH, time in us, truth JSON); None once the
        server closed the connection."""
        assert self.sock is not None
        data = self.sock.recv(1 << 20)
        if not data:
            return None
        return self._reader.feed(data)

    def read_pending(self) -> list[tuple[bytes, int, bytes]]:
        """Everything already received and not read, without waiting (the end of a run)."""
        if self.sock is None:
            return []
        out: list[tuple[bytes, int, bytes]] = []
        self.sock.setblocking(False)
        try:
            while True:
                data = self.sock.recv(1 << 20)
                if not data:
                    break
                out += self._reader.feed(data)
        except (BlockingIOError, InterruptedError, ConnectionError):
            pass
        finally:
            self.sock.setblocking(True)
        return out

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
