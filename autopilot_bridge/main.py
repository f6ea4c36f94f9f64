"""`tethersim autopilot`: the autopilot process. Wires the HAL, the flight stack and the GCS links.

One thread, one event loop: wait on the simulator socket and both UDP links; every HIL_SENSOR runs
one flight-software step and is answered with exactly one HIL_ACTUATOR_CONTROLS (lockstep), then
the telemetry due at that simulated instant goes out; GCS input is handled as it arrives. The only
other thread writes the flight log (flight_log.py), so the loop never waits on the disk.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import selectors
import signal
import socket
import sys
import time
from pathlib import Path

from autopilot_bridge import mavlink_signing
from autopilot_bridge.face import PERSONALITIES, make_face
from autopilot_bridge.flight_log import FlightLog, LogDirectory
from autopilot_bridge.flight_stack import FlightStack
from autopilot_bridge.hil_link import HilLink
from autopilot_bridge.log_transfer import LogTransfer
from autopilot_bridge.mavlink_gcs import LinkState, MavlinkGcs
from autopilot_bridge.params import ParamTable
from autopilot_bridge.scheduler import RateDivider
from autopilot_bridge.tcp_link import TcpServer
from autopilot_bridge.topics import GpsSample, ImuSample
from autopilot_bridge.udp_link import UdpLink
from autopilot_bridge.warm_up import warm_up
from mavlink_wire.spin_wait import SpinWait

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

log = logging.getLogger("autopilot")
RECONNECT_S = 0.1  # a refused connection on loopback costs little: a started stack connects soon


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}") from None
    if not 0 < number < 65536:
        raise argparse.ArgumentTypeError(f"port out of range in {text!r}")
    return host or "127.0.0.1", number


def _port(text: str) -> int:
    number = int(text)
    if not 0 <= number < 65536:
        raise argparse.ArgumentTypeError(f"port out of range: {text}")
    return number


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="tethersim autopilot", description=__doc__.splitlines()[0])
    ap.add_argument(
        "--sim",
        type=_address,
        default=("127.0.0.1", 4560),
        metavar="HOST:PORT",
        help="physics server to connect to (PX4 simulator protocol, TCP; default 127.0.0.1:4560)",
    )
    ap.add_argument("--bind", default="127.0.0.1", help="local address of the UDP links (default loopback)")
    ap.add_argument("--gcs-port", type=_port, default=18570, help="local UDP port of the GCS link (0: any)")
    ap.add_argument(
        "--gcs-remote",
        type=_address,
        default=("127.0.0.1", 14550),
        metavar="HOST:PORT",
        help="where the GCS link sends (QGroundControl listens on 14550)",
    )
    ap.add_argument("--api-port", type=_port, default=14580, help="local UDP port of the API link (0: any)")
    ap.add_argument(
        "--api-remote",
        type=_address,
        default=("127.0.0.1", 14540),
        metavar="HOST:PORT",
        help="where the API link sends (MAVSDK udpin://0.0.0.0:14540 listens there)",
    )
    ap.add_argument(
        "--personality",
        choices=PERSONALITIES,
        default="px4",
        help="the MAVLink face: px4 (default) or ardupilot (ArduCopter modes, dialect, parameters, TCP)",
    )
    ap.add_argument(
        "--tcp-port",
        type=_port,
        default=5760,
        help="ardupilot personality: MAVLink TCP port on --bind, as SITL's SERIAL0 (default 5760; 0: any)",
    )
    ap.add_argument(
        "--airframe",
        choices=airframes(),
        help="a parameter set shipped for a known vehicle (autopilot_bridge/airframes/NAME.toml), "
        "applied before --params",
    )
    ap.add_argument(
        "--gcs-host",
        help="address of the ground station the GCS link sends to (default: the host of --gcs-remote, "
        "127.0.0.1); a non-loopback address makes the GCS link listen on all interfaces to reach it",
    )
    ap.add_argument(
        "--signing-key-file",
        type=Path,
        metavar="FILE",
        help="MAVLink 2 signing: FILE holds the 32-byte secret as 64 hex digits; everything sent is "
        "signed, unsigned or wrongly signed input is ignored",
    )
    ap.add_argument("--params", type=Path, help="TOML file with a [params] table of NAME = value")
    ap.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set one parameter at start (repeatable; applied after --params)",
    )
    ap.add_argument(
        "--sysid",
        type=int,
        metavar="N",
        help="MAVLink system id (sets MAV_SYS_ID; PX4 SITL instance i is i+1; default 1)",
    )
    ap.add_argument(
        "--log-dir",
        type=Path,
        default=Path("logs"),
        help="where each armed period's ULog goes, as DIR/YYYY-MM-DD/HH_MM_SS.ulg (default logs/)",
    )
    ap.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return ap


AIRFRAMES = Path(__file__).resolve().parent / "airframes"


def airframes() -> list[str]:
    """The names of the parameter sets shipped in autopilot_bridge/airframes/."""
    return sorted(p.stem for p in AIRFRAMES.glob("*.toml"))


def load_params(path: Path | None, overrides: list[str], airframe: str | None = None) -> ParamTable:
    """The parameter table with the airframe's, the file's and the command line's values applied (in
    that order); errors name the culprit."""
    table = ParamTable()
    items: list[tuple[str, float]] = []
    for source in ([AIRFRAMES / f"{airframe}.toml"] if airframe else []) + ([path] if path else []):
        with source.open("rb") as f:
            data = tomllib.load(f)
        section = data.get("params", {})
        if not isinstance(section, dict):
            raise ValueError(f"{source}: [params] must be a table")
        items += [(str(k), v) for k, v in section.items()]
    for text in overrides:
        name, sep, value = text.partition("=")
        if not sep:
            raise ValueError(f"--param expects NAME=VALUE, got {text!r}")
        items.append((name.strip(), value.strip()))
    for name, value in items:
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"parameter {name}: {value!r} is not a number") from None
        reason = table.set(name, number)
        if reason:
            raise ValueError(reason)
    return table


def gcs_endpoints(args: argparse.Namespace) -> tuple[str, tuple[str, int]]:
    """(bind address, remote) of the GCS link: --gcs-host replaces the remote's host; a socket bound to
    loopback cannot reach another machine, so a ground station elsewhere needs all interfaces."""
    if not args.gcs_host:
        return args.bind, args.gcs_remote
    remote = (args.gcs_host, args.gcs_remote[1])
    try:
        loopback = ipaddress.ip_address(socket.gethostbyname(args.gcs_host)).is_loopback
    except (OSError, ValueError):
        loopback = False
    return (args.bind if loopback else "0.0.0.0"), remote


class Autopilot:
    """The process: owns the sockets and runs the loop until stopped."""

    def __init__(
        self, args: argparse.Namespace, params: ParamTable, signing_key: bytes | None = None
    ) -> None:
        warm_up(params)  # compile or load the sensor-rate kernels before the first sample
        self.stack = FlightStack(params)
        system_id = params.get_int("MAV_SYS_ID")
        self.hil = HilLink(*args.sim, system_id=system_id)
        face = make_face(args.personality)
        gcs_bind, gcs_remote = gcs_endpoints(args)
        self.gcs_link = UdpLink(
            "gcs", (gcs_bind, args.gcs_port), gcs_remote, system_id=system_id, dialect=face.dialect
        )
        self.api_link = UdpLink(
            "api", (args.bind, args.api_port), args.api_remote, system_id=system_id, dialect=face.dialect
        )
        self.gcs = MavlinkGcs(self.stack, self.gcs_link, self.api_link, signing_key=signing_key, face=face)
        self.flight_log = FlightLog(args.log_dir, self.stack)
        self.gcs.text_listeners.append(self.flight_log.on_text)
        self.gcs.log_transfer = LogTransfer(LogDirectory(args.log_dir), self.flight_log.current_file)
        self.selector = selectors.DefaultSelector()
        for ls in self.gcs.links:
            self.selector.register(ls.link.sock, selectors.EVENT_READ, ls)
        self.tcp: TcpServer | None = None
        if args.personality == "ardupilot":
            self.tcp = TcpServer((args.bind, args.tcp_port), face.dialect, system_id)
            self.selector.register(self.tcp.sock, selectors.EVENT_READ, "tcp")
        self.hil_registered = False
        self.hil_fd = -1
        self.hil_heartbeat = RateDivider(1.0)
        self.frame_wait = SpinWait()  # how the loop waits for the simulator's next frame
        self.awaiting_frame = False
        self.running = True
        self.next_connect = 0.0
        self.busy = 0.0
        self.window_start = time.monotonic()

    def stop(self, *_: object) -> None:
        self.running = False

    def _connect(self, now: float) -> None:
        if self.hil.connected or now < self.next_connect:
            return
        if self.hil.connect():
            self.selector.register(self.hil.fileno(), selectors.EVENT_READ, "hil")
            self.hil_registered = True
        else:
            self.next_connect = now + RECONNECT_S

    def _drop_hil(self) -> None:
        if self.hil_registered:
            try:
                self.selector.unregister(self.hil_fd)
            except (KeyError, ValueError):
                pass
            self.hil_registered = False
        if self.stack.commander.armed:
            self.stack.commander.disarm(force=True, reason="simulator link lost")

    def _on_hil(self) -> None:
        for sample in self.hil.read():
            if isinstance(sample, ImuSample):
                motors = self.stack.on_imu(sample)
                self.hil.write_motors(sample.time_usec, motors, self.stack.commander.armed)
                if self.hil_heartbeat.due(sample.time_usec):
                    self.hil.write_heartbeat()
                self.gcs.tick(sample.time_usec)
                self.flight_log.on_step(sample)
            elif isinstance(sample, GpsSample):
                self.stack.on_gps(sample)
            else:
                self.stack.on_truth(sample)

    def run(self) -> int:
        log.info(
            "system %d: GCS link on UDP %d -> %s:%d, API link on UDP %d -> %s:%d, simulator %s:%d",
            self.gcs_link.mav.srcSystem,
            self.gcs_link.local_port,
            *self.gcs_link.remote,
            self.api_link.local_port,
            *self.api_link.remote,
            *self.hil.address,
        )
        if self.tcp is not None:
            log.info("%s personality, MAVLink TCP on %d", self.gcs.face.name, self.tcp.local_port)
        while self.running:
            now = time.monotonic()
            self._connect(now)
            events = self._poll_for_frame() if self.hil_registered else []
            if not events:
                events = self.selector.select(timeout=0.002 if self.gcs.log_transfer.active else 0.05)
            start = time.monotonic()
            for key, _ in events:
                if key.data == "hil":
                    if self.awaiting_frame:
                        self.awaiting_frame = False
                        self.frame_wait.end()
                    self.hil_fd = key.fd
                    self._on_hil()
                    if not self.hil.connected:
                        self._drop_hil()
                elif key.data == "tcp":
                    self._accept_tcp()
                elif isinstance(key.data, LinkState):
                    self.gcs.receive(key.data)
            self.gcs.poll()
            self._drop_closed_tcp()
            self._account(start)
        self.hil.close()
        self.flight_log.close()
        for ls in self.gcs.links:
            ls.link.close()
        if self.tcp is not None:
            self.tcp.close()
        log.info("autopilot stopped")
        return 0

    def _poll_for_frame(self) -> list:
        """Poll every socket without sleeping while the simulator's frames have been coming quickly
        (an unpaced lockstep server); [] once sleeping is the better wait (mavlink_wire.spin_wait)."""
        if self.awaiting_frame:
            polling = self.frame_wait.polling
        else:
            self.awaiting_frame = True
            polling = self.frame_wait.begin()
        while polling:
            events = self.selector.select(timeout=0)
            if events:
                return events
            polling = self.frame_wait.spin()
        return []

    def _accept_tcp(self) -> None:
        assert self.tcp is not None
        link = self.tcp.accept()
        if link is not None:
            self.selector.register(link.sock, selectors.EVENT_READ, self.gcs.add_link(link, "tcp"))

    def _drop_closed_tcp(self) -> None:
        for ls in self.gcs.links[2:]:
            if ls.link.closed:
                log.info("MAVLink %s closed", ls.link.name)
                self.gcs.remove_link(ls)
                try:
                    self.selector.unregister(ls.link.sock)
                except (KeyError, ValueError):
                    pass
                ls.link.close()

    def _account(self, start: float) -> None:
        end = time.monotonic()
        self.busy += end - start
        if end - self.window_start >= 1.0:
            self.gcs.load_permille = min(1000, round(1000 * self.busy / (end - self.window_start)))
            self.busy, self.window_start = 0.0, end


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        sysid = [f"MAV_SYS_ID={args.sysid}"] if args.sysid is not None else []
        params = load_params(args.params, args.param + sysid, args.airframe)
    except (OSError, ValueError, tomllib.TOMLDecodeError) as exc:
        print(f"tethersim autopilot: {exc}", file=sys.stderr)
        return 2
    signing_key = None
    if args.signing_key_file is not None:
        try:
            signing_key = mavlink_signing.load_key(args.signing_key_file)
        except ValueError as exc:
            print(f"tethersim autopilot: {exc}", file=sys.stderr)
            return 2
    try:
        autopilot = Autopilot(args, params, signing_key)
    except OSError as exc:
        print(f"tethersim autopilot: cannot open the ground-station links: {exc}", file=sys.stderr)
        return 1
    signal.signal(signal.SIGINT, autopilot.stop)
    signal.signal(signal.SIGTERM, autopilot.stop)
    return autopilot.run()


if __name__ == "__main__":
    sys.exit(main())
