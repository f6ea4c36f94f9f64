"""A process that loads the physics kernels does not import SciPy's linear algebra, and numba's BLAS
still works in it for code that calls it (vehicle_model/numba_start.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

LOAD_AND_CHECK = """
import sys
import numpy as np
from numba import njit
from vehicle_model.model import load_kernels

load_kernels()
print("scipy.linalg after the kernels:", "scipy.linalg" in sys.modules)

@njit
def product(a, b):
    return np.dot(a, b)

a = np.arange(12.0).reshape(3, 4)
b = np.arange(4.0)
assert np.array_equal(product(a, b), a @ b)
print("scipy.linalg after np.dot in njit:", "scipy.linalg" in sys.modules)
"""


def test_loading_the_kernels_imports_no_scipy_linalg_and_blas_still_works() -> None:
    done = subprocess.run([sys.executable, "-c", LOAD_AND_CHECK], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert "scipy.linalg after the kernels: False" in done.stdout, done.stdout
    # numba's BLAS probe was put back: typing np.dot imports SciPy's BLAS as numba always did
    assert "scipy.linalg after np.dot in njit: True" in done.stdout, done.stdout
