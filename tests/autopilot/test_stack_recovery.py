"""The simulator link: lockstep framing against a small fake server, and recovery from a killed
autopilot against the real one."""

import math
import time

import pytest
from fake_sim import FakeSimulator
from stack_procs import Gcs, Stack, free_port, mavutil

pytestmark = pytest.mark.integration
M = mavutil.mavlink


def test_one_actuator_message_per_sensor_frame_and_reconnect(tmp_path):
    import subprocess

    from stack_procs import ROOT, TETHERSIM

    sim = FakeSimulator()
    sim.start()
    gcs_remote = free_port()
    proc = subprocess.Popen(
        [
            *TETHERSIM,
            "autopilot",
            "--sim",
            f"127.0.0.1:{sim.port}",
            "--gcs-port",
            "0",
            "--api-port",
            "0",
            "--gcs-remote",
            f"127.0.0.1:{gcs_remote}",
            "--api-remote",
            f"127.0.0.1:{free_port()}",
            "--log-level",
            "WARNING",
        ],
        cwd=ROOT,
    )
    gcs = Gcs(gcs_remote)
    try:
        gcs.connect()
        with sim.lock:
            answers, sent = list(sim.actuators), list(sim.sent_times)
        assert len(answers) > 100 and sim.lockstep_since > 0
        # Every answer is stamped with a frame that was sent, no frame is answered twice, and once
        # in lockstep every frame is answered (the last may still be in flight).
        stamps = [m.time_usec for m in answers]
        assert len(set(stamps)) == len(stamps) and set(stamps) <= set(sent)
        in_lockstep = [t for t in sent if t >= sim.lockstep_since]
        assert len(set(in_lockstep) - set(stamps)) <= 1
        assert all(m.flags & 1 for m in answers)
        assert all(m.mode == 0 and not any(m.controls) for m in answers)  # disarmed: motors off
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 10
        armed = []
        while len(armed) <= 50 and time.monotonic() < deadline:
            with sim.lock:
                armed = [m for m in sim.actuators if m.mode & 128]
            time.sleep(0.05)
        assert len(armed) > 50
        assert all(m.mode == 1 | 128 for m in armed)
        assert all(0.0 < m.controls[0] <= 1.0 and m.controls[4] == 0.0 for m in armed)  # idle spin, 4 motors
        # Server restart: the connection drops and time starts over; the autopilot reconnects, disarmed.
        connections = sim.connections
        sim.drop()
        deadline = time.monotonic() + 15
        while sim.connections == connections and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sim.connections > connections
        gcs.wait_disarmed(10.0)
    finally:
        gcs.close()
        proc.terminate()
        proc.wait(10)
        sim.stop()


def test_killed_autopilot_the_server_stops_the_motors_and_a_restart_flies_again(tmp_path):
    stack = Stack(tmp_path)
    gcs = Gcs(stack.gcs_remote)
    try:
        gcs.connect()
        gcs.take_off(math.nan)  # MIS_TAKEOFF_ALT, 2.5 m
        home = gcs.wait(lambda m: True, ("HOME_POSITION",), 10.0, "home")
        # Flying: a GPS fix 1.5 m above home (the first fix after the take-off can still read lower: the
        # receiver's lag and its vertical noise at the 2.5 m take-off altitude).
        flying = gcs.wait(lambda m: m.alt > home.altitude + 1500, ("GPS_RAW_INT",), 10.0, "GPS 1.5 m up")
        stack.kill_autopilot()
        time.sleep(2.0)  # the server goes on alone: motors stopped, the vehicle falls and lands
        assert stack.sim.poll() is None
        stack.start_autopilot()
        gcs.texts.clear()
        gcs.connect()
        gcs.wait_landed(20.0)
        gcs.wait_disarmed(10.0)
        landed = gcs.wait(
            lambda m: m.time_usec > flying.time_usec, ("GPS_RAW_INT",), 10.0, "GPS after restart"
        )
        assert landed.alt * 1e-3 < home.altitude * 1e-3 + 1.0  # the same simulation, vehicle down
        gcs.take_off(math.nan)
        again = gcs.wait(lambda m: m.relative_alt > 2000, ("GLOBAL_POSITION_INT",), 30.0, "flying again")
        assert again.relative_alt < 3000
    finally:
        gcs.close()
        stack.stop()
