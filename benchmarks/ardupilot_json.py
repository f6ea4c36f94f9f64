"""Lockstep real-time factor of the ArduPilot JSON backend against a client that answers at once.

Why: ArduPilot's JSON SITL is the lockstep master (it blocks until each answer), so the real-time
factor the backend allows is the inverse of one round trip: a servo packet over UDP, the server's
frame (2 RK4 steps of 1.25 ms at 400 Hz frames, rotors, JSON encoding, truth), the JSON line back.
The server runs as a real process (`python -m sitl.server_main --protocol ardupilot-json`); the
client here sends ArduPilot's documented servo packet (`<HHI16H`, magic 18458) at 400 Hz frames with
hover PWM and parses each JSON answer, as SIM_JSON does.

Run:  .venv/bin/python benchmarks/ardupilot_json.py [--seconds 20] [--no-zenoh] [--preset field] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RATE = 400  # ArduCopter's default SIM_RATE_HZ
HOVER_PWM = 1550


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(preset: str, zenoh: bool, summary: Path) -> tuple[subprocess.Popen, int]:
    port = free_port()
    command = [
        sys.executable, "-m", "sitl.server_main", "--protocol", "ardupilot-json", "--port", str(port),
        "--preset", preset, "--summary", str(summary), "--run-dir", str(summary.parent),
        "--log-level", "INFO",
    ]
    command += ["--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"] if zenoh else ["--no-zenoh"]
    proc = subprocess.Popen(command, cwd=REPO, stderr=subprocess.PIPE, text=True)
    for line in proc.stderr:
        if "listening for the autopilot" in line:
            break
    else:
        raise RuntimeError("the server did not start")
    return proc, port


def fly(port: int, seconds: float) -> dict:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(10.0)
    server = ("127.0.0.1", port)

    def step(count: int) -> dict:
        sock.sendto(struct.pack("<HHI16H", 18458, RATE, count, *([HOVER_PWM] * 4 + [0] * 12)), server)
        data, _ = sock.recvfrom(65536)
        return json.loads(data)

    count = 1
    for _ in range(RATE):  # 1 s warm-up (and the vehicle lifts off its gear)
        step(count)
        count += 1
    windows = []
    start_wall = time.perf_counter()
    start_sim = step(count)["timestamp"]
    count += 1
    for _ in range(int(seconds)):
        wall0 = time.perf_counter()
        for _ in range(RATE):
            answer = step(count)
            count += 1
        windows.append(1.0 / (time.perf_counter() - wall0))
    total_wall = time.perf_counter() - start_wall
    sim = answer["timestamp"] - start_sim
    sock.close()
    return {
        "real_time_factor": sim / total_wall,
        "median_window": statistics.median(windows),
        "best_window": max(windows),
        "wall_per_frame_us": total_wall / (count - RATE - 1) * 1e6,
        "frames": count - 1,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds to time (default 20)")
    parser.add_argument("--preset", default="field", help="server preset (default field, n = 20 tether)")
    parser.add_argument("--no-zenoh", action="store_true", help="run the server without Zenoh")
    parser.add_argument("--json", type=Path, help="write the figures here as JSON")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        summary = Path(tmp) / "summary.json"
        proc, port = start_server(args.preset, not args.no_zenoh, summary)
        try:
            figures = fly(port, args.seconds)
        finally:
            proc.terminate()
            proc.wait(30)
        server = json.loads(summary.read_text())
    figures["server_cpu_per_frame_us"] = server["cpu_time_s"] / max(1, server["frames"]) * 1e6
    figures["preset"] = args.preset
    figures["zenoh"] = not args.no_zenoh
    print(
        f"ArduPilot JSON lockstep, {args.preset} preset, 400 Hz frames, "
        f"zenoh {'on' if figures['zenoh'] else 'off'}: "
        f"{figures['real_time_factor']:.1f}x real time (median 1 s window {figures['median_window']:.1f}x, "
        f"best {figures['best_window']:.1f}x), {figures['wall_per_frame_us']:.0f} us per round trip, "
        f"server CPU {figures['server_cpu_per_frame_us']:.0f} us per frame"
    )
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
