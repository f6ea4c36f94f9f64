"""Compile (or load) every physics kernel the server steps with: `python -m sitl.warm_kernels`.

On a fresh install numba's cache is empty and the kernels take about 20 s of each of two cores to
compile. `make test` runs this once before the parallel pass: otherwise the two pytest workers
and the servers their tests start each compile the same kernels at the same time, and a start-up that
waits for a server can run out of time.

The two processes share the work without overlap. A moving base's run also steps the fixed-anchor
kernels (its landed start settles with the base held where it is at t = 0), so warming each base
family through a run's own start compiled the fixed anchor's step and the reeling step in both
processes at once: 33 s of wall and 52 s of CPU, against 22 s and about 32 s now (alternately).
Here one process takes the fixed anchor's kernels (step, frame step, the truth's forces) and the
moving base's frame, the other the reeling tether's on either base; each moving-base kernel is called
from a state that needs no settling.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable

import numpy as np

from sitl import config, ground_winch, sensors, world
from vehicle_model import initial
from vehicle_model.model import load_kernels

DT = 1e-3


def warm_fixed_anchor() -> None:
    """A fixed anchor's step and frame step, the one kernel every truth sample calls, and a moving
    base's frame (from its laid-out start: a run's own start would settle on the fixed anchor first),
    whose loop steps the rotors' kernels from Python."""
    load_kernels()
    cfg = config.from_dict({})
    model = world.build_model(cfg)
    state = model.step(world.initial_state(model, cfg), DT, 25.0, np.zeros(3))
    model.tether_observables(state, 25.0, np.zeros(3))
    warm_sensors(cfg)
    ship = config.from_dict({"base": {"kind": "ship"}})
    model = world.build_model(ship)
    landed = initial.landed(model, (ship.start.north_m, ship.start.east_m))
    model.step_frame(landed, DT, 1, world.build_rotors(ship), np.zeros(4))  # the rotors stepped in Python


def warm_sensors(cfg: config.SimConfig) -> None:
    """The sensors' per-frame kernels, with the argument types the server's frame gives them."""
    rng = np.random.default_rng(0)
    level, zero = np.eye(3), np.zeros(3)
    force = sensors.frame_specific_force(level, zero, zero, 0.004, 9.8)
    sensors.Imu(cfg.sensors.imu, rng, 250.0, False).sample(force, zero, 0.5)
    sensors.Magnetometer(cfg.sensors.mag, rng, False).sample(level)
    sensors.Magnetometer(cfg.sensors.mag, rng, True).sample(level)


def warm_reeling() -> None:
    """The reeling tether's step on a fixed anchor (every winch run settles with it), then on a moving
    base (stepped once from its laid-out start)."""
    fixed_winch = config.from_dict({"winch": {"enabled": True}})
    drum = ground_winch.GroundWinch(fixed_winch, world.build_model(fixed_winch))
    drum.warm_up(drum.initial_state(fixed_winch, DT), DT)
    ship_winch = config.from_dict({"base": {"kind": "ship"}, "winch": {"enabled": True}})
    drum = ground_winch.GroundWinch(ship_winch, world.build_model(ship_winch))
    start = ship_winch.start
    drum.warm_up(drum.tether.landed(drum.settings.initial_length, (start.north_m, start.east_m)), DT)


def _run(share: Callable[[], None]) -> None:
    share()


def main() -> None:
    """The two shares on two processes."""
    start = time.perf_counter()
    with multiprocessing.get_context("fork").Pool(2) as pool:
        pool.map(_run, (warm_fixed_anchor, warm_reeling))
    print(f"physics kernels ready in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
