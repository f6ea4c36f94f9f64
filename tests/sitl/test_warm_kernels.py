"""`python -m sitl.warm_kernels` (run by `make test` before the parallel pass) loads every physics kernel
a server's run steps with, on either base, with and without the winch.

Checked by signature, whatever the state of numba's cache: in a fresh process the warm-up's two shares
load (or compile) their kernels, then each family's start and a few frames, as the server runs them,
must add no specialisation. A missing one would compile in the first server that needs it, tens of
seconds on a fresh install, while a test waits for that server to start.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CHECK = """
import json, sys
import numpy as np
sys.path.insert(0, "tests")
from kernel_signatures import added_by
from sitl import config, ground_winch, warm_kernels, world

def every_family():
    for base in ("fixed", "ship"):
        for winch in (False, True):
            cfg = config.from_dict({"base": {"kind": base}, "winch": {"enabled": winch}})
            model = world.build_model(cfg)
            props = world.build_rotors(cfg)
            if winch:  # as the server starts a winch run: its own landed start, the drum stepping the tether
                drum = ground_winch.GroundWinch(cfg, model)
                s = drum.initial_state(cfg, 1e-3)
                for _ in range(3):
                    s, thrust, moment = model.step_frame(s, 1e-3, 4, props, np.full(4, 0.3), drum.step)
                drum.model_of(s).tether_observables(s, thrust, moment)  # the truth's cut model
            else:
                s = world.initial_state(model, cfg)
                for _ in range(3):
                    s, thrust, moment = model.step_frame(s, 1e-3, 4, props, np.full(4, 0.3))
                model.tether_observables(s, thrust, moment)

warm_kernels.warm_fixed_anchor()
warm_kernels.warm_reeling()
print(json.dumps(added_by(every_family)))
"""


def test_a_run_of_every_family_after_the_warm_up_loads_no_other_kernel() -> None:
    done = subprocess.run([sys.executable, "-c", CHECK], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads(done.stdout.strip().splitlines()[-1]) == {}
