"""Message rates over a sliding window of arrival times, as `ros2 topic hz` reports them.

Pure bookkeeping: callers pass the arrival times in (any monotonic clock), so the numbers are
testable without waiting and the same code serves the mirror's status, `telemetry list` and `hz`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field


@dataclass(frozen=True)
class RateSummary:
    """What one window says: average rate and the spread of the intervals behind it."""

    rate_hz: float
    samples: int
    min_interval_s: float
    max_interval_s: float
    std_interval_s: float


@dataclass
class RateMeter:
    """Arrival times of one stream within the last `window_s` seconds."""

    window_s: float = 5.0
    times: deque[float] = field(default_factory=deque)
    total: int = 0

    def add(self, t: float) -> None:
        self.times.append(t)
        self.total += 1
        self._forget_before(t - self.window_s)

    def _forget_before(self, cutoff: float) -> None:
        while self.times and self.times[0] < cutoff:
            self.times.popleft()

    def last(self) -> float | None:
        return self.times[-1] if self.times else None

    def rate(self, now: float) -> float:
        """Samples per second over the window ending `now`; 0 once the stream has gone silent."""
        self._forget_before(now - self.window_s)
        if len(self.times) < 2:
            return 0.0
        span = self.times[-1] - self.times[0]
        if span <= 0.0:
            return 0.0
        # A stream that stopped must read as slowing down, not as its old rate forever.
        silent = now - self.times[-1]
        mean_interval = span / (len(self.times) - 1)
        if silent > mean_interval:
            span += silent - mean_interval
        return (len(self.times) - 1) / span

    def summary(self, now: float) -> RateSummary:
        rate = self.rate(now)
        intervals = [b - a for a, b in zip(self.times, list(self.times)[1:], strict=False)]
        if not intervals:
            return RateSummary(rate, len(self.times), math.nan, math.nan, math.nan)
        mean = sum(intervals) / len(intervals)
        std = math.sqrt(sum((x - mean) ** 2 for x in intervals) / len(intervals))
        return RateSummary(rate, len(self.times), min(intervals), max(intervals), std)


@dataclass
class RateTable:
    """One RateMeter per key, for `telemetry list` and the mirror's per-message rates."""

    window_s: float = 5.0
    meters: dict[str, RateMeter] = field(default_factory=dict)

    def add(self, key: str, t: float) -> None:
        meter = self.meters.get(key)
        if meter is None:
            meter = self.meters[key] = RateMeter(self.window_s)
        meter.add(t)

    def rates(self, now: float) -> dict[str, float]:
        return {key: meter.rate(now) for key, meter in sorted(self.meters.items())}
