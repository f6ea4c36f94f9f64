"""Dynamics of a tethered multicopter: rigid body plus a chain of n rigid links (docs/physics.md)."""

from vehicle_model.kernel_cache import invalidate_stale_cache

invalidate_stale_cache()  # before the compiled kernels are imported

# ruff: noqa: E402

from vehicle_model.base_motion import SEA_STATE_4, FixedBase, SeaState, Ship, Truck, UniformBase
from vehicle_model.model import SimulationDiverged, TetheredMulticopter, hat, rotation_from_euler
from vehicle_model.params import Environment, TetherParams, VehicleParams
from vehicle_model.state import State
from vehicle_model.wind import Gust, Turbulence, Wind

__all__ = [
    "SEA_STATE_4",
    "Environment",
    "FixedBase",
    "Gust",
    "SeaState",
    "Ship",
    "SimulationDiverged",
    "State",
    "TetherParams",
    "TetheredMulticopter",
    "Truck",
    "Turbulence",
    "UniformBase",
    "VehicleParams",
    "Wind",
    "hat",
    "rotation_from_euler",
]
