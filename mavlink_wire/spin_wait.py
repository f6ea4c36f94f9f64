"""How either end of a lockstep simulator link waits for the other: poll without sleeping first, then sleep.

In lockstep the physics server and the autopilot take turns: each frame one sends and then waits a few
hundred microseconds for the other's answer. Sleeping in `select` for that wait costs more than the
wait on a virtual machine: on this project's 2-core VM a loopback TCP round trip between two sleeping
processes takes about 145 us and 50 us of CPU a side (the core halts and is woken by the hypervisor),
against about 12 us when the waiting side keeps polling (benchmarks/README.md, "spin_wait").

So a wait that has been short recently is polled first, for up to `budget_s`, giving the core away
(`sched_yield`) between polls; a long wait (a paced, real-time frame loop) sleeps at once. A yield that
took long means another process wanted this core: polling would take CPU from it, so the wait sleeps
from there on. The decision changes only when the answer is noticed, never what is answered or in
which order: a lockstep run stays bit-identical.
"""

from __future__ import annotations

import os
import time

BUDGET_S = 1e-3  # the longest wait worth polling for: a lockstep turn of the other side, with margin
CONTENDED_S = 30e-6  # a yield that took longer than this ran another process: stop polling


class SpinWait:
    """One link end's waits: `begin()` when a wait starts, `spin()` after each empty poll, `end()` on data.

    `spin()` says whether to poll again at once (True) or to sleep in a blocking poll (False).
    """

    def __init__(self, budget_s: float = BUDGET_S) -> None:
        self.budget_s = budget_s
        self._worth = True  # the last wait was shorter than the budget
        self._started = 0.0
        self._until = 0.0
        self.spun = 0  # waits that ended while polling
        self.slept = 0  # waits that went to sleep (too long, or the core was wanted)

    def begin(self) -> None:
        now = time.perf_counter()
        self._started = now
        self._until = now + self.budget_s if self._worth else now

    def spin(self) -> bool:
        if time.perf_counter() >= self._until:
            self._until = 0.0
            return False
        before = time.perf_counter()
        os.sched_yield()
        if time.perf_counter() - before > CONTENDED_S:
            self._until = 0.0
            return False
        return True

    def end(self) -> None:
        """The awaited message arrived: was the wait short enough to poll for next time?"""
        now = time.perf_counter()
        if now < self._until:
            self.spun += 1
        else:
            self.slept += 1
        self._worth = now - self._started < self.budget_s
        self._until = 0.0
