"""Compile (or load) every physics kernel the server steps with: `python -m sitl.warm_kernels`.

On a fresh install numba's cache is empty and the kernels take about a minute of each of two cores to
compile. `make test` runs this once before the parallel pass: otherwise the two pytest workers
and the servers their tests start each compile the same kernels at the same time, and a start-up that
waits for a server can run out of time. Each family: the fixed anchor (step and frame step), the
winch's reeling tether, and both on a moving base.
"""

from __future__ import annotations

import multiprocessing
import time

import numpy as np

from sitl import config, ground_winch, world
from vehicle_model.model import load_kernels


def _warm(base: str) -> None:
    """One base's kernels: without the winch, then with it (whose landed start settles on a fixed base)."""
    if base == "fixed":
        load_kernels()
    for winch in (False, True):
        cfg = config.from_dict({"base": {"kind": base}, "winch": {"enabled": winch}})
        model = world.build_model(cfg)
        if winch:
            drum = ground_winch.GroundWinch(cfg, model)
            drum.warm_up(drum.initial_state(cfg, 1e-3), 1e-3)
        else:
            state = model.step(world.initial_state(model, cfg), 1e-3, 25.0, np.zeros(3))
            if base == "fixed":  # what every truth sample calls: one kernel for every base
                model.tether_observables(state, 25.0, np.zeros(3))


def main() -> None:
    """The fixed and the moving base on two processes: each compiles kernels of its own (about 1 min each)."""
    start = time.perf_counter()
    with multiprocessing.get_context("fork").Pool(2) as pool:
        pool.map(_warm, ("fixed", "ship"))
    print(f"physics kernels ready in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
