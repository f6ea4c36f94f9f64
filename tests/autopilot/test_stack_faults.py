"""Failsafes against faults injected into the real physics server (over Zenoh)."""

import pytest
from stack_procs import Gcs, Stack, mavutil

pytestmark = pytest.mark.integration
M = mavutil.mavlink


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_gps_loss_in_flight_is_an_estimator_failsafe_that_lands(tmp_path, personality):
    stack = Stack(tmp_path, zenoh=True, personality=personality)
    gcs = Gcs.of(stack)
    try:
        gcs.connect()
        gcs.take_off()
        stack.inject("gps-loss")
        gcs.wait(gcs.in_mode("land"), ("HEARTBEAT",), 30.0, "LAND")
        if gcs.ardupilot:  # what DroneKit's ekf_ok and is_armable read
            gcs.wait(
                lambda m: not m.flags & M.EKF_PRED_POS_HORIZ_ABS, ("EKF_STATUS_REPORT",), 10.0, "EKF not ok"
            )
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
