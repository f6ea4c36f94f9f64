"""Fixed-rate tasks on the sensor clock: a task is due when HIL_SENSOR time has advanced one period.

The wall clock never enters here, so a lockstep run at any speed executes the same tasks at the
same simulated instants.
"""

from __future__ import annotations


class RateDivider:
    """Fires at most once per period of the driving clock (microseconds)."""

    def __init__(self, rate_hz: float) -> None:
        if rate_hz <= 0.0:
            raise ValueError("rate must be > 0")
        self.period_us = round(1e6 / rate_hz)
        self.next_us = -1

    def set_rate(self, rate_hz: float) -> None:
        self.period_us = round(1e6 / rate_hz)
        self.next_us = -1

    def due(self, now_us: int) -> bool:
        """True once per period. A jump (clock restart, long stall) re-anchors instead of bursting."""
        if (
            self.next_us < 0
            or now_us < self.next_us - self.period_us
            or now_us > self.next_us + 10 * self.period_us
        ):
            self.next_us = now_us + self.period_us
            return True
        if now_us >= self.next_us:
            self.next_us += self.period_us
            return True
        return False
