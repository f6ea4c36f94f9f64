"""Real processes for the integration tests: `tethersim sim` and `tethersim autopilot` on free ports,
and a small pymavlink ground station that keeps its heartbeat going while it waits."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

ROOT = Path(__file__).resolve().parents[2]
TETHERSIM = [sys.executable, "-m", "scenarios.cli"]


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Stack:
    """A physics server and an autopilot wired together on free ports; stop() ends both."""

    def __init__(
        self,
        tmp: Path,
        seed: int = 1,
        sim_args: tuple[str, ...] = (),
        autopilot_args: tuple[str, ...] = (),
        zenoh: bool = False,
        gcs_remote: int | None = None,
    ) -> None:
        self.tmp = tmp
        self.zenoh = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}" if zenoh else ""
        self.sim_port = free_port(socket.SOCK_STREAM)
        self.gcs_remote, self.api_remote = free_port(), free_port()
        if gcs_remote is not None:  # a default port (14550), for a documented recipe run as written
            self.gcs_remote = gcs_remote
        self.gcs_port, self.api_port = free_port(), free_port()
        self.autopilot_args = autopilot_args
        self.log_dir = tmp / "logs"  # the autopilot's ULogs (a later --log-dir in autopilot_args wins)
        self._logs: list = []
        self.sim = subprocess.Popen(
            [
                *TETHERSIM,
                "sim",
                "--port",
                str(self.sim_port),
                "--speed",
                "0",
                "--seed",
                str(seed),
                *(["--zenoh-listen", self.zenoh] if zenoh else ["--no-zenoh"]),
                "--run-dir",
                str(tmp / "sim"),
                "--log-level",
                "WARNING",
                *sim_args,
            ],
            cwd=ROOT,
            stdout=self._log("sim.log"),
            stderr=subprocess.STDOUT,
        )
        self.autopilot: subprocess.Popen | None = None
        self.start_autopilot()

    def _log(self, name: str):
        handle = open(self.tmp / name, "ab")  # closed in stop()
        self._logs.append(handle)
        return handle

    def start_autopilot(self) -> None:
        self.autopilot = subprocess.Popen(
            [
                *TETHERSIM,
                "autopilot",
                "--sim",
                f"127.0.0.1:{self.sim_port}",
                "--gcs-port",
                str(self.gcs_port),
                "--api-port",
                str(self.api_port),
                "--gcs-remote",
                f"127.0.0.1:{self.gcs_remote}",
                "--api-remote",
                f"127.0.0.1:{self.api_remote}",
                "--log-dir",
                str(self.log_dir),
                "--log-level",
                "WARNING",
                *self.autopilot_args,
            ],
            cwd=ROOT,
            stdout=self._log("autopilot.log"),
            stderr=subprocess.STDOUT,
        )

    def inject(self, *fault: str) -> None:
        """`tethersim sim inject ...` into this server (needs zenoh=True)."""
        subprocess.run(
            [*TETHERSIM, "sim", "inject", "--connect", self.zenoh, *fault],
            cwd=ROOT,
            check=True,
            timeout=60,
            capture_output=True,
        )

    def kill_autopilot(self) -> None:
        assert self.autopilot is not None
        self.autopilot.kill()
        self.autopilot.wait(10)

    def stop(self) -> None:
        for proc in (self.autopilot, self.sim):
            if proc is not None and proc.poll() is None:
                proc.terminate()
        for proc in (self.autopilot, self.sim):
            if proc is not None:
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(5)
        for handle in self._logs:
            handle.close()


class Gcs:
    """A pymavlink ground station listening where the autopilot's GCS link sends."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        self.mav = self.conn.mav
        self.last_heartbeat = 0.0
        self.texts: list[str] = []
        self.heartbeats = True

    def close(self) -> None:
        self.conn.close()

    def _beat(self) -> None:
        now = time.monotonic()
        if self.heartbeats and now - self.last_heartbeat >= 0.5:
            self.last_heartbeat = now
            self.mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )

    def recv(self, types=None, timeout: float = 1.0):
        """The next message (of the given types), heartbeating meanwhile; None on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            self._beat()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            msg = self.conn.recv_match(blocking=True, timeout=min(remaining, 0.2))
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)
            if types is None or msg.get_type() in types:
                return msg

    def wait(self, predicate, types, timeout: float, what: str):
        """The first message of `types` for which predicate(msg) is true; fails the test after timeout."""
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            msg = self.recv(types, timeout=deadline - time.monotonic())
            if msg is not None:
                last = msg
                if predicate(msg):
                    return msg
        raise AssertionError(f"timed out waiting for {what}; last {last}; texts {self.texts[-8:]}")

    def connect(self, timeout: float = 60.0):
        """Wait for the autopilot's heartbeat, then until it reports it could arm (prearm check healthy)."""
        self.wait(lambda m: m.get_srcComponent() == 1, ("HEARTBEAT",), timeout, "heartbeat")
        prearm = mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
        return self.wait(
            lambda m: m.onboard_control_sensors_health & prearm, ("SYS_STATUS",), timeout, "armable"
        )

    def command(self, command: int, *params: float, timeout: float = 10.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, command, 0, *p)
        return self.wait(lambda m: m.command == command, ("COMMAND_ACK",), timeout, f"ACK of {command}")

    def command_int(
        self, command: int, frame: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0, timeout: float = 10.0
    ):
        self.mav.command_int_send(1, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)
        return self.wait(lambda m: m.command == command, ("COMMAND_ACK",), timeout, f"ACK of {command}")

    def set_param(self, name: str, value: float, int32: bool = False):
        import struct

        if int32:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            kind = mavutil.mavlink.MAV_PARAM_TYPE_INT32
        else:
            wire, kind = float(value), mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        self.mav.param_set_send(1, 1, name.encode(), wire, kind)
        return self.wait(lambda m: m.param_id == name, ("PARAM_VALUE",), 10.0, f"PARAM_VALUE {name}")

    def position(self, timeout: float = 5.0):
        return self.wait(lambda m: True, ("GLOBAL_POSITION_INT",), timeout, "position")

    def mode_is(self, main: int, sub: int):
        custom = (main << 16) | (sub << 24)
        return lambda m: m.get_srcComponent() == 1 and m.custom_mode == custom

    def wait_landed(self, timeout: float = 60.0):
        M = mavutil.mavlink
        return self.wait(
            lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND,
            ("EXTENDED_SYS_STATE",),
            timeout,
            "landed",
        )

    def wait_disarmed(self, timeout: float = 30.0):
        armed = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return self.wait(
            lambda m: m.get_srcComponent() == 1 and not m.base_mode & armed,
            ("HEARTBEAT",),
            timeout,
            "disarmed",
        )

    def take_off(self, altitude: float = math.nan, timeout: float = 60.0) -> None:
        ack = self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == 0, self.texts
        ack = self.command(
            mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, altitude
        )
        assert ack.result == 0, self.texts
        self.wait(self.mode_is(4, 3), ("HEARTBEAT",), timeout, "AUTO.LOITER after takeoff")
