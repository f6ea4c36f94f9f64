"""Truth-topic throughput: sample rate and publish-to-remote-subscriber latency on loopback Zenoh.

Why: the dashboard and every other consumer see the vehicle through `tethersim/<vehicle>/truth/state`;
the promise (issue 13) is every sensor frame, 250 Hz, with none lost and p99 latency under 2 ms
while the dashboard and two other subscribers are attached. A publisher process sends real truth
payloads (made by sitl.truth from the default configuration, about 4 kB of JSON with 21 tether
nodes) at --rate Hz, each stamped with its send time and a sequence number; this process subscribes
from its own Zenoh session and measures. Attached
meanwhile: `tethersim dashboard`, `tethersim telemetry echo` (output discarded) and `tethersim
telemetry hz`, all real processes. Everything listens on free loopback ports.

Each sample is built from the numbers again, as the physics server builds it (`--writer server`,
json_text.encode(truth.state_payload(...)), the default), or is one text built once (`--writer fixed`: the
transport alone). `--cost` measures only the writing, in process, at 20 and 200 tether links.

Run:  .venv/bin/python benchmarks/telemetry.py [--rate 250] [--duration 20] [--writer server|fixed]
      [--cost] [--json FILE] [--strict]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import host_cpu  # noqa: E402  (beside this script)

from scenarios.ports import free_port  # noqa: E402
from sitl.config import ZenohConfig  # noqa: E402
from sitl.zenoh_link import TruthChannel, open_session  # noqa: E402

VEHICLE = "bench"
KEY = f"tethersim/{VEHICLE}/truth/state"
FLOOR_FRACTION = 0.99  # of --rate received (issue 13: every sensor frame, 250 Hz)
FLOOR_P99_MS = 2.0
ATTACHED = ["tethersim dashboard", "tethersim telemetry echo", "tethersim telemetry hz"]


def truth_args(links: int | None = None) -> tuple:
    """The arguments of `truth.state_payload` for one instant of the default configuration.

    The physics server's own pieces, in process without sockets: its snapshot, its run status with a
    stand-in autopilot link (the counters it then carries) and its geodetic conversion.
    """
    import dataclasses
    from types import SimpleNamespace

    from sitl import config
    from sitl.server import SimulationServer

    cfg = config.load()
    if links is not None:
        cfg = dataclasses.replace(cfg, tether=dataclasses.replace(cfg.tether, links=links))
    server = SimulationServer(cfg)
    issues = dict.fromkeys(("malformed_bytes", "bad_crc", "bad_frame", "unknown_message", "nan_actuator",
                            "out_of_range_actuator"), 0)
    server.link = SimpleNamespace(connected=True, connections=1, dropped_messages=0, refused_connections=0,
                                  issues=issues)
    server.phase = "realtime"
    snap = server._snapshot()
    return (VEHICLE, server._truth_model(snap.state), snap, server.tether_status, server._run_status(),
            server._geodetic(snap.state))


def builders(args: tuple) -> dict[str, Callable[[], str]]:
    """One sample's text: "server" built from the numbers again every call as the server builds it
    (`json_text.encode(truth.state_payload(...))`), "fixed" the same text every time."""
    from sitl import json_text, truth

    def server() -> str:
        return json_text.encode(truth.state_payload(*args)).decode()

    once = server()
    return {"server": server,
            "fixed": lambda: once}  # built once: what is left is the transport's and the loop's cost


def stamped(build: Callable[[], str], fields: dict) -> str:
    """The sample with `fields` added at the end: the same document as the dict with them added."""
    return build()[:-1] + ", " + json.dumps(fields)[1:]


def run_publisher(endpoint: str, rate: float, duration: float, writer: str) -> None:
    """The publisher side (a separate process): paced by absolute deadlines, stamped just before building."""
    build = builders(truth_args())[writer]
    session = open_session(ZenohConfig(mode="peer", listen=(endpoint,), connect=()))
    channel = TruthChannel(session, VEHICLE, lambda: "{}")
    period = 1.0 / rate
    start = time.monotonic()
    n = 0
    try:
        while time.monotonic() - start < duration:
            # How late this send is against its deadline: the publisher's own scheduling delay, which
            # tells a loaded machine apart from a slow transport.
            fields = {"bench_seq": n, "bench_lateness": time.monotonic() - (start + n * period),
                      "bench_send_time": time.time()}
            channel.publish(stamped(build, fields))
            n += 1
            delay = start + n * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    finally:
        channel.close()
        session.close()


def sample_cost(repeats: int = 21, number: int = 200, paced_samples: int = 250, rounds: int = 3) -> list:
    """Per-sample cost (us) of building one truth text as the server does, at n = 20 and 200.

    CPU time of this thread (the machine is shared: wall time would count the other jobs' turns too).
    "loop": back to back, `number` a repeat, best and median of the repeats (warm caches). "paced":
    one sample every 4 ms as the server publishes at 250 Hz, mean over `paced_samples` a round, best
    and median of the rounds (caches gone cold between samples, as in the server).
    """
    rows = []
    for links in (20, 200):
        writers = builders(truth_args(links))
        del writers["fixed"]
        loop: dict[str, list[float]] = {name: [] for name in writers}
        paced: dict[str, list[float]] = {name: [] for name in writers}
        for _ in range(repeats):
            for name, build in writers.items():
                t0 = time.thread_time()
                for _ in range(number):
                    build()
                loop[name].append((time.thread_time() - t0) / number * 1e6)
        for _ in range(rounds):
            for name, build in writers.items():
                spent = 0.0
                tick = time.monotonic()
                for _ in range(paced_samples):
                    tick += 0.004
                    time.sleep(max(0.0, tick - time.monotonic()))
                    t0 = time.thread_time()
                    build()
                    spent += time.thread_time() - t0
                paced[name].append(spent / paced_samples * 1e6)
        row: dict = {"links": links, "bytes": len(writers["server"]())}
        for name in writers:
            row[name] = {}
            for kind, values in (("loop", loop[name]), ("paced", paced[name])):
                values.sort()
                row[name][kind] = {"best_us": values[0], "median_us": values[len(values) // 2]}
        rows.append(row)
    return rows


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (Linux /proc), NaN when it cannot be read."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return math.nan
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def percentile(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return math.nan
    index = min(len(sorted_values) - 1, max(0, math.ceil(q / 100.0 * len(sorted_values)) - 1))
    return sorted_values[index]


def measure(endpoint: str, rate: float, duration: float, warmup: float, attach: bool, writer: str) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="tethersim-bench-telemetry-"))
    tethersim = [sys.executable, "-m", "scenarios.cli"]
    procs: list[subprocess.Popen] = []
    names: list[str] = []

    def start(name: str, argv: list[str]) -> None:
        with (tmp / f"{name}.log").open("wb") as log:
            procs.append(subprocess.Popen(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT))
        names.append(name)

    total = warmup + duration + 2.0
    start("publisher", [sys.executable, __file__, "--publisher", endpoint, "--rate", str(rate),
                        "--duration", str(total), "--writer", writer])
    if attach:
        start("dashboard", [*tethersim, "dashboard", "--port", "0", "--connect", endpoint])
        with open(os.devnull, "wb") as devnull:
            procs.append(subprocess.Popen([*tethersim, "telemetry", "echo", KEY, "--connect", endpoint],
                                          cwd=ROOT, stdout=devnull, stderr=subprocess.DEVNULL))
        names.append("echo")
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
        cpu0 = [cpu_seconds(p.pid) for p in procs] + [time.process_time()]
        machine0 = host_cpu.snapshot()
        time.sleep(duration)
        t1 = time.time()
        cpu1 = [cpu_seconds(p.pid) for p in procs] + [time.process_time()]
        machine = host_cpu.shares(machine0, host_cpu.snapshot())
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
        "writer": writer, "payload_bytes": len(builders(truth_args())["server"]()),
        "cpu_percent": {name: 100.0 * (b - a) / (t1 - t0)
                        for name, a, b in zip([*names, "measuring subscriber"], cpu0, cpu1, strict=True)},
        "latency_ms": {"p50": percentile(latencies, 50), "p90": percentile(latencies, 90),
                       "p99": percentile(latencies, 99), "p99.9": percentile(latencies, 99.9),
                       "max": latencies[-1] if latencies else math.nan},
        "publisher_lateness_ms": {"p50": percentile(lateness, 50), "p99": percentile(lateness, 99),
                                  "max": lateness[-1] if lateness else math.nan},
        "load_average_1min": os.getloadavg()[0], "cpus": os.cpu_count(),
        "attached": ATTACHED if attach else [],
        "machine_cpu_percent": machine,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=250.0,
                    help="Hz published (default 250: every sensor frame)")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds measured (default 20)")
    ap.add_argument("--warmup", type=float, default=4.0,
                    help="seconds between the first sample and the measurement (default 4)")
    ap.add_argument("--no-attach", action="store_true",
                    help="without the dashboard and the two other subscribers")
    ap.add_argument("--writer", choices=("server", "fixed"), default="server",
                    help="how the publisher writes each sample: as the server does (default), or one text "
                         "built once (the transport alone)")
    ap.add_argument("--cost", action="store_true",
                    help="only the per-sample cost of writing one truth sample, n = 20 and 200")
    ap.add_argument("--json", type=Path, help="also write the result here")
    ap.add_argument("--strict", action="store_true", help="exit 1 if below the floor")
    ap.add_argument("--publisher", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.publisher:
        run_publisher(args.publisher, args.rate, args.duration, args.writer)
        return 0
    if args.cost:
        rows = sample_cost()
        print("CPU per truth sample (us, best / median), encoded as the server writes it (json_text)")
        for row in rows:
            cost = row["server"]
            print(f"n = {row['links']:3d} ({row['bytes']} B): " + "; ".join(
                f"{kind} {cost[kind]['best_us']:.0f} / {cost[kind]['median_us']:.0f}"
                for kind in ("loop", "paced")))
        load = os.getloadavg()[0]
        print(f"load average {load:.1f} on {os.cpu_count()} CPUs")
        if args.json:
            args.json.write_text(json.dumps({"cost": rows, "load_average_1min": load}, indent=2) + "\n")
        return 0
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    result = measure(endpoint, args.rate, args.duration, args.warmup, not args.no_attach, args.writer)
    lat = result["latency_ms"]
    ok = result["rate_hz"] >= FLOOR_FRACTION * args.rate and result["lost"] == 0 and lat["p99"] < FLOOR_P99_MS
    result["floor"] = {"rate_hz": FLOOR_FRACTION * args.rate, "lost": 0, "p99_ms": FLOOR_P99_MS, "met": ok}
    print(f"truth topic {KEY}: {result['samples']} samples in {result['duration_s']:.1f} s = "
          f"{result['rate_hz']:.1f} Hz (requested {args.rate:g}), lost {result['lost']}, "
          f"{result['payload_bytes']} B each")
    print(f"latency publish -> remote subscriber (ms): p50 {lat['p50']:.3f}  p90 {lat['p90']:.3f}  "
          f"p99 {lat['p99']:.3f}  p99.9 {lat['p99.9']:.3f}  max {lat['max']:.3f}")
    late = result["publisher_lateness_ms"]
    print(f"publisher's own lateness behind its deadlines (ms): p50 {late['p50']:.3f}  p99 {late['p99']:.3f} "
          f"max {late['max']:.3f}; load average {result['load_average_1min']:.1f} on {result['cpus']} CPUs")
    print(f"attached: {', '.join(result['attached']) or 'nothing else'}; publisher writes with {args.writer}")
    print("CPU in the window (% of one core): " + ", ".join(f"{name} {pct:.1f}"
                                                           for name, pct in result["cpu_percent"].items()))
    if steal := host_cpu.describe(result["machine_cpu_percent"]):
        print(steal)
    print(f"floor (the requested rate, none lost, p99 < {FLOOR_P99_MS:g} ms): {'met' if ok else 'NOT met'}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 1 if args.strict and not ok else 0


if __name__ == "__main__":
    sys.exit(main())
