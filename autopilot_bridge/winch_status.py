"""The ground winch as the flight software knows it: from its WINCH_STATUS, as PX4 drivers meet the
controllers at a topic, and the few DO_WINCH commands the autopilot sends it.

The winch is ground hardware, MAVLink component 169 of this vehicle's system (sitl/winch_link.py);
the autopilot only listens to it and, around take-off and landing, asks it to pay out or reel in.
What it gives the flight software (docs/autopilot.md, "The winch"):

- the reach: a winch whose brake holds (WINCH_STATUS CLUTCH_ENGAGED or LOCKED) cannot pay out, so the
  vehicle may go no farther than the cable that is out; otherwise the drum's whole cable (TET_LENGTH);
- the tension at the drum for the over-tension failsafe while the status is fresh (TET_WINCH_TOUT),
  the thrust-based estimate otherwise;
- with TET_WINCH_AUTO, a braked drum released for a take-off (RATE_CONTROL at the climb rate, LOCK when
  the climb is done) and driven for a landing (RATE_CONTROL reeling in at the line speed the descent
  frees, LOCK on touchdown). A drum in its constant-tension mode is not braked and is left alone: it
  pays out and reels in by itself, which is what that mode is for.

Pure: no sockets. The requests wait in `requests` for mavlink_gcs to send.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot_bridge.params import ParamTable
from autopilot_bridge.topics import WinchStatus

NEWTONS_PER_KG = 9.80665  # WINCH_STATUS.tension is in kg
WINCH_COMPONENT = 169  # MAV_COMP_ID_WINCH
# MAV_WINCH_STATUS_FLAG bits that mean the drum is held and cannot pay out.
CLUTCH_ENGAGED, LOCKED = 8, 16
# WINCH_ACTIONS (MAV_CMD_DO_WINCH param 2) the autopilot uses.
RATE_CONTROL, LOCK = 2, 3
RATE_STEP = 0.1  # m/s: a landing's reel-in rate is commanded again when it has changed this much
RATE_PERIOD_S = 1.0  # ... and at most once a second


@dataclass(frozen=True)
class WinchRequest:
    """One MAV_CMD_DO_WINCH for the winch: WINCH_ACTIONS, p3 length (m), p4 rate (m/s)."""

    action: int
    length: float = math.nan
    rate: float = math.nan
    why: str = ""


class WinchMonitor:
    def __init__(self, params: ParamTable) -> None:
        self.params = params
        self.status = WinchStatus()
        self.requests: list[WinchRequest] = []
        self.driving = ""  # "takeoff" or "landing" while the autopilot drives the drum, else ""
        self._last_rate = math.nan
        self._last_rate_s = -math.inf

    # ---- what the winch says ------------------------------------------------------------
    def on_status(self, now: float, line_length: float, speed: float, tension_kg: float, flags: int) -> None:
        self.status = WinchStatus(now, float(line_length), float(speed), float(tension_kg) * NEWTONS_PER_KG,
                                  int(flags))

    def fresh(self, now: float) -> bool:
        return now - self.status.received_s <= self.params["TET_WINCH_TOUT"]

    def braked(self, now: float) -> bool:
        return self.fresh(now) and bool(self.status.flags & (CLUTCH_ENGAGED | LOCKED))

    def available_length(self, now: float) -> float | None:
        """The cable the vehicle may use: what is out while the brake holds; None: the drum's (TET_LENGTH)."""
        if self.braked(now) and math.isfinite(self.status.line_length):
            return self.status.line_length
        return None

    def tension(self, now: float) -> float | None:
        """The drum's load cell (N) while the status is fresh, else None."""
        t = self.status.tension
        return t if self.fresh(now) and math.isfinite(t) else None

    def speed_limit(self) -> float:
        """The fastest the vehicle may climb or descend: the winch's line speed (TET_WINCH_SPD), or inf."""
        limit = self.params["TET_WINCH_SPD"]
        return limit if limit > 0.0 else math.inf

    # ---- take-off and landing -----------------------------------------------------------
    def _auto(self) -> bool:
        return self.params.get_int("TET_WINCH_AUTO") == 1

    def on_takeoff(self, now: float) -> None:
        """The vehicle leaves the ground: a braked drum pays out at the climb rate."""
        if self._auto() and self.braked(now):
            rate = min(self.params["MPC_TKO_SPEED"], self.speed_limit())
            self.requests.append(WinchRequest(RATE_CONTROL, rate=rate, why="pay out for take-off"))
            self.driving = "takeoff"

    def on_climb_done(self) -> None:
        if self.driving == "takeoff":
            self.requests.append(WinchRequest(LOCK, why="take-off done"))
            self.driving = ""

    def on_descent(self, now: float, line_rate: float) -> None:
        """A landing descent, freeing `line_rate` m/s of cable (>= 0): a braked drum, or one the autopilot
        already drives, reels that in; commanded again as the rate changes, at most once a second."""
        if not self._auto() or not (self.driving == "landing" or self.braked(now)):
            return
        rate = -min(max(line_rate, 0.0), self.speed_limit())
        changed = not math.isfinite(self._last_rate) or abs(rate - self._last_rate) >= RATE_STEP
        if self.driving != "landing" or (changed and now - self._last_rate_s >= RATE_PERIOD_S):
            self.requests.append(WinchRequest(RATE_CONTROL, rate=rate, why="reel in for landing"))
            self.driving = "landing"
            self._last_rate, self._last_rate_s = rate, now

    def on_touchdown(self) -> None:
        if self.driving:
            self.requests.append(WinchRequest(LOCK, why="landed"))
            self.driving = ""
            self._last_rate = math.nan
