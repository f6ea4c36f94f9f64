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
            disarmed = list(sim.actuators)
        assert len(disarmed) > 100
        # Exactly one answer per frame, stamped with that frame's time, lockstep flag set.
        times = [t for t, _ in disarmed]
        assert len(set(times)) == len(times)
        assert all(m.time_usec == t for t, m in disarmed)
        assert all(m.flags & 1 for _, m in disarmed)
        assert all(m.mode == 0 and not any(m.controls) for _, m in disarmed)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with sim.lock:
                armed = [m for _, m in sim.actuators if m.mode & 128]
            if len(armed) > 50:
                break
            time.sleep(0.05)
        assert all(m.mode == 1 | 128 for m in armed)
        assert all(0.0 < m.controls[0] <= 1.0 and m.controls[4] == 0.0 for m in armed)  # idle spin, 4 motors
        frames_before = sim.sensor_frames
        with sim.lock:
            answered = len(sim.actuators)
        assert frames_before - answered <= 1  # lockstep: the server never ran ahead
        # Server restart: drop the connection; the autopilot reconnects and disarms (time restarted).
        sim.loop.time_usec = 1_000_000
        connections = sim.connections
        sim.lockstep_timeout = 0.01  # the fake server treats the next short silence as a fault and drops
        deadline = time.monotonic() + 15
        while sim.connections == connections and time.monotonic() < deadline:
            time.sleep(0.05)
        sim.lockstep_timeout = 2.0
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
        flying = gcs.wait(lambda m: m.alt > 0, ("GPS_RAW_INT",), 10.0, "GPS")
        home = gcs.wait(lambda m: True, ("HOME_POSITION",), 10.0, "home")
        assert flying.alt * 1e-3 > home.altitude * 1e-3 + 1.5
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
