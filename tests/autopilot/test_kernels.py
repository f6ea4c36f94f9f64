"""The autopilot's compiled sensor-rate kernels: the warm-up compiles every specialisation a flight uses.

A kernel called with another argument type than the warm-up's (an int for a float, a read-only or
strided array) compiles anew in the middle of a flight: a stall of a second on the lockstep's serial
path. Flying after the warm-up must add no signature.
"""

from __future__ import annotations

import math

from closed_loop import ClosedLoop
from numba.core.registry import CPUDispatcher

from autopilot_bridge import control, estimator, tether_observer
from autopilot_bridge.topics import NavState
from autopilot_bridge.warm_up import warm_up


def kernels() -> dict[str, CPUDispatcher]:
    found = {}
    for module in (control, estimator, tether_observer):
        for name, value in vars(module).items():
            if isinstance(value, CPUDispatcher):
                found[f"{module.__name__}.{name}"] = value
    return found


def test_a_flight_after_the_warm_up_compiles_nothing_new() -> None:
    warm_up()
    before = {name: list(k.signatures) for name, k in kernels().items()}
    # the kernels the flight path calls from Python (the others are compiled into them)
    assert sum(1 for s in before.values() if s) >= 6, before
    cl = ClosedLoop()
    c = cl.stack.commander
    assert cl.run(10.0, until=lambda l: l.stack.commander.preflight_failure() is None)
    assert c.arm().accepted and c.takeoff(math.nan).accepted
    assert cl.run(30.0, until=lambda l: l.stack.commander.mode == NavState.AUTO_LOITER)
    cl.run(2.0)
    after = {name: list(k.signatures) for name, k in kernels().items()}
    assert after == before
