"""The tether reach is measured from the anchor, not from home: a seeded random flight against the
real stack lands away from home, takes off from there (which moves home) and repositions anywhere
within reach of the anchor; no leg is refused. Then a leg inside the reach of the new home but
beyond the reach of the anchor is refused, with a STATUSTEXT saying why, and the vehicle hovers on.

The physics server's default tether (20 x 0.5 m) is anchored 1 m north of where the vehicle
starts, so the autopilot is told so with TET_ANCHOR_N = 1 (a value set by the user wins over the
default, the first home). Reach: TET_LENGTH 10 - TET_REACH_MARGIN 1 = 9 m. Arrival tolerance
0.8 m on the autopilot's own estimate.
"""

import math
import random

import pytest
from stack_procs import Gcs, Stack, mavutil

from autopilot_bridge import geo

pytestmark = pytest.mark.integration
M = mavutil.mavlink
ANCHOR = (1.0, 0.0)  # north, east of the first home (m)
REACH = 9.0


@pytest.fixture
def stack(tmp_path):
    s = Stack(tmp_path, seed=3, autopilot_args=("--param", "TET_ANCHOR_N=1.0"))
    gcs = Gcs(s.gcs_remote)
    yield s, gcs
    gcs.close()
    s.stop()


def test_random_flight_within_reach_of_the_anchor_is_never_refused(stack):
    _, gcs = stack
    gcs.connect()
    first = gcs.wait(lambda m: True, ("HOME_POSITION",), 30.0, "home")
    lat0, lon0, alt0 = first.latitude * 1e-7, first.longitude * 1e-7, first.altitude * 1e-3

    def local(msg):
        n, e, _ = geo.to_local(msg.lat * 1e-7, msg.lon * 1e-7, 0.0, lat0, lon0, 0.0)
        return n, e

    def fly_to(north, east, altitude):
        lat, lon, _ = geo.to_geodetic(north, east, 0.0, lat0, lon0, alt0)
        ack = gcs.command_int(
            M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, -1, 1, 0, math.nan,
            round(lat * 1e7), round(lon * 1e7), alt0 + altitude,
        )  # fmt: skip
        return ack.result

    def arrived_at(north, east):
        def check(m):
            n, e = local(m)
            return math.hypot(n - north, e - east) < 0.8

        return check

    def land_here():
        assert gcs.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        gcs.wait_landed(60.0)
        gcs.wait_disarmed(30.0)

    rng = random.Random(20261215)
    legs = 0
    for _ in range(2):
        gcs.take_off()  # from wherever it landed: home moves here
        for _ in range(2):
            # Anywhere within 7 m of the anchor (3-D), 2 to 4 m up: well inside the 9 m reach.
            altitude = rng.uniform(2.0, 4.0)
            radius = rng.uniform(2.0, math.sqrt(7.0**2 - altitude**2))
            bearing = rng.uniform(0.0, 2.0 * math.pi)
            north, east = ANCHOR[0] + radius * math.cos(bearing), ANCHOR[1] + radius * math.sin(bearing)
            assert fly_to(north, east, altitude) == M.MAV_RESULT_ACCEPTED, gcs.texts[-4:]
            gcs.wait(
                arrived_at(north, east), ("GLOBAL_POSITION_INT",), 60.0, f"leg to {north:.1f}, {east:.1f}"
            )
            legs += 1
        land_here()
    # Land 4 m south of the first home (5 m from the anchor), take off from there.
    gcs.take_off()
    assert fly_to(-4.0, 0.0, 3.0) == M.MAV_RESULT_ACCEPTED
    gcs.wait(arrived_at(-4.0, 0.0), ("GLOBAL_POSITION_INT",), 60.0, "4 m south")
    land_here()
    landed = local(gcs.position())  # near 4 m south: the tether pulls a little on the way down
    gcs.take_off()
    home = gcs.wait(lambda m: True, ("HOME_POSITION",), 10.0, "the new home")
    n, e, _ = geo.to_local(home.latitude * 1e-7, home.longitude * 1e-7, 0.0, lat0, lon0, 0.0)
    assert math.hypot(n - landed[0], e - landed[1]) < 0.5  # home moved to where it armed
    assert math.hypot(n + 4.0, e) < 2.0
    # 8 m south of the first home: about 4 m from home, but 9.5 m from the anchor (3 m up): refused.
    gcs.texts.clear()
    assert fly_to(-8.0, 0.0, 3.0) == M.MAV_RESULT_DENIED
    gcs.wait(lambda m: "from the tether anchor" in "".join(gcs.texts), ("STATUSTEXT",), 5.0, "the reason")
    assert "Reposition denied" in "".join(gcs.texts)
    here = gcs.position()
    gcs.wait(gcs.mode_is(4, 3), ("HEARTBEAT",), 5.0, "still holding")
    assert math.hypot(local(here)[0] - n, local(here)[1] - e) < 0.8  # hovering over its home
    # RTL goes back to this home (4 m south), inside the reach, and lands there.
    assert gcs.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == M.MAV_RESULT_ACCEPTED
    gcs.wait_landed(60.0)
    final = gcs.position()
    assert math.hypot(local(final)[0] - n, local(final)[1] - e) < 0.8
    assert legs == 4
