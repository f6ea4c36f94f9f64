"""The server builds a truth/state sample only while a subscriber matches its key (a plain `tethersim
up` at `--speed 0` has none: the mirror takes truth/status), and says so nowhere else: truth/status
goes out either way with the rate a subscriber would get. Real Zenoh sessions on loopback: two peers,
or two clients of a router."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pytest
import zenoh
from sitl_helpers import free_port

from sitl.zenoh_link import TruthChannel, session_config, truth_key

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "telemetry"))
from telemetry_procs import wait_for


def _wait(predicate) -> bool:
    return bool(wait_for(predicate, 20.0, interval=0.01))


@pytest.fixture(params=["peers", "clients of a router"])
def sessions(request):
    """The server's session and a viewer's: peer to peer, or both clients of a Zenoh router (the
    deployment docs/zenoh-router-client.json5 describes), where the subscriber is known through it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    opened = []
    if request.param == "peers":
        opened.append(zenoh.open(session_config(listen=[endpoint])))
        opened.append(zenoh.open(session_config(connect=[endpoint])))
    else:
        opened.append(zenoh.open(session_config(mode="router", listen=[endpoint])))
        opened += [zenoh.open(session_config(mode="client", connect=[endpoint])) for _ in range(2)]
    yield opened[-2], opened[-1]
    for session in reversed(opened):
        session.close()


def test_truth_is_built_only_while_someone_subscribes_and_the_status_always_goes_out(sessions) -> None:
    server, viewer = sessions
    channel = TruthChannel(server, "drone1", lambda: "{}")
    built: list[int] = []
    truths: list[dict] = []
    statuses: list[dict] = []
    status_subscriber = viewer.declare_subscriber(
        truth_key("drone1", "status"), lambda s: statuses.append(json.loads(s.payload.to_bytes())))

    def offer(i: int) -> None:
        def build() -> bytes:
            built.append(i)
            return json.dumps({"time": i}).encode()
        channel.publish(build, ("lockstep", str(i // 50)),
                        lambda rate: {"time": i, "truth_rate_hz": rate})
        time.sleep(0.004)

    try:
        assert _wait(lambda: not channel.wanted)
        for i in range(100):  # nobody takes truth/state
            offer(i)
        assert built == []
        assert _wait(lambda: len(statuses) >= 2)  # the status went out regardless (a change at i = 50)
        assert statuses[-1]["truth_rate_hz"] > 50  # the rate of the samples due, not of those built

        truth_subscriber = viewer.declare_subscriber(
            truth_key("drone1", "state"), lambda s: truths.append(json.loads(s.payload.to_bytes())))
        assert _wait(lambda: channel.wanted), "the server never saw the subscriber"
        for i in range(100, 200):
            offer(i)
        assert built == list(range(100, 200))
        assert _wait(lambda: len(truths) == 100) and [t["time"] for t in truths] == built

        truth_subscriber.undeclare()
        assert _wait(lambda: not channel.wanted), "the server still builds for a subscriber that left"
        for i in range(200, 250):
            offer(i)
        assert built == list(range(100, 200))
    finally:
        status_subscriber.undeclare()
        channel.close()
