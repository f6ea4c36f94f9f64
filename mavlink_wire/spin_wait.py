"""How either end of a lockstep simulator link waits for the other: poll without sleeping first, then sleep.

In lockstep the physics server and the autopilot take turns: each frame one sends and then waits a few
hundred microseconds for the other's answer. Sleeping in `select` for that wait costs more than the
wait on a virtual machine: on this project's 2-core VM a loopback TCP round trip between two sleeping
processes takes about 145 us and 50 us of CPU a side (the core halts and is woken by the hypervisor),
against about 12 us when the waiting side keeps polling (benchmarks/README.md, "spin_wait").

So a wait that has been short recently is polled first, for up to `budget_s`, giving the core away
(`sched_yield`) between polls; a long wait (a paced, real-time frame loop) sleeps at once. Polling is
only worth it on an otherwise idle machine: a core that polls looks busy, and the scheduler then
queues the work of other processes (a second stack, a test client) behind it instead of moving it
there; two stacks at once ran 25 % slower polling. So a wait polls only while no more processes are
runnable than there are cores (`/proc/loadavg`, read at every poll), and sleeps from the moment
that changes or a yield takes long (another process wanted this very core). The decision changes
only when the answer is noticed, never what is answered or in which order: a lockstep run stays
bit-identical.
"""

from __future__ import annotations

import os
import time

BUDGET_S = 1e-3  # the longest wait worth polling for: a lockstep turn of the other side, with margin
CONTENDED_S = 30e-6  # a yield that took longer than this ran another process: stop polling
CORES = os.cpu_count() or 1


class RunQueue:
    """How many threads are runnable right now, machine-wide (the caller included); None if unknown."""

    def __init__(self, path: str = "/proc/loadavg") -> None:
        try:
            self._fd: int | None = os.open(path, os.O_RDONLY)
        except OSError:  # not Linux: decide by the yields alone
            self._fd = None

    def runnable(self) -> int | None:
        if self._fd is None:
            return None
        try:  # "0.52 0.58 0.59 2/210 4061": the fourth field is runnable/total
            return int(os.pread(self._fd, 128, 0).split()[3].split(b"/")[0])
        except (OSError, IndexError, ValueError):
            return None


_RUN_QUEUE = RunQueue()


class SpinWait:
    """One link end's waits: `begin()` when a wait starts, `spin()` after each empty poll, `end()` on data.

    `begin()` and `spin()` say whether to poll (again) at once (True) or to sleep in a blocking poll.
    """

    def __init__(self, budget_s: float = BUDGET_S, run_queue: RunQueue | None = None) -> None:
        self.budget_s = budget_s
        self._run_queue = _RUN_QUEUE if run_queue is None else run_queue
        self._worth = True  # the last wait was shorter than the budget
        self._started = 0.0
        self._until = 0.0
        self.spun = 0  # waits that ended while polling
        self.slept = 0  # waits that went to sleep (too long, or the core was wanted)

    def begin(self) -> bool:
        """A wait starts: True if it should poll first, False to sleep at once."""
        now = time.perf_counter()
        self._started = now
        polling = self._worth and self._machine_free()
        self._until = now + self.budget_s if polling else 0.0
        return polling

    @property
    def polling(self) -> bool:
        """Still within this wait's polling (after another socket's message interrupted it)."""
        return time.perf_counter() < self._until

    def spin(self) -> bool:
        if time.perf_counter() >= self._until:
            self._until = 0.0
            return False
        before = time.perf_counter()
        os.sched_yield()
        if time.perf_counter() - before > CONTENDED_S or not self._machine_free():
            self._until = 0.0
            return False
        return True

    def _machine_free(self) -> bool:
        runnable = self._run_queue.runnable()
        return runnable is None or runnable <= CORES

    def end(self) -> None:
        """The awaited message arrived: was the wait short enough to poll for next time?"""
        now = time.perf_counter()
        if now < self._until:
            self.spun += 1
        else:
            self.slept += 1
        self._worth = now - self._started < self.budget_s
        self._until = 0.0
