"""Several vehicles numbered as PX4 numbers its SITL instances.

PX4 derives everything per instance i from one number (`px4 -i i`): MAV_SYS_ID = i + 1
(`ROMFS/px4fmu_common/init.d-posix/rcS`), the simulator's TCP port 4560 + i (`simulator_tcp_port`
in `px4-rc.mavlinksim`), the GCS link's local UDP port 18570 + i sending to 14550 (so one
QGroundControl sees every vehicle, each by its system id), the API link's local port 14580 + i
sending to 14540 + i, capped at 14549 above instance 9 so it never lands on 14550
(`px4-rc.mavlink`). tethersim names instance i `drone{i+1}` on Zenoh. Pure: numbers in, numbers out.
"""

from __future__ import annotations

from dataclasses import dataclass

MAX_VEHICLES = 250  # MAV_SYS_ID 1..250
API_REMOTE_SPAN = 9  # px4-rc.mavlink: instances above 9 share 14540 + 9


@dataclass(frozen=True)
class BasePorts:
    """The ports of instance 0; instance i adds i to every one but the ground station's."""

    sim: int = 4560
    gcs_local: int = 18570
    gcs_remote: int = 14550  # the same for every instance
    api_local: int = 14580
    api_remote: int = 14540


@dataclass(frozen=True)
class Instance:
    """One vehicle of the fleet: its ports, MAVLink system id, Zenoh name and home offset (m east)."""

    index: int
    system_id: int
    name: str
    sim_port: int
    gcs_local_port: int
    gcs_remote_port: int
    api_local_port: int
    api_remote_port: int
    east_m: float


def instances(count: int, ports: BasePorts = BasePorts(), spacing_m: float = 5.0,
              first_name: str = "drone1") -> list[Instance]:
    """The fleet of `count` vehicles, homes `spacing_m` apart along east; one vehicle keeps `first_name`."""
    if not 1 <= count <= MAX_VEHICLES:
        raise ValueError(f"--vehicles: expected 1..{MAX_VEHICLES}, got {count}")
    fleet = []
    for i in range(count):
        fleet.append(Instance(
            index=i,
            system_id=i + 1,
            name=first_name if count == 1 else f"drone{i + 1}",
            sim_port=ports.sim + i,
            gcs_local_port=ports.gcs_local + i,
            gcs_remote_port=ports.gcs_remote,
            api_local_port=ports.api_local + i,
            api_remote_port=ports.api_remote + min(i, API_REMOTE_SPAN),
            east_m=i * spacing_m,
        ))
    return fleet
