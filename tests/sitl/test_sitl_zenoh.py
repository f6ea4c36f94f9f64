"""Truth on Zenoh, seen from a second, real Zenoh session; the config query; faults by Zenoh and CLI."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import pytest
import zenoh
from sitl_helpers import REPO, FakeAutopilot, ServerProcess

pytestmark = pytest.mark.integration

SCHEMAS = Path(__file__).resolve().parents[2] / "sitl" / "telemetry" / "schemas"
SCHEMA = json.loads((SCHEMAS / "truth_state.json").read_text())
STATUS_SCHEMA = json.loads((SCHEMAS / "truth_status.json").read_text())


def client_session(endpoint: str) -> zenoh.Session:
    config = zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "peer",
                "connect": {"endpoints": [endpoint]},
                "listen": {"endpoints": []},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
    )
    return zenoh.open(config)


class TruthLog:
    """Every truth/state sample with its arrival time (perf_counter)."""

    def __init__(self) -> None:
        self.samples: list[tuple[float, dict]] = []
        self.lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.samples.append((time.perf_counter(), json.loads(sample.payload.to_bytes())))

    def wait_for(self, predicate, timeout: float = 10.0, after: float = -1.0) -> dict:
        """The first sample later than `after` (simulation time) that satisfies `predicate`."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                for _, payload in self.samples:
                    if payload["time"] > after and predicate(payload):
                        return payload
            time.sleep(0.05)
        raise AssertionError("no truth sample satisfied the condition")


def ask(session: zenoh.Session, key: str, payload: str | None = None) -> dict:
    for _ in range(50):  # the session may take a moment to meet the server's queryables
        for reply in session.get(key, payload=payload, timeout=5.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.1)
    raise AssertionError(f"no answer on {key}")


def inject(endpoint: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sitl.server_main", "inject", "--connect", endpoint, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_truth_rate_fields_schema_config_and_faults(tmp_path):
    server = ServerProcess(tmp_path, "--noise-free", zenoh=True)
    session = client_session(server.zenoh_endpoint)
    stop = threading.Event()
    try:
        truth, status = TruthLog(), TruthLog()
        subscriber = session.declare_subscriber("tethersim/drone1/truth/state", truth)
        status_subscriber = session.declare_subscriber("tethersim/drone1/truth/status", status)
        waiting = status.wait_for(lambda p: p["status"] == "waiting")  # published while it waits, too
        ap = FakeAutopilot(server.port)
        first = ap.next_sensor()
        # One message, armed, without the lockstep flag: real time; then silence, as from a dead autopilot.
        ap.send_actuators(first.time_usec, [0.5] * 4, armed=True, lockstep=False)

        def drain() -> None:
            while not stop.is_set() and not ap.closed:
                ap.next_message(("HIL_SENSOR",), timeout=0.2)

        reader = threading.Thread(target=drain, daemon=True)
        reader.start()
        spinning = truth.wait_for(lambda p: p["mode"] == "realtime" and p["motors"]["commands"] == [0.5] * 4)
        # The change of mode goes out on truth/status with the first truth sample that shows it.
        first_realtime = truth.wait_for(lambda p: p["mode"] == "realtime")
        assert status.wait_for(lambda p: p["mode"] == "realtime")["time"] == first_realtime["time"]
        assert waiting["mode"] == "none" and waiting["time"] == 0.0
        # The ESCs time out 0.2 s (simulated) after the last actuator message and the rotors spin down.
        stopped = truth.wait_for(
            lambda p: p["motors"]["commands"] == [0.0] * 4 and max(p["motors"]["speeds"]) < 0.01,
            after=spinning["time"],
        )
        assert 0.15 < stopped["time"] - spinning["time"] < 1.0 and stopped["link"]["armed"]
        with truth.lock, status.lock:
            truth.samples.clear()
            status.samples.clear()
        time.sleep(2.0)
        with truth.lock, status.lock:
            samples = list(truth.samples)
            statuses = list(status.samples)
        arrivals = [t for t, _ in samples]
        assert len(samples) > 100
        assert (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) >= 100.0
        stamps = [p["time_usec"] for _, p in samples]
        assert all(b > a for a, b in itertools.pairwise(stamps))
        for _, payload in samples[:: max(1, len(samples) // 20)]:
            jsonschema.validate(payload, SCHEMA)
        latest = samples[-1][1]
        assert latest["vehicle"] == "drone1" and latest["status"] == "running"
        assert len(latest["tether"]["nodes"]) == 21 and len(latest["tether"]["link_angles_rad"]) == 20
        assert latest["tether"]["anchor"] == [1.0, 0.0, 0.0]
        assert latest["position"][2] == pytest.approx(-0.119, abs=0.005)
        assert {"frames", "late_frames", "worst_lateness_ms", "real_time_factor"} <= set(latest["pacing"])
        assert latest["link"]["connected"] and latest["link"]["actuator_messages"] == 1
        # truth/status: about 5 a wall second beside some 250 truth samples, saying what truth/state says
        assert 7 <= len(statuses) <= 12, len(statuses)
        for _, payload in statuses:
            jsonschema.validate(payload, STATUS_SCHEMA)
        last_status = statuses[-1][1]
        assert (last_status["status"], last_status["mode"]) == (latest["status"], latest["mode"])
        assert last_status["faults"] == latest["faults"]
        assert last_status["link"]["actuator_messages"] == 1
        measured = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])
        assert last_status["truth_rate_hz"] == pytest.approx(measured, rel=0.25)

        config = ask(session, "tethersim/drone1/truth/config")
        assert config["config"]["tether"]["links"] == 20 and config["running"]["tether_attached"]

        answer = ask(session, "tethersim/drone1/command/fault", json.dumps({"fault": "motor", "motor": 1}))
        assert answer["accepted"], answer
        truth.wait_for(lambda p: p["motors"]["health"][0] == 0.0 and p["faults"]["motor_health"][0] == 0.0)
        refused = ask(
            session, "tethersim/drone1/command/fault", json.dumps({"fault": "motor", "motor": "one"})
        )
        assert not refused["accepted"] and "'motor'" in refused["message"]

        session.put("tethersim/drone1/command/wind", json.dumps({"mean": [2.0, 0.0, 0.0]}))
        truth.wait_for(lambda p: p["wind"] == [2.0, 0.0, 0.0])
        gust = inject(server.zenoh_endpoint, "gust", "0", "3", "0", "--duration", "1")
        assert gust.returncode == 0, gust.stderr
        truth.wait_for(lambda p: p["wind"][0] == 2.0 and p["wind"][1] > 1.0)  # the gust blows east on top

        lost = inject(server.zenoh_endpoint, "gps-loss", "--duration", "30")
        assert lost.returncode == 0 and json.loads(lost.stdout)["accepted"], lost.stderr
        truth.wait_for(lambda p: p["faults"]["gps_outage"])
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not any(
            m.fix_type == 1 for m in ap.received.get("HIL_GPS", [])
        ):
            time.sleep(0.05)
        assert any(m.fix_type == 1 and m.satellites_visible == 0 for m in ap.received["HIL_GPS"])

        snag = inject(server.zenoh_endpoint, "snag", "--node", "10")
        assert snag.returncode == 0, snag.stderr
        snagged = truth.wait_for(lambda p: p["tether"]["snagged"])
        assert snagged["tether"]["links"] == 10 and snagged["faults"]["tether"] == "snagged"
        broken = inject(server.zenoh_endpoint, "break")
        assert broken.returncode == 0, broken.stderr
        detached = truth.wait_for(lambda p: not p["tether"]["attached"])
        assert detached["faults"]["tether"] == "broken" and detached["tether"]["nodes"] == [
            detached["position"]
        ]
        assert inject(server.zenoh_endpoint, "break").returncode == 0  # accepted, then refused when applied
        truth.wait_for(lambda p: any("rejected tether_break" in e["text"] for e in p["events"]))
        subscriber.undeclare()
        status_subscriber.undeclare()
        assert server.alive()
    finally:
        stop.set()
        session.close()
        assert server.stop() == 0, server.log


def test_inject_without_a_server_says_so(tmp_path):
    from sitl_helpers import free_port

    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "sitl.fault_cli",
            "--connect",
            f"tcp/127.0.0.1:{free_port()}",
            "--timeout",
            "1",
            "gps-restore",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "tethersim sim inject" in result.stderr
