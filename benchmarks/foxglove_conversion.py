"""Cost of the Foxglove conversion: one live truth sample, and a scenario's flight.mcap.

Why: `tethersim telemetry foxglove` and `record FILE.mcap` convert every truth sample (125 Hz) in
Python, and every scenario run writes flight.mcap after it flies; both must stay small beside what
they serve. Measured here, not in tests (the machine is shared):
- per truth sample: a real payload (sitl.truth on the default configuration, 21 tether nodes)
  converted and logged by `FoxgloveChannels.log_sample` into an MCAP file, median of 5 repeats;
- per scenario: the library's hover flown in direct mode, then flight.mcap written from its
  recording (the runner's `_write_flight_mcap`), against the flight's own time.

Run:  .venv/bin/python benchmarks/foxglove_conversion.py [--samples 2000]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from sitl import config, truth, world  # noqa: E402
from sitl.telemetry.foxglove_sink import open_mcap_file  # noqa: E402
from vehicle_model import initial  # noqa: E402


def truth_payload() -> bytes:
    cfg = config.load()
    model = world.build_model(cfg)
    state = initial.hanging(model, np.array([0.0, 0.0, -5.0]))
    commands = np.full(4, 0.6)
    snap = truth.Snapshot(1_000_000, state, 8.0, np.zeros(3), commands, commands, 8.0 * commands**2,
                          np.ones(4), np.zeros(3))
    run = truth.RunStatus("running", "", "realtime", {"real_time_factor": 1.0})
    tether = truth.TetherStatus(attached=True, original_links=model.links)
    return json.dumps(truth.state_payload("bench", model, snap, tether, run, (47.0, 8.0, 400.0))).encode()


def per_sample(samples: int) -> tuple[float, int]:
    payload = truth_payload()
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(5):
            channels, writer = open_mcap_file(Path(tmp) / f"{repeat}.mcap", overwrite=True)
            start = time.perf_counter()
            for i in range(samples):
                channels.log_sample("tethersim/bench/truth/state", payload, 1_000_000_000 + i * 8_000_000)
            writer.close()
            times.append((time.perf_counter() - start) / samples)
    return statistics.median(times), len(payload)


def per_scenario() -> tuple[float, float, int, int]:
    from scenarios import loader
    from scenarios.direct import run_direct
    from scenarios.runner import _write_flight_mcap

    scenario = loader.load(ROOT / "scenarios" / "library" / "hover.toml")
    start = time.perf_counter()
    outcome = run_direct(scenario)
    flight = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "flight.mcap"
        start = time.perf_counter()
        _write_flight_mcap(scenario, outcome.recording, path, [])
        writing = time.perf_counter() - start
        size = path.stat().st_size
    return flight, writing, len(outcome.recording), size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000, help="truth samples per repeat (default 2000)")
    args = ap.parse_args()
    seconds, size = per_sample(args.samples)
    print(f"truth sample ({size} B JSON): {seconds * 1e3:.3f} ms converted and logged, "
          f"{seconds * 125 * 100:.1f} % of a core at 125 Hz")
    flight, writing, rows, size = per_scenario()
    print(f"hover (direct, {rows} rows): flown in {flight:.1f} s, flight.mcap written in {writing:.1f} s "
          f"({writing / flight * 100:.0f} % of the flight), {size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
