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

from autopilot_bridge.face import PERSONALITIES
from autopilot_bridge.face_ardupilot import MODE_NAMES as ARDUCOPTER_MODES
from autopilot_bridge.mavlink_signing import load_key
from autopilot_bridge.topics import NavState
from scenarios import fleet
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
            if msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
                self.mode = ARDUCOPTER_MODES.get(msg.custom_mode, str(msg.custom_mode))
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
    ap.add_argument(
        "--personality",
        choices=PERSONALITIES,
        default="px4",
        help="the autopilot's MAVLink face: px4 (default) or ardupilot (MAVProxy, DroneKit; adds TCP)",
    )
    ap.add_argument(
        "--tcp-port", type=int, default=5760, help="ardupilot personality: MAVLink TCP port (SITL's 5760)"
    )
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
    ap.add_argument(
        "--vehicles",
        type=int,
        default=1,
        help="number of tethered vehicles, numbered as PX4 SITL instances: instance i adds i to every "
        "port above (but --qgc-port), has system id i+1 and is drone{i+1} on Zenoh (default 1)",
    )
    ap.add_argument("--spacing", type=float, default=5.0, help="m between the vehicles' homes, along east")
    return ap


def fleet_of(args: argparse.Namespace) -> list[fleet.Instance]:
    """The vehicles `up` starts: one per PX4-style instance, from the command line's base ports."""
    ports = fleet.BasePorts(args.sim_port, args.gcs_port, args.qgc_port, args.api_port, args.mavsdk_port)
    return fleet.instances(args.vehicles, ports, args.spacing, args.vehicle)


def instance_zenoh(args: argparse.Namespace, instance: fleet.Instance) -> list[str]:
    """Instance 0 listens on the well-known endpoint; the others connect to it and listen on a free port.

    Zenoh peers do not forward each other's data, but the gossip through instance 0 lets every tool
    that connects to the well-known endpoint find and reach each server directly.
    """
    if instance.index == 0:
        return ["--zenoh-listen", args.zenoh]
    return ["--zenoh-listen", "tcp/127.0.0.1:0", "--zenoh-connect", args.zenoh]


def child_commands(args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    """(name, argv) of every process `up` starts, in start order."""
    python = [sys.executable, "-m", "scenarios.cli"]
    vehicles = fleet_of(args)
    airframe = getattr(args, "airframe", None)
    children: list[tuple[str, list[str]]] = []
    for v in vehicles:
        suffix = "" if len(vehicles) == 1 else f" {v.name}"
        sim = [*python, "sim", "--port", str(v.sim_port), "--speed", repr(args.speed),
               "--seed", str(args.seed)]
        sim += ["--no-zenoh"] if args.no_zenoh else instance_zenoh(args, v)
        sim += ["--vehicle", v.name] + (["--config", args.config] if args.config else [])
        sim += ["--autopilot-gcs", f"127.0.0.1:{v.gcs_local_port}"]  # the winch and base report there too
        sim += ["--preset", airframe] if airframe else []
        if v.index > 0:
            sim += ["--home-offset", "0", repr(v.east_m), "--instance", str(v.index),
                    "--run-dir", f"runs/sim/{v.name}"]
        # Several autopilots arming in the same second would write the same ULog name: one folder each.
        log_dir = args.log_dir if len(vehicles) == 1 else str(Path(args.log_dir) / v.name)
        autopilot = [
            *python,
            "autopilot",
            "--sim",
            f"127.0.0.1:{v.sim_port}",
            "--gcs-port",
            str(v.gcs_local_port),
            "--gcs-remote",
            f"127.0.0.1:{v.gcs_remote_port}",
            *(["--gcs-host", args.gcs_host] if args.gcs_host != "127.0.0.1" else []),
            *(["--signing-key-file", args.signing_key_file] if args.signing_key_file else []),
            "--api-port",
            str(v.api_local_port),
            "--api-remote",
            f"127.0.0.1:{v.api_remote_port}",
            "--log-dir",
            log_dir,
            "--log-level",
            "WARNING",
        ]
        autopilot += ["--airframe", airframe] if airframe else []
        if args.personality != "px4":  # ArduPilot SITL's instances: SERIAL0 at 5760 + 10 i
            autopilot += ["--personality", args.personality, "--tcp-port", str(args.tcp_port + 10 * v.index)]
        if len(vehicles) > 1:
            autopilot += ["--sysid", str(v.system_id)]
        children += [(f"physics server{suffix}", sim), (f"autopilot{suffix}", autopilot)]
        if not args.no_zenoh:
            mirror = [*python, "telemetry", "mirror", "--mavlink", f"udpout:127.0.0.1:{v.gcs_local_port}",
                      "--connect", args.zenoh, "--vehicle", v.name]
            if len(vehicles) > 1:
                mirror += ["--system-id", str(v.system_id)]  # only this vehicle's messages, by system id
            children.append((f"telemetry mirror{suffix}", mirror))
    if dashboard_available(args):
        children.append(
            ("dashboard", [*python, "dashboard", "--port", str(args.dashboard_port), "--connect",
                           args.zenoh, "--vehicle", vehicles[0].name, "--log-level", "WARNING"])
        )
    if not args.no_zenoh and not args.no_foxglove:  # one server publishes every vehicle's channels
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
    vehicles = fleet_of(args)
    lines = [
        "tethersim is up." if len(vehicles) == 1 else f"tethersim is up: {len(vehicles)} vehicles.",
        f"  QGroundControl : UDP {args.qgc_port} (QGC's default; it listens, the vehicle sends there)",
        f"  MAVSDK         : udpin://0.0.0.0:{args.mavsdk_port}",
        f"  pymavlink      : udpin:127.0.0.1:{args.qgc_port}  or  udpout:127.0.0.1:{args.gcs_port}",
    ]
    if args.personality == "ardupilot":
        lines += [
            f"  MAVProxy       : mavproxy.py --master tcp:127.0.0.1:{args.tcp_port}",
            f"  DroneKit       : connect('tcp:127.0.0.1:{args.tcp_port}', wait_ready=True)",
        ]
    if len(vehicles) > 1:
        lines[1] = (f"  QGroundControl : UDP {args.qgc_port} (QGC's default; every vehicle sends there, "
                    "each by its system id)")
        lines[2:4] = [
            f"  {v.name:<15}: system id {v.system_id}, MAVSDK udpin://0.0.0.0:{v.api_remote_port}, "
            f"pymavlink udpout:127.0.0.1:{v.gcs_local_port}, simulator TCP {v.sim_port}, "
            f"home {v.east_m:g} m east"
            for v in vehicles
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
        self.vehicles = fleet_of(args)
        self.statuses = {v.system_id: Status() for v in self.vehicles}  # told apart by system id
        self.status = self.statuses[1]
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
            for v in self.vehicles:
                try:
                    self.sock.sendto(beat.pack(self.mav), ("127.0.0.1", v.gcs_local_port))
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
                status = self.statuses.get(msg.get_srcSystem())
                if status is not None and msg.get_type() != "BAD_DATA":
                    status.update(msg, wall)

    def status_line(self) -> str:
        """The first vehicle's full status; with several, each one's mode and altitude after it."""
        line = self.status.line()
        for v in self.vehicles[1:]:
            other = self.statuses[v.system_id]
            alt = format(other.altitude_m, ".1f") if math.isfinite(other.altitude_m) else "-"
            line += f" | {v.name} {other.mode} {'ARMED' if other.armed else 'disarmed'} alt {alt}"
        return line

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
                line = self.status_line()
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
    if not 1 <= args.vehicles <= fleet.MAX_VEHICLES:
        print(f"tethersim up: --vehicles must be 1..{fleet.MAX_VEHICLES}, got {args.vehicles}",
              file=sys.stderr)
        return 2
    if not math.isfinite(args.spacing):
        print("tethersim up: --spacing must be a finite number of metres", file=sys.stderr)
        return 2
    if args.vehicles > 1 and args.vehicle != "drone1":
        print("tethersim up: several vehicles are named drone1..droneN; --vehicle names a single one",
              file=sys.stderr)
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
