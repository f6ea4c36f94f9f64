"""`tethersim up --vehicles 2`: two tethered vehicles fly at once from one pymavlink ground station,
each addressed by its system id, and one Zenoh network carries both.

The vehicles are real processes (two physics servers, two autopilots, two mirrors) in lockstep as
fast as they go; the ground station is pymavlink listening where every GCS link sends, as one
QGroundControl does. One test runs on free ports (the base ports are options), one on the real
defaults (14550, 4560/4561, 7447) under the machine-wide default-port lock.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import re
import socket
import subprocess
import sys
import threading
import time

import pytest
from default_ports import DefaultPorts
from stack_procs import ROOT, MavlinkReader, free_port, free_port_block, mavutil

from autopilot_bridge import geo
from sitl.config import ZenohConfig
from sitl.zenoh_link import open_session

pytestmark = pytest.mark.integration
M = mavutil.mavlink


class FleetGcs:
    """One pymavlink ground station for every vehicle: messages kept apart by their system id."""

    def __init__(self, address: str) -> None:
        self.conn = mavutil.mavlink_connection(address, source_system=255, source_component=190)
        self.mav = self.conn.mav
        self.last_beat = 0.0
        self.latest: dict[tuple[int, str], object] = {}
        self.texts: list[tuple[int, str]] = []
        self.reader = MavlinkReader(self.conn, self._note, self._beat)

    def close(self) -> None:
        self.reader.close()

    def _beat(self) -> None:
        now = time.monotonic()
        if now - self.last_beat >= 0.5:
            self.last_beat = now
            self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def _note(self, msg) -> None:
        self.latest[(msg.get_srcSystem(), msg.get_type())] = msg
        if msg.get_type() == "STATUSTEXT":
            self.texts.append((msg.get_srcSystem(), msg.text))

    def recv(self, timeout: float):
        return self.reader.next(timeout)

    def wait(self, system: int, kind: str, predicate, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            msg = self.recv(0.2)
            if msg is None or msg.get_srcSystem() != system or msg.get_type() != kind:
                continue
            if msg.get_srcComponent() != 1:
                continue
            last = msg
            if predicate(msg):
                return msg
        raise AssertionError(f"system {system}: timed out waiting for {what}; last {last}; "
                             f"texts {self.texts[-6:]}")

    def command(self, system: int, command: int, *params: float):
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(system, 1, command, 0, *p)
        return self.wait(system, "COMMAND_ACK", lambda m: m.command == command, 15.0, f"ACK of {command}")

    def armable(self, system: int) -> None:
        prearm = M.MAV_SYS_STATUS_PREARM_CHECK
        self.wait(system, "SYS_STATUS", lambda m: m.onboard_control_sensors_health & prearm, 180.0, "armable")


class TruthCollector:
    """Every truth/state and mirrored HEARTBEAT sample on the Zenoh network, by key."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(endpoint,)))
        self.lock = threading.Lock()
        self.last: dict[str, dict] = {}
        self.counts: dict[str, int] = {}
        self.subscribers = [
            self.session.declare_subscriber(expr, self._on_sample)
            for expr in ("tethersim/*/truth/state", "tethersim/*/mavlink/HEARTBEAT")
        ]

    def _on_sample(self, sample) -> None:
        payload = json.loads(sample.payload.to_bytes())
        key = str(sample.key_expr)
        with self.lock:
            self.last[key] = payload
            self.counts[key] = self.counts.get(key, 0) + 1

    def snapshot(self) -> dict[str, dict]:
        with self.lock:
            return dict(self.last)

    def close(self) -> None:
        for s in self.subscribers:
            s.undeclare()
        self.session.close()


def up(*args: str, fast: bool = True) -> subprocess.Popen:
    """`tethersim up ARGS`; `fast`: lockstep as fast as it goes and no dashboard (the free-port tests)."""
    extra = ["--speed", "0", "--no-dashboard", "--no-foxglove"] if fast else []
    return subprocess.Popen(
        [sys.executable, "-m", "scenarios.cli", "up", *extra, *args],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )


@contextlib.contextmanager
def running(proc: subprocess.Popen):
    """`up` running; a failure inside says what `up` and its children printed (a port taken, a crash)."""
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        yield lines
    except AssertionError as exc:
        raise AssertionError(f"{exc}\n--- tethersim up said:\n{''.join(lines[-40:])}") from None
    finally:
        if proc.poll() is None:
            proc.send_signal(2)  # Ctrl-C: `up` stops its children in order
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def fly_both(gcs: FleetGcs, altitudes: dict[int, float]) -> dict[int, object]:
    """Arm and take off each vehicle by its system id; wait until both hold their own altitude at once."""
    for system in altitudes:
        gcs.wait(system, "HEARTBEAT", lambda m: True, 180.0, "heartbeat")
        gcs.armable(system)
    for system, altitude in altitudes.items():
        home = gcs.wait(system, "HOME_POSITION", lambda m: True, 30.0, "HOME_POSITION")
        ack = gcs.command(system, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == M.MAV_RESULT_ACCEPTED, gcs.texts
        amsl = home.altitude * 1e-3 + altitude  # NAV_TAKEOFF p7 is AMSL, as PX4 reads it
        ack = gcs.command(system, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, amsl)
        assert ack.result == M.MAV_RESULT_ACCEPTED, gcs.texts
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline:
        gcs.recv(0.2)
        positions = {s: gcs.latest.get((s, "GLOBAL_POSITION_INT")) for s in altitudes}
        if all(p is not None and abs(p.relative_alt * 1e-3 - altitudes[s]) < 0.4
               for s, p in positions.items()):
            return positions
    raise AssertionError(f"not both at their altitudes: {positions}; texts {gcs.texts[-6:]}")


def check_fleet(gcs: FleetGcs, zenoh: TruthCollector, spacing: float) -> None:
    # Different altitudes per system id: each command reached only the vehicle it named.
    positions = fly_both(gcs, {1: 3.0, 2: 5.0})
    homes = {s: gcs.latest[(s, "HOME_POSITION")] for s in (1, 2)}
    north, east, _ = geo.to_local(homes[2].latitude * 1e-7, homes[2].longitude * 1e-7, 0.0,
                                  homes[1].latitude * 1e-7, homes[1].longitude * 1e-7, 0.0)
    # The autopilots' homes are GPS estimates (each with its own few decimetres of error).
    assert north == pytest.approx(0.0, abs=2.0) and east == pytest.approx(spacing, abs=2.0)
    # The servers' configured homes are exact: spaced along east, each in its place of the shared wind.
    # Ask until both servers have answered: on a loaded machine the collector's peer session can learn
    # of one server's queryable later than the other's (the truth samples below get the same 30 s).
    configs: dict[str, dict] = {}
    wanted = {"tethersim/drone1/truth/config", "tethersim/drone2/truth/config"}
    deadline = time.monotonic() + 30.0
    while not wanted <= set(configs) and time.monotonic() < deadline:
        for reply in zenoh.session.get("tethersim/*/truth/config", timeout=5.0):
            if reply.ok is not None:
                configs[str(reply.ok.key_expr)] = json.loads(reply.ok.payload.to_bytes())["config"]
    assert wanted <= set(configs), sorted(configs)
    first, second = configs["tethersim/drone1/truth/config"], configs["tethersim/drone2/truth/config"]
    north, east, _ = geo.to_local(second["home"]["latitude_deg"], second["home"]["longitude_deg"], 0.0,
                                  first["home"]["latitude_deg"], first["home"]["longitude_deg"], 0.0)
    assert north == pytest.approx(0.0, abs=0.01) and east == pytest.approx(spacing, abs=0.01)
    assert second["home"]["altitude_m"] == first["home"]["altitude_m"]
    assert first["wind"]["field_origin"] == [0.0, 0.0, 0.0]
    assert second["wind"]["field_origin"] == [0.0, spacing, 0.0]
    assert first["tether"]["anchor"] == second["tether"]["anchor"]  # each its own anchor, near its own home
    assert positions[1].relative_alt != positions[2].relative_alt
    # Zenoh carries both: truth and mirrored MAVLink under each vehicle's name, from its own system.
    deadline = time.monotonic() + 30.0
    needed = {f"tethersim/drone{i}/{leaf}" for i in (1, 2) for leaf in ("truth/state", "mavlink/HEARTBEAT")}
    while time.monotonic() < deadline and not needed <= set(zenoh.snapshot()):
        time.sleep(0.2)
    seen = zenoh.snapshot()
    assert needed <= set(seen), sorted(seen)
    for i, altitude in ((1, 3.0), (2, 5.0)):
        truth = seen[f"tethersim/drone{i}/truth/state"]
        assert truth["vehicle"] == f"drone{i}"
        assert -truth["position"][2] == pytest.approx(altitude, abs=0.6)
        assert truth["tether"]["attached"] and truth["tether"]["anchored"]
        assert seen[f"tethersim/drone{i}/mavlink/HEARTBEAT"]["source_system"] == i
    g1, g2 = (seen[f"tethersim/drone{i}/truth/state"]["geodetic"] for i in (1, 2))
    _, truth_east, _ = geo.to_local(g2["latitude_deg"], g2["longitude_deg"], 0.0,
                                    g1["latitude_deg"], g1["longitude_deg"], 0.0)
    assert truth_east == pytest.approx(spacing, abs=2.0)  # homes 5 m apart, each vehicle near its own


def land_only(gcs: FleetGcs, system: int, other: int) -> None:
    """A command addressed to one system id changes that vehicle only: it lands, the other holds."""
    loiter, land = (4 << 16) | (3 << 24), (4 << 16) | (6 << 24)
    ack = gcs.command(system, M.MAV_CMD_DO_SET_MODE, 1, 4, 6)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    gcs.wait(system, "HEARTBEAT", lambda m: m.custom_mode == land, 30.0, "AUTO.LAND")
    for _ in range(3):  # the next heartbeats of the other vehicle: still holding, in the air
        beat = gcs.wait(other, "HEARTBEAT", lambda m: True, 10.0, "heartbeat")
        assert beat.custom_mode == loiter, beat
    assert gcs.latest[(other, "GLOBAL_POSITION_INT")].relative_alt > 2000



async def mavsdk_system_id(port: int) -> int:
    """The system id of the autopilot MAVSDK finds on `udpin://0.0.0.0:PORT` (an API link's remote)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        drone = await mavsdk.first_autopilot(timeout_s=30.0)
        assert drone is not None, f"MAVSDK found no autopilot on {port}"
        return await drone.get_system_id()


def test_two_vehicles_fly_at_once_from_one_ground_station_on_free_ports():
    qgc = free_port()
    zenoh = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    mavsdk = free_port_block(2)
    proc = up("--vehicles", "2", "--spacing", "5",
              "--sim-port", str(free_port_block(2, socket.SOCK_STREAM)),
              "--gcs-port", str(free_port_block(2)), "--qgc-port", str(qgc),
              "--api-port", str(free_port_block(2)), "--mavsdk-port", str(mavsdk),
              "--zenoh", zenoh, "--status-interval", "1")
    gcs = FleetGcs(f"udpin:127.0.0.1:{qgc}")
    collector = TruthCollector(zenoh)
    try:
        with running(proc) as lines:
            check_fleet(gcs, collector, 5.0)
            started = [m.group(1) for line in lines if (m := re.match(r"started (.+) \(pid \d+\)", line))]
            assert started == ["physics server drone1", "autopilot drone1", "telemetry mirror drone1",
                               "physics server drone2", "autopilot drone2", "telemetry mirror drone2"]
            # The status line follows each vehicle by its system id too.
            pattern = re.compile(r"ARMED\s+alt\s+[23]\.\d+ m .*\| drone2 AUTO_LOITER ARMED alt [45]\.\d")
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline and not any(pattern.search(line) for line in lines[-10:]):
                time.sleep(0.2)
            assert any(pattern.search(line) for line in lines[-10:]), lines[-5:]
            land_only(gcs, 2, 1)
            # Each API link sends to its own port, 14540 + i as PX4's: MAVSDK there finds that vehicle.
            assert asyncio.run(mavsdk_system_id(mavsdk + 1)) == 2
    finally:
        collector.close()
        gcs.close()
    assert proc.returncode == 0


def test_two_vehicles_on_the_real_default_ports():
    """The README's `tethersim up --vehicles 2`, as written: simulators on 4560 and 4561, both GCS links
    to 14550 (where pymavlink listens, as QGroundControl does), API links to 14540 and 14541."""
    with DefaultPorts():  # another default-port test waits for us, and we for it
        proc = up("--vehicles", "2", fast=False)
        gcs = FleetGcs("udpin:0.0.0.0:14550")
        collector = TruthCollector("tcp/127.0.0.1:7447")
        try:
            with running(proc):
                check_fleet(gcs, collector, 5.0)
                assert asyncio.run(mavsdk_system_id(14541)) == 2  # instance 1's API link, for MAVSDK
        finally:
            collector.close()
            gcs.close()
    assert proc.returncode == 0
