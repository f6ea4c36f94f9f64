"""The autopilot process: HAL over the HIL link, estimator, PD control, modes, GCS links. MAVLink only."""

from mavlink_wire.numba_start import import_numba_arrays_without_scipy

import_numba_arrays_without_scipy()  # before this process's first kernel (mavlink_wire/numba_start.py)
