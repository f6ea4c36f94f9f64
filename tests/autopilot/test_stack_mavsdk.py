"""MAVSDK (4.x, the native binding) against the real stack on the API link: health, arm, takeoff,
goto, hold, an offboard session with position setpoints, its failsafe when the stream stops, land.

Tolerances: takeoff to 3 m within 0.35 m, goto within 0.6 m, offboard setpoint within 0.5 m
(on the autopilot's own estimate, as MAVSDK reports it).
"""

import asyncio
import math

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
from stack_procs import Gcs, Stack

from autopilot_bridge import geo

pytestmark = pytest.mark.integration


async def first(stream, predicate, timeout: float, what: str):
    async def scan():
        async for value in stream:
            if predicate(value):
                return value
        return None

    try:
        return await asyncio.wait_for(scan(), timeout)
    except TimeoutError:
        raise AssertionError(f"timed out waiting for {what}") from None


async def fly(stack: Stack, gcs: Gcs) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        handle = await mavsdk.add_any_connection(f"udpin://0.0.0.0:{stack.api_remote}")
        drone = await mavsdk.first_autopilot(timeout_s=60.0)
        assert drone is not None
        telemetry, action, offboard = TelemetryAsync(drone), ActionAsync(drone), OffboardAsync(drone)
        await first(telemetry.subscribe_health_all_ok(), bool, 60.0, "health all ok")
        health = await telemetry.health()
        assert health.is_global_position_ok and health.is_home_position_ok and health.is_armable

        await action.set_takeoff_altitude(3.0)  # MIS_TAKEOFF_ALT over the parameter protocol
        assert await action.get_takeoff_altitude() == pytest.approx(3.0)
        await action.arm()
        await action.takeoff()
        await first(telemetry.subscribe_in_air(), bool, 30.0, "in air")
        await first(
            telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 60.0, "hold after takeoff"
        )
        position = await telemetry.position()
        assert abs(position.relative_altitude_m - 3.0) < 0.35

        home = await telemetry.home()
        lat, lon, _ = geo.to_geodetic(3.0, 2.0, 0.0, home.latitude_deg, home.longitude_deg, 0.0)
        await action.goto_location(lat, lon, home.absolute_altitude_m + 3.0, 0.0)

        def arrived(p):
            n, e, _ = geo.to_local(
                p.latitude_deg, p.longitude_deg, 0.0, home.latitude_deg, home.longitude_deg, 0.0
            )
            return math.hypot(n - 3.0, e - 2.0) < 0.6 and abs(p.relative_altitude_m - 3.0) < 0.35

        await first(telemetry.subscribe_position(), arrived, 60.0, "goto arrival")
        await action.hold()
        assert await telemetry.flight_mode() == FlightMode.HOLD

        # Offboard: a position setpoint 2 m east of the local origin, 3 m up.
        origin = await telemetry.position_velocity_ned()
        target = PositionNedYaw(
            origin.position.north_m, origin.position.east_m - 2.0, -3.0 + home.local_down_m, 0.0
        )
        await offboard.set_position_ned(target)
        await offboard.start()
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 10.0, "offboard")

        def at_target(pv):
            p = pv.position
            return (
                math.dist((p.north_m, p.east_m, p.down_m), (target.north_m, target.east_m, target.down_m))
                < 0.5
            )

        await first(telemetry.subscribe_position_velocity_ned(), at_target, 60.0, "offboard setpoint reached")

        # The stream stops (the SDK loses its link): the autopilot falls back to position hold.
        await mavsdk.remove_connection(handle)
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, lambda: gcs.wait(gcs.mode_is(3, 0), ("HEARTBEAT",), 30.0, "POSCTL"))
        assert any("offboard lost" in t for t in gcs.texts)
        await mavsdk.add_any_connection(f"udpin://0.0.0.0:{stack.api_remote}")
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.POSCTL, 30.0, "POSCTL seen")

        await action.land()
        await first(telemetry.subscribe_in_air(), lambda in_air: not in_air, 60.0, "on the ground")
        await first(telemetry.subscribe_armed(), lambda armed: not armed, 30.0, "auto-disarm")


def test_mavsdk_flight_offboard_and_its_failsafe(tmp_path):
    stack = Stack(tmp_path)
    gcs = Gcs(stack.gcs_remote)  # a second ground station, on the GCS link, to watch the failsafe
    try:
        asyncio.run(fly(stack, gcs))
    finally:
        gcs.close()
        stack.stop()
