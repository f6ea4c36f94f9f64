"""Compile (or load) every physics kernel the server steps with: `python -m sitl.warm_kernels`.

On a fresh install numba's cache is empty and the kernels take about two and a half minutes of one
core to compile. `make test` runs this once before the parallel pass: otherwise the two pytest workers
and the servers their tests start each compile the same kernels at the same time, and a start-up that
waits for a server can run out of time. Each family: the fixed anchor (step and frame step), the
winch's reeling tether, and both on a moving base.
"""

from __future__ import annotations

import time

import numpy as np

from sitl import config, ground_winch, world
from vehicle_model.model import load_kernels


def main() -> None:
    start = time.perf_counter()
    load_kernels()
    for base in ({"kind": "fixed"}, {"kind": "ship"}):
        for winch in (False, True):
            cfg = config.from_dict({"base": base, "winch": {"enabled": winch}})
            model = world.build_model(cfg)
            if winch:
                drum = ground_winch.GroundWinch(cfg, model)
                drum.warm_up(drum.initial_state(cfg, 1e-3), 1e-3)
            else:
                model.step(world.initial_state(model, cfg), 1e-3, 25.0, np.zeros(3))
    print(f"physics kernels ready in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
