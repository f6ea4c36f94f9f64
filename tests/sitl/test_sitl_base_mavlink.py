"""The moving base and the winch behind one ground link, seen by a real pymavlink ground station and a
socket playing the autopilot's GCS link (which floods the link with its telemetry, as the autopilot's UDP
link does to every peer). The server runs as a process with a truck base and the winch on; a fake
autopilot drives it in lockstep."""

from __future__ import annotations

import itertools
import math
import socket
import textwrap

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from sitl_helpers import FakeAutopilot, ServerProcess

from scenarios import ports
from sitl import config as sim_config
from sitl import world
from sitl.geodesy import Geodetic, LocalFrame

pytestmark = pytest.mark.integration

CONFIG = """
    [winch]
    enabled = true
    initial_length = 3.0
    [base]
    kind = "truck"
    heading_deg = 45.0
    speed = 4.0
    start_time = 1.0
    [ground_link]
    gcs_address = "127.0.0.1:{gcs}"
    autopilot_address = "127.0.0.1:{autopilot}"
"""


def test_follow_target_and_winch_status_reach_the_gcs_and_the_autopilot(tmp_path):
    gcs_port, autopilot_port = ports.free_port(socket.SOCK_DGRAM), ports.free_port(socket.SOCK_DGRAM)
    text = textwrap.dedent(CONFIG.format(gcs=gcs_port, autopilot=autopilot_port))
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190)
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the autopilot's GCS link (udp_link)
    autopilot.bind(("127.0.0.1", autopilot_port))
    autopilot.setblocking(False)
    server = ServerProcess(tmp_path, "--lockstep", "--speed", "0", config_text=text)
    ap = FakeAutopilot(server.port)
    flight_controller = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    telemetry = flight_controller.attitude_encode(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(flight_controller)
    at_gcs, at_autopilot, acks = [], [], []
    ground_link = None
    try:
        msg = ap.next_sensor()
        end = msg.time_usec + 6_000_000
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        sent_command = False
        while msg.time_usec < end:
            ap.send_actuators(msg.time_usec, [0.0] * 4, armed=False)
            msg = ap.next_sensor()
            assert msg is not None, "the server stopped sending frames\n" + server.log
            while (m := gcs.recv_match(blocking=False)) is not None:
                at_gcs.append(m)
            while True:
                try:
                    data, ground_link = autopilot.recvfrom(65536)
                except BlockingIOError:
                    break
                at_autopilot += [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
            if ground_link is not None:
                for _ in range(20):  # the autopilot streams its telemetry to every peer, this one too
                    autopilot.sendto(telemetry, ground_link)
                if not sent_command and msg.time_usec > 3_000_000:  # it commands the winch there too
                    sent_command = True
                    command = flight_controller.command_long_encode(1, 169, mavlink.MAV_CMD_DO_WINCH, 0, 1,
                                                                    2, math.nan, 0.5, 0, 0, 0)
                    autopilot.sendto(command.pack(flight_controller), ground_link)
                    command = flight_controller.command_long_encode(101, 191, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                                                    1, 4, 0, 0, 0, 0, 0)
                    autopilot.sendto(command.pack(flight_controller), ground_link)
        acks = [m for m in at_autopilot if m.get_type() == "COMMAND_ACK"]
    finally:
        ap.close()
        assert server.stop() == 0, server.log
        gcs.close()
        autopilot.close()

    for received in (at_gcs, at_autopilot):
        targets = [m for m in received if m.get_type() == "FOLLOW_TARGET"]
        assert targets and all((m.get_srcSystem(), m.get_srcComponent()) == (101, 191) for m in targets)
        statuses = [m for m in received if m.get_type() == "WINCH_STATUS"]
        assert statuses and all((m.get_srcSystem(), m.get_srcComponent()) == (1, 169) for m in statuses)
        stamps = [m.timestamp * 1e-3 for m in targets[1:]]  # [0]: the waiting server's
        assert stamps[-1] > 5.0 and max(b - a for a, b in itertools.pairwise(stamps)) <= 0.26  # 4 Hz
    # What it reports is the truck's anchor at the message's time (base_motion, placed at tether.anchor).
    config = sim_config.from_dict({"base": {"kind": "truck", "heading_deg": 45.0, "speed": 4.0,
                                            "start_time": 1.0}, "winch": {"enabled": True}})
    motion = world.base_motion(config)
    home = config.home
    frame = LocalFrame(Geodetic(home.latitude_deg, home.longitude_deg, home.altitude_m))
    moved = 0.0
    for m in targets[1:]:
        sample = motion.sample(m.timestamp * 1e-3)
        g = frame.to_geodetic(*(float(x) for x in sample.position))
        assert abs(m.lat - g.latitude_deg * 1e7) <= 1 and abs(m.lon - g.longitude_deg * 1e7) <= 1
        assert m.alt == pytest.approx(g.altitude_m, abs=1e-3)
        assert np.allclose(m.vel, sample.velocity, atol=1e-5)
        moved = max(moved, float(np.linalg.norm(sample.velocity)))
    assert moved > 3.0  # the truck did drive
    # Commands from the autopilot's side are answered there: the winch accepts, the base refuses.
    assert [(a.command, a.result, a.get_srcSystem(), a.get_srcComponent()) for a in acks] == [
        (mavlink.MAV_CMD_DO_WINCH, mavlink.MAV_RESULT_ACCEPTED, 1, 169),
        (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_UNSUPPORTED, 101, 191)]
    later = [m for m in at_autopilot if m.get_type() == "WINCH_STATUS" and m.time_usec > 4_000_000]
    assert later and later[-1].speed > 0.3  # paying out at the commanded 0.5 m/s
