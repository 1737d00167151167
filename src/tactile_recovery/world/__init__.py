"""The world: obstacles, their signed distance, normals and closest points."""

from .obstacles import (
    Box,
    Compound,
    Cylinder,
    HalfSpace,
    PackedWorld,
    Sphere,
    World,
    frame_with_z,
    pack,
    rotation_zyx,
)
from .sdf import primitive_sdf, query

__all__ = [
    "Box",
    "Compound",
    "Cylinder",
    "HalfSpace",
    "PackedWorld",
    "Sphere",
    "World",
    "frame_with_z",
    "pack",
    "primitive_sdf",
    "query",
    "rotation_zyx",
]
