"""Lockstep real-time factor of the physics server against a minimal autopilot that answers at once.

Why: in lockstep the simulator and the autopilot take turns, so the real-time factor is the inverse of
one round trip: the server's frame (4 RK4 steps at 1 kHz, rotors, sensors, MAVLink encoding, truth),
the TCP hop, the autopilot's answer, the hop back. The floor is 10x for the Table 1 tether (n = 2) and
the default field tether (n = 20). The server runs as a real process (`python -m sitl.server_main`),
the autopilot here is pymavlink over a real socket, answering each HIL_SENSOR immediately.

It also times the server's frame alone, in this process with the socket replaced by a no-op, so the
report can say what bounds the round trip.

Run:  .venv/bin/python benchmarks/lockstep.py [--seconds 20] [--no-zenoh] [--json FILE] [--strict]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from scenarios.ports import free_port  # noqa: E402  (children bind it: below the ephemeral range)

FLOOR = 10.0
CASES = {"paper (n = 2)": ["--preset", "paper"], "field (n = 20)": ["--preset", "field"]}


def start_server(extra: list[str], zenoh: bool, summary: Path, priority: int) -> tuple[subprocess.Popen, int]:
    port = free_port()
    command = [
        sys.executable,
        "-m",
        "sitl.server_main",
        "--port",
        str(port),
        "--lockstep",
        "--speed",
        "0",
        "--summary",
        str(summary),
        "--run-dir",
        str(summary.parent),
        "--log-level",
        "WARNING",
        *extra,
    ]
    command += ["--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"] if zenoh else ["--no-zenoh"]
    if priority:
        command += ["--realtime-priority", str(priority)]
    proc = subprocess.Popen(
        command, cwd=REPO, stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1")
    )
    threading.Thread(target=lambda: [None for _ in proc.stderr], daemon=True).start()
    return proc, port


def connect(port: int, timeout: float = 180.0) -> socket.socket:
    deadline = time.monotonic() + timeout
    while True:
        try:
            sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return sock
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def fly(sock: socket.socket, seconds: float) -> dict:
    """Answer every HIL_SENSOR at once until `seconds` of simulation time passed (after 1 s of warm-up).

    The run is cut into one-second windows of simulated time: on a shared machine the median window
    says what the server does, the best window what it can do when nothing else runs.
    """
    parser = mavlink.MAVLink(None)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    controls = [0.0] * 16
    busy = 0.0
    cpu0 = 0.0
    start_wall = start_sim = None
    window_wall = window_sim = None
    windows: list[float] = []
    frames = 0
    sock.settimeout(30.0)
    while True:
        data = sock.recv(65536)
        if not data:
            raise RuntimeError("server closed the connection")
        t0 = time.perf_counter()
        last = None
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "HIL_SENSOR":
                last = msg
        if last is None:
            continue
        sim = last.time_usec * 1e-6
        if start_wall is None and sim >= 1.0:  # one simulated second of warm-up
            start_wall, start_sim, frames, busy = t0, sim, 0, 0.0
            cpu0 = time.process_time()
            window_wall, window_sim = t0, sim
        sock.sendall(mav.hil_actuator_controls_encode(last.time_usec, controls, 129, 1).pack(mav))
        busy += time.perf_counter() - t0
        frames += 1
        if start_wall is None:
            continue
        if sim - window_sim >= 1.0 - 1e-9:
            windows.append((sim - window_sim) / (t0 - window_wall))
            window_wall, window_sim = t0, sim
        if sim - start_sim >= seconds:
            wall = time.perf_counter() - start_wall
            return {
                "real_time_factor": (sim - start_sim) / wall,
                "frames": frames,
                "median_window_rtf": statistics.median(windows),
                "best_window_rtf": max(windows),
                "wall_per_frame_us": wall / frames * 1e6,
                "autopilot_per_frame_us": busy / frames * 1e6,
                "autopilot_cpu_per_frame_us": (time.process_time() - cpu0) / frames * 1e6,
            }


def server_frame_cost(preset: str, frames: int = 250, repeats: int = 12) -> float:
    """The server's frame alone (physics, sensors, encoding, truth snapshot), socket replaced by a no-op."""
    from sitl import config as config_module
    from sitl.server import LOCKSTEP, SimulationServer

    class NullLink:
        connected = True

        def send(self, data: bytes) -> None:
            pass

    server = SimulationServer(config_module.from_dict({"preset": preset, "zenoh": {"enabled": False}}))
    server.link = NullLink()
    server.phase = LOCKSTEP
    server.pacer.speed = 0.0  # unpaced, as with --speed 0
    server.last_actuator_us = 0
    server.commands[:] = 0.0
    for _ in range(200):
        server._frame()
        server.last_actuator_us = server.time_us
    best = math.inf
    for _ in range(repeats):  # the fastest repeat is the one the rest of the machine disturbed least
        t0 = time.perf_counter()
        for _ in range(frames):
            server._frame()
            server.last_actuator_us = server.time_us
        best = min(best, (time.perf_counter() - t0) / frames)
    return best * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds measured per case")
    parser.add_argument("--no-zenoh", action="store_true", help="run the server without its Zenoh session")
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=0,
        metavar="PRIO",
        help="SCHED_FIFO priority PRIO for the server's frame loop and this autopilot (a shared machine)",
    )
    parser.add_argument("--json", type=Path, help="write the figures here")
    parser.add_argument("--strict", action="store_true", help="exit 1 if a case is below the 10x floor")
    args = parser.parse_args()
    results = {}
    if args.realtime_priority:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.realtime_priority))
    with tempfile.TemporaryDirectory() as tmp:
        for name, extra in CASES.items():
            summary = Path(tmp) / f"summary-{len(results)}.json"
            proc, port = start_server(extra, not args.no_zenoh, summary, args.realtime_priority)
            try:
                sock = connect(port)
                figures = fly(sock, args.seconds)
                sock.close()
            finally:
                proc.terminate()
                proc.wait(30)
            served = json.loads(summary.read_text())
            figures["server_cpu_per_frame_us"] = served["cpu_time_s"] / max(1, served["frames"]) * 1e6
            figures["server_frame_us"] = server_frame_cost(extra[1])
            results[name] = figures
    scheduling = f"SCHED_FIFO {args.realtime_priority}" if args.realtime_priority else "normal scheduling"
    print(
        f"lockstep, 1 kHz physics, 250 Hz sensor frames, noise on, Zenoh {'off' if args.no_zenoh else 'on'}, "
        f"{scheduling}, "
        f"{args.seconds:g} s simulated per case, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}"
    )
    ok = True
    for name, f in results.items():
        other = f["wall_per_frame_us"] - f["server_frame_us"] - f["autopilot_per_frame_us"]
        passed = f["median_window_rtf"] >= FLOOR
        ok &= passed
        cpu = f["server_cpu_per_frame_us"] + f["autopilot_cpu_per_frame_us"]
        print(
            f"  {name:15s} {f['real_time_factor']:6.1f}x real time over the run, median 1-s window "
            f"{f['median_window_rtf']:.1f}x, best {f['best_window_rtf']:.1f}x ({'ok' if passed else 'BELOW'} "
            f"floor {FLOOR:g}x)\n  {'':15s} per frame {f['wall_per_frame_us']:.0f} us wall = server frame "
            f"{f['server_frame_us']:.0f} us (compute only, best of 12 in-process repeats) + autopilot "
            f"{f['autopilot_per_frame_us']:.0f} us + TCP hops and scheduling {other:.0f} us"
            f"\n  {'':15s} CPU per frame (user + system, all threads): "
            f"server {f['server_cpu_per_frame_us']:.0f} us"
            f" + autopilot {f['autopilot_cpu_per_frame_us']:.0f} us = {cpu:.0f} us, i.e. "
            f"{4000.0 / cpu:.1f}x if the two processes had the machine to themselves"
        )
    print(
        "  bound: the turn-taking round trip; the server's share is Python per-step overhead around the "
        "compiled RK4 (4 steps per frame) plus the rotor model, sensors and MAVLink encoding."
    )
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0 if ok or not args.strict else 1


if __name__ == "__main__":
    sys.exit(main())
