"""Timeline.needs_observation: where it says time alone decides a frame, the timeline does the same
thing without the observation, so a lockstep runner may release that frame without waiting for its truth.

Checked against the timeline itself given the observation at every frame: two timelines fly the same
made-up flight side by side, one always observing, the other handed an observation that raises when
read (and a NaN position) wherever needs_observation, given the autopilot's estimate, says False.
Their commands, targets, events and step records must be the same frame for frame, and the second
must really have skipped frames. A third timeline is not updated at all where needs_observation
without an estimate says False, as a sitl run's server runs through those frames without holding
them (scenarios/sitl_run.py `_horizon`): the same again.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping

import numpy as np

from scenarios.spec import Step
from scenarios.timeline import Timeline

FRAME_S = 0.008  # the truth rate of a sitl run, 125 Hz


class Unobserved(Mapping):
    def __getitem__(self, key: str) -> float:
        raise AssertionError(f"read {key!r} at a frame said to need no observation")

    def __iter__(self) -> Iterator[str]:
        return iter(())

    def __len__(self) -> int:
        return 0


class Pilot:
    """Records every command with its time; refuses the first arm (the timeline retries it)."""

    def __init__(self, clock: list[float]) -> None:
        self.clock, self.log, self.arms = clock, [], 0

    def _say(self, *what: object) -> None:
        self.log.append((round(self.clock[0], 6), *what))

    def arm(self):
        self.arms += 1
        self._say("arm")
        return "not ready" if self.arms == 1 else None

    def disarm(self, force):
        self._say("disarm", force)

    def takeoff(self, target):
        self._say("takeoff", tuple(target))

    def hold(self, target):
        self._say("hold", tuple(target))

    def follow(self, offset):
        self._say("follow", tuple(offset))

    def goto(self, target, speed):
        self._say("goto", tuple(target), speed)

    def land(self):
        self._say("land")

    def inject(self, command):
        self._say("inject", repr(command))

    def set_param(self, name, value):
        self._say("set_param", name, value)


def flight(t: float) -> tuple[dict, np.ndarray]:
    """A made-up flight: climbs to 5 m from 3 s, drifts east, lands after 40 s."""
    altitude = 0.0 if t < 3 else min(5.0, (t - 3) * 1.0) if t < 40 else max(0.0, 5.0 - (t - 40))
    position = np.array([0.0, 0.1 * max(0.0, t - 10), -altitude])
    landed = altitude < 0.05
    observation = {"time": t, "altitude": altitude, "north": position[0], "east": position[1],
                   "down": position[2], "speed": 0.5, "climb_rate": 0.0, "position_error": 0.1,
                   "tension": 3.0 + 0.01 * t, "tilt_deg": 2.0, "theta_max_deg": 10.0, "landed": landed,
                   "in_air": not landed, "armed": 1 < t < 48, "disarmed": not 1 < t < 48,
                   "reached": False, "base_north": 0.0, "base_east": 0.0, "base_down": 0.0}
    return observation, position


STEPS = (
    Step("arm"),
    Step("takeoff", {"altitude": 5.0}, at=2.5),  # placed from the true position; done by the estimate
    Step("wait_until", {"condition": "altitude > 4.5"}),
    Step("hold", {"duration": 6.0}, name="hold"),
    Step("set_param", {"name": "MPC_XY_VEL_MAX", "value": 3.0}, at=14.0),
    Step("goto", {"offset": (1.0, 0.0, 0.0), "wait": False}),
    Step("wait", {"duration": 4.5}),
    Step("gust", {"amplitude": (2.0, 0.0, 0.0)}, at=25.0),
    Step("hold", {"duration": 10.0}),
    Step("land", when="tension > 3.2"),
    Step("wait_until", {"condition": "landed and disarmed"}, timeout=30.0),
)


def fly(skip: bool, run_through: bool = False) -> tuple[Pilot, Timeline, list, int]:
    clock = [0.0]
    pilot = Pilot(clock)
    timeline = Timeline(STEPS, home=np.zeros(3))
    targets, skipped = [], 0
    for k in range(int(60.0 / FRAME_S)):
        now = clock[0] = k * FRAME_S
        estimate = flight(now - FRAME_S)[1] + 0.05  # the autopilot's belief: a frame old, a bit off
        if run_through and not timeline.needs_observation(now):
            skipped += 1  # not even updated: the frame was never held
        elif skip and not timeline.needs_observation(now, estimate):
            skipped += 1
            timeline.update(now, Unobserved(), np.full(3, math.nan), pilot, estimate)
        else:
            observation, position = flight(now)
            timeline.update(now, observation, position, pilot, estimate)
        targets.append(tuple(timeline.target))
        if timeline.done:
            break
    return pilot, timeline, targets, skipped


def assert_same_decisions(flown: tuple, reference: tuple) -> None:
    """Two flights of `fly`: the same commands at the same times, targets, events and step records."""
    (pilot, timeline, targets, _), (r_pilot, r_timeline, r_targets, _) = flown, reference
    assert pilot.log == r_pilot.log
    assert np.array_equal(np.array(targets), np.array(r_targets), equal_nan=True)
    assert timeline.events == r_timeline.events
    assert [(r.started, r.finished, r.outcome) for r in timeline.records] == [
        (r.started, r.finished, r.outcome) for r in r_timeline.records]


def test_frames_said_to_need_no_observation_are_decided_the_same_without_it():
    observing = fly(skip=False)
    skipping = fly(skip=True)
    assert observing[1].completed, observing[1].failure
    assert_same_decisions(skipping, observing)
    # The climb, the holds, the wait, the arm's retry and the `at` steps' waits: most of the flight.
    assert skipping[3] > 0.5 * len(observing[2]), (skipping[3], len(observing[2]))
    assert observing[0].arms == 2  # the refusal was retried


def test_frames_time_alone_decides_need_no_update_at_all():
    observing = fly(skip=False)
    running = fly(skip=False, run_through=True)
    assert_same_decisions(running, observing)
    # The holds, the wait, the arm's retry and the `at` steps' waits (the climb needs the estimate).
    assert running[3] > 0.4 * len(observing[2]), (running[3], len(observing[2]))


def test_a_step_that_acts_or_watches_needs_the_observation():
    timeline = Timeline((Step("wait_until", {"condition": "altitude > 1"}),
                         Step("hold", {"duration": 2.0})), home=np.zeros(3))
    assert timeline.needs_observation(0.0)  # a condition is watched
    observation, position = flight(10.0)
    timeline.update(10.0, observation, position, Pilot([10.0]), position)  # met: the hold starts
    assert timeline.index == 1 and timeline.phase == "running"
    assert not timeline.needs_observation(11.0)
    assert timeline.needs_observation(12.0)  # the hold ends: what follows may act on the position
