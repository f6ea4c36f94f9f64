"""What numba loads in the simulator's and the autopilot's processes before their first kernel:
everything but SciPy's BLAS.

The first kernel a process loads makes numba import its array functions, and that module asks at
import whether BLAS is there by importing `scipy.linalg`: 0.2 s of the 0.45 - 0.6 s a process spends
loading its kernels from the cache (benchmarks/README.md, tether_step.py, thirteenth session). The
answer only picks how numba's compiled `np.correlate` and `np.convolve` take an inner product; no
kernel of this project calls either, or BLAS at all. So that module is imported here with the probe
answering "no BLAS", and the probe is put back at once: code that does call BLAS (`np.dot` in an
njit function) still imports SciPy when it is typed, as before.

The modules that compile kernels call it when they are imported: the autopilot's `control`,
`estimator` and `tether_observer`, and `sitl.sensors` and `sitl.world`, which the physics server, a
direct run and a sweep's warm-up import before their first kernel. Package `__init__` files do not:
a telemetry machine imports `sitl` and never numba, and reading a scenario file imports
`autopilot_bridge` for its flight-stack personalities alone (both tested). The physics package
leaves the process as it finds it.
"""

from __future__ import annotations

import sys


def import_numba_arrays_without_scipy() -> bool:
    """Import numba's array functions without its BLAS probe; False when they were already imported
    (or numba has no such probe: the import is then numba's own, unchanged)."""
    if "numba.np.arraymath" in sys.modules:
        return False
    import numba.np.linalg as linalg

    probe = getattr(linalg, "ensure_blas", None)
    if probe is None:
        return False

    def no_blas() -> None:
        raise ImportError("not probed: tethersim's kernels call no BLAS")

    linalg.ensure_blas = no_blas
    try:
        import numba.np.arraymath as arraymath
    finally:
        linalg.ensure_blas = probe
    if getattr(arraymath, "ensure_blas", None) is no_blas:
        arraymath.ensure_blas = probe
    return True
