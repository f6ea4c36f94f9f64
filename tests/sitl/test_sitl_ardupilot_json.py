"""`tethersim sim --protocol ardupilot-json` driven by a JSON SITL client written in this test from
ArduPilot's documented format (libraries/SITL/examples/JSON/readme.md), not from the server's code:
servo packets `<HHI16H` (magic 18458, frame_rate, frame_count, pwm us) or `<HHI32H` (magic 29569) over
UDP, answered by one JSON line with timestamp, imu.gyro, imu.accel_body, position, velocity and an
attitude.
"""

from __future__ import annotations

import json
import socket
import struct
import time

import numpy as np
import pytest
from sitl_helpers import ServerProcess
from test_sitl_zenoh import TruthLog, ask, client_session

pytestmark = pytest.mark.integration

G = 9.796  # the configured gravity (Table 1)
RATE = 400  # ArduCopter's default SIM_RATE_HZ / loop rate
REQUIRED = ("timestamp", "imu", "position", "velocity")


class JsonSitlClient:
    """What ArduPilot's SIM_JSON does on its side: send servos, read the newest JSON line back."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.server = ("127.0.0.1", port)

    def send(self, frame_count: int, pwm: list[int], frame_rate: int = RATE, channels: int = 16) -> None:
        pwm = pwm + [0] * (channels - len(pwm))
        magic = 18458 if channels == 16 else 29569
        self.sock.sendto(struct.pack(f"<HHI{channels}H", magic, frame_rate, frame_count, *pwm), self.server)

    def receive(self, timeout: float = 10.0) -> dict | None:
        self.sock.settimeout(timeout)
        try:
            data, _ = self.sock.recvfrom(65536)
        except TimeoutError:
            return None
        lines = [line for line in data.decode().split("\n") if line.strip()]
        assert len(lines) == 1, data
        return json.loads(lines[0])

    def step(self, frame_count: int, pwm: list[int], **kwargs) -> dict:
        self.send(frame_count, pwm, **kwargs)
        answer = self.receive()
        assert answer is not None, f"no answer to frame {frame_count}"
        return answer

    def close(self) -> None:
        self.sock.close()


def test_rest_lockstep_repeat_reset_and_climb_on_full_pwm(tmp_path):
    server = ServerProcess(tmp_path, "--protocol", "ardupilot-json", "--noise-free", zenoh=True)
    session = client_session(server.zenoh_endpoint)
    truth = TruthLog()
    subscriber = session.declare_subscriber("tethersim/drone1/truth/state", truth)
    client = JsonSitlClient(server.port)
    try:
        # Rest: motors at 1000 us, one second at 400 Hz. The accelerometer reads -g on body z.
        rest = [client.step(k, [1000] * 4) for k in range(1, RATE + 1)]
        for answer in rest:
            assert all(key in answer for key in REQUIRED)
            assert "quaternion" in answer or "attitude" in answer
        times = np.array([a["timestamp"] for a in rest])
        assert np.allclose(np.diff(times), 1.0 / RATE)
        accel = np.array([a["imu"]["accel_body"] for a in rest[-100:]])
        assert accel.mean(axis=0) == pytest.approx([0.0, 0.0, -G], abs=0.02)
        assert np.abs(np.array([a["imu"]["gyro"] for a in rest[-100:]])).max() < 1e-3
        assert rest[-1]["quaternion"] == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-3)
        rest_z = rest[-1]["position"][2]
        assert -0.2 < rest_z < 0.0  # the centre of mass on its gear, just above the ground (NED z up < 0)
        assert rest[-1]["rng_1"] == pytest.approx(-rest_z, abs=1e-6)  # optional rangefinder, downward

        # Lockstep: the same frame_count again is answered again, unchanged (nothing stepped).
        again = client.step(RATE, [2000] * 4)
        assert again == rest[-1]
        # A new count steps exactly 1 / frame_rate, whatever the pace of the packets.
        time.sleep(0.3)
        nxt = client.step(RATE + 1, [1000] * 4)
        assert nxt["timestamp"] == pytest.approx(rest[-1]["timestamp"] + 1.0 / RATE, abs=1e-9)

        # Climb on full PWM: one second at 2000 us lifts the vehicle well clear of the ground.
        climb = [client.step(k, [2000] * 4) for k in range(RATE + 2, 2 * RATE + 2)]
        heights = -np.array([a["position"][2] for a in climb])
        assert heights[-1] > 1.0 and np.all(np.diff(heights[RATE // 4 :]) > 0)
        assert climb[-1]["velocity"][2] < -1.0  # moving up (NED)
        assert min(climb[-1]["motor"]["rpm"]) > 0.9 * 1100 * 60 / (2 * np.pi)

        # Zenoh truth follows the same world (its height, and the status of a running lockstep).
        state = truth.wait_for(lambda p: -p["position"][2] > 1.0 and p["tether"]["attached"], 10.0)
        assert state["status"] == "running" and state["pacing"]["lockstep"]

        # Faults work as with PX4's protocol: a wind command shows in the apparent wind.
        wind = json.dumps({"fault": "wind", "mean": [6, 0, 0]})
        verdict = ask(session, "tethersim/drone1/command/fault", wind)
        assert verdict["accepted"], verdict
        windy = [client.step(k, [1000] * 4) for k in range(2 * RATE + 2, 2 * RATE + 42)]
        assert windy[-1]["windvane"]["speed"] > 3.0

        # A smaller frame_count: ArduPilot restarted. The world starts again from rest at time 0.
        reset = client.step(1, [1000] * 4)
        assert reset["timestamp"] == pytest.approx(1.0 / RATE, abs=1e-9)
        assert reset["position"] == pytest.approx(rest[0]["position"], abs=1e-9)
        assert reset["velocity"] == pytest.approx(rest[0]["velocity"], abs=1e-9)

        # 32-channel packets (SERVO_32_ENABLE) are served the same way.
        wide = client.step(2, [1000] * 4, channels=32)
        assert wide["timestamp"] == pytest.approx(2.0 / RATE, abs=1e-9)
    finally:
        client.close()
        subscriber.undeclare()
        session.close()
        assert server.stop() == 0, server.log
    summary = json.loads(server.summary.read_text())
    assert summary["protocol"] == "ardupilot-json"
    assert summary["repeated_frames"] == 1 and summary["world_resets"] == 1


def test_malformed_servo_packets_are_counted_and_ignored(tmp_path):
    server = ServerProcess(tmp_path, "--protocol", "ardupilot-json", "--noise-free")
    client = JsonSitlClient(server.port)
    try:
        first = client.step(1, [1000] * 4)
        bad = [
            struct.pack("<HHI16H", 12345, RATE, 2, *([1000] * 16)),  # wrong magic
            struct.pack("<HHI16H", 18458, RATE, 2, *([1000] * 16))[:20],  # short
            struct.pack("<HHI32H", 18458, RATE, 2, *([1000] * 32)),  # 16-channel magic, 32 channels
            struct.pack("<HHI16H", 18458, RATE, 2, *([1500, 65000, 1500, 1500] + [0] * 12)),  # absurd PWM
            struct.pack("<HHI16H", 18458, RATE, 2, *([5] * 16)),  # absurd PWM, small
            struct.pack("<HHI16H", 18458, 0, 2, *([1000] * 16)),  # frame_rate 0
            b"",
            b"\xff" * 3,
        ]
        for packet in bad:
            client.sock.sendto(packet, client.server)
        assert client.receive(timeout=0.5) is None, "a malformed packet must not be answered"
        assert server.alive()
        after = client.step(2, [1000] * 4)  # the next good packet is served as if nothing happened
        assert after["timestamp"] == pytest.approx(first["timestamp"] + 1.0 / RATE, abs=1e-9)
    finally:
        client.close()
        assert server.stop() == 0, server.log
    summary = json.loads(server.summary.read_text())
    assert summary["bad_packets"] == {
        "wrong_magic": 1,
        "wrong_length": 4,
        "bad_frame_rate": 1,
        "absurd_pwm": 2,
    }, summary
    assert "servo packet from" in server.log and "ignored" in server.log
