"""`tethersim telemetry list|echo|hz|record|replay` as a user runs them, against a real truth publisher."""

from __future__ import annotations

import json
import re
import subprocess
import threading
import time

import pytest
import zenoh
from telemetry_procs import FAKE_VEHICLE, ROOT, TETHERSIM, Collector, free_port, peer_session, wait_for

from sitl.telemetry import cli as telemetry_cli

pytestmark = pytest.mark.integration

VEHICLE = FAKE_VEHICLE
TRUTH = f"tethersim/{VEHICLE}/truth/state"


@pytest.fixture(scope="module")
def endpoint(fake_stack):
    """The shared stand-in stack's Zenoh endpoint, once its truth is flowing."""
    with peer_session(connect=fake_stack["endpoint"]) as session:
        collector = Collector(session, TRUTH)
        assert wait_for(lambda: collector.count(TRUTH) > 0, 30.0), "the truth publisher did not start"
        collector.close()
    return fake_stack["endpoint"]


def telemetry(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run([*TETHERSIM, "telemetry", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def test_echo_prints_one_json_per_line(endpoint):
    result = telemetry("echo", "tethersim/*/truth/state", "--count", "3", "--with-key", "--connect", endpoint)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert len(lines) == 3
    rows = [json.loads(line) for line in lines]
    assert all(r["key"] == TRUTH and r["payload"]["schema"] == "tethersim.truth.state/1" for r in rows)
    assert rows[0]["payload"]["time"] < rows[1]["payload"]["time"] < rows[2]["payload"]["time"]
    assert rows[0]["t"] <= rows[1]["t"] <= rows[2]["t"]


def test_echo_prints_the_bare_payload_by_default(endpoint):
    result = telemetry("echo", TRUTH, "--count", "1", "--connect", endpoint)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["schema"] == "tethersim.truth.state/1"


def test_get_asks_a_queryable(endpoint):
    result = telemetry("get", f"tethersim/{VEHICLE}/truth/config", "--connect", endpoint)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout) == {"fake": True, "vehicle": VEHICLE}  # what the fake server answers
    nobody = telemetry("get", "tethersim/nobody/status", "--timeout", "1", "--connect", endpoint)
    assert nobody.returncode == 1 and "no queryable answered" in nobody.stderr


def test_hz_reports_the_publishing_rate(endpoint):
    result = telemetry("hz", TRUTH, "--count", "2", "--period", "0.7", "--connect", endpoint)
    assert result.returncode == 0, result.stderr
    reports = [line for line in result.stdout.splitlines() if "average rate" in line]
    assert len(reports) == 2
    rate = float(reports[-1].split("average rate:")[1].split("Hz")[0])
    assert 90.0 < rate < 160.0  # the publisher runs at 125 Hz


def test_list_shows_keys_rates_and_queryables(endpoint):
    result = telemetry("list", "--duration", "1.5", "--connect", endpoint)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    rows = {line.split()[0]: line.split() for line in lines if line.startswith("tethersim/")}
    assert float(rows[TRUTH][1]) > 80.0
    assert f"queryable: tethersim/{VEHICLE}/truth/config" in result.stdout or \
        "queryable: tethersim/*/truth/config" in result.stdout


def test_record_then_replay_with_original_timing(endpoint, tmp_path):
    path = tmp_path / "run.jsonl"
    result = telemetry("record", str(path), "--duration", "1.5", "--connect", endpoint)
    assert result.returncode == 0, result.stderr
    everything = [json.loads(line) for line in path.read_text().splitlines()]
    assert all(set(r) == {"t", "key", "payload"} for r in everything)
    assert f"tethersim/{VEHICLE}/mavlink/ATTITUDE" in {r["key"] for r in everything}  # all keys by default
    rows = [r for r in everything if r["key"] == TRUTH]
    assert len(rows) > 100 and rows[0]["payload"]["schema"] == "tethersim.truth.state/1"
    times = [r["t"] for r in rows]
    assert times == sorted(times)  # one publisher: arrival order is publication order

    # Replay under another vehicle name, beside the live one, and watch it from a separate session.
    replayed_key = "tethersim/replayed/truth/state"
    with peer_session(connect=endpoint) as session:
        collector = Collector(session, replayed_key)
        time.sleep(0.5)
        replay = telemetry("replay", str(path), "--vehicle", "replayed", "--warmup", "0.5",
                           "--connect", endpoint)
        assert replay.returncode == 0, replay.stderr
        assert wait_for(lambda: collector.count(replayed_key) >= len(rows), 5.0)
        samples = collector.by_key()[replayed_key]
        collector.close()
    assert [p["time"] for _, p in samples] == [r["payload"]["time"] for r in rows]
    recorded_span = times[-1] - times[0]
    replayed_span = samples[-1][0] - samples[0][0]
    assert replayed_span > 0.8 * recorded_span  # paced like the original, not dumped at once


def test_record_refuses_to_overwrite_and_bad_input_is_explained(tmp_path, capsys):
    """Checked before any session opens, so in-process: each error names what is wrong, nothing is lost."""
    path = tmp_path / "keep.jsonl"
    path.write_text("precious\n")
    with pytest.raises(SystemExit, match="exists"):
        telemetry_cli.main(["record", str(path), "--duration", "1"])
    assert path.read_text() == "precious\n"
    with pytest.raises(SystemExit, match="not found"):
        telemetry_cli.main(["echo", TRUTH, "--config", str(tmp_path / "nope.json5")])
    with pytest.raises(SystemExit) as bad_key:
        telemetry_cli.main(["echo", "tethersim//x"])
    assert bad_key.value.code == 2 and "invalid key expression" in capsys.readouterr().err
    garbage = tmp_path / "garbage.jsonl"
    garbage.write_text("not json\n")
    with pytest.raises(SystemExit, match="no samples"):
        telemetry_cli.main(["replay", str(garbage)])
    with pytest.raises(SystemExit, match="--count must be > 0"):
        telemetry_cli.main(["echo", TRUTH, "--count", "0"])


def test_the_router_client_example_config_reaches_a_router(tmp_path):
    """docs/zenoh-router-client.json5, its addresses pointed at a router on loopback (the second one dead)."""
    router_port, dead_port = free_port(), free_port()
    text = (ROOT / "docs" / "zenoh-router-client.json5").read_text()
    endpoints = re.findall(r'"(tcp/[0-9.]+:\d+)"', text)
    assert len(endpoints) == 2
    text = text.replace(endpoints[0], f"tcp/127.0.0.1:{router_port}").replace(endpoints[1],
                                                                              f"tcp/127.0.0.1:{dead_port}")
    config = tmp_path / "client.json5"
    config.write_text(text)
    router = zenoh.open(zenoh.Config.from_json5(json.dumps({
        "mode": "router", "listen": {"endpoints": [f"tcp/127.0.0.1:{router_port}"]},
        "scouting": {"multicast": {"enabled": False}}})))
    stop = threading.Event()

    def publish() -> None:
        n = 0
        while not stop.is_set():
            router.put("tethersim/routed/truth/state", json.dumps({"n": n}))
            n += 1
            time.sleep(0.05)

    publisher = threading.Thread(target=publish, daemon=True)
    publisher.start()
    try:
        result = telemetry("echo", "tethersim/routed/**", "--count", "2", "--config", str(config))
    finally:
        stop.set()
        publisher.join(5)
        router.close()
    assert result.returncode == 0, result.stderr
    counters = [json.loads(line)["n"] for line in result.stdout.splitlines()]
    assert len(counters) == 2 and counters[0] < counters[1]
