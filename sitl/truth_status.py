"""The physics server's status on `tethersim/<vehicle>/truth/status`: its run state a few times a second.

A process that reports on the physics server (the MAVLink mirror's status queryable) needs what it
is doing, its pacing and link counters and how fast it publishes truth, not the truth itself: a
subscription to truth/state draws every sample over the network (125 a wall second at --speed 0,
4 - 18 kB each), and that delivery cost the lockstep a fifth to a quarter of its speed on 2 cores
(benchmarks/README.md, eleventh session). So the server publishes this small payload beside its
truth, about `MAX_HZ` a wall second at most and at once when its status, mode or detail changes.

Pure: the server hands in its run status and clock; schema `sitl/telemetry/schemas/truth_status.json`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # sitl.truth imports the physics, which the telemetry tools never load
    from sitl.truth import RunStatus

SCHEMA = "tethersim.truth.status/1"
MAX_HZ = 5.0  # a consumer that calls the server gone after 1 s of silence has five chances


def status_payload(vehicle: str, time_s: float, run: RunStatus, truth_rate_hz: float) -> dict:
    """The truth/status message: the run-state fields of truth/state, and the truth's wall-clock rate."""
    return {
        "schema": SCHEMA,
        "vehicle": vehicle,
        "time": time_s,
        "status": run.status,
        "status_detail": run.detail,
        "mode": run.mode,
        "truth_rate_hz": truth_rate_hz,
        "pacing": run.pacing,
        "link": run.link,
        "faults": run.faults,
    }


@dataclass
class StatusSchedule:
    """When a status goes out beside a truth sample: `MAX_HZ` at most, and whenever the state changed."""

    max_hz: float = MAX_HZ
    _last_wall: float = -math.inf
    _last_state: object = None

    def due(self, wall_s: float, state: object) -> bool:
        """`state`: anything that compares equal while nothing worth telling at once has changed."""
        # 5 % short of the interval: a caller that offers a sample every 1 / max_hz s (the idle truth)
        # is not skipped every other time by its jitter
        if state == self._last_state and wall_s - self._last_wall < 0.95 / self.max_hz:
            return False
        self._last_wall, self._last_state = wall_s, state
        return True
