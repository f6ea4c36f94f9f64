"""A seeded lockstep flight stays bit-identical across changes that do not touch the physics.

The reference is a digest of a short sitl run (the library's hover with a 3 s hold, seed 1: physics
server and autopilot processes in lockstep, the runner as ground station), captured from the code
*before* the speed work of issue 13 and committed beside this test in
`golden/lockstep_hover.json`. A speed-up that changes one bit of the time series or of the
autopilot's flight log fails here, whatever the timing of the machine.

Regenerate the digest only when the physics, the sensors, the autopilot's algorithms or the
time-series format change on purpose, and say so in the commit:

    PYTHONPATH=$PWD python tests/scenarios/test_lockstep_golden.py --write
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from scenarios import Scenario, run  # noqa: E402

HOVER = ROOT / "scenarios" / "library" / "hover.toml"
GOLDEN = Path(__file__).resolve().parent / "golden" / "lockstep_hover.json"
HOLD_S = 3.0
# ULog topics whose every field is on the simulated clock (the log's header carries a wall-clock
# date, and its writer thread's flushes are not part of the flight)
ULOG_TOPICS = ("vehicle_local_position", "vehicle_attitude", "actuator_outputs", "sensor_combined",
               "tether_estimate", "vehicle_status")


def golden_scenario() -> Scenario:
    hover = Scenario.load(HOVER)
    steps = [dict(step) for step in hover.data["steps"]]
    for step in steps:
        if step.get("name") == "hold":
            step["duration"] = HOLD_S
    return hover.with_values({"steps": steps})


def ulog_digests(run_dir: Path) -> dict[str, str]:
    """sha256 of each compared topic's data (every field, every sample) in the run's one ULog."""
    from pyulog import ULog

    (path,) = (run_dir / "sitl" / "logs").rglob("*.ulg")
    ulog = ULog(str(path))
    out = {}
    for name in ULOG_TOPICS:
        data = ulog.get_dataset(name).data
        h = hashlib.sha256()
        for field in sorted(data):
            h.update(field.encode())
            h.update(data[field].tobytes())
        out[name] = h.hexdigest()
    return out


def digest(run_dir: Path) -> dict:
    series = (run_dir / "timeseries.csv").read_bytes()
    return {
        "timeseries_rows": len(series.splitlines()),
        "timeseries_sha256": hashlib.sha256(series).hexdigest(),
        "ulog_sha256": ulog_digests(run_dir),
    }


@pytest.mark.integration
@pytest.mark.serial
def test_seeded_lockstep_run_matches_the_reference_digest(tmp_path) -> None:
    expected = json.loads(GOLDEN.read_text())
    result = run(golden_scenario(), tmp_path, progress=False, plots=False, mcap=False)
    assert result.passed, result.error or result.failure
    got = digest(tmp_path)
    assert got["timeseries_rows"] == expected["timeseries_rows"], got
    head = (tmp_path / "timeseries.csv").read_text()[:400]
    assert got["timeseries_sha256"] == expected["timeseries_sha256"], head
    assert got["ulog_sha256"] == expected["ulog_sha256"]


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: test_lockstep_golden.py --write   (regenerates the reference: read the docstring)")
    import subprocess

    with tempfile.TemporaryDirectory() as tmp:
        run(golden_scenario(), Path(tmp), progress=False, plots=False, mcap=False)
        record = digest(Path(tmp))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    record["made_from"] = f"{commit}: hover.toml, hold {HOLD_S:g} s, seed 1, lockstep"
    GOLDEN.write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))
