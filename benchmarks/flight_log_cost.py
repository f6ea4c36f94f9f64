"""What the flight log costs the control loop: the time of one sensor step of the flight software
with and without the ULog recorder, while hovering armed (when it records).

The steps are the autopilot's own (`FlightStack.on_imu`), fed from a recorded hover so the physics is
not timed; the log is written by the real writer thread to a temporary directory. Cases interleave
repeat by repeat (the machine is shared); the median of the repeats is reported.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/flight_log_cost.py [--repeats 5] [--steps 2000]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "autopilot"))

from closed_loop import ClosedLoop

from autopilot_bridge.flight_log import FlightLog
from autopilot_bridge.topics import NavState


def hover() -> ClosedLoop:
    cl = ClosedLoop()
    c = cl.stack.commander
    cl.run(10.0, until=lambda l: l.stack.commander.preflight_failure() is None)
    c.arm()
    c.takeoff(math.nan)
    cl.run(20.0, until=lambda l: l.stack.commander.mode == NavState.AUTO_LOITER)
    return cl


def record(cl: ClosedLoop, steps: int) -> list:
    """The sensor samples of `steps` hover steps (GPS every 25th), replayed below without physics."""
    samples = []
    for i in range(steps):
        gps = cl.gps() if i % 25 == 0 else None
        imu = cl.imu()
        samples.append((gps, imu))
        if gps is not None:
            cl.stack.on_gps(gps)
        cl.advance(cl.stack.on_imu(imu))
    return samples


def run(cl: ClosedLoop, samples: list, flight_log: FlightLog | None) -> float:
    t0 = cl.stack.last_time_usec
    start = time.perf_counter()
    for i, (gps, imu) in enumerate(samples):
        imu.time_usec = t0 + (i + 1) * 4000
        if gps is not None:
            cl.stack.on_gps(gps)
        cl.stack.on_imu(imu)
        if flight_log is not None:
            flight_log.on_step(imu)
    return (time.perf_counter() - start) / len(samples)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args()
    cl = hover()
    samples = record(cl, args.steps)
    with tempfile.TemporaryDirectory() as tmp:
        flight_log = FlightLog(Path(tmp), cl.stack)
        without, with_log = [], []
        for _ in range(args.repeats):
            without.append(run(cl, samples, None))
            with_log.append(run(cl, samples, flight_log))
        flight_log.close()
        size = sum(p.stat().st_size for p in Path(tmp).rglob("*.ulg"))
    a, b = statistics.median(without), statistics.median(with_log)
    print(f"sensor step without the log: {a * 1e6:.1f} us, with: {b * 1e6:.1f} us (+{(b - a) * 1e6:.1f} us)")
    print(f"log written: {size / 1e3:.0f} kB for {args.repeats * args.steps * 0.004:.0f} s of flight")
    return 0


if __name__ == "__main__":
    sys.exit(main())
