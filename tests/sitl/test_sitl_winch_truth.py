"""The winch on Zenoh truth: deployed length, mode, drum speed and tension, from a real server process,
validated against the truth schema; a DO_WINCH from a real pymavlink socket shows up in truth."""

from __future__ import annotations

import textwrap
import time

import jsonschema
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from sitl_helpers import FakeAutopilot, ServerProcess, free_port
from test_sitl_zenoh import SCHEMA, TruthLog, client_session

pytestmark = pytest.mark.integration


def test_truth_carries_the_winch_and_follows_a_winch_command(tmp_path):
    winch_port, gcs_port = free_port(), free_port()
    config = textwrap.dedent(f"""
        [winch]
        enabled = true
        initial_length = 4.0
        [ground_link]
        port = {winch_port}
        gcs_address = "127.0.0.1:{gcs_port}"
    """)
    server = ServerProcess(tmp_path, "--lockstep", "--speed", "0", config_text=config, zenoh=True)
    session = client_session(server.zenoh_endpoint)
    winch = mavutil.mavlink_connection(f"udpout:127.0.0.1:{winch_port}", source_system=255)
    try:
        truth = TruthLog()
        subscriber = session.declare_subscriber("tethersim/drone1/truth/state", truth)
        time.sleep(1.0)  # the subscriber meets the server's publisher
        ap = FakeAutopilot(server.port)

        def run(seconds: float) -> None:
            msg = ap.next_sensor()
            end = msg.time_usec + round(seconds * 1e6)
            while msg.time_usec < end:
                ap.send_actuators(msg.time_usec, [0.0] * 4, armed=False)
                msg = ap.next_sensor()
                assert msg is not None, server.log
            ap.pending.insert(0, msg)

        run(2.0)
        first = truth.wait_for(lambda p: p["status"] == "running" and p["time"] > 1.5)
        jsonschema.validate(first, SCHEMA)
        w = first["tether"]["winch"]
        assert w["mode"] == "tension" and not w["braking"]
        # The deployed length is the tether's: links of 0.5 m and a last one that varies.
        assert first["tether"]["length_m"] == pytest.approx(w["deployed_length_m"], abs=1e-9)
        assert len(first["tether"]["nodes"]) == first["tether"]["links"] + 1

        winch.mav.command_long_send(1, mavlink.MAV_COMP_ID_WINCH, mavlink.MAV_CMD_DO_WINCH, 0, 1,
                                    mavlink.WINCH_RATE_CONTROL, 0.0, 0.8, 0, 0, 0)
        ack = None
        deadline = time.monotonic() + 20.0
        while ack is None and time.monotonic() < deadline:
            run(0.05)
            ack = winch.recv_match(type="COMMAND_ACK", blocking=False)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        switched = truth.wait_for(lambda p: p["tether"]["winch"]["mode"] == "rate")
        mark, before = switched["time"], switched["tether"]["winch"]["deployed_length_m"]
        run(2.0)
        later = truth.wait_for(lambda p: p["time"] > mark + 1.5)
        jsonschema.validate(later, SCHEMA)
        w = later["tether"]["winch"]
        assert w["speed_m_s"] == pytest.approx(0.8, abs=0.03)
        paid = w["deployed_length_m"] - before
        assert 0.4 * (later["time"] - mark) < paid <= 0.8 * (later["time"] - mark) + 0.01
        assert later["tether"]["links"] > switched["tether"]["links"]  # links split off at the drum
        subscriber.undeclare()
    finally:
        winch.close()
        session.close()
        server.stop()
