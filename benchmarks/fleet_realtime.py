"""How many tethered vehicles run at real time: `tethersim up --vehicles N --speed 1`, real-time factor per N.

Why: every vehicle is three processes (physics server, autopilot, mirror) on a machine with a few
cores, so at some N the servers can no longer keep the wall clock and their real-time factor falls
below 1. For each N the whole stack starts on free ports (no dashboard, no Foxglove server), warms
up, and then for --seconds of wall time the script listens to every vehicle's truth on Zenoh: the
real-time factor of vehicle k is its simulated time advanced over the wall time elapsed, and the
server's own real-time factor (over its last wall second, by its own clock) is averaged beside it
as a cross-check of the receive times. The vehicles stand landed and disarmed (the physics,
sensors, autopilot and telemetry all run at their full rates either way). The machine's load
average is recorded beside the figures: on a shared machine they are pessimistic.

Run:  .venv/bin/python benchmarks/fleet_realtime.py [--vehicles 1 2 3] [--seconds 10] [--warmup 8]
                                                    [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from sitl.config import ZenohConfig  # noqa: E402 - after the repository is on the path
from sitl.zenoh_link import open_session  # noqa: E402

sys.path.insert(0, str(REPO / "tests" / "autopilot"))
from stack_procs import free_port_block  # noqa: E402

REAL_TIME = 0.98  # a vehicle keeps real time when its factor is at least this


class Clocks:
    """Per vehicle: (wall time, simulated time, late frames) of the first and latest truth sample, and
    the server's own real-time factors (each over its last wall second, by its own clock)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.first: dict[str, tuple[float, float, int]] = {}
        self.last: dict[str, tuple[float, float, int]] = {}
        self.reported: dict[str, list[float]] = {}
        self.recording = False

    def on_sample(self, sample: zenoh.Sample) -> None:
        if not self.recording:
            return
        wall = time.monotonic()
        truth = json.loads(sample.payload.to_bytes())
        if truth.get("status") != "running":
            return
        vehicle = str(sample.key_expr).split("/")[1]
        pacing = truth.get("pacing", {})
        point = (wall, float(truth["time"]), int(pacing.get("late_frames", 0)))
        with self.lock:
            self.first.setdefault(vehicle, point)
            self.last[vehicle] = point
            factors = self.reported.setdefault(vehicle, [])
            reported = pacing.get("real_time_factor")
            if isinstance(reported, (int, float)) and (not factors or factors[-1] != reported):
                factors.append(float(reported))


def measure(count: int, seconds: float, warmup: float) -> dict:
    zenoh_port = free_port_block(1, socket.SOCK_STREAM)
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    argv = [sys.executable, "-m", "scenarios.cli", "up", "--vehicles", str(count), "--speed", "1",
            "--no-dashboard", "--no-foxglove", "--zenoh", endpoint, "--status-interval", "5",
            "--sim-port", str(free_port_block(count, socket.SOCK_STREAM)),
            "--gcs-port", str(free_port_block(count, socket.SOCK_DGRAM)),
            "--qgc-port", str(free_port_block(1, socket.SOCK_DGRAM)),
            "--api-port", str(free_port_block(count, socket.SOCK_DGRAM)),
            "--mavsdk-port", str(free_port_block(count, socket.SOCK_DGRAM))]
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    clocks = Clocks()
    session = open_session(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(endpoint,)))
    subscriber = session.declare_subscriber("tethersim/*/truth/state", clocks.on_sample)
    try:
        # Until every vehicle runs (start-up compiles and settles), then the warm-up, then the window.
        deadline = time.monotonic() + 120.0
        clocks.recording = True
        while len(clocks.last) < count and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(warmup)
        with clocks.lock:
            clocks.first.clear()
            clocks.last.clear()
            clocks.reported.clear()
        load_before = os.getloadavg()
        time.sleep(seconds)
        load_after = os.getloadavg()
        with clocks.lock:
            first, last = dict(clocks.first), dict(clocks.last)
            reported = {k: list(v) for k, v in clocks.reported.items()}
    finally:
        subscriber.undeclare()
        session.close()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    factors, late, server = {}, {}, {}
    for vehicle in sorted(last):
        (w0, s0, l0), (w1, s1, l1) = first[vehicle], last[vehicle]
        factors[vehicle] = (s1 - s0) / (w1 - w0) if w1 > w0 else 0.0
        late[vehicle] = l1 - l0
        values = reported.get(vehicle, [])
        server[vehicle] = sum(values) / len(values) if values else 0.0
    return {"vehicles": count, "heard": len(last), "real_time_factor": factors, "late_frames": late,
            "server_factor": server, "min_factor": min(factors.values(), default=0.0),
            "load_before": load_before, "load_after": load_after}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--seconds", type=float, default=10.0, help="wall seconds measured per N")
    parser.add_argument("--warmup", type=float, default=8.0, help="wall seconds after all vehicles run")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args()
    rows = []
    print(f"{os.cpu_count()} CPUs; load average (1, 5, 15 min) at start {os.getloadavg()}")
    for count in args.vehicles:
        row = measure(count, args.seconds, args.warmup)
        rows.append(row)
        keeps = row["heard"] == count and row["min_factor"] >= REAL_TIME
        factors = " ".join(f"{v:.3f}" for v in row["real_time_factor"].values())
        servers = " ".join(f"{v:.3f}" for v in row["server_factor"].values())
        print(f"N = {count}: real-time factor per vehicle {factors} (min {row['min_factor']:.3f}; "
              f"the servers' own {servers}), load {row['load_before'][0]:.2f} -> "
              f"{row['load_after'][0]:.2f}: {'real time' if keeps else 'BEHIND'}", flush=True)
    kept = [r["vehicles"] for r in rows if r["heard"] == r["vehicles"] and r["min_factor"] >= REAL_TIME]
    print(f"vehicles at real time (factor >= {REAL_TIME}): up to {max(kept, default=0)} of those tried")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
