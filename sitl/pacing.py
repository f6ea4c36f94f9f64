"""Pacing: absolute deadlines against the wall clock, lateness statistics, and the lockstep gate.

Frame k after a (re)start at wall time `base` is due at `base + k * period / speed`. Deadlines are
absolute, never "now + period", so sleeping late once does not shift every later frame: simulated
time minus wall time stays bounded by the worst lateness, over an hour as over a second. Only when the
loop falls hopelessly behind (a suspended process, a debugger) does the pacer start a new base, and it
counts that. Lockstep is a separate decision (the gate): a frame may follow only the autopilot's answer
to the previous one.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

_BIN_S = 10e-6  # lateness histogram resolution
_BINS = 2000  # 0 .. 20 ms, plus one overflow bin
_DRIFT_WINDOW = 250  # frames: one second at 250 Hz


@dataclass
class PacingStats:
    """Counters of one run: frames, late frames, worst lateness, restarts of the clock base."""

    frames: int = 0
    paced_frames: int = 0  # frames that had a wall-clock deadline
    late_frames: int = 0
    worst_lateness_s: float = 0.0
    worst_at_frame: int = 0  # which frame (count since the start) was the latest
    rebases: int = 0
    worst_offset_s: float = 0.0  # largest |simulated - wall x speed| of a frame since the last rebase
    histogram: np.ndarray = field(default_factory=lambda: np.zeros(_BINS + 1, dtype=np.int64))
    # Drift: how the mean offset (simulated - wall x speed) of the last second of paced frames differs
    # from that of the first second (since the last rebase). A single late frame does not move it.
    _first: list = field(default_factory=list)
    _last: deque = field(default_factory=lambda: deque(maxlen=_DRIFT_WINDOW))
    _percentiles_at: int = -1  # paced_frames when _percentiles was computed
    _percentiles: tuple = (0.0, 0.0, 0.0)

    def add_offset(self, offset: float) -> None:
        if len(self._first) < _DRIFT_WINDOW:
            self._first.append(offset)
        self._last.append(offset)
        if abs(offset) > self.worst_offset_s:
            self.worst_offset_s = abs(offset)

    def restart_drift(self) -> None:
        self._first.clear()
        self._last.clear()

    @property
    def drift_s(self) -> float:
        if not self._first:
            return 0.0
        return sum(self._last) / len(self._last) - sum(self._first) / len(self._first)

    def lateness_percentile(self, q: float) -> float:
        """Lateness (s) below which a fraction q of paced frames were sent (bin resolution 10 us)."""
        return self.lateness_percentiles((q,))[0]

    def lateness_percentiles(self, qs: tuple[float, ...]) -> tuple[float, ...]:
        """`lateness_percentile` of each q, from one cumulative sum of the histogram."""
        cumulative = np.cumsum(self.histogram)
        total = int(cumulative[-1])
        if total == 0:
            return tuple(0.0 for _ in qs)
        indices = np.searchsorted(cumulative, [q * total for q in qs], side="left").tolist()
        return tuple(min(index, _BINS) * _BIN_S + _BIN_S for index in indices)

    def _reported_percentiles(self) -> tuple[float, float, float]:
        """p50, p99, p99.9 (s), computed again only when a paced frame was added: every truth sample
        reports them, and a lockstep run adds no paced frame after its start."""
        if self._percentiles_at != self.paced_frames:
            self._percentiles_at = self.paced_frames
            self._percentiles = self.lateness_percentiles((0.5, 0.99, 0.999))  # zeros before any
        return self._percentiles

    def as_dict(self) -> dict:
        p50, p99, p999 = self._reported_percentiles()
        return {
            "frames": self.frames,
            "paced_frames": self.paced_frames,
            "late_frames": self.late_frames,
            "worst_lateness_ms": self.worst_lateness_s * 1e3,
            "worst_at_frame": self.worst_at_frame,
            "lateness_p50_ms": p50 * 1e3,
            "lateness_p99_ms": p99 * 1e3,
            "lateness_p999_ms": p999 * 1e3,
            "drift_ms": self.drift_s * 1e3,
            "worst_offset_ms": self.worst_offset_s * 1e3,
            "rebases": self.rebases,
        }


class Pacer:
    """Deadlines for frames of `period_s` simulated seconds at `speed` times real time (0: unpaced)."""

    def __init__(
        self, period_s: float, speed: float, late_threshold_s: float, rebase_after_s: float = 0.5
    ) -> None:
        self.period_s = period_s
        self.speed = speed
        self.late_threshold_s = late_threshold_s
        self.rebase_after_s = rebase_after_s
        self.stats = PacingStats()
        self._base = 0.0
        self._count = 0  # frames since the base

    def restart(self, now: float) -> None:
        """The next frame is due one period after `now` (after a pause, a connection, a mode change)."""
        self._base = now
        self._count = 0

    def deadline(self) -> float | None:
        """Wall time (s) at which the next frame is due; None when unpaced."""
        if self.speed <= 0.0:
            return None
        return self._base + (self._count + 1) * self.period_s / self.speed

    def record(self, now: float, count_lateness: bool = True) -> float:
        """A frame was sent at `now`; returns its lateness (s, 0 when unpaced or early)."""
        self.stats.frames += 1
        due = self.deadline()
        self._count += 1
        if due is None:
            return 0.0
        lateness = max(0.0, now - due)
        if count_lateness:
            stats = self.stats
            stats.paced_frames += 1
            stats.histogram[min(int(lateness / _BIN_S), _BINS)] += 1
            if lateness > self.late_threshold_s:
                stats.late_frames += 1
            if lateness > stats.worst_lateness_s:
                stats.worst_lateness_s = lateness
                stats.worst_at_frame = stats.frames
            stats.add_offset(self._count * self.period_s - (now - self._base) * self.speed)
        if lateness > self.rebase_after_s:
            self.stats.rebases += 1
            self.stats.restart_drift()
            self.restart(now)
        return lateness

    def sim_minus_wall_s(self, now: float) -> float:
        """Simulated time minus (wall time x speed) since the base: bounded when pacing holds."""
        if self.speed <= 0.0:
            return 0.0
        return self._count * self.period_s - (now - self._base) * self.speed


class LockstepGate:
    """In lockstep, a new frame waits for the autopilot's answer to the last frame sent.

    An answer is an actuator message whose time_usec is at least the last frame's time (PX4 stamps
    it with its lockstep clock, which the last HIL_SENSOR set) or 0 (an autopilot that does not stamp).
    Older stamps answer frames already superseded (sent while freewheeling): they update the motor
    commands but do not release a frame, so a backlog never makes the simulator run ahead.
    """

    def __init__(self) -> None:
        self.answered = False
        self.stale_answers = 0

    def frame_sent(self) -> None:
        self.answered = False

    def on_actuator(self, time_usec: int, last_frame_usec: int) -> None:
        if time_usec == 0 or time_usec >= last_frame_usec:
            self.answered = True
        else:
            self.stale_answers += 1


def real_time_factor(sim_elapsed_s: float, wall_elapsed_s: float) -> float:
    """Simulated seconds per wall second (0 when no wall time has passed)."""
    if wall_elapsed_s <= 0.0 or not math.isfinite(wall_elapsed_s):
        return 0.0
    return sim_elapsed_s / wall_elapsed_s
