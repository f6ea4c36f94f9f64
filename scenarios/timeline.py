"""The timeline: walks a scenario's steps in order against what the vehicle is doing. Pure logic.

Each step first waits for its trigger (`at` a time, `when` a condition, or nothing), then acts
through a Pilot, then, if it is a step that waits (hold, wait, takeoff, goto, wait_until), stays
current until it is done. A refused command or a step that waits longer than its timeout fails the
timeline, which then stops issuing anything: the run ends and the summary says which step and why.
Both runners (direct and sitl) drive the same Timeline, so a scenario means the same in each.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from scenarios.spec import WAITING_ACTIONS, Step
from sitl import faults

# A refused arm or take-off is tried again (a real autopilot refuses to arm until its estimator has
# converged, and a ground station keeps asking) every RETRY_S of simulated time, until the timeout.
RETRIED_ACTIONS = ("arm", "takeoff")
RETRY_S = 0.5


class Pilot(Protocol):
    """What the timeline commands. Each method returns None when accepted, else the refusal's reason."""

    def arm(self) -> str | None: ...
    def disarm(self, force: bool) -> str | None: ...
    def takeoff(self, target: np.ndarray) -> str | None: ...
    def hold(self, target: np.ndarray) -> str | None: ...
    def follow(self, offset: np.ndarray) -> str | None: ...
    def goto(self, target: np.ndarray, speed: float | None) -> str | None: ...
    def land(self) -> str | None: ...
    def inject(self, command: faults.Command) -> str | None: ...
    def set_param(self, name: str, value: float) -> str | None: ...


def follow_offset(step: Step) -> np.ndarray:
    """A follow step's place relative to the base, NED (m)."""
    a = step.args
    return np.array([a["north"], a["east"], -a["up"]], dtype=float)


def base_position(observation: Mapping[str, float | bool]) -> np.ndarray:
    """Where the base's anchor is (NED, m), from the observation (NaN where unknown)."""
    return np.array([float(observation.get(k, math.nan)) for k in ("base_north", "base_east", "base_down")])


@dataclass
class StepRecord:
    """When a step started and finished (s of simulation time), for windows and the report."""

    index: int
    name: str
    action: str
    started: float = math.nan
    finished: float = math.nan
    outcome: str = "pending"  # pending | done | failed | skipped


@dataclass
class Timeline:
    steps: tuple[Step, ...]
    home: np.ndarray  # NED of the take-off point (the ground under the start position)
    acceptance: tuple[float, float] = (0.5, 0.3)  # m: horizontal and vertical acceptance radii
    target: np.ndarray = field(default_factory=lambda: np.full(3, math.nan))  # commanded position, NED
    index: int = 0
    phase: str = "trigger"  # trigger | running
    phase_since: float = 0.0
    retry_at: float = -math.inf
    failure: str = ""
    events: list[tuple[float, str]] = field(default_factory=list)
    records: list[StepRecord] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.records = [StepRecord(i, s.name, s.action) for i, s in enumerate(self.steps)]

    @property
    def done(self) -> bool:
        return self.index >= len(self.steps) or bool(self.failure)

    @property
    def completed(self) -> bool:
        return self.index >= len(self.steps) and not self.failure

    def reached(self, position: np.ndarray) -> bool:
        """Within the acceptance radii of the target (axes without a target count as reached)."""
        t = self.target
        horizontal = 0.0 if math.isnan(t[0]) else math.hypot(position[0] - t[0], position[1] - t[1])
        vertical = 0.0 if math.isnan(t[2]) else abs(position[2] - t[2])
        return horizontal < self.acceptance[0] and vertical < self.acceptance[1]

    def needs_observation(self, now: float, believed: np.ndarray | None = None) -> bool:
        """Whether update(now, ..., believed) may read the observation or the true position; False only
        where what it does at `now` depends on the time (and the estimate `believed`, when given) alone:
        a timed step (hold, wait) still running, a refused step's retry not due yet, a step whose `at`
        has not come, a take-off or go-to the estimate shows not done yet. A lockstep runner need not
        wait for the truth of such a frame before releasing it: the decisions are the same."""
        if self.done:
            return False
        step = self.steps[self.index]
        if self.phase == "trigger":
            return not (now < self.retry_at - 1e-9 or (step.at is not None and now < step.at - 1e-9))
        timed = step.action in ("hold", "wait")  # _finished reads the clock alone for these
        judged = step.action in ("takeoff", "goto") and step.args.get("wait", True) and believed is not None
        if timed or judged:
            # done: the next step acts (a timed step's end does not look at the position)
            return self._finished(step, now, {}, self.target if believed is None else believed)
        return True

    def update(
        self,
        now: float,
        observation: Mapping[str, float | bool],
        position: np.ndarray,
        pilot: Pilot,
        believed: np.ndarray | None = None,
    ) -> None:
        """Advance as far as the current observation allows (several instant steps may run at once).

        `position` is the true position (targets are placed from it); `believed` the autopilot's own
        estimate, which decides when a take-off or go-to is done, as the autopilot itself would
        (default: the true position, as in direct mode).
        """
        believed = position if believed is None else believed
        while not self.done:
            step = self.steps[self.index]
            if self.phase == "trigger":
                if now < self.retry_at - 1e-9:
                    return
                if not self._triggered(step, now, observation):
                    if now - self.phase_since > step.timeout and step.when is not None:
                        self._fail(now, f"condition '{step.when}' not met within {step.timeout:g} s")
                    return
                record = self.records[self.index]
                if math.isnan(record.started):
                    record.started = now
                reason = self._act(step, now, position, pilot, observation)
                if (
                    reason
                    and step.action in RETRIED_ACTIONS
                    and now - record.started + RETRY_S <= step.timeout
                ):
                    if self.retry_at == -math.inf:
                        self.events.append(
                            (
                                now,
                                f"step {self.index} {step.describe()}: refused ({reason}), "
                                f"trying again every {RETRY_S:g} s",
                            )
                        )
                    self.retry_at = now + RETRY_S
                    return
                self.retry_at = -math.inf
                self.events.append(
                    (now, f"step {self.index} {step.describe()}" + (f": refused: {reason}" if reason else ""))
                )
                if reason:
                    self._fail(now, f"refused: {reason}")
                    return
                self.phase, self.phase_since = "running", now
            if not self._finished(step, now, observation, believed):
                if step.action in WAITING_ACTIONS and now - self.phase_since > step.timeout:
                    self._fail(now, f"not done within {step.timeout:g} s")
                return
            self.records[self.index].finished = now
            self.records[self.index].outcome = "done"
            self.index += 1
            self.phase, self.phase_since = "trigger", now

    def _fail(self, now: float, reason: str) -> None:
        step = self.steps[self.index]
        self.failure = f"step {self.index} ({step.describe()}): {reason}"
        self.records[self.index].outcome = "failed"
        self.records[self.index].finished = now
        for record in self.records[self.index + 1 :]:
            record.outcome = "skipped"
        self.events.append((now, f"timeline failed: {self.failure}"))

    @staticmethod
    def _triggered(step: Step, now: float, observation: Mapping[str, float | bool]) -> bool:
        if step.at is not None:
            return now >= step.at - 1e-9
        if step.when is not None:
            return step.when.holds(observation)
        return True

    def _act(self, step: Step, now: float, position: np.ndarray, pilot: Pilot,
             observation: Mapping[str, float | bool]) -> str | None:
        a = step.args
        if step.action == "arm":
            return pilot.arm()
        if step.action == "disarm":
            return pilot.disarm(bool(a.get("force", False)))
        if step.action == "takeoff":
            target = np.array([position[0], position[1], self.home[2] - a["altitude"]])
            reason = pilot.takeoff(target)
            if not reason:
                self.target = target
            return reason
        if step.action == "hold":
            if np.any(np.isnan(self.target)):
                self.target = np.array(position, dtype=float)
            return pilot.hold(self.target.copy())
        if step.action == "follow":
            offset = follow_offset(step)
            reason = pilot.follow(offset)
            if not reason:
                self.target = base_position(observation) + offset
            return reason
        if step.action == "goto":
            if "position" in a:
                target = np.array(a["position"], dtype=float)
            else:
                base = self.target if not np.any(np.isnan(self.target)) else np.asarray(position, dtype=float)
                target = base + np.array(a["offset"], dtype=float)
            reason = pilot.goto(target, a.get("speed"))
            if not reason:
                self.target = target
            return reason
        if step.action == "land":
            reason = pilot.land()
            if not reason:
                self.target = np.array([position[0], position[1], math.nan])
            return reason
        if step.action in ("set_wind", "gust", "fault"):
            return pilot.inject(step.fault_command())
        if step.action == "set_param":
            return pilot.set_param(a["name"], a["value"])
        return None  # wait, wait_until: nothing to command

    def _finished(
        self, step: Step, now: float, observation: Mapping[str, float | bool], believed: np.ndarray
    ) -> bool:
        a = step.args
        if step.action == "follow":  # the target rides the base
            self.target = base_position(observation) + follow_offset(step)
        if step.action in ("hold", "wait", "follow"):
            return now - self.phase_since >= a["duration"] - 1e-9
        if step.action == "wait_until":
            return a["condition"].holds(observation)
        if step.action == "takeoff" and a.get("wait", True):
            # As the autopilot's navigator decides it: the altitude alone.
            return math.isnan(self.target[2]) or abs(believed[2] - self.target[2]) < self.acceptance[1]
        if step.action == "goto" and a.get("wait", True):
            return self.reached(believed)
        return True

    def windows(self) -> dict[str, tuple[float, float]]:
        """Named steps -> [started, finished] (finished is NaN for a step still running)."""
        return {r.name: (r.started, r.finished) for r in self.records if r.name}
