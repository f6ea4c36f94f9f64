"""Real processes, real sockets and real Zenoh sessions for the telemetry tests, all on free ports."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from scenarios import ports
from sitl.config import ZenohConfig
from sitl.zenoh_link import open_session

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
SCHEMAS = ROOT / "sitl" / "telemetry" / "schemas"
TETHERSIM = [sys.executable, "-m", "scenarios.cli"]
FAKES = [sys.executable, str(HERE / "telemetry_fakes.py")]
FAKE_VEHICLE = "fake1"  # the <vehicle> of the shared stand-in stack (conftest.fake_stack)


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A free loopback port (TCP unless told), below the kernel's ephemeral range (scenarios.ports)."""
    return ports.free_port(kind)


def wait_for(predicate: Callable[[], Any], timeout: float, interval: float = 0.1) -> Any:
    """The first truthy value of predicate() within timeout seconds (a guard against hangs), else None."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            return None
        time.sleep(interval)


def load_schema(name: str) -> dict:
    return json.loads((SCHEMAS / name).read_text())


class Proc:
    """A child process with its output in a log file; stop() always ends it."""

    def __init__(self, name: str, argv: list[str], log_dir: Path) -> None:
        self.name, self.argv = name, argv
        self.log = log_dir / f"{name}.log"
        self.popen: subprocess.Popen | None = None
        self.start()

    def start(self) -> None:
        with self.log.open("ab") as out:
            self.popen = subprocess.Popen(self.argv, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)

    @property
    def pid(self) -> int:
        assert self.popen is not None
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def kill(self) -> None:
        if self.popen is not None and self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(10)

    def stop(self) -> None:
        if self.popen is None or self.popen.poll() is not None:
            return
        self.popen.terminate()
        try:
            self.popen.wait(10)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait(5)

    def output(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""


@contextmanager
def processes(log_dir: Path) -> Iterator[Callable[..., Proc]]:
    """A factory of Procs that are all stopped on the way out, whatever happened."""
    started: list[Proc] = []

    def start(name: str, argv: list[str]) -> Proc:
        proc = Proc(name, argv, log_dir)
        started.append(proc)
        return proc

    try:
        yield start
    finally:
        for proc in started:  # all at once: each takes a moment to close its Zenoh session
            if proc.alive():
                proc.popen.terminate()
        for proc in reversed(started):
            proc.stop()


@contextmanager
def peer_session(connect: str | None = None, listen: str | None = None) -> Iterator[zenoh.Session]:
    """A separate, real Zenoh peer session (closed afterwards: an open one keeps the interpreter alive)."""
    session = open_session(ZenohConfig(mode="peer", listen=(listen,) if listen else ("tcp/127.0.0.1:0",),
                                       connect=(connect,) if connect else (), multicast_scouting=False))
    try:
        yield session
    finally:
        session.close()


class Collector:
    """Every sample on a key expression: (receive time, key, parsed JSON payload)."""

    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self._lock = threading.Lock()
        self.samples: list[tuple[float, str, Any]] = []
        self.subscriber = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        payload = json.loads(sample.payload.to_bytes())
        with self._lock:
            self.samples.append((time.monotonic(), str(sample.key_expr), payload))

    def clear(self) -> None:
        with self._lock:
            self.samples.clear()

    def by_key(self, since: float = 0.0) -> dict[str, list[tuple[float, Any]]]:
        out: dict[str, list[tuple[float, Any]]] = {}
        with self._lock:
            for t, key, payload in self.samples:
                if t >= since:
                    out.setdefault(key, []).append((t, payload))
        return out

    def count(self, key: str) -> int:
        with self._lock:
            return sum(1 for _, k, _ in self.samples if k == key)

    def close(self) -> None:
        self.subscriber.undeclare()


def rate_hz(arrivals: list[tuple[float, Any]]) -> float:
    """Samples per second between the first and the last arrival."""
    if len(arrivals) < 2:
        return 0.0
    return (len(arrivals) - 1) / (arrivals[-1][0] - arrivals[0][0])


def query_json(session: zenoh.Session, selector: str, timeout: float = 3.0) -> list[tuple[str, Any]]:
    replies = []
    for reply in session.get(selector, timeout=timeout):
        if reply.ok is not None:
            replies.append((str(reply.ok.key_expr), json.loads(reply.ok.payload.to_bytes())))
    return replies
