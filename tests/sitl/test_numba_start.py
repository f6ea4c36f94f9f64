"""The simulator's and the autopilot's processes load their kernels without importing SciPy's linear
algebra, and numba's BLAS still works in them for code that calls it (mavlink_wire/numba_start.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

LOADS = {
    # what the physics server loads first (a direct run: the autopilot's package, below)
    "physics": "import sitl.server\nfrom vehicle_model.model import load_kernels\nload_kernels()",
    # what the autopilot loads before it connects
    "autopilot": "from autopilot_bridge.warm_up import warm_up\nwarm_up()",
    # what a sweep loads before it forks its workers (a direct run's kernels)
    "sweep": "from scenarios.sweep import warm_up\nwarm_up()",
}

CHECK = """
import sys
import numpy as np
from numba import njit
{load}
print("scipy.linalg after the kernels:", "scipy.linalg" in sys.modules)

@njit
def product(a, b):
    return np.dot(a, b)

a = np.arange(12.0).reshape(3, 4)
b = np.arange(4.0)
assert np.array_equal(product(a, b), a @ b)
print("scipy.linalg after np.dot in njit:", "scipy.linalg" in sys.modules)
"""


@pytest.mark.parametrize("process", sorted(LOADS))
def test_loading_the_kernels_imports_no_scipy_linalg_and_blas_still_works(process: str) -> None:
    done = subprocess.run([sys.executable, "-c", CHECK.format(load=LOADS[process])], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "scipy.linalg after the kernels: False" in done.stdout, done.stdout
    # numba's BLAS probe was put back: typing np.dot imports SciPy's BLAS as numba always did
    assert "scipy.linalg after np.dot in njit: True" in done.stdout, done.stdout


def test_reading_a_scenario_or_starting_a_sweep_imports_no_numba() -> None:
    """The call sites sit in the modules that compile kernels, not in package __init__ files: reading a
    scenario file (`tethersim scenario check`) and a sweep's start before its warm-up stay light."""
    code = ("import sys\nimport scenarios.sweep\nfrom scenarios import Scenario\n"
            "Scenario.load('scenarios/library/hover.toml')\nprint('numba' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"

