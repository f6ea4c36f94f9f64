"""Failsafes against faults injected into the real physics server (over Zenoh)."""

import pytest
from stack_procs import Gcs, Stack, mavutil

pytestmark = pytest.mark.integration
M = mavutil.mavlink


def test_gps_loss_in_flight_is_an_estimator_failsafe_that_lands(tmp_path):
    stack = Stack(tmp_path, zenoh=True)
    gcs = Gcs(stack.gcs_remote)
    try:
        gcs.connect()
        gcs.take_off()
        stack.inject("gps-loss")
        gcs.wait(gcs.mode_is(4, 6), ("HEARTBEAT",), 30.0, "AUTO.LAND")
        assert any("estimator unhealthy" in t for t in gcs.texts)
        status = gcs.wait(lambda m: True, ("SYS_STATUS",), 10.0, "SYS_STATUS")
        assert not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
        gcs.wait_landed(90.0)
        stack.inject("gps-restore")
        gcs.wait(
            lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS,
            ("SYS_STATUS",),
            30.0,
            "GPS healthy again",
        )
    finally:
        gcs.close()
        stack.stop()
