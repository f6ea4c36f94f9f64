"""The heading at homes far apart: the physics server's field comes from the World Magnetic Model at
`[home]` and the autopilot takes its declination from the same model at its GPS origin, so the
heading estimate is right in Lisbon (declination about -1 deg), Reykjavik (-11 deg, a steep field)
and Sydney (+13 deg), where a fixed 3 deg would be off by up to 14 deg. Real `tethersim sim` and
`tethersim autopilot` processes, a pymavlink ground station, the truth from Zenoh."""

from __future__ import annotations

import math
import time

import pytest
from stack_procs import Gcs, Stack, TruthSubscriber

pytestmark = pytest.mark.integration

START_YAW_DEG = 40.0
HOMES = {
    "lisbon": (38.7223, -9.1393, 50.0),
    "reykjavik": (64.1466, -21.9426, 20.0),
    "sydney": (-33.8688, 151.2093, 30.0),
}


def wrap(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


@pytest.mark.parametrize("home", sorted(HOMES))
def test_heading_estimate_is_right_and_held_far_from_the_default_home(tmp_path, home):
    lat, lon, alt = HOMES[home]
    config = tmp_path / "home.toml"
    config.write_text(
        f"[home]\nlatitude_deg = {lat}\nlongitude_deg = {lon}\naltitude_m = {alt}\n"
        f"[start]\nyaw_deg = {START_YAW_DEG}\n"
    )
    sim_args = ("--config", str(config), "--utc-start", "2026-06-01T12:00:00Z")
    stack = Stack(tmp_path, sim_args=sim_args, zenoh=True)
    gcs = Gcs(stack.gcs_remote)
    truth = TruthSubscriber(stack.zenoh, "tethersim/drone1/truth/state")
    try:
        gcs.connect()
        # On the ground: the estimate agrees with the true heading once the GPS origin is known.
        gcs.wait(lambda m: True, ("HOME_POSITION",), 60.0, "HOME_POSITION (GPS origin)")
        att = gcs.wait(lambda m: True, ("ATTITUDE",), 10.0, "ATTITUDE")
        att = gcs.wait(lambda m: True, ("ATTITUDE",), 10.0, "ATTITUDE")
        assert abs(wrap(math.degrees(att.yaw) - START_YAW_DEG)) < 3.0, math.degrees(att.yaw)

        # The truth subscriber must be live before the flight it is to see (Zenoh peers connect lazily).
        deadline = time.monotonic() + 60.0
        while not truth.samples and time.monotonic() < deadline:
            gcs.recv(("HEARTBEAT",), timeout=0.1)  # keep reading: a full socket buffer drops what follows
        assert truth.samples, "no truth on Zenoh before take-off"
        gcs.set_param("MIS_TAKEOFF_ALT", 2.0)
        gcs.take_off()
        # Hover for 3 s of simulation time: the true heading stays where it was, and so does the estimate.
        first = gcs.position()
        while True:
            msg = gcs.wait(lambda m: True, ("ATTITUDE",), 10.0, "ATTITUDE")
            assert abs(wrap(math.degrees(msg.yaw) - START_YAW_DEG)) < 3.0, math.degrees(msg.yaw)
            if (msg.time_boot_ms - first.time_boot_ms) * 1e-3 >= 3.0:
                break
        with truth.lock:
            airborne = [(p["time"], p["euler_deg"][2]) for p in truth.samples if -p["position"][2] > 1.0]
        assert len(airborne) > 10, "truth samples in the air"
        errors = sorted(abs(wrap(yaw - START_YAW_DEG)) for _, yaw in airborne)
        typical, worst = errors[len(errors) // 2], errors[-1]
        print(home, "true yaw error in the air: median", typical, "worst", worst)
        # A wrong declination would be off by its whole error (4 deg at Lisbon, 14 at Reykjavik) all the
        # time: the median shows it. A steep field (Reykjavik: 75 deg) turns a tilt error into a heading
        # error 3.8 times larger; before the start-up gyro calibration an unlearned bias gave a median
        # of 3.1 deg there (a CI run) and a worst of 5.1; with it, medians of 0.05 - 0.26 there and a
        # worst of 0.42 deg (three runs).
        assert typical < 1.0
        assert worst < 3.0
    finally:
        truth.close()
        gcs.close()
        stack.stop()
