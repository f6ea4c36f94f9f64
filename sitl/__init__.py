"""The physics server: PX4 simulator protocol, pacing and lockstep, sensors, Zenoh truth."""

from mavlink_wire.numba_start import import_numba_arrays_without_scipy

import_numba_arrays_without_scipy()  # before this process's first kernel (mavlink_wire/numba_start.py)
