"""Sitl mode: the library's hover flies on the real stack (physics server and autopilot processes on
free ports, lockstep, MAVLink ground station), passes, records a tlog pymavlink reads, and two runs
with the same seed give byte-identical time series."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from scenarios import Scenario, run

sys.path.insert(0, str(Path(__file__).resolve().parent))
from flight_checks import check_flight_mcap

# bit-identical runs and interrupted sweeps: run alone, not beside another worker (README, Tests)
pytestmark = pytest.mark.serial

ROOT = Path(__file__).resolve().parents[2]
HOVER = ROOT / "scenarios" / "library" / "hover.toml"


@pytest.fixture(scope="module")
def two_hovers(tmp_path_factory) -> tuple[Path, Path, subprocess.CompletedProcess]:
    """The hover twice at once (the serial pass leaves a core to each): once from the command line (with
    plots), once through the Python API."""
    first = tmp_path_factory.mktemp("hover_cli")
    # Its output goes to files, not pipes: a full pipe nobody reads during the other run would stall
    # the command-line runner, and with it the lockstep whose frames it holds.
    out, err = first.parent / "hover_cli.stdout", first.parent / "hover_cli.stderr"
    with out.open("w") as stdout, err.open("w") as stderr:
        cli = subprocess.Popen(
            [sys.executable, "-m", "scenarios.cli", "scenario", "run", str(HOVER), "--out", str(first)],
            cwd=ROOT,
            stdout=stdout,
            stderr=stderr,
        )
    second = tmp_path_factory.mktemp("hover_api")
    try:
        run(Scenario.load(HOVER), second, progress=False, plots=False, mcap=False)
        cli.wait(timeout=600)
    finally:
        if cli.poll() is None:
            cli.kill()
            cli.wait()
    finished = subprocess.CompletedProcess(cli.args, cli.returncode, out.read_text(), err.read_text())
    return first, second, finished


@pytest.mark.integration
def test_hover_passes_in_sitl(two_hovers) -> None:
    first, _, proc = two_hovers
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "hover (sitl): PASS" in proc.stdout
    assert "s of simulation" in proc.stderr  # progress on stderr
    summary = json.loads((first / "summary.json").read_text())
    assert summary["passed"] is True and summary["mode"] == "sitl"
    assert summary["sitl"]["missing_truth_frames"] == 0
    assert summary["sitl"]["exit_codes"] == {"autopilot": 0, "sim": 0}
    hold = next(c for c in summary["criteria"] if c["name"] == "hold_altitude")
    assert hold["window"][1] - hold["window"][0] == pytest.approx(30.0, abs=0.01)
    for name in ("report.md", "link_angles.png", "tether_shape.png", "timeseries.csv"):
        assert (first / name).is_file()


@pytest.mark.integration
def test_the_flight_log_is_a_tlog_pymavlink_reads(two_hovers) -> None:
    first, _, _ = two_hovers
    log = mavutil.mavlink_connection(str(first / "flight.tlog"))
    kinds: dict[str, int] = {}
    acks = set()
    modes = set()
    while (msg := log.recv_match()) is not None:
        kind = msg.get_type()
        kinds[kind] = kinds.get(kind, 0) + 1
        if kind == "COMMAND_ACK" and msg.result == 0:
            acks.add(msg.command)
        if kind == "HEARTBEAT" and msg.get_srcSystem() == 1:
            modes.add((msg.custom_mode >> 16) & 0xFF)
    assert kinds.get("HEARTBEAT", 0) > 10 and kinds.get("ATTITUDE", 0) > 100
    assert {400, 22, 176} <= acks  # arm, takeoff, set mode (hold, land), all accepted
    assert 4 in modes  # AUTO (takeoff, loiter, land)
    assert log.timestamp > 1e9  # wall-clock stamps, as MAVProxy writes them
    # and the file is a timestamp and one whole frame per record (the autopilot packs a step's messages
    # into one datagram: the log splits them, as pymavlink's mavfile logs)
    records = tlog_records(first / "flight.tlog")
    assert len(records) == sum(kinds.values())
    assert all(stamp > 1e15 for stamp, _ in records)


def tlog_records(path: Path) -> list[tuple[int, bytes]]:
    data = path.read_bytes()
    records, i = [], 0
    while i < len(data):
        (stamp,) = struct.unpack_from(">Q", data, i)
        i += 8
        assert data[i] == 0xFD, f"byte {i}: not a MAVLink 2 frame after the record's timestamp"
        end = i + 12 + data[i + 1] + (13 if data[i + 2] & mavutil.mavlink.MAVLINK_IFLAG_SIGNED else 0)
        assert end <= len(data), f"the record at byte {i - 8} runs past the end"
        records.append((stamp, data[i:end]))
        i = end
    return records


@pytest.mark.integration
def test_the_run_leaves_a_flight_mcap_of_its_time_series(two_hovers) -> None:
    first, _, _ = two_hovers
    check_flight_mcap(first, "drone1", with_mavlink=True)


@pytest.mark.integration
def test_same_seed_same_time_series_in_lockstep(two_hovers) -> None:
    first, second, _ = two_hovers
    a = (first / "timeseries.csv").read_bytes()
    b = (second / "timeseries.csv").read_bytes()
    assert len(a.splitlines()) > 30 * 100  # the 30 s hold alone is 3000 rows at >= 100 Hz
    sitl = [json.loads((d / "summary.json").read_text())["sitl"] for d in (first, second)]
    assert a == b, (
        _first_difference(a, b),
        [
            {
                k: s[k]
                for k in (
                    "missing_truth_frames",
                    "missing_truth_times_us",
                    "missing_estimates",
                    "keepalive_heartbeats",
                )
            }
            for s in sitl
        ],
    )
    modes = {line.rsplit(b",", 1)[1] for line in a.splitlines()[1:]}
    assert {b"TAKEOFF", b"HOLD", b"LAND"} <= modes


def _first_difference(a: bytes, b: bytes) -> str:
    rows_a, rows_b = a.decode().splitlines(), b.decode().splitlines()
    header = rows_a[0].split(",")
    for i, (x, y) in enumerate(zip(rows_a, rows_b, strict=False)):
        if x != y:
            cells = [(h, u, v) for h, u, v in zip(header, x.split(","), y.split(","), strict=False) if u != v]
            return f"rows {len(rows_a)} vs {len(rows_b)}; first difference at row {i}: {cells[:6]}"
    return f"rows {len(rows_a)} vs {len(rows_b)}"


@pytest.mark.integration
def test_hover_passes_under_the_ardupilot_personality(tmp_path) -> None:
    """`personality = "ardupilot"`: the same flight through ArduCopter's face (GUIDED take-off above
    home, LOITER hold, LAND), and the mode column reads ArduCopter's mode names."""
    hover = Scenario.load(HOVER)
    steps = [dict(step) for step in hover.data["steps"]]
    for step in steps:
        if step.get("name") == "hold":
            step["duration"] = 5.0  # lean: the hold itself is the PX4 test's subject
    scenario = hover.with_values({"personality": "ardupilot", "steps": steps})
    assert scenario.personality == "ardupilot"
    result = run(scenario, tmp_path, progress=False, plots=False, mcap=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["passed"] is True, summary
    assert result is not None
    modes = set((tmp_path / "timeseries.csv").read_text().split())
    assert any("GUIDED" in m for m in modes) and any("LAND" in m for m in modes)


def test_the_autopilot_leaves_its_ulog_in_the_run_dir(two_hovers) -> None:
    from pyulog import ULog

    first, _, _ = two_hovers
    (path,) = (first / "sitl" / "logs").rglob("*.ulg")
    ulog = ULog(str(path))
    lpos = ulog.get_dataset("vehicle_local_position").data
    assert -lpos["z"].max() < 0.5 < -lpos["z"].min()  # from the ground up
    assert ulog.logged_messages[0].message == "Armed"
