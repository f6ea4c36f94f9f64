"""The fleet's numbering as PX4 numbers SITL instances, and what `tethersim up --vehicles N` starts
(the argv of each child: pure functions, no process started)."""

from __future__ import annotations

import sys

import pytest

from scenarios import fleet, launcher


def test_instances_follow_px4s_rcs_and_px4_rc_mavlink() -> None:
    vehicles = fleet.instances(12)
    second = vehicles[1]
    assert (second.system_id, second.name, second.sim_port) == (2, "drone2", 4561)
    assert (second.gcs_local_port, second.gcs_remote_port) == (18571, 14550)
    assert (second.api_local_port, second.api_remote_port) == (14581, 14541)
    assert second.east_m == 5.0
    assert {v.gcs_remote_port for v in vehicles} == {14550}  # one QGroundControl sees them all
    # px4-rc.mavlink: above instance 9 the offboard remote stays at 14549, never reaching 14550.
    assert [v.api_remote_port for v in vehicles[9:]] == [14549, 14549, 14549]
    assert fleet.instances(1, first_name="mine")[0].name == "mine"
    with pytest.raises(ValueError, match=r"1\.\.250"):
        fleet.instances(0)


def test_one_vehicle_starts_exactly_what_it_started_before_fleets() -> None:
    args = launcher.build_parser().parse_args([])
    py = [sys.executable, "-m", "scenarios.cli"]
    children = dict(launcher.child_commands(args))
    assert children["physics server"] == [*py, "sim", "--port", "4560", "--speed", "1.0", "--seed", "0",
                                          "--zenoh-listen", "tcp/127.0.0.1:7447", "--vehicle", "drone1",
                                          "--autopilot-gcs", "127.0.0.1:18570"]  # the ground hardware reports
    assert children["autopilot"] == [*py, "autopilot", "--sim", "127.0.0.1:4560", "--gcs-port", "18570",
                                     "--gcs-remote", "127.0.0.1:14550", "--api-port", "14580",
                                     "--api-remote", "127.0.0.1:14540", "--log-dir", "logs",
                                     "--log-level", "WARNING"]
    assert children["telemetry mirror"] == [*py, "telemetry", "mirror", "--mavlink", "udpout:127.0.0.1:18570",
                                            "--connect", "tcp/127.0.0.1:7447", "--vehicle", "drone1"]


def test_the_second_vehicle_is_instance_1_on_the_first_ones_zenoh_network() -> None:
    args = launcher.build_parser().parse_args(["--vehicles", "2", "--spacing", "7.5", "--no-dashboard",
                                                    "--no-foxglove"])
    children = dict(launcher.child_commands(args))
    assert sorted(children) == sorted(f"{kind} drone{i}" for i in (1, 2)
                                      for kind in ("physics server", "autopilot", "telemetry mirror"))
    sim = children["physics server drone2"]
    assert sim[sim.index("--port") + 1] == "4561"
    assert sim[sim.index("--home-offset") + 1: sim.index("--home-offset") + 3] == ["0", "7.5"]
    assert sim[sim.index("--instance") + 1] == "1" and sim[sim.index("--vehicle") + 1] == "drone2"
    assert sim[sim.index("--zenoh-connect") + 1] == "tcp/127.0.0.1:7447"  # instance 0 listens there
    assert sim[sim.index("--zenoh-listen") + 1] == "tcp/127.0.0.1:0"
    first = children["physics server drone1"]
    assert "--zenoh-connect" not in first and "--home-offset" not in first
    autopilot = children["autopilot drone2"]
    assert autopilot[autopilot.index("--sysid") + 1] == "2"
    assert autopilot[autopilot.index("--gcs-remote") + 1] == "127.0.0.1:14550"
    assert autopilot[autopilot.index("--api-remote") + 1] == "127.0.0.1:14541"
    assert autopilot[autopilot.index("--log-dir") + 1] == "logs/drone2"  # ULogs of one second never collide
    mirror = children["telemetry mirror drone2"]
    assert mirror[mirror.index("--system-id") + 1] == "2"
    assert mirror[mirror.index("--mavlink") + 1] == "udpout:127.0.0.1:18571"


def test_bad_fleet_options_are_refused_with_a_message(capsys) -> None:
    assert launcher.main(["--vehicles", "0"]) == 2
    assert "--vehicles must be 1..250" in capsys.readouterr().err
    assert launcher.main(["--vehicles", "2", "--vehicle", "alpha"]) == 2
    assert "--vehicle names a single one" in capsys.readouterr().err
    assert launcher.main(["--vehicles", "2", "--spacing", "nan"]) == 2
    assert "--spacing" in capsys.readouterr().err
