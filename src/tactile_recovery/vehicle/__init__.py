"""The vehicle: parameters, tensegrity shell, rigid-body dynamics and motors."""

from .dynamics import STATE_SIZE, VehicleArrays
from .params import VehicleParams, rod_directions, tensegrity_vertices, vehicle_preset

__all__ = [
    "STATE_SIZE",
    "VehicleArrays",
    "VehicleParams",
    "rod_directions",
    "tensegrity_vertices",
    "vehicle_preset",
]
