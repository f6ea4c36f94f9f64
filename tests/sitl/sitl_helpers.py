"""Helpers for the physics-server tests: free ports, the server as a real subprocess, a fake autopilot.

The fake autopilot speaks pymavlink over a real TCP connection, as PX4 does: it connects to the
server, reads HIL_SENSOR / HIL_GPS / HIL_STATE_QUATERNION and answers with HIL_ACTUATOR_CONTROLS.
"""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from scenarios import ports

REPO = Path(__file__).resolve().parents[2]
STARTUP_TIMEOUT_S = 180.0  # generous: the first start after a vehicle_model edit recompiles numba kernels


def free_port() -> int:
    """A free loopback TCP port, below the kernel's ephemeral range (scenarios.ports)."""
    return ports.free_port(socket.SOCK_STREAM)


class ServerProcess:
    """`python -m sitl.server_main` with its own free ports; stderr is collected for assertions."""

    def __init__(
        self, tmp_path: Path, *args: str, config_text: str | None = None, zenoh: bool = False
    ) -> None:
        self.port = free_port()
        self.zenoh_port = free_port() if zenoh else None
        self.summary = tmp_path / f"summary-{self.port}.json"
        command = [
            sys.executable,
            "-m",
            "sitl.server_main",
            "--port",
            str(self.port),
            "--run-dir",
            str(tmp_path / "run"),
            "--summary",
            str(self.summary),
        ]
        if config_text is not None:
            path = tmp_path / f"config-{self.port}.toml"
            path.write_text(config_text)
            command += ["--config", str(path)]
        if zenoh:
            command += ["--zenoh-listen", f"tcp/127.0.0.1:{self.zenoh_port}"]
        else:
            command += ["--no-zenoh"]
        command += list(args)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        self.lines: list[str] = []
        self._ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        if not self._ready.wait(STARTUP_TIMEOUT_S):
            self.stop()
            raise RuntimeError("server did not start:\n" + self.log)

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)
            if "listening for the autopilot" in line:
                self._ready.set()
        self._ready.set()

    @property
    def log(self) -> str:
        return "".join(self.lines)

    @property
    def zenoh_endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._reader.join(5)
        return self.proc.returncode


class FakeAutopilot:
    """Connects like PX4 does, reads HIL_* messages, answers with HIL_ACTUATOR_CONTROLS."""

    def __init__(self, port: int, host: str = "127.0.0.1", timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.sock = socket.create_connection((host, port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.setblocking(False)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.pending: list = []
        self.received: dict[str, list] = {}
        self.closed = False

    def _read(self, timeout: float) -> None:
        ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout))
        if not ready:
            return
        try:
            data = self.sock.recv(65536)
        except BlockingIOError:
            return
        except ConnectionResetError:
            self.closed = True
            return
        if not data:
            self.closed = True
            return
        self.pending.extend(self.parser.parse_buffer(data) or [])

    def next_message(self, kinds: tuple[str, ...], timeout: float = 10.0):
        """The next message of one of `kinds` (every message is also kept in `received`); None on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            while self.pending:
                msg = self.pending.pop(0)
                kind = msg.get_type()
                self.received.setdefault(kind, []).append(msg)
                if kind in kinds:
                    return msg
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self.closed:
                return None
            self._read(min(remaining, 0.1))

    def next_sensor(self, timeout: float = 10.0):
        return self.next_message(("HIL_SENSOR",), timeout)

    def actuators(self, time_usec: int, controls, armed: bool = True, lockstep: bool = True) -> bytes:
        values = [float(c) for c in controls] + [0.0] * (16 - len(controls))
        return self.mav.hil_actuator_controls_encode(
            time_usec, values, 129 if armed else 1, 1 if lockstep else 0
        ).pack(self.mav)

    def send_actuators(self, time_usec: int, controls, armed: bool = True, lockstep: bool = True) -> None:
        self.send_raw(self.actuators(time_usec, controls, armed, lockstep))

    def send_raw(self, data: bytes) -> None:
        self.sock.setblocking(True)
        try:
            self.sock.sendall(data)
        finally:
            self.sock.setblocking(False)

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass
