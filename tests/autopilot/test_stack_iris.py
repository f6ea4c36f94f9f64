"""PX4's iris on the real stack: `tethersim sim --preset iris` (Gazebo-classic's iris: 1.545 kg,
7.07 N rotors at asymmetric positions, fast motors) flown by `tethersim autopilot --airframe iris`
from a pymavlink ground station: take off, hover, land."""

from __future__ import annotations

import pytest
from stack_procs import Gcs, Stack, mavutil

pytestmark = pytest.mark.integration
M = mavutil.mavlink


def test_iris_takes_off_hovers_and_lands(tmp_path):
    stack = Stack(tmp_path, sim_args=("--preset", "iris"), autopilot_args=("--airframe", "iris"))
    gcs = Gcs(stack.gcs_remote)
    try:
        gcs.connect()
        gcs.mav.param_request_read_send(1, 1, b"VEH_MASS", -1)
        mass = gcs.wait(lambda m: m.param_id == "VEH_MASS", ("PARAM_VALUE",), 10.0, "VEH_MASS")
        assert mass.param_value == pytest.approx(1.545, abs=1e-4)  # the iris parameter set is loaded
        gcs.set_param("MIS_TAKEOFF_ALT", 3.0)
        gcs.take_off()
        first = gcs.position()
        alts = []
        while True:
            msg = gcs.position()
            alts.append(msg.relative_alt * 1e-3)
            if (msg.time_boot_ms - first.time_boot_ms) * 1e-3 >= 4.0:
                break
        assert min(alts) > 3.0 - 0.35 and max(alts) < 3.0 + 0.35, (min(alts), max(alts))
        assert gcs.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        gcs.wait_landed(60.0)
    finally:
        gcs.close()
        stack.stop()
    sim_log = (tmp_path / "sim.log").read_text()
    assert "diverged" not in sim_log, sim_log
