"""The autopilot with ground hardware on its GCS link, played by pymavlink scripts as the real thing would
be: a winch (component 169 of the vehicle's system) sending WINCH_STATUS and answering DO_WINCH, and a
moving base sending FOLLOW_TARGET. Real processes, real UDP, lockstep (stack_procs.LOCKSTEP_SPEED)."""

from __future__ import annotations

import math

import pytest
from stack_procs import Gcs, Stack, free_port, mavutil

pytestmark = pytest.mark.integration
M = mavutil.mavlink
DO_WINCH = M.MAV_CMD_DO_WINCH
HEALTHY, MOVING = M.MAV_WINCH_STATUS_HEALTHY, M.MAV_WINCH_STATUS_MOVING
CLUTCH = M.MAV_WINCH_STATUS_CLUTCH_ENGAGED


class FakeWinch:
    """The winch as ground hardware: WINCH_STATUS to the autopilot's GCS port, DO_WINCH obeyed and ACKed."""

    def __init__(self, stack: Stack) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{stack.gcs_port}", source_system=1, source_component=169
        )
        self.length, self.tension_kg, self.flags = 3.0, 0.3, HEALTHY | CLUTCH
        self.commands: list[tuple[int, float]] = []  # (action, rate) of each DO_WINCH

    def pump(self) -> None:
        """One WINCH_STATUS out; every DO_WINCH that came in is carried out and ACKed."""
        self.conn.mav.winch_status_send(0, self.length, 0.0, self.tension_kg, 48.0, 0.0, 32767, self.flags)
        while (msg := self.conn.recv_match(type="COMMAND_LONG", blocking=False)) is not None:
            if msg.command != DO_WINCH or msg.target_component != 169:
                continue
            action = int(msg.param2)
            self.commands.append((action, msg.param4))
            self.flags = HEALTHY | (CLUTCH if action == 3 else MOVING)
            self.conn.mav.command_ack_send(DO_WINCH, 0, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def close(self) -> None:
        self.conn.close()


def said(gcs: Gcs, text: str, timeout: float = 10.0) -> None:
    """The vehicle said `text` (in STATUSTEXTs already seen or still to come; long ones come in chunks)."""
    if text not in "".join(gcs.texts):
        gcs.wait(lambda m: text in "".join(gcs.texts), ("STATUSTEXT",), timeout, repr(text))


def wait_pumping(gcs: Gcs, winch: FakeWinch, predicate, timeout: float, what: str):
    """Run the ground station and the winch together until predicate(msg) holds for a GCS message."""
    return gcs.wait(lambda m: (winch.pump(), predicate(m))[1], None, timeout, what)


def test_the_winch_sets_the_reach_feeds_the_tension_failsafe_and_is_driven_for_takeoff_and_landing(tmp_path):
    stack = Stack(tmp_path, autopilot_args=("--param", "TET_WINCH_TOUT=30", "--param", "TET_WINCH_SPD=1.0"))
    gcs = Gcs.of(stack)
    winch = FakeWinch(stack)
    try:
        gcs.connect()
        wait_pumping(gcs, winch, lambda m: m.get_type() == "HEARTBEAT", 10.0, "a heartbeat while pumping")
        # DO_WINCH to every component: the winch answers, the autopilot stays silent (PX4's Commander).
        # The winch keeps reporting meanwhile, as ground hardware does: 3 s of wall time in lockstep is up
        # to 24 s of the autopilot's clock at the tests' 8x (and was over TET_WINCH_TOUT = 30 unpaced).
        gcs.mav.command_long_send(1, 0, DO_WINCH, 0, 1, 3, 0, 0, 0, 0, 0)
        with pytest.raises(AssertionError):
            wait_pumping(gcs, winch, lambda m: m.get_type() == "COMMAND_ACK" and m.command == DO_WINCH, 3.0,
                         "an ACK of a broadcast DO_WINCH")
        ack = gcs.command(DO_WINCH, 1, 3)  # addressed to the autopilot itself: refused with the reason
        assert ack.result == M.MAV_RESULT_UNSUPPORTED
        said(gcs, "the winch is component 169")
        # braked with 3 m out: the reach is 3 - 1 m, so a 2.5 m take-off is refused
        nan = math.nan
        ack = gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, nan)
        assert ack.result == M.MAV_RESULT_DENIED
        said(gcs, "reach 2.0 m")
        winch.length = 10.0  # more cable out, still braked: the take-off fits
        wait_pumping(gcs, winch, lambda m: m.get_type() == "HEARTBEAT", 5.0, "the new length heard")
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        ack = gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, nan)
        assert ack.result == 0, gcs.texts
        wait_pumping(gcs, winch, lambda m: m.get_type() == "STATUSTEXT" and "Takeoff complete" in m.text,
                     90.0, "take-off complete")
        locked = lambda m: any(a == 3 for a, _ in winch.commands)  # noqa: E731
        wait_pumping(gcs, winch, locked, 20.0, "LOCK after the climb")
        # released at the climb rate (MPC_TKO_SPEED 1.5 limited by TET_WINCH_SPD 1.0), locked after it
        assert winch.commands[0] == (2, pytest.approx(1.0)), winch.commands
        # the drum's load cell over TET_TENSION_MAX (15 N) for TET_TENSION_T: RTL
        winch.tension_kg = 2.0
        wait_pumping(gcs, winch, lambda m: m.get_type() == "HEARTBEAT" and gcs.mode_is(4, 5)(m), 30.0, "RTL")
        said(gcs, "tether tension 20 N at the winch")
        winch.tension_kg = 0.3
        # the landing reels in (a negative rate) and locks on touchdown
        wait_pumping(gcs, winch, lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                     and m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 120.0, "landed")
        wait_pumping(gcs, winch, lambda m: winch.commands[-1][0] == 3, 20.0, "LOCK on touchdown")
        reel_in = [rate for action, rate in winch.commands if action == 2 and rate < 0.0]
        assert reel_in and all(-1.0 <= rate < 0.0 for rate in reel_in), winch.commands
    finally:
        winch.close()
        gcs.close()
        stack.stop()


class FakeBase:
    """A moving base (system 7) sending FOLLOW_TARGET, its motion a function of the simulator's clock."""

    def __init__(self, stack: Stack, origin: tuple[float, float, float]) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{stack.gcs_port}", source_system=7,
                                               source_component=1)
        self.origin = origin  # lat, lon, alt of the base at rest

    def send(self, north: float, east: float, v_north: float, v_east: float, time_ms: int) -> None:
        lat0, lon0, alt0 = self.origin
        lat = lat0 + math.degrees(north / 6_378_137.0)
        lon = lon0 + math.degrees(east / (6_378_137.0 * math.cos(math.radians(lat0))))
        self.conn.mav.follow_target_send(time_ms, 0b11, round(lat * 1e7), round(lon * 1e7), alt0,
                                         [v_north, v_east, 0.0], [0, 0, 0], [1, 0, 0, 0], [0, 0, 0],
                                         [0, 0, 0], 0)

    def close(self) -> None:
        self.conn.close()


def local(msg, origin) -> tuple[float, float]:
    """North, east (m) of a message's lat/lon (degE7) from another's (HOME_POSITION's latitude/longitude,
    or lat/lon)."""
    def degrees(m):
        return (m.latitude, m.longitude) if hasattr(m, "latitude") else (m.lat, m.lon)
    (lat, lon), (lat0, lon0) = degrees(msg), degrees(origin)
    north = math.radians((lat - lat0) * 1e-7) * 6_378_137.0
    east = math.radians((lon - lon0) * 1e-7) * 6_378_137.0 * math.cos(math.radians(lat0 * 1e-7))
    return north, east


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_follow_target_mode_follows_a_moving_base_and_holds_when_it_is_lost(tmp_path, personality):
    params = ("--param", "FLW_TGT_HT=3", "--param", "FOLL_OFS_Z=-3")
    stack = Stack(tmp_path, personality=personality, autopilot_args=params)
    gcs = Gcs.of(stack)
    flag = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    follow = (flag, 23) if gcs.ardupilot else (flag, 4, 8)
    base = None
    try:
        gcs.connect()
        home = gcs.wait(lambda m: True, ("HOME_POSITION",), 30.0, "home")
        base = FakeBase(stack, (home.latitude * 1e-7, home.longitude * 1e-7, home.altitude * 1e-3))
        gcs.take_off(home.altitude * 1e-3 + 3.0)
        if gcs.ardupilot:
            ack = gcs.command(M.MAV_CMD_DO_SET_MODE, *follow)
            assert ack.result != 0
            said(gcs, "set FOLL_ENABLE = 1")
            gcs.set_param("FOLL_ENABLE", 1, int32=True)
        ack = gcs.command(M.MAV_CMD_DO_SET_MODE, *follow)
        assert ack.result != 0
        said(gcs, "no target")
        # the base drives north at 2 m/s for 3 s, then stands still 4 m from home
        start_ms = None
        def base_at(t):
            moving = min(max(t, 0.0), 3.0)
            return -2.0 + 2.0 * moving, (2.0 if 0.0 <= t < 3.0 else 0.0)
        sent = 0
        while sent < 5:  # a few reports before asking for the mode
            msg = gcs.recv(("GLOBAL_POSITION_INT",), 5.0)
            if msg is not None:
                base.send(-2.0, 0.0, 0.0, 0.0, msg.time_boot_ms)
                sent += 1
        ack = gcs.command(M.MAV_CMD_DO_SET_MODE, *follow)
        assert ack.result == 0, gcs.texts
        errors = []
        while True:
            msg = gcs.recv(("GLOBAL_POSITION_INT",), 5.0)
            assert msg is not None, "no position"
            start_ms = msg.time_boot_ms if start_ms is None else start_ms
            t = (msg.time_boot_ms - start_ms) / 1000.0
            north, v = base_at(t)
            base.send(north, 0.0, v, 0.0, msg.time_boot_ms)
            n, e = local(msg, home)
            errors.append((t, math.hypot(n - north, e), msg.relative_alt * 1e-3))
            if t > 11.0:
                break
        settled = [err for t, err, _ in errors if t > 8.0]
        assert max(settled) < 1.0, errors[-5:]  # above the base, where it stopped
        assert all(abs(alt - 3.0) < 1.0 for t, _, alt in errors if t > 8.0), errors[-5:]
        # the base falls silent: the target is lost after 3 s, the vehicle holds, still in the mode
        gcs.wait(lambda m: "Follow target lost" in m.text, ("STATUSTEXT",), 30.0, "target lost")
        heartbeat = gcs.wait(lambda m: m.get_srcComponent() == 1, ("HEARTBEAT",), 5.0, "heartbeat")
        expected = 23 if gcs.ardupilot else (4 << 16) | (8 << 24)
        assert heartbeat.custom_mode == expected
    finally:
        if base is not None:
            base.close()
        gcs.close()
        stack.stop()


def test_the_servers_truck_is_followed_with_the_tether_anchored_on_it(tmp_path):
    """The physics server's own moving base: a truck carrying the tether's anchor reports itself with
    FOLLOW_TARGET on the ground link; the autopilot follows it, the reach measured from the truck."""
    gcs_port = free_port()
    config = tmp_path / "truck.toml"
    # The truck sets off at 60 s of simulated time: the take-off and the switch to follow must come
    # first, and at the stack tests' 8x that is 7.5 s of wall for this test's ground station (at 30 s,
    # a clean-clone run on a loaded machine saw the truck leave during the climb: the taut tether's
    # tension failsafe sent the vehicle home).
    config.write_text(
        "[base]\nkind = 'truck'\nspeed = 2.0\nstart_time = 60.0\nanchor_offset = [0.0, 0.0, 0.0]\n"
        f"[ground_link]\ngcs_address = '127.0.0.1:{gcs_port}'\n"
    )
    params = ("--param", "TET_ANCHOR_MODE=1", "--param", "FLW_TGT_HT=5", "--param", "TET_ANCHOR_N=0")
    stack = Stack(tmp_path, sim_args=("--config", str(config)), autopilot_args=params, gcs_remote=gcs_port,
                  ground_hardware=True)
    gcs = Gcs.of(stack)
    try:
        gcs.connect()
        home = gcs.wait(lambda m: True, ("HOME_POSITION",), 30.0, "home")
        target = gcs.wait(lambda m: True, ("FOLLOW_TARGET",), 30.0, "the truck's FOLLOW_TARGET")
        base_system = target.get_srcSystem()
        assert base_system != 1
        gcs.take_off(home.altitude * 1e-3 + 5.0)
        ack = gcs.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 8)
        assert ack.result == 0, gcs.texts
        errors, travelled, first = [], 0.0, None
        while travelled < 16.0:  # 8 s at 2 m/s once it has set off
            target = gcs.wait(lambda m: m.get_srcSystem() == base_system, ("FOLLOW_TARGET",), 30.0, "truck")
            here = gcs.position()
            first = target if first is None else first
            travelled = local(target, first)[0]
            n, e = local(here, target)
            errors.append((travelled, math.hypot(n, e), math.hypot(target.vel[0], target.vel[1])))
        moving = [err for dist, err, speed in errors if dist > 8.0]
        assert moving and max(moving) < 1.5, errors[-5:]  # above the truck as it drives on
        assert "Follow target lost" not in "".join(gcs.texts)
    finally:
        gcs.close()
        stack.stop()
