"""The physics server's status beside its truth (sitl/truth_status.py): when it goes out, what it says."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import jsonschema

from sitl import truth, truth_status

SCHEMA = json.loads(
    (Path(__file__).resolve().parents[2] / "sitl" / "telemetry" / "schemas" / "truth_status.json").read_text()
)


def test_at_most_max_hz_while_nothing_changes():
    schedule = truth_status.StatusSchedule(max_hz=5.0)
    offered = [i * 0.004 for i in range(2500)]  # a truth sample every 4 ms of wall for 10 s
    sent = [t for t in offered if schedule.due(t, ("lockstep", ""))]
    assert 49 <= len(sent) <= 53  # 5 Hz, within the 5 % the schedule allows for jitter
    assert min(b - a for a, b in itertools.pairwise(sent)) >= 0.95 / 5.0


def test_a_caller_at_max_hz_with_jitter_is_never_skipped():
    schedule = truth_status.StatusSchedule(max_hz=5.0)
    times = [i * 0.2 + (0.002 if i % 2 else -0.002) for i in range(1, 50)]  # the idle truth, 5 Hz
    assert all(schedule.due(t, ("waiting", "")) for t in times)


def test_a_change_goes_out_at_once():
    schedule = truth_status.StatusSchedule(max_hz=5.0)
    assert schedule.due(0.0, ("waiting", "waiting for an autopilot"))
    assert not schedule.due(0.01, ("waiting", "waiting for an autopilot"))
    assert schedule.due(0.02, ("lockstep", ""))  # 20 ms later, because the state changed
    assert not schedule.due(0.03, ("lockstep", ""))
    assert schedule.due(0.04, ("diverged", "NaN in the state"))


def test_payload_carries_the_run_status_and_validates():
    run = truth.RunStatus("running", "", "lockstep", {"frames": 10, "real_time_factor": 7.5},
                          {"connected": True, "armed": True}, {"gps_outage": False, "tether": "attached"})
    payload = truth_status.status_payload("drone1", 12.5, run, 124.0)
    jsonschema.validate(payload, SCHEMA)
    assert payload["time"] == 12.5 and payload["truth_rate_hz"] == 124.0
    assert (payload["status"], payload["mode"], payload["pacing"], payload["link"], payload["faults"]) == (
        run.status, run.mode, run.pacing, run.link, run.faults)
