"""`tethersim up`: the whole stack in one command, on the embedded defaults.

Starts the physics server, the autopilot and the MAVLink-to-Zenoh mirror as child processes, says
how to connect, and keeps a one-line live status (sim time, real-time factor, mode, altitude,
tether tension) read from the autopilot's own MAVLink stream: the launcher registers as a peer of
the GCS link with a non-GCS heartbeat, so it never counts as a ground station for the data-link
failsafe. A child that exits is reported and the others are stopped; Ctrl-C stops them all.
"""

from __future__ import annotations

import argparse
import math
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge.mavlink_signing import load_key
from autopilot_bridge.topics import NavState
from scenarios.processes import die_with_parent

STOP_TIMEOUT_S = 5.0
MODE_NAMES = {state.value: state.name for state in NavState}  # (main, sub) -> AUTO_LOITER ...


@dataclass
class Status:
    """What the status line shows, as last heard on the MAVLink stream."""

    sim_time_s: float = math.nan
    mode: str = "-"
    armed: bool = False
    altitude_m: float = math.nan
    tension_n: float = math.nan
    rtf: float = math.nan
    _rtf_ref: tuple[float, float] | None = field(default=None, repr=False)

    def update(self, msg, wall: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
            self.mode = MODE_NAMES.get((main, sub), f"{main}/{sub}")
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "GLOBAL_POSITION_INT":
            self.altitude_m = msg.relative_alt * 1e-3
        elif kind == "NAMED_VALUE_FLOAT" and msg.name == "TET_TENS":
            self.tension_n = msg.value
        elif kind == "GPS_RAW_INT" and msg.time_usec > 0:  # the simulator's clock (HIL_GPS time)
            self.sim_time_s = msg.time_usec * 1e-6
            if self._rtf_ref is None or wall - self._rtf_ref[0] > 5.0 or self.sim_time_s < self._rtf_ref[1]:
                self._rtf_ref = (wall, self.sim_time_s)
            elif wall - self._rtf_ref[0] > 0.5:
                self.rtf = (self.sim_time_s - self._rtf_ref[1]) / (wall - self._rtf_ref[0])

    def line(self) -> str:
        def num(value: float, fmt: str) -> str:
            return format(value, fmt) if math.isfinite(value) else "-"

        return (
            f"sim {num(self.sim_time_s, '8.1f')} s  x{num(self.rtf, '.1f')} real time  "
            f"{self.mode:<12} {'ARMED' if self.armed else 'disarmed':<8}  "
            f"alt {num(self.altitude_m, '5.2f')} m  tether {num(self.tension_n, '5.2f')} N"
        )


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="tethersim up", description=__doc__.splitlines()[0])
    ap.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="physics pacing, multiple of real time; 0 = as fast as lockstep allows (default 1)",
    )
    ap.add_argument("--sim-port", type=int, default=4560, help="TCP port of the physics server")
    ap.add_argument("--gcs-port", type=int, default=18570, help="the autopilot's local GCS-link UDP port")
    ap.add_argument("--qgc-port", type=int, default=14550, help="where the GCS link sends (QGroundControl)")
    ap.add_argument("--api-port", type=int, default=14580, help="the autopilot's local API-link UDP port")
    ap.add_argument("--mavsdk-port", type=int, default=14540, help="where the API link sends (MAVSDK)")
    ap.add_argument(
        "--zenoh", default="tcp/127.0.0.1:7447", help="Zenoh endpoint the physics server listens on"
    )
    ap.add_argument("--no-zenoh", action="store_true", help="no Zenoh: no truth, no mirror, no dashboard")
    ap.add_argument("--config", help="physics server configuration (TOML; tethersim sim --print-config)")
    ap.add_argument(
        "--airframe",
        choices=("iris",),
        help="a known vehicle for both: the server's preset and the autopilot's parameter set (PX4's iris)",
    )
    ap.add_argument("--vehicle", default="drone1", help="vehicle name in the Zenoh keys (default drone1)")
    ap.add_argument("--dashboard-port", type=int, default=8050, help="HTTP port of the live dashboard")
    ap.add_argument("--no-dashboard", action="store_true", help="do not start the web dashboard")
    ap.add_argument("--foxglove-port", type=int, default=8765, help="live Foxglove WebSocket port")
    ap.add_argument("--no-foxglove", action="store_true", help="do not start the live Foxglove server")
    ap.add_argument("--seed", type=int, default=0, help="seed of the simulation's random sources")
    ap.add_argument(
        "--duration", type=float, default=0.0, help="stop everything after this many wall seconds"
    )
    ap.add_argument("--status-interval", type=float, default=0.5, help="seconds between status updates")
    ap.add_argument(
        "--gcs-host",
        default="127.0.0.1",
        help="address of the ground station the autopilot's GCS link sends to (default 127.0.0.1)",
    )
    ap.add_argument(
        "--signing-key-file",
        help="MAVLink 2 signing key for the autopilot (64 hex digits); see docs/autopilot.md",
    )
    ap.add_argument(
        "--log-dir", default="logs", help="the autopilot's ULog directory (DIR/YYYY-MM-DD/HH_MM_SS.ulg)"
    )
    return ap


def child_commands(args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    """(name, argv) of every process `up` starts, in start order."""
    python = [sys.executable, "-m", "scenarios.cli"]
    sim = [
        *python,
        "sim",
        "--port",
        str(args.sim_port),
        "--speed",
        repr(args.speed),
        "--seed",
        str(args.seed),
    ]
    sim += ["--no-zenoh"] if args.no_zenoh else ["--zenoh-listen", args.zenoh]
    sim += ["--vehicle", args.vehicle] + (["--config", args.config] if args.config else [])
    sim += ["--preset", args.airframe] if getattr(args, "airframe", None) else []
    autopilot = [
        *python,
        "autopilot",
        "--sim",
        f"127.0.0.1:{args.sim_port}",
        "--gcs-port",
        str(args.gcs_port),
        "--gcs-remote",
        f"127.0.0.1:{args.qgc_port}",
        *(["--gcs-host", args.gcs_host] if args.gcs_host != "127.0.0.1" else []),
        *(["--signing-key-file", args.signing_key_file] if args.signing_key_file else []),
        "--api-port",
        str(args.api_port),
        "--api-remote",
        f"127.0.0.1:{args.mavsdk_port}",
        "--log-dir",
        args.log_dir,
        "--log-level",
        "WARNING",
    ]
    autopilot += ["--airframe", args.airframe] if getattr(args, "airframe", None) else []
    children = [("physics server", sim), ("autopilot", autopilot)]
    if not args.no_zenoh:
        children.append(
            (
                "telemetry mirror",
                [
                    *python,
                    "telemetry",
                    "mirror",
                    "--mavlink",
                    f"udpout:127.0.0.1:{args.gcs_port}",
                    "--connect",
                    args.zenoh,
                    "--vehicle",
                    args.vehicle,
                ],
            )
        )
        if dashboard_available(args):
            children.append(
                ("dashboard", [*python, "dashboard", "--port", str(args.dashboard_port), "--connect",
                               args.zenoh, "--vehicle", args.vehicle, "--log-level", "WARNING"])
            )
        if not args.no_foxglove:
            children.append(("foxglove server", [*python, "telemetry", "--log-level", "WARNING", "foxglove",
                                                 "--port", str(args.foxglove_port), "--connect", args.zenoh]))
    return children


def dashboard_available(args: argparse.Namespace) -> bool:
    """The dashboard is an optional extra (`pip install tethersim[dashboard]`): start it when installed."""
    if args.no_zenoh or args.no_dashboard:
        return False
    import importlib.util

    return importlib.util.find_spec("aiohttp") is not None and importlib.util.find_spec("plotly") is not None


def connection_help(args: argparse.Namespace) -> str:
    lines = [
        "tethersim is up.",
        f"  QGroundControl : UDP {args.qgc_port} (QGC's default; it listens, the vehicle sends there)",
        f"  MAVSDK         : udpin://0.0.0.0:{args.mavsdk_port}",
        f"  pymavlink      : udpin:127.0.0.1:{args.qgc_port}  or  udpout:127.0.0.1:{args.gcs_port}",
    ]
    if not args.no_zenoh:
        lines.append(f"  Zenoh          : {args.zenoh}   (tethersim telemetry list --connect {args.zenoh})")
    if dashboard_available(args):
        lines.append(f"  Dashboard      : http://127.0.0.1:{args.dashboard_port}")
    elif not args.no_zenoh and not args.no_dashboard:
        lines.append("  Dashboard      : not installed (pip install 'tethersim[dashboard]', or make run)")
    if not args.no_zenoh and not args.no_foxglove:
        lines.append(f"  Foxglove       : ws://127.0.0.1:{args.foxglove_port}   (Foxglove: Open connection)")
    lines.append("Ctrl-C stops everything.")
    return "\n".join(lines)


class Launcher:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.children: list[tuple[str, subprocess.Popen]] = []
        self.stopping = False
        self.status = Status()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, srcSystem=254, srcComponent=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.last_beat = 0.0

    def request_stop(self, *_: object) -> None:
        self.stopping = True

    def start(self) -> None:
        for name, argv in child_commands(self.args):
            # Ctrl-C reaches us and we stop them in order; if we are killed outright, they follow.
            proc = subprocess.Popen(argv, start_new_session=True, preexec_fn=die_with_parent)
            self.children.append((name, proc))
            print(f"started {name} (pid {proc.pid})", flush=True)

    def stop_all(self) -> None:
        for _, proc in reversed(self.children):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for name, proc in reversed(self.children):
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                print(f"tethersim up: {name} did not stop, killing it", file=sys.stderr)
                proc.kill()
                proc.wait()
        self.sock.close()

    def _listen(self) -> None:
        wall = time.monotonic()
        if wall - self.last_beat >= 1.0:  # registers us as a peer of the GCS link; not a GCS heartbeat
            self.last_beat = wall
            beat = self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
            )
            try:
                self.sock.sendto(beat.pack(self.mav), ("127.0.0.1", self.args.gcs_port))
            except OSError:
                pass
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, OSError):
                return
            try:
                messages = self.parser.parse_buffer(data) or []
            except Exception:  # a bad datagram must not stop the launcher
                self.parser = mavlink.MAVLink(None)
                self.parser.robust_parsing = True
                continue
            for msg in messages:
                if msg.get_type() != "BAD_DATA":
                    self.status.update(msg, wall)

    def run(self) -> int:
        self.start()
        print(connection_help(self.args), flush=True)
        tty = sys.stdout.isatty()
        started = time.monotonic()
        next_status = started
        code = 0
        while not self.stopping:
            for name, proc in self.children:
                if proc.poll() is not None:
                    print(
                        f"\ntethersim up: {name} exited with code {proc.returncode}; stopping the rest",
                        file=sys.stderr,
                        flush=True,
                    )
                    code = 1
                    self.stopping = True
                    break
            if self.stopping:
                break
            self._listen()
            now = time.monotonic()
            if now >= next_status:
                next_status = now + self.args.status_interval
                line = self.status.line()
                print(f"\r{line}\033[K" if tty else line, end="" if tty else "\n", flush=True)
            if self.args.duration > 0 and now - started >= self.args.duration:
                break
            time.sleep(0.05)
        if tty:
            print()
        self.stop_all()
        print("tethersim up: stopped", flush=True)
        return code


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.speed < 0 or not math.isfinite(args.speed):
        print("tethersim up: --speed must be >= 0", file=sys.stderr)
        return 2
    if args.signing_key_file:
        try:
            load_key(Path(args.signing_key_file))
        except ValueError as exc:
            print(f"tethersim up: {exc}", file=sys.stderr)
            return 2
    launcher = Launcher(args)
    signal.signal(signal.SIGINT, launcher.request_stop)
    signal.signal(signal.SIGTERM, launcher.request_stop)
    return launcher.run()


if __name__ == "__main__":
    sys.exit(main())
