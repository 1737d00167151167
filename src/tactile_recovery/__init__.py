"""tactile-recovery: collision-resilient drones with tactile feedback.

A batched, compiled simulator of a quadrotor in an icosahedral tensegrity shell hitting its
world, after Bredenbeck et al., Drones 2025 (9), 758. Conventions: world z up; quaternions
(w, x, y, z), body -> world; body rates in the body frame; obstacle normals point outward.
"""

__version__ = "0.1.0"

from . import _numba_cache

_numba_cache.configure()

from .contact import ContactParams
from .control import ControllerParams
from .simulation import SimLog, SimOptions, hover_state, simulate
from .vehicle import VehicleParams
from .world import Box, Compound, Cylinder, HalfSpace, Sphere, World

__all__ = [
    "Box",
    "Compound",
    "ContactParams",
    "ControllerParams",
    "Cylinder",
    "HalfSpace",
    "SimLog",
    "SimOptions",
    "Sphere",
    "VehicleParams",
    "World",
    "__version__",
    "hover_state",
    "simulate",
]
