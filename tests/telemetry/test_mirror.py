"""The MAVLink mirror against a real pymavlink UDP vehicle and a real Zenoh truth publisher.

A separate Zenoh session (the test's) receives truth and the mirrored MAVLink at the rates they are
streamed, checks every payload against the documented schemas, asks the status queryable, and then
watches the mirror ride out the vehicle restarting.
"""

from __future__ import annotations

import os
import socket
import time

import jsonschema
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink
from telemetry_fakes import STREAM_RATES
from telemetry_procs import (
    FAKE_VEHICLE,
    SCHEMAS,
    TETHERSIM,
    Collector,
    free_port,
    load_schema,
    peer_session,
    processes,
    query_json,
    rate_hz,
    wait_for,
)

pytestmark = pytest.mark.integration

VEHICLE = FAKE_VEHICLE
MEASURE_S = 4.0
ENVELOPE = {"schema", "receive_time", "source_system", "source_component"}


@pytest.fixture(scope="module")
def stack(fake_stack):
    """The shared stand-in stack, watched from a separate Zenoh session of the test's own."""
    with peer_session(connect=fake_stack["endpoint"]) as session:
        collector = Collector(session, "tethersim/**")
        try:
            yield {**fake_stack, "session": session, "collector": collector}
        finally:
            collector.close()


def _wait_streaming(collector: Collector, key: str, timeout: float = 30.0) -> None:
    assert wait_for(lambda: collector.count(key) > 0, timeout), f"nothing arrived on {key}"


def test_truth_and_mirrored_mavlink_arrive_at_their_rates_with_valid_payloads(stack):
    collector = stack["collector"]
    _wait_streaming(collector, f"tethersim/{VEHICLE}/mavlink/HEARTBEAT")
    _wait_streaming(collector, f"tethersim/{VEHICLE}/truth/state")
    since = time.monotonic()
    time.sleep(MEASURE_S)
    samples = collector.by_key(since)

    truth = samples[f"tethersim/{VEHICLE}/truth/state"]
    assert rate_hz(truth) >= 100.0
    truth_schema = load_schema("truth_state.json")
    for _, payload in truth[:: max(1, len(truth) // 20)]:
        jsonschema.validate(payload, truth_schema)

    envelope = load_schema("mavlink_message.json")
    for name, promised in STREAM_RATES.items():
        arrivals = samples.get(f"tethersim/{VEHICLE}/mavlink/{name}", [])
        assert arrivals, f"{name} was not mirrored"
        # Counted over the window, not divided by the first-to-last span: a vehicle that stalls catches
        # up in a burst (as the stand-in's schedule does), which a span of six 2 Hz messages reads as
        # 3.5 Hz on a loaded machine; a mirror that drops or repeats messages still fails the count.
        expected = MEASURE_S * promised
        assert abs(len(arrivals) - expected) <= max(1.5, 0.25 * expected), (name, len(arrivals), expected)
        fieldnames = set(mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")].fieldnames)
        specific = SCHEMAS / f"mavlink_{name}.json"
        schema = load_schema(specific.name) if specific.exists() else None
        for _, payload in arrivals:
            jsonschema.validate(payload, envelope)
            if schema is not None:
                jsonschema.validate(payload, schema)
            assert set(payload) - ENVELOPE == fieldnames
            assert payload["source_system"] == 1
    values = [p["value"] for _, p in samples[f"tethersim/{VEHICLE}/mavlink/NAMED_VALUE_FLOAT"]]
    assert None in values and 1.5 in values  # NaN became null; numbers stayed numbers
    heartbeat = samples[f"tethersim/{VEHICLE}/mavlink/HEARTBEAT"][-1][1]
    assert heartbeat["autopilot"] == 12 and heartbeat["schema"] == "tethersim.mavlink/1"


def test_status_queryable_reports_processes_link_and_pacing(stack):
    _wait_streaming(stack["collector"], f"tethersim/{VEHICLE}/mavlink/HEARTBEAT")
    replies = query_json(stack["session"], f"tethersim/{VEHICLE}/status")
    assert [key for key, _ in replies] == [f"tethersim/{VEHICLE}/status"]
    status = replies[0][1]
    jsonschema.validate(status, load_schema("mavlink_mirror_status.json"))
    processes = status["processes"]
    assert processes["mirror"]["pid"] == stack["mirror"].pid
    assert processes["autopilot"]["up"] and processes["autopilot"]["mode"] == "AUTO.LOITER"
    assert processes["physics"]["up"] and processes["physics"]["truth_rate_hz"] > 50.0
    assert status["link"]["healthy"] and status["link"]["heartbeats_sent"] >= 1
    assert status["link"]["rates_hz"]["ATTITUDE"] > 10.0
    assert status["pacing"]["real_time_factor"] == 1.0  # passed through from truth/state


def test_vehicles_stay_apart_and_default_to_their_system_id(stack):
    collector = stack["collector"]
    _wait_streaming(collector, "tethersim/7/mavlink/HEARTBEAT")
    samples = collector.by_key()
    assert all(p["source_system"] == 7 for _, p in samples["tethersim/7/mavlink/HEARTBEAT"])
    mine = [p for key, arrivals in samples.items() if key.startswith(f"tethersim/{VEHICLE}/mavlink/")
            for _, p in arrivals]
    assert mine and all(p["source_system"] == 1 for p in mine)
    assert query_json(stack["session"], "tethersim/7/status")[0][1]["vehicle"] == "7"


def test_mirror_survives_the_vehicle_restarting(stack):
    collector, session = stack["collector"], stack["session"]
    vehicle, mirror = stack["vehicle"], stack["mirror"]
    key = f"tethersim/{VEHICLE}/mavlink/ATTITUDE"
    _wait_streaming(collector, key)
    vehicle.kill()

    def autopilot_down():
        replies = query_json(session, f"tethersim/{VEHICLE}/status")
        return replies and not replies[0][1]["processes"]["autopilot"]["up"] and replies[0][1]

    status = wait_for(autopilot_down, 20.0, 0.5)
    assert status, "the status never noticed the vehicle had gone"
    assert status["link"]["link_losses"] >= 1 and status["processes"]["physics"]["up"]
    sent_while_down = status["link"]["heartbeats_sent"]

    vehicle.start()  # same UDP port, a new process that knows nothing of the mirror
    collector.clear()
    assert wait_for(lambda: collector.count(key) >= 10, 30.0), "mirroring did not resume after the restart"
    assert mirror.alive(), mirror.output()
    status = query_json(session, f"tethersim/{VEHICLE}/status")[0][1]
    assert status["processes"]["autopilot"]["up"] and status["link"]["heartbeats_sent"] > sent_while_down


def test_the_mirror_draws_the_physics_status_not_every_truth_sample(tmp_path):
    """Its status answer needs the server's run state, which truth/status carries a few times a second;
    a subscription to truth/state would bring every sample over the network (the lockstep lost a fifth
    to a quarter of its speed to that). Checked on a network of its own, by whether a publisher has a
    matching subscriber."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with peer_session(listen=endpoint) as session, processes(tmp_path) as start:
        state = session.declare_publisher("tethersim/solo/truth/state")
        status = session.declare_publisher("tethersim/solo/truth/status")
        mirror = start("mirror", [*TETHERSIM, "telemetry", "mirror", "--zenoh", endpoint, "--mavlink",
                                  f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}", "--vehicle", "solo"])
        assert wait_for(lambda: status.matching_status.matching, 60.0), mirror.output()
        assert wait_for(lambda: query_json(session, "tethersim/solo/status"), 30.0)  # it is up and answering
        assert not state.matching_status.matching
