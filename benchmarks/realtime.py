"""Real-time pacing of the physics server: how late its frames go out, and whether it drifts.

Why: without lockstep the server paces frames to absolute wall-clock deadlines (frame k due at
start + k x 4 ms), so one late frame must not shift the next and simulated time minus wall time must
stay bounded. Floors: 99th percentile of frame lateness below 1 ms, no drift beyond 5 ms, over 60 s.
Drift is measured as the change of the mean offset (simulated minus wall time) from the first second
to the last, so it shows accumulation; a single late frame shows in the lateness figures instead.

The server runs as a real process for --duration simulated seconds at real time (`--no-lockstep`); a
pymavlink autopilot answers every frame, as a real-time autopilot would. The lateness figures are the
server's own (its pacer records every frame against its deadline); they arrive in its --summary file.

Run:  .venv/bin/python benchmarks/realtime.py [--duration 60] [--preset field] [--json FILE] [--strict]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from scenarios.ports import free_port  # noqa: E402  (children bind it: below the ephemeral range)

P99_FLOOR_MS = 1.0
DRIFT_FLOOR_MS = 5.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="simulated (= wall) seconds")
    parser.add_argument("--preset", default="field", choices=["field", "paper"])
    parser.add_argument("--no-zenoh", action="store_true")
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=0,
        metavar="PRIO",
        help="pass --realtime-priority PRIO to the server (SCHED_FIFO; 0: normal scheduling)",
    )
    parser.add_argument("--json", type=Path, help="write the figures here")
    parser.add_argument("--strict", action="store_true", help="exit 1 if a floor is missed")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        summary = Path(tmp) / "summary.json"
        port = free_port()
        command = [
            sys.executable,
            "-m",
            "sitl.server_main",
            "--port",
            str(port),
            "--no-lockstep",
            "--preset",
            args.preset,
            "--duration",
            str(args.duration),
            "--summary",
            str(summary),
            "--run-dir",
            tmp,
            "--log-level",
            "WARNING",
        ]
        if args.realtime_priority:
            command += ["--realtime-priority", str(args.realtime_priority)]
        command += ["--no-zenoh"] if args.no_zenoh else ["--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
        proc = subprocess.Popen(
            command, cwd=REPO, stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1")
        )
        threading.Thread(target=lambda: [None for _ in proc.stderr], daemon=True).start()
        deadline = time.monotonic() + 180.0
        while True:
            try:
                sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("the server did not start") from None
                time.sleep(0.05)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        reader = mavlink.MAVLink(None)
        controls = [0.0] * 16
        frames = 0
        sock.settimeout(10.0)
        try:
            while True:
                data = sock.recv(65536)
                if not data:
                    break
                for msg in reader.parse_buffer(data) or []:
                    if msg.get_type() == "HIL_SENSOR":
                        frames += 1
                        sock.sendall(
                            mav.hil_actuator_controls_encode(msg.time_usec, controls, 129, 0).pack(mav)
                        )
        except (ConnectionResetError, TimeoutError):
            pass
        proc.wait(60)
        result = json.loads(summary.read_text())

    pacing = result["pacing"]
    p99, p999, worst = pacing["lateness_p99_ms"], pacing["lateness_p999_ms"], pacing["worst_lateness_ms"]
    drift = abs(pacing["drift_ms"])
    scheduling = f"SCHED_FIFO {args.realtime_priority}" if args.realtime_priority else "normal scheduling"
    print(
        f"real time, {args.preset} preset, {args.duration:g} s, Zenoh {'off' if args.no_zenoh else 'on'}, "
        f"{scheduling}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}"
    )
    print(
        f"  frames {pacing['paced_frames']} (autopilot saw {frames}), late (> 1 ms) {pacing['late_frames']}, "
        f"clock restarts {pacing['rebases']}"
    )
    print(
        f"  lateness p50 {pacing['lateness_p50_ms']:.2f} ms, p99 {p99:.2f} ms (floor {P99_FLOOR_MS:g}), "
        f"p99.9 {p999:.2f} ms, worst {worst:.2f} ms (10 us bins)"
    )
    print(
        f"  drift (mean simulated - wall, last second minus first): {pacing['drift_ms']:+.3f} ms "
        f"(floor {DRIFT_FLOOR_MS:g}); largest single offset {pacing['worst_offset_ms']:.2f} ms; "
        f"overall real-time factor {result['real_time_factor_overall']:.5f}"
    )
    ok = p99 < P99_FLOOR_MS and drift < DRIFT_FLOOR_MS and pacing["rebases"] == 0
    print("  floors:", "met" if ok else "MISSED")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0 if ok or not args.strict else 1


if __name__ == "__main__":
    sys.exit(main())
