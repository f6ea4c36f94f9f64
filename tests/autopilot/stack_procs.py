"""Real processes for the integration tests: `tethersim sim` and `tethersim autopilot` on free ports,
and a small pymavlink ground station that reads its socket and heartbeats on a thread of its own."""

from __future__ import annotations

import contextlib
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from scenarios import ports

ROOT = Path(__file__).resolve().parents[2]
TETHERSIM = [sys.executable, "-m", "scenarios.cli"]
# Lockstep, paced at no more than 8 times real time. Unpaced, the stack now runs 10 - 15x on an idle
# machine (the lockstep waits poll), and these tests' ground stations, a pymavlink script reading on a
# Python thread, no longer see every transient: at that rate an ArduPilot-personality test missed the
# whole RTL climb (its TCP link's telemetry outran the reader and was dropped at the autopilot). 8x is
# above what these tests ran at before (6 - 7x), and what a scripted ground station keeps up with.
LOCKSTEP_SPEED = "8"


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A free loopback port (UDP unless told), below the kernel's ephemeral range (scenarios.ports)."""
    return ports.free_port(kind)


def free_port_block(count: int, kind: int = socket.SOCK_DGRAM) -> int:
    """A base port with `count` consecutive free ports after it (instance i takes base + i)."""
    return ports.free_port_block(count, kind)


def wait_tcp(port: int, timeout: float = 60.0) -> None:
    """Until something accepts on TCP `port` (the autopilot starts listening a moment after launch)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1.0):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise AssertionError(f"nothing accepts on TCP {port}") from None
            time.sleep(0.2)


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
        personality: str = "px4",
        ground_hardware: bool = False,
    ) -> None:
        """`ground_hardware`: the server's ground link (winch, moving base) reports to the autopilot's
        GCS port too, as `tethersim up` sets it up."""
        self.tmp = tmp
        self.personality = personality
        self.tcp_port = free_port(socket.SOCK_STREAM)  # the ardupilot personality's MAVLink TCP port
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
                LOCKSTEP_SPEED,
                "--seed",
                str(seed),
                *(["--zenoh-listen", self.zenoh] if zenoh else ["--no-zenoh"]),
                "--run-dir",
                str(tmp / "sim"),
                "--log-level",
                "WARNING",
                *(["--autopilot-gcs", f"127.0.0.1:{self.gcs_port}"] if ground_hardware else []),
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
                "--personality",
                self.personality,
                "--tcp-port",
                str(self.tcp_port),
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


# The same flight states under both personalities: PX4 (main, sub) or ArduCopter mode numbers.
PX4_MODES = {"hold": ((4, 3),), "land": ((4, 6),), "rtl": ((4, 5),), "mission": ((4, 4),)}
ARDUCOPTER_MODES = {"hold": (4, 5, 16, 17), "land": (9,), "rtl": (6, 21), "mission": (3,)}


class MavlinkReader:
    """Drains a pymavlink connection on a thread, as a ground station's link thread does.

    A test that sleeps, or reads slowly while a lockstep run streams at several times real time, would
    otherwise let the socket buffer fill; the kernel then drops what arrives next, the COMMAND_ACK of
    the command just sent included. `on_message` runs on the thread for every message (bookkeeping
    such as STATUSTEXT); `tick` runs every turn (the heartbeat)."""

    def __init__(self, conn, on_message: Callable[[object], None], tick: Callable[[], None]) -> None:
        self.conn = conn
        self.inbox: queue.Queue = queue.Queue()
        self._on_message = on_message
        self._tick = tick
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs-reader", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._tick()
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except (OSError, ValueError):  # the connection was closed under us
                return
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            self._on_message(msg)
            self.inbox.put(msg)

    def next(self, timeout: float):
        """The next message in arrival order, or None after `timeout` seconds."""
        try:
            return self.inbox.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.conn.close()


class TruthSubscriber:
    """The simulator's ground truth (Zenoh truth/state) as a test or a benchmark sees it: the latest
    sample, and every sample while `recording` is set. Its own peer session, connected to `endpoint`
    only (explicit endpoint, no scouting), so it sees nothing but the stack under test."""

    def __init__(self, endpoint: str, key: str = "tethersim/*/truth/state", recording: bool = True) -> None:
        import json

        import zenoh

        self._decode = json.loads
        config = {
            "mode": "peer",
            "connect": {"endpoints": [endpoint]},
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}},
        }
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
        self.lock = threading.Lock()
        self.samples: list[dict] = []
        self.recording = recording
        self.latest: dict | None = None
        self.sub = self.session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample) -> None:
        data = self._decode(sample.payload.to_bytes())
        with self.lock:
            self.latest = data
            if self.recording:
                self.samples.append(data)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


class Gcs:
    """A pymavlink ground station listening where the autopilot's GCS link sends."""

    def __init__(self, port: int | None = None, url: str | None = None, personality: str = "px4") -> None:
        self.conn = mavutil.mavlink_connection(
            url or f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        self.mav = self.conn.mav
        self.last_heartbeat = 0.0
        self.texts: list[str] = []
        self.heartbeats = True
        self.ardupilot = personality == "ardupilot"
        self.home_altitude = math.nan  # from the last HOME_POSITION seen
        self.reader = MavlinkReader(self.conn, self._note, self._beat)

    @classmethod
    def of(cls, stack: Stack) -> Gcs:
        """The ground station a personality's user would use: UDP 14550-style for PX4, TCP for ArduPilot."""
        if stack.personality == "ardupilot":
            wait_tcp(stack.tcp_port)
            return cls(url=f"tcp:127.0.0.1:{stack.tcp_port}", personality="ardupilot")
        return cls(stack.gcs_remote)

    def close(self) -> None:
        self.reader.close()

    def _note(self, msg) -> None:
        if msg.get_type() == "STATUSTEXT":
            self.texts.append(msg.text)
        elif msg.get_type() == "HOME_POSITION":
            self.home_altitude = msg.altitude * 1e-3

    def _beat(self) -> None:
        now = time.monotonic()
        if self.heartbeats and now - self.last_heartbeat >= 0.5:
            self.last_heartbeat = now
            self.mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )

    def recv(self, types=None, timeout: float = 1.0):
        """The next message (of the given types) the reader has queued; None on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            msg = self.reader.next(min(remaining, 0.2))
            if msg is not None and (types is None or msg.get_type() in types):
                return msg

    def wait_text(self, fragment: str, timeout: float, what: str, since: int = 0) -> str:
        """A STATUSTEXT containing `fragment` among those received from `texts[since]` on. The reader
        records each as it arrives, so one that came while another wait let it pass still counts. Like
        `wait`, it reads the queue as it goes: what is read next came after the text."""
        deadline = time.monotonic() + timeout
        while True:
            msg = self.recv(("STATUSTEXT",), timeout=0.05)  # the queue up to now, as `wait` reads it
            if msg is None or fragment in msg.text:
                for text in self.texts[since:]:
                    if fragment in text:
                        return text
            if time.monotonic() >= deadline:
                raise AssertionError(f"timed out waiting for {what}; texts {self.texts[-8:]}")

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

        if int32 and self.ardupilot:  # C-cast: the float carries the integer's value
            wire, kind = float(value), mavutil.mavlink.MAV_PARAM_TYPE_INT32
        elif int32:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            kind = mavutil.mavlink.MAV_PARAM_TYPE_INT32
        else:
            wire, kind = float(value), mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        echo = lambda m: m.param_id == name  # noqa: E731
        for _ in range(2):  # as ground stations do: PARAM_SET again when no PARAM_VALUE comes back
            self.mav.param_set_send(1, 1, name.encode(), wire, kind)
            with contextlib.suppress(AssertionError):
                return self.wait(echo, ("PARAM_VALUE",), 5.0, f"PARAM_VALUE {name}")
        self.mav.param_set_send(1, 1, name.encode(), wire, kind)
        return self.wait(echo, ("PARAM_VALUE",), 10.0, f"PARAM_VALUE {name}")

    def position(self, timeout: float = 5.0):
        return self.wait(lambda m: True, ("GLOBAL_POSITION_INT",), timeout, "position")

    def mode_is(self, main: int, sub: int):
        custom = (main << 16) | (sub << 24)
        return lambda m: m.get_srcComponent() == 1 and m.custom_mode == custom

    def in_mode(self, name: str):
        """A HEARTBEAT predicate: the vehicle is in flight state `name` (hold, land, rtl, mission)."""
        if self.ardupilot:
            numbers = ARDUCOPTER_MODES[name]
            return lambda m: m.get_srcComponent() == 1 and m.custom_mode in numbers
        customs = [(main << 16) | (sub << 24) for main, sub in PX4_MODES[name]]
        return lambda m: m.get_srcComponent() == 1 and m.custom_mode in customs

    def set_mode(self, name: str):
        """DO_SET_MODE into flight state `name` as each personality numbers it; the COMMAND_ACK."""
        flag = mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.ardupilot:
            number = {"hold": 4, "land": 9, "rtl": 6, "mission": 3}[name]
            return self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, flag, number)
        return self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, flag, *PX4_MODES[name][0])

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
        """Arm and take off to `altitude` (AMSL; NaN: the default), then wait until it holds there.

        ArduPilot's way: GUIDED, arm, NAV_TAKEOFF with p7 above home (NaN: 2.5 m)."""
        M = mavutil.mavlink
        if self.ardupilot:
            assert self.set_mode("hold").result == 0, self.texts
            if not math.isfinite(self.home_altitude):
                self.wait(lambda m: True, ("HOME_POSITION",), 30.0, "HOME_POSITION")
        ack = self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == 0, self.texts
        if self.ardupilot:
            relative = altitude - self.home_altitude if math.isfinite(altitude) else 2.5
            ack = self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, relative)
            assert ack.result == 0, self.texts
            self.wait(lambda m: "Takeoff complete" in m.text, ("STATUSTEXT",), timeout, "takeoff complete")
            return
        ack = self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, altitude)
        assert ack.result == 0, self.texts
        self.wait(self.mode_is(4, 3), ("HEARTBEAT",), timeout, "AUTO.LOITER after takeoff")


def stop_mavproxy(child) -> None:
    """`exit` to MAVProxy in its pseudo-terminal, as a user quits it; a MAVProxy whose threads linger is
    killed and reaped (on a loaded machine it can take longer than pexpect's 0.1 s to die)."""
    import pexpect  # only the MAVProxy tests need it

    if child.isalive():
        with contextlib.suppress(OSError):
            child.sendline("exit")
        with contextlib.suppress(pexpect.TIMEOUT, pexpect.EOF):
            child.expect(pexpect.EOF, timeout=10)
    if child.isalive():
        with contextlib.suppress(ProcessLookupError):
            os.kill(child.pid, signal.SIGKILL)
        deadline = time.monotonic() + 10.0
        while child.isalive() and time.monotonic() < deadline:
            time.sleep(0.1)
    with contextlib.suppress(Exception):  # the child is gone; only the terminal is left to close
        child.close(force=True)
