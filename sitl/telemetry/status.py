"""The answer of the `tethersim/<vehicle>/status` queryable: which processes are up and how the links are.

Pure: the mirror hands in what it has counted and the latest physics status it has heard
(`truth/status`, sitl/truth_status.py), this returns the JSON-ready dict (schema
sitl/telemetry/schemas/mavlink_mirror_status.json). "Up" is judged from what arrives, never from
process tables, so the same answer is right when the vehicle is real hardware on a radio.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sitl.telemetry.mavlink_json import STATUS_SCHEMA, flight_mode_name, is_armed

# A MAVLink link is up while something arrived within this many seconds (3 missed 1 Hz heartbeats).
LINK_TIMEOUT_S = 3.0
# The physics server publishes its status (truth/status) about 5 times a second, running or waiting:
# a second of silence means it is gone or stopped.
PHYSICS_TIMEOUT_S = 1.0


@dataclass
class LinkCounters:
    """What the mirror counts on its MAVLink link."""

    connection: str
    started_at: float
    messages: int = 0
    bad_data: int = 0
    heartbeats_sent: int = 0
    link_losses: int = 0
    last_heard: float | None = None
    rates_hz: dict[str, float] = field(default_factory=dict)


@dataclass
class PhysicsView:
    """The latest `truth/status` the mirror heard, and when."""

    last_heard: float | None = None
    latest: Mapping[str, Any] | None = None


def _age(now: float, then: float | None) -> float | None:
    return None if then is None else max(0.0, now - then)


def status_payload(vehicle: str, now: float, pid: int, link: LinkCounters,
                   heartbeat: Mapping[str, Any] | None, physics_view: PhysicsView) -> dict[str, Any]:
    link_age = _age(now, link.last_heard)
    link_up = link_age is not None and link_age < LINK_TIMEOUT_S
    physics_age = _age(now, physics_view.last_heard)
    physics_up = physics_age is not None and physics_age < PHYSICS_TIMEOUT_S
    autopilot: dict[str, Any] = {"up": link_up, "last_heard_s": link_age}
    if heartbeat is not None:
        autopilot.update({
            "system_id": heartbeat.get("source_system"), "component_id": heartbeat.get("source_component"),
            "autopilot": heartbeat.get("autopilot"), "type": heartbeat.get("type"),
            "system_status": heartbeat.get("system_status"),
            "armed": is_armed(int(heartbeat.get("base_mode", 0))),
            "mode": flight_mode_name(int(heartbeat.get("autopilot", 0)), int(heartbeat.get("base_mode", 0)),
                                     int(heartbeat.get("custom_mode", 0))),
        })
    latest = physics_view.latest or {}
    rate = latest.get("truth_rate_hz")  # the server's own count of its truth samples
    physics: dict[str, Any] = {"up": physics_up, "last_heard_s": physics_age,
                               "truth_rate_hz": float(rate) if physics_up and isinstance(rate, (int, float))
                               else 0.0,
                               "status": latest.get("status"), "mode": latest.get("mode"),
                               "sim_time": latest.get("time")}
    return {
        "schema": STATUS_SCHEMA,
        "vehicle": vehicle,
        "time": now,
        "processes": {
            "mirror": {"up": True, "pid": pid, "uptime_s": max(0.0, now - link.started_at)},
            "autopilot": autopilot,
            "physics": physics,
        },
        "link": {
            "connection": link.connection, "healthy": link_up, "last_heard_s": link_age,
            "messages": link.messages, "messages_per_s": sum(link.rates_hz.values()),
            "rates_hz": dict(link.rates_hz), "bad_data": link.bad_data,
            "heartbeats_sent": link.heartbeats_sent, "link_losses": link.link_losses,
        },
        # The physics server's own counters, passed through as it publishes them (truth/status).
        "pacing": dict(latest.get("pacing") or {}),
        "simulator_link": dict(latest.get("link") or {}),
        "faults": dict(latest.get("faults") or {}),
    }
