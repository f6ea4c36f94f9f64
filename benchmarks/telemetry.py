"""Truth-topic throughput: sample rate and publish-to-remote-subscriber latency on loopback Zenoh.

Why: the dashboard and every other consumer see the vehicle through `tethersim/<vehicle>/truth/state`;
the promise is >= 100 Hz with p99 latency under 5 ms while the dashboard and two other subscribers
are attached. A publisher process sends real truth payloads (made by sitl.truth from the default
configuration, about 4 kB of JSON with 21 tether nodes) at --rate Hz, each stamped with its send time
and a sequence number; this process subscribes from its own Zenoh session and measures. Attached
meanwhile: `tethersim dashboard`, `tethersim telemetry echo` (output discarded) and `tethersim
telemetry hz`, all real processes. Everything listens on free loopback ports.

Run:  .venv/bin/python benchmarks/telemetry.py [--rate 125] [--duration 20] [--json FILE] [--strict]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitl.config import ZenohConfig  # noqa: E402
from sitl.zenoh_link import TruthChannel, open_session  # noqa: E402

VEHICLE = "bench"
KEY = f"tethersim/{VEHICLE}/truth/state"
FLOOR_HZ = 100.0
FLOOR_P99_MS = 5.0
ATTACHED = ["tethersim dashboard", "tethersim telemetry echo", "tethersim telemetry hz"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def truth_template() -> dict:
    """One real truth/state payload of the default configuration (the physics server's own code)."""
    import numpy as np

    from sitl import config, truth, world

    cfg = config.load()
    model = world.build_model(cfg)
    s = world.initial_state(model, cfg)
    zeros = np.zeros(4)
    snap = truth.Snapshot(0, s, 0.0, np.zeros(3), zeros, zeros, zeros, np.ones(4), np.zeros(3))
    run = truth.RunStatus("running", "", "realtime", {"real_time_factor": 1.0})
    tether = truth.TetherStatus(True, original_links=model.links)
    return truth.state_payload(VEHICLE, model, snap, tether, run, (47.0, 8.0, 400.0))


def run_publisher(endpoint: str, rate: float, duration: float) -> None:
    """The publisher side (a separate process): paced by absolute deadlines, stamped just before encoding."""
    payload = truth_template()
    session = open_session(ZenohConfig(mode="peer", listen=(endpoint,), connect=()))
    channel = TruthChannel(session, VEHICLE, lambda: "{}")
    period = 1.0 / rate
    start = time.monotonic()
    n = 0
    try:
        while time.monotonic() - start < duration:
            payload["time"] = n * period
            payload["bench_seq"] = n
            # How late this send is against its deadline: the publisher's own scheduling delay, which
            # tells a loaded machine apart from a slow transport.
            payload["bench_lateness"] = time.monotonic() - (start + n * period)
            payload["bench_send_time"] = time.time()
            channel.publish(json.dumps(payload))
            n += 1
            delay = start + n * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    finally:
        channel.close()
        session.close()


def percentile(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return math.nan
    index = min(len(sorted_values) - 1, max(0, math.ceil(q / 100.0 * len(sorted_values)) - 1))
    return sorted_values[index]


def measure(endpoint: str, rate: float, duration: float, warmup: float, attach: bool) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="tethersim-bench-telemetry-"))
    tethersim = [sys.executable, "-m", "scenarios.cli"]
    procs: list[subprocess.Popen] = []

    def start(name: str, argv: list[str]) -> None:
        with (tmp / f"{name}.log").open("wb") as log:
            procs.append(subprocess.Popen(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT))

    total = warmup + duration + 2.0
    start("publisher", [sys.executable, __file__, "--publisher", endpoint, "--rate", str(rate),
                        "--duration", str(total)])
    if attach:
        start("dashboard", [*tethersim, "dashboard", "--port", "0", "--connect", endpoint])
        with open(os.devnull, "wb") as devnull:
            procs.append(subprocess.Popen([*tethersim, "telemetry", "echo", KEY, "--connect", endpoint],
                                          cwd=ROOT, stdout=devnull, stderr=subprocess.DEVNULL))
        start("hz", [*tethersim, "telemetry", "hz", KEY, "--connect", endpoint])

    lock = threading.Lock()
    arrivals: list[tuple[float, float, int, float]] = []  # (receive unix time, latency s, seq, lateness s)

    def on_sample(sample) -> None:
        received = time.time()
        data = json.loads(sample.payload.to_bytes())
        with lock:
            arrivals.append((received, received - data["bench_send_time"], data["bench_seq"],
                             data["bench_lateness"]))

    session = open_session(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",), connect=(endpoint,)))
    try:
        subscriber = session.declare_subscriber(KEY, on_sample)
        deadline = time.monotonic() + 60.0
        while not arrivals and time.monotonic() < deadline:  # the publisher builds its model first
            time.sleep(0.1)
        if not arrivals:
            raise SystemExit(f"no truth arrived from the publisher (logs in {tmp})")
        time.sleep(warmup)  # then let the attached subscribers connect and settle
        with lock:
            arrivals.clear()
        t0 = time.time()
        time.sleep(duration)
        t1 = time.time()
        with lock:
            window = list(arrivals)
        subscriber.undeclare()
    finally:
        session.close()
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
    latencies = sorted(1e3 * lat for _, lat, _, _ in window)
    lateness = sorted(1e3 * late for _, _, _, late in window)
    seqs = [s for _, _, s, _ in window]
    expected = (max(seqs) - min(seqs) + 1) if seqs else 0
    return {
        "rate_requested_hz": rate, "duration_s": t1 - t0, "samples": len(window),
        "rate_hz": len(window) / (t1 - t0), "lost": expected - len(set(seqs)),
        "payload_bytes": len(json.dumps(truth_template())),
        "latency_ms": {"p50": percentile(latencies, 50), "p90": percentile(latencies, 90),
                       "p99": percentile(latencies, 99), "p99.9": percentile(latencies, 99.9),
                       "max": latencies[-1] if latencies else math.nan},
        "publisher_lateness_ms": {"p50": percentile(lateness, 50), "p99": percentile(lateness, 99),
                                  "max": lateness[-1] if lateness else math.nan},
        "load_average_1min": os.getloadavg()[0], "cpus": os.cpu_count(),
        "attached": ATTACHED if attach else [],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=125.0,
                    help="Hz published (default 125, the physics server's default)")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds measured (default 20)")
    ap.add_argument("--warmup", type=float, default=4.0,
                    help="seconds between the first sample and the measurement (default 4)")
    ap.add_argument("--no-attach", action="store_true",
                    help="without the dashboard and the two other subscribers")
    ap.add_argument("--json", type=Path, help="also write the result here")
    ap.add_argument("--strict", action="store_true", help="exit 1 if below the floor")
    ap.add_argument("--publisher", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.publisher:
        run_publisher(args.publisher, args.rate, args.duration)
        return 0
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    result = measure(endpoint, args.rate, args.duration, args.warmup, not args.no_attach)
    lat = result["latency_ms"]
    ok = result["rate_hz"] >= FLOOR_HZ and lat["p99"] < FLOOR_P99_MS
    result["floor"] = {"rate_hz": FLOOR_HZ, "p99_ms": FLOOR_P99_MS, "met": ok}
    print(f"truth topic {KEY}: {result['samples']} samples in {result['duration_s']:.1f} s = "
          f"{result['rate_hz']:.1f} Hz (requested {args.rate:g}), lost {result['lost']}, "
          f"{result['payload_bytes']} B each")
    print(f"latency publish -> remote subscriber (ms): p50 {lat['p50']:.3f}  p90 {lat['p90']:.3f}  "
          f"p99 {lat['p99']:.3f}  p99.9 {lat['p99.9']:.3f}  max {lat['max']:.3f}")
    late = result["publisher_lateness_ms"]
    print(f"publisher's own lateness behind its deadlines (ms): p50 {late['p50']:.3f}  p99 {late['p99']:.3f} "
          f"max {late['max']:.3f}; load average {result['load_average_1min']:.1f} on {result['cpus']} CPUs")
    print(f"attached: {', '.join(result['attached']) or 'nothing else'}")
    print(f"floor ({FLOOR_HZ:g} Hz, p99 < {FLOOR_P99_MS:g} ms): {'met' if ok else 'NOT met'}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 1 if args.strict and not ok else 0


if __name__ == "__main__":
    sys.exit(main())
