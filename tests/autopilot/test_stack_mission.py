"""A mission of a few waypoints uploaded over MAVLink and flown in AUTO.MISSION on the real stack."""

import pytest
from stack_procs import Gcs, Stack, mavutil

from autopilot_bridge import geo

pytestmark = pytest.mark.integration
M = mavutil.mavlink
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def test_mission_upload_download_fly_and_land(tmp_path):
    stack = Stack(tmp_path)
    gcs = Gcs(stack.gcs_remote)
    try:
        gcs.connect()
        home = gcs.wait(lambda m: True, ("HOME_POSITION",), 30.0, "home")
        lat0, lon0, alt0 = home.latitude * 1e-7, home.longitude * 1e-7, home.altitude * 1e-3
        plan = [
            (M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 3.0),
            (M.MAV_CMD_NAV_WAYPOINT, 3.0, 0.0, 3.0),
            (M.MAV_CMD_NAV_WAYPOINT, 3.0, 3.0, 4.0),
            (M.MAV_CMD_NAV_WAYPOINT, 0.0, 3.0, 4.0),
            (M.MAV_CMD_NAV_LAND, 0.0, 3.0, 0.0),
        ]
        items = []
        for seq, (command, north, east, alt) in enumerate(plan):
            lat, lon, _ = geo.to_geodetic(north, east, 0.0, lat0, lon0, alt0)
            x, y = (0, 0) if command == M.MAV_CMD_NAV_TAKEOFF else (round(lat * 1e7), round(lon * 1e7))
            items.append(
                gcs.mav.mission_item_int_encode(
                    1, 1, seq, REL, command, 0, 1, 0, 0, 0, float("nan"), x, y, alt
                )
            )
        gcs.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
        while True:
            msg = gcs.wait(
                lambda m: True,
                ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"),
                10.0,
                "mission request",
            )
            if msg.get_type() == "MISSION_ACK":
                assert msg.type == M.MAV_MISSION_ACCEPTED
                break
            gcs.conn.mav.send(items[msg.seq])
        # Download it back.
        gcs.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
        count = gcs.wait(lambda m: True, ("MISSION_COUNT",), 10.0, "count")
        assert count.count == len(items)
        for seq in range(count.count):
            gcs.mav.mission_request_int_send(1, 1, seq, M.MAV_MISSION_TYPE_MISSION)
            item = gcs.wait(lambda m, s=seq: m.seq == s, ("MISSION_ITEM_INT",), 10.0, f"item {seq}")
            assert (item.command, item.x, item.y) == (items[seq].command, items[seq].x, items[seq].y)
        gcs.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
        for kind in (M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY):
            gcs.mav.mission_request_list_send(1, 1, kind)
            assert (
                gcs.wait(lambda m, k=kind: m.mission_type == k, ("MISSION_COUNT",), 10.0, "empty").count == 0
            )

        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        ack = gcs.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        reached = []
        while len(reached) < len(items):
            msg = gcs.wait(lambda m: True, ("MISSION_ITEM_REACHED",), 60.0, f"reached after {reached}")
            if msg.seq not in reached:
                reached.append(msg.seq)
        assert reached == list(range(len(items)))
        gcs.wait_landed(60.0)
        gcs.wait_disarmed(30.0)
        final = gcs.position()
        n, e, _ = geo.to_local(final.lat * 1e-7, final.lon * 1e-7, 0.0, lat0, lon0, 0.0)
        assert abs(n - 0.0) < 0.7 and abs(e - 3.0) < 0.7

        # Current item, then clear.
        gcs.mav.mission_set_current_send(1, 1, 2)
        gcs.wait(lambda m: m.seq == 2 and m.total == len(items), ("MISSION_CURRENT",), 10.0, "current 2")
        gcs.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
        ack = gcs.wait(lambda m: True, ("MISSION_ACK",), 10.0, "clear ack")
        assert ack.type == M.MAV_MISSION_ACCEPTED
        gcs.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
        assert gcs.wait(lambda m: m.mission_type == 0, ("MISSION_COUNT",), 10.0, "count").count == 0
    finally:
        gcs.close()
        stack.stop()
