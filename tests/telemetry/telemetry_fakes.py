"""Stand-ins for the stack, real on the wire: a pymavlink UDP "vehicle" and a Zenoh truth publisher.

Run as scripts (so a test can kill and restart them):
    python telemetry_fakes.py vehicle --port PORT [--system-id 1]
    python telemetry_fakes.py truth --listen tcp/127.0.0.1:PORT [--vehicle NAME] [--hz 125]

The vehicle binds a UDP port as the autopilot's GCS link does, answers whoever sends it a valid
MAVLink packet, and streams STREAM_RATES. The truth publisher uses the physics server's own payload
code (sitl.truth) and publisher (sitl.zenoh_link.TruthChannel) on a real model, moving the vehicle
and tether along a slow, known path instead of integrating the dynamics.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from pymavlink.dialects.v20 import common as mavlink

# Hz of each message the fake vehicle streams (PX4-like; fast enough to measure in a few seconds).
STREAM_RATES = {"HEARTBEAT": 1.0, "ATTITUDE": 20.0, "LOCAL_POSITION_NED": 10.0,
                "POSITION_TARGET_LOCAL_NED": 5.0, "SYS_STATUS": 2.0, "NAMED_VALUE_FLOAT": 4.0}
PX4_AUTO_LOITER = (4 << 16) | (3 << 24)
PEER_TIMEOUT_S = 10.0


def _messages(mav: mavlink.MAVLink, name: str, t: float, boot_ms: int) -> list:
    """One message of stream `name` at time t (s since start): values move so a viewer sees change."""
    if name == "HEARTBEAT":
        armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if t > 2.0 else 0
        return [mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                     mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed, PX4_AUTO_LOITER,
                                     mavlink.MAV_STATE_ACTIVE)]
    if name == "ATTITUDE":
        return [mav.attitude_encode(boot_ms, 0.05 * math.sin(t), 0.04 * math.cos(t), 0.1 * t % math.pi,
                                    0.0, 0.0, 0.1)]
    if name == "LOCAL_POSITION_NED":
        return [mav.local_position_ned_encode(boot_ms, 0.3 * math.sin(0.5 * t), 0.0,
                                              -(2.0 + 0.5 * math.sin(t)), 0.0, 0.0, -0.5 * math.cos(t))]
    if name == "POSITION_TARGET_LOCAL_NED":
        return [mav.position_target_local_ned_encode(boot_ms, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                     0.0, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0)]
    if name == "SYS_STATUS":
        return [mav.sys_status_encode(0x2F, 0x2F, 0x2F, 250, 16000, -1, -1, 0, 0, 0, 0, 0, 0)]
    if name == "NAMED_VALUE_FLOAT":
        # NaN on purpose: the mirror must publish it as null.
        return [mav.named_value_float_encode(boot_ms, b"TET_TENS", float("nan") if int(t) % 2 else 1.5)]
    raise KeyError(name)


def run_vehicle(port: int, system_id: int) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.005)
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=1)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    peers: dict[tuple[str, int], float] = {}
    start = time.monotonic()
    due = {name: start for name in STREAM_RATES}
    while True:
        now = time.monotonic()
        try:
            data, address = sock.recvfrom(65536)
            if any(m.get_type() == "HEARTBEAT" for m in parser.parse_buffer(data) or []):
                peers[address] = now
        except (TimeoutError, BlockingIOError):
            pass
        except OSError:
            pass
        peers = {a: seen for a, seen in peers.items() if now - seen < PEER_TIMEOUT_S}
        for name, hz in STREAM_RATES.items():
            if now < due[name]:
                continue
            due[name] += 1.0 / hz
            for msg in _messages(mav, name, now - start, int((now - start) * 1000)):
                packet = msg.pack(mav)
                for address in peers:
                    sock.sendto(packet, address)


def run_truth(listen: str, vehicle: str, hz: float) -> None:
    import numpy as np

    from sitl import config, truth, truth_status, world
    from sitl.zenoh_link import TruthChannel, open_session
    from vehicle_model import initial

    cfg = config.load()
    model = world.build_model(cfg)
    base = initial.hanging(model, np.array([0.0, 0.0, -2.0]))  # not settled: the path below sets the shape
    session = open_session(config.ZenohConfig(mode="peer", listen=(listen,), connect=()))
    channel = TruthChannel(session, vehicle, lambda: json.dumps({"fake": True, "vehicle": vehicle}))
    running = [True]
    signal.signal(signal.SIGTERM, lambda *_: running.__setitem__(0, False))
    start = time.monotonic()
    n = 0
    try:
        while running[0]:
            t = n / hz
            s = base
            s.position = np.array([0.3 * math.sin(0.5 * t), 0.0, -(2.0 + 0.5 * math.sin(t))])
            tilt = 1.4 + 0.05 * math.sin(0.7 * t)  # rad from down: the tether reaches out, above the ground
            s.link_directions = np.tile([math.sin(tilt), 0.0, math.cos(tilt)], (model.links, 1))
            s.link_rates = np.zeros((model.links, 3))
            s.time = t
            commands = np.full(4, 0.6 + 0.05 * math.sin(t))
            snap = truth.Snapshot(int(t * 1e6), s, 8.0, np.zeros(3), commands, commands, 8.0 * commands ** 2,
                                  np.ones(4), np.zeros(3))
            run = truth.RunStatus("running", "", "realtime", {"real_time_factor": 1.0, "late_frames": 0})
            tether = truth.TetherStatus(attached=True, original_links=model.links)
            payload = truth.state_payload(vehicle, model, snap, tether, run, (47.0, 8.0, 400.0))
            channel.publish(json.dumps(payload), (run.status, run.mode),
                            lambda rate, t=t, run=run: truth_status.status_payload(vehicle, t, run, rate))
            n += 1
            delay = start + n / hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    finally:
        channel.close()
        session.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="what", required=True)
    v = sub.add_parser("vehicle")
    v.add_argument("--port", type=int, required=True)
    v.add_argument("--system-id", type=int, default=1)
    t = sub.add_parser("truth")
    t.add_argument("--listen", required=True)
    t.add_argument("--vehicle", default="drone1")
    t.add_argument("--hz", type=float, default=125.0)
    args = ap.parse_args()
    if args.what == "vehicle":
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
        run_vehicle(args.port, args.system_id)
    else:
        run_truth(args.listen, args.vehicle, args.hz)


if __name__ == "__main__":
    main()
