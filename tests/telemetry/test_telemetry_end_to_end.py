"""End to end on the real stack: `tethersim sim` + `tethersim autopilot` + `tethersim telemetry mirror`.

A separate Zenoh session receives truth and the mirrored GCS-link telemetry at the rates the physics
server and the autopilot promise, with payloads valid against the documented schemas; the mirror
then rides out the real autopilot being killed and started again.
"""

from __future__ import annotations

import socket
import time

import jsonschema
import pytest
from telemetry_procs import (
    SCHEMAS,
    TETHERSIM,
    Collector,
    free_port,
    load_schema,
    peer_session,
    processes,
    query_json,
    wait_for,
)

from autopilot_bridge.mavlink_gcs import NORMAL_RATES

pytestmark = pytest.mark.integration

VEHICLE = "e2e"
MEASURE_S = 4.0


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("e2e")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim_port = free_port()
    gcs_port, gcs_remote = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    api_port, api_remote = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    autopilot_cmd = [*TETHERSIM, "autopilot", "--sim", f"127.0.0.1:{sim_port}", "--gcs-port", str(gcs_port),
                     "--gcs-remote", f"127.0.0.1:{gcs_remote}", "--api-port", str(api_port),
                     "--api-remote", f"127.0.0.1:{api_remote}", "--log-level", "WARNING"]
    with processes(tmp) as start:
        start("sim", [*TETHERSIM, "sim", "--port", str(sim_port), "--zenoh-listen", endpoint,
                      "--vehicle", VEHICLE, "--run-dir", str(tmp / "run"), "--log-level", "WARNING"])
        autopilot = start("autopilot", autopilot_cmd)
        mirror = start("mirror", [*TETHERSIM, "telemetry", "mirror", "--mavlink",
                                  f"udpout:127.0.0.1:{gcs_port}", "--zenoh", endpoint, "--vehicle", VEHICLE])
        with peer_session(connect=endpoint) as session:
            collector = Collector(session, f"tethersim/{VEHICLE}/**")
            try:
                yield {"session": session, "collector": collector, "autopilot": autopilot, "mirror": mirror}
            finally:
                collector.close()


def test_truth_and_mirrored_gcs_telemetry_at_promised_rates(stack):
    collector = stack["collector"]
    heartbeat = f"tethersim/{VEHICLE}/mavlink/HEARTBEAT"
    truth_key = f"tethersim/{VEHICLE}/truth/state"
    assert wait_for(lambda: collector.count(heartbeat) >= 2 and collector.count(truth_key) > 0, 60.0), \
        "the stack did not come up"
    since = time.monotonic()
    time.sleep(MEASURE_S)
    samples = collector.by_key(since)

    truth = samples[truth_key]
    # Rates on the simulation's clock, which paces both the server and the autopilot: a loaded machine
    # that runs the stack below real time slows every stream alike and breaks no promise.
    simulated = truth[-1][1]["time"] - truth[0][1]["time"]
    assert simulated > 0.5 * MEASURE_S and (len(truth) - 1) / simulated >= 100.0
    schema = load_schema("truth_state.json")
    for _, payload in truth[:: max(1, len(truth) // 25)]:
        jsonschema.validate(payload, schema)
    assert truth[-1][1]["status"] == "running" and len(truth[-1][1]["tether"]["nodes"]) >= 2

    envelope = load_schema("mavlink_message.json")
    for name, promised in NORMAL_RATES.items():
        arrivals = samples.get(f"tethersim/{VEHICLE}/mavlink/{name}", [])
        if promised >= 1.0:
            assert arrivals, f"{name} ({promised} Hz on the GCS link) was not mirrored"
        if promised >= 4.0:
            assert len(arrivals) / simulated == pytest.approx(promised, rel=0.25), name
        specific = SCHEMAS / f"mavlink_{name}.json"
        for _, payload in arrivals:
            jsonschema.validate(payload, envelope)
            if specific.exists():
                jsonschema.validate(payload, load_schema(specific.name))
    assert samples[heartbeat][-1][1]["autopilot"] == 12  # PX4 personality


def test_status_aggregates_autopilot_and_physics(stack):
    assert wait_for(lambda: stack["collector"].count(f"tethersim/{VEHICLE}/mavlink/HEARTBEAT"), 60.0)
    status = query_json(stack["session"], f"tethersim/{VEHICLE}/status")[0][1]
    jsonschema.validate(status, load_schema("mavlink_mirror_status.json"))
    assert status["processes"]["autopilot"]["up"] and status["processes"]["physics"]["up"]
    assert status["processes"]["physics"]["status"] == "running"
    assert status["pacing"]["real_time_factor"] > 0.0 and "late_frames" in status["pacing"]
    assert status["simulator_link"]["connected"] is True
    config = query_json(stack["session"], f"tethersim/{VEHICLE}/truth/config")
    assert config, "the physics server's config queryable did not answer"


def test_mirror_rides_out_the_autopilot_restarting(stack):
    collector, autopilot, mirror = stack["collector"], stack["autopilot"], stack["mirror"]
    key = f"tethersim/{VEHICLE}/mavlink/ATTITUDE"
    assert wait_for(lambda: collector.count(key), 60.0)
    autopilot.kill()

    def down():
        replies = query_json(stack["session"], f"tethersim/{VEHICLE}/status")
        return replies and not replies[0][1]["processes"]["autopilot"]["up"]

    assert wait_for(down, 20.0, 0.5), "the status never noticed the autopilot had gone"
    autopilot.start()
    collector.clear()
    assert wait_for(lambda: collector.count(key) >= 10, 60.0), "mirroring did not resume after the restart"
    assert mirror.alive(), mirror.output()
