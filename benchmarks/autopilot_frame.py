"""The autopilot's sensor frame alone: what one HIL_SENSOR costs the real autopilot process's loop.

Why: in the stack the autopilot's read, flight software and answer sit on the lockstep's serial path,
and its streams and log share the cores with everything else, but the stack's figures move 2 - 5x with
the host. Here the real `Autopilot` (autopilot_bridge/main.py, every part as `tethersim up` builds it)
is connected over loopback TCP to this script, which plays the simulator in the same process: the
vehicle_model physics and sensors of the autopilot tests' closed loop, encoded by the physics server's
own HIL encoder (HIL_SENSOR every frame, HIL_GPS at 10 Hz, HIL_STATE_QUATERNION at 50 Hz, as the
server's defaults). It arms, takes off to the loiter, then times `Autopilot._on_hil` plus the GCS
poll for every frame: the physics, the encoding and this side's socket are outside the timing. The
GCS and API links stream to UDP sockets this script drains outside the timing.

The parts are timed by wrappers around the five calls `_on_hil` makes (about 0.2 us each, inside
the total); "serial" is what the server waits for (read, flight software, motors out), "after" what
runs while the server computes its next frame (streams, log). Runs of the same tree vary with the
host like every figure here; compare trees by alternating runs.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/autopilot_frame.py [--frames 2500] [--repeats 3]
"""

from __future__ import annotations

import argparse
import math
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "autopilot"))

import host_cpu  # noqa: E402
from closed_loop import HOME, Physics  # noqa: E402

from autopilot_bridge import geo  # noqa: E402
from autopilot_bridge.main import Autopilot, build_parser, load_params  # noqa: E402
from autopilot_bridge.topics import NavState  # noqa: E402
from sitl.hil_protocol import ActuatorControls, HilDecoder, HilEncoder  # noqa: E402
from sitl.truth import quaternion_from_rotation  # noqa: E402

PARTS = ("read", "on_imu", "write_motors", "tick", "log")
SERIAL = ("read", "on_imu", "write_motors")
GPS_EVERY, STATE_EVERY, HEARTBEAT_EVERY = 25, 5, 250  # frames at 250 Hz: 10 Hz, 50 Hz, 1 Hz
UTC_START_USEC = 1_780_000_000_000_000  # 2026-05-28: inside WMM2025's years


class Simulator:
    """This script's side of the HIL link: physics, sensors, the server's encoder, one frame a call."""

    def __init__(self, listener: socket.socket) -> None:
        self.listener = listener
        self.conn: socket.socket | None = None
        self.physics = Physics(seed=3)
        self.encoder = HilEncoder(1, 1)
        self.decoder = HilDecoder(4, 1)
        self.frames = 0

    def accept(self) -> None:
        self.conn, _ = self.listener.accept()
        self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.conn.settimeout(5.0)

    def send_frame(self) -> None:
        p, enc = self.physics, self.encoder
        imu = p.imu()
        altitude = HOME[2] - float(p.state.position[2])
        parts = [
            enc.hil_sensor(imu.time_usec, imu.accel, imu.gyro, imu.mag, imu.pressure_hpa, altitude, 15.0)
        ]
        if self.frames % GPS_EVERY == 0:
            fix = p.gps()
            parts.append(enc.hil_gps(
                UTC_START_USEC + imu.time_usec, fix.fix_type, fix.latitude_deg, fix.longitude_deg,
                fix.altitude_m, tuple(fix.velocity_ned), fix.eph_m, fix.epv_m, fix.satellites,
            ))
        if self.frames % STATE_EVERY == 0:
            s = p.state
            lat, lon, alt = geo.to_geodetic(*s.position.tolist(), *HOME)
            parts.append(enc.hil_state_quaternion(
                imu.time_usec, quaternion_from_rotation(s.attitude), s.body_rates, lat, lon, alt, s.velocity,
                0.0, imu.accel,
            ))
        if self.frames % HEARTBEAT_EVERY == 0:
            parts.append(enc.heartbeat())
        assert self.conn is not None
        self.conn.sendall(b"".join(parts))
        self.frames += 1

    def answer(self) -> None:
        """The autopilot's HIL_ACTUATOR_CONTROLS for the last frame; the physics advances with it."""
        assert self.conn is not None
        while True:
            events = self.decoder.feed(self.conn.recv(65536))
            motors = [e for e in events if isinstance(e, ActuatorControls)]
            if motors:
                self.physics.advance(motors[-1].commands)
                return


def udp_sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def drain(sock: socket.socket) -> None:
    try:
        while True:
            sock.recv(65536)
    except BlockingIOError:
        pass


class PartTimer:
    """Wall time of each wrapped call, summed per part over a window of frames."""

    def __init__(self) -> None:
        self.totals = dict.fromkeys(PARTS, 0.0)

    def wrap(self, name: str, call):
        totals, clock = self.totals, time.perf_counter

        def timed(*args):
            start = clock()
            try:
                return call(*args)
            finally:
                totals[name] += clock() - start

        return timed

    def take(self) -> dict[str, float]:
        taken = dict(self.totals)
        for name in PARTS:
            self.totals[name] = 0.0
        return taken


def build(log_dir: Path, gcs: socket.socket, api: socket.socket) -> tuple[Autopilot, Simulator]:
    listener = socket.create_server(("127.0.0.1", 0))
    argv = [
        "--sim", f"127.0.0.1:{listener.getsockname()[1]}", "--gcs-port", "0", "--api-port", "0",
        "--gcs-remote", f"127.0.0.1:{gcs.getsockname()[1]}",
        "--api-remote", f"127.0.0.1:{api.getsockname()[1]}", "--log-dir", str(log_dir),
    ]
    args = build_parser().parse_args(argv)
    autopilot = Autopilot(args, load_params(None, []))
    sim = Simulator(listener)
    autopilot._connect(time.monotonic())
    sim.accept()
    return autopilot, sim


def frame(
    autopilot: Autopilot, sim: Simulator, sinks: tuple[socket.socket, ...], profiler=None
) -> tuple[float, float]:
    """One lockstep turn; returns the autopilot's (wall, CPU) seconds for it (a cProfile profiler, if
    given, is on for the autopilot's part only)."""
    sim.send_frame()
    wall, cpu = time.perf_counter(), time.thread_time()
    if profiler is not None:
        profiler.enable()
    autopilot._on_hil()
    autopilot.gcs.poll()
    if profiler is not None:
        profiler.disable()
    wall, cpu = time.perf_counter() - wall, time.thread_time() - cpu
    sim.answer()
    for s in sinks:
        drain(s)
    return wall, cpu


def fly_to_loiter(autopilot: Autopilot, sim: Simulator, sinks: tuple[socket.socket, ...]) -> None:
    stack = autopilot.stack
    for limit, done in (
        (15.0, lambda: stack.commander.preflight_failure() is None),
        (30.0, lambda: stack.commander.mode == NavState.AUTO_LOITER),
    ):
        for i in range(round(limit * 250)):
            frame(autopilot, sim, sinks)
            if i % 25 == 0 and done():
                break
        else:
            raise SystemExit(f"the autopilot did not get there in {limit} s of flight")
        if not stack.commander.armed:
            result = stack.commander.arm()
            if not result.accepted:
                raise SystemExit(f"arming refused: {result.reason}")
            stack.commander.takeoff(math.nan)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2500, help="timed frames a repeat (default 2500: 10 s)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cprofile", type=int, metavar="N", default=0,
                    help="after the repeats, one more under cProfile: its N largest functions by own time")
    args = ap.parse_args()
    gcs, api = udp_sink(), udp_sink()
    sinks = (gcs, api)
    with tempfile.TemporaryDirectory() as tmp:
        autopilot, sim = build(Path(tmp), gcs, api)
        fly_to_loiter(autopilot, sim, sinks)
        timer = PartTimer()
        autopilot.hil.read = timer.wrap("read", autopilot.hil.read)
        autopilot.stack.on_imu = timer.wrap("on_imu", autopilot.stack.on_imu)
        autopilot.hil.write_motors = timer.wrap("write_motors", autopilot.hil.write_motors)
        autopilot.gcs.tick = timer.wrap("tick", autopilot.gcs.tick)
        autopilot.flight_log.on_step = timer.wrap("log", autopilot.flight_log.on_step)
        before = host_cpu.snapshot()
        rows = []
        for _ in range(args.repeats):
            walls, cpus = [], []
            for _ in range(args.frames):
                wall, cpu = frame(autopilot, sim, sinks)
                walls.append(wall)
                cpus.append(cpu)
            parts = timer.take()
            per_frame = {k: v / args.frames for k, v in parts.items()}
            rows.append((statistics.median(walls), statistics.mean(walls), statistics.mean(cpus), per_frame))
        steal = host_cpu.shares(before, host_cpu.snapshot())
        if args.cprofile:
            import cProfile
            import pstats

            profiler = cProfile.Profile()
            for _ in range(args.frames):
                frame(autopilot, sim, sinks, profiler)
            pstats.Stats(profiler, stream=sys.stdout).sort_stats("tottime").print_stats(args.cprofile)
        armed, mode = autopilot.stack.commander.armed, autopilot.stack.commander.mode
        autopilot.flight_log.close()
    print(f"the autopilot's frame alone, hovering (armed {armed}, {mode.name}), "
          f"{args.frames} frames x {args.repeats}")
    for i, (median, mean, cpu, parts) in enumerate(rows):
        serial = sum(parts[k] for k in SERIAL)
        after = sum(parts[k] for k in PARTS if k not in SERIAL)
        detail = ", ".join(f"{k} {parts[k] * 1e6:.1f}" for k in PARTS)
        print(f"  repeat {i + 1}: {median * 1e6:.1f} us wall (median; mean {mean * 1e6:.1f}), "
              f"{cpu * 1e6:.1f} us CPU; serial {serial * 1e6:.1f}, after {after * 1e6:.1f} "
              f"(mean us: {detail})")
    line = host_cpu.describe(steal)
    if line:
        print(f"  {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
