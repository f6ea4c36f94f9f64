"""The magnetometer's field comes from the World Magnetic Model at `[home]`: three homes far apart,
each checked against NOAA NCEI's own WMM implementation (`wmm-calculator`), an implementation
independent of the one the server uses (`pygeomag`)."""

from __future__ import annotations

import numpy as np
import pytest
from sitl_helpers import FakeAutopilot, ServerProcess
from test_sitl_server import lockstep_answers
from wmm import wmm_calc

from sitl import utc

pytestmark = pytest.mark.integration

UTC_START = "2026-06-01T12:00:00Z"
HOMES = {
    "lisbon": (38.7223, -9.1393, 50.0),
    "reykjavik": (64.1466, -21.9426, 20.0),
    "sydney": (-33.8688, 151.2093, 30.0),
}


def reference_field_gauss(lat: float, lon: float, alt_m: float) -> np.ndarray:
    model = wmm_calc()
    model.setup_time(dyear=utc.decimal_year(utc.parse_utc(UTC_START)))
    model.setup_env(lat, lon, alt_m, unit="m", msl=False)
    return np.array([model.get_Bx()[0], model.get_By()[0], model.get_Bz()[0]]) * 1e-5  # nT -> gauss


@pytest.mark.parametrize("home", sorted(HOMES))
def test_hil_sensor_mag_is_the_world_magnetic_model_at_home(tmp_path, home):
    lat, lon, alt = HOMES[home]
    config = f"[home]\nlatitude_deg = {lat}\nlongitude_deg = {lon}\naltitude_m = {alt}\n"
    server = ServerProcess(
        tmp_path, "--lockstep", "--speed", "0", "--noise-free", "--utc-start", UTC_START, config_text=config
    )
    try:
        ap = FakeAutopilot(server.port)
        frames = lockstep_answers(ap, 50, [0.0] * 4)  # at rest, level, nose north (start yaw 0)
        mag = np.array([[m.xmag, m.ymag, m.zmag] for m in frames[-10:]]).mean(axis=0)
        ap.close()
    finally:
        assert server.stop() == 0, server.log
    expected = reference_field_gauss(lat, lon, alt)
    assert mag == pytest.approx(expected, abs=2e-4)  # 20 nT: the two implementations and a level gear
    assert np.linalg.norm(mag) == pytest.approx(np.linalg.norm(expected), rel=1e-4)


def test_a_fixed_field_is_still_available_and_a_date_outside_the_model_is_refused(tmp_path):
    fixed = "[sensors.mag]\nfield_model = 'fixed'\ninclination_deg = 60.0\ndeclination_deg = 10.0\n"
    server = ServerProcess(tmp_path, "--lockstep", "--speed", "0", "--noise-free", config_text=fixed)
    try:
        ap = FakeAutopilot(server.port)
        frames = lockstep_answers(ap, 20, [0.0] * 4)
        m = frames[-1]
        assert np.degrees(np.arctan2(m.ymag, m.xmag)) == pytest.approx(10.0, abs=0.1)
        ap.close()
    finally:
        assert server.stop() == 0, server.log

    import subprocess
    import sys

    from sitl_helpers import REPO

    done = subprocess.run(
        [sys.executable, "-m", "sitl.server_main", "--no-zenoh", "--utc-start", "2035-01-01T00:00:00Z"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "life span" in done.stderr, done.stderr
