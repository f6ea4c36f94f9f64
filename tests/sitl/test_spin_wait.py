"""The lockstep link's wait policy: poll while the other side answers quickly, sleep when it does not or
when another process wants the core. A fake clock and yield: what is tested is the decision, not the
machine's speed."""

from __future__ import annotations

import pytest

from mavlink_wire import spin_wait
from mavlink_wire.spin_wait import CORES, RunQueue, SpinWait


class FakeTime:
    def __init__(self) -> None:
        self.now = 100.0
        self.yield_cost = 1e-6  # what one sched_yield takes: another process ran if this is long

    def perf_counter(self) -> float:
        return self.now

    def sched_yield(self) -> None:
        self.now += self.yield_cost


class FakeRunQueue(RunQueue):
    def __init__(self, runnable: int | None = 2) -> None:
        self.count = runnable

    def runnable(self) -> int | None:
        return self.count


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> FakeTime:
    fake = FakeTime()
    monkeypatch.setattr(spin_wait.time, "perf_counter", fake.perf_counter)
    monkeypatch.setattr(spin_wait.os, "sched_yield", fake.sched_yield)
    return fake


def test_a_fresh_wait_polls_until_its_budget_then_sleeps(clock: FakeTime) -> None:
    wait = SpinWait(budget_s=1e-3, run_queue=FakeRunQueue(CORES))
    assert wait.begin() is True
    polls = 0
    while wait.spin():
        polls += 1
    assert polls == pytest.approx(1000, abs=2)  # 1 ms of 1 us yields
    assert wait.spin() is False  # once asleep, it stays asleep for this wait
    wait.end()
    assert (wait.spun, wait.slept) == (0, 1)


def test_after_a_long_wait_the_next_one_sleeps_at_once_and_a_short_one_brings_polling_back(
    clock: FakeTime,
) -> None:
    wait = SpinWait(budget_s=1e-3, run_queue=FakeRunQueue(CORES))
    wait.begin()
    clock.now += 3.6e-3  # a paced, real-time server: the next frame comes 4 ms later
    wait.end()
    assert wait.begin() is False
    assert wait.spin() is False
    clock.now += 200e-6  # the frames come quickly again (this wait slept, but was short)
    wait.end()
    assert wait.begin() is True
    assert wait.spin() is True
    clock.now += 100e-6
    wait.end()
    assert (wait.spun, wait.slept) == (1, 2)


def test_a_slow_yield_means_the_core_is_wanted_and_the_wait_sleeps(clock: FakeTime) -> None:
    wait = SpinWait(budget_s=1e-3, run_queue=FakeRunQueue(CORES))
    wait.begin()
    assert wait.spin() is True
    clock.yield_cost = 200e-6  # another runnable process took the core for 200 us
    assert wait.spin() is False
    clock.yield_cost = 1e-6
    assert wait.spin() is False
    wait.end()
    assert wait.slept == 1
    wait.begin()  # the wait itself was short: the next one polls again, and looks again
    assert wait.spin() is True


def test_a_wait_sleeps_at_once_while_more_threads_are_runnable_than_there_are_cores(clock: FakeTime) -> None:
    queue = FakeRunQueue(CORES + 1)  # e.g. a second stack's server and autopilot both working
    wait = SpinWait(budget_s=1e-3, run_queue=queue)
    assert wait.begin() is False
    assert wait.spin() is False
    clock.now += 100e-6
    wait.end()
    queue.count = CORES  # the machine is free again: this stack's two processes and nothing else
    assert wait.begin() is True
    queue.count = CORES + 1  # a third thread wants a core: stop polling at once
    assert wait.spin() is False
    assert wait.polling is False
    wait.end()
    queue.count = None  # not Linux: the yields alone decide
    assert wait.begin() is True
    assert wait.spin() is True


def test_the_run_queue_is_read_from_proc_loadavg(tmp_path) -> None:
    loadavg = tmp_path / "loadavg"
    loadavg.write_text("0.52 0.58 0.59 3/210 4061\n")
    assert RunQueue(str(loadavg)).runnable() == 3
    loadavg.write_text("garbage\n")
    assert RunQueue(str(loadavg)).runnable() is None
    assert RunQueue(str(tmp_path / "missing")).runnable() is None
