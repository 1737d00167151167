"""Obstacle descriptions and their packing into the arrays the kernels read.

An obstacle is a primitive (:class:`HalfSpace`, :class:`Box`, :class:`Cylinder`,
:class:`Sphere`) or a :class:`Compound` (a union of primitives: a U-shaped trap, an
L-shaped corner). A :class:`World` is the ground plane (optional) plus a list of obstacles.
:func:`pack` turns one world per trial (same obstacle count or not) into padded arrays with
a leading trial axis, so every trial of a batch can have its own obstacle placement.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Union

import numpy as np

from .sdf import KIND_BOX, KIND_CYLINDER, KIND_HALFSPACE, KIND_NONE, KIND_SPHERE, PRIM_WIDTH


def _unit(v, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"{what}: must be a non-zero finite 3-vector")
    return v / n


def frame_with_z(axis) -> np.ndarray:
    """A rotation matrix whose third column is the unit ``axis`` (deterministic choice of x, y)."""
    z = _unit(axis, "axis")
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def rotation_zyx(yaw_deg: float = 0.0, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """Rotation matrix ``Rz(yaw) Ry(pitch) Rx(roll)`` from angles in degrees."""
    y, p, r = np.radians([yaw_deg, pitch_deg, roll_deg])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    return Rz @ Ry @ Rx


@dataclass
class HalfSpace:
    """Everything behind the plane through ``point`` with outward ``normal`` (a wall, the ground)."""

    point: Sequence[float] = (0.0, 0.0, 0.0)
    normal: Sequence[float] = (0.0, 0.0, 1.0)

    def rows(self):
        return [(KIND_HALFSPACE, np.asarray(self.point, float), frame_with_z(self.normal), (0, 0, 0))]


@dataclass
class Box:
    """A box of full edge lengths ``size`` centred at ``center``, rotated by ``rotation`` (3x3)."""

    center: Sequence[float]
    size: Sequence[float]
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def rows(self):
        size = np.asarray(self.size, dtype=float).reshape(3)
        if np.any(size <= 0):
            raise ValueError("box.size: every edge must be > 0")
        return [(KIND_BOX, np.asarray(self.center, float), np.asarray(self.rotation, float), size / 2)]


@dataclass
class Cylinder:
    """A finite cylinder of ``radius`` and ``length`` along ``axis`` centred at ``center``."""

    center: Sequence[float]
    radius: float
    length: float
    axis: Sequence[float] = (0.0, 0.0, 1.0)

    def rows(self):
        if not (self.radius > 0 and self.length > 0):
            raise ValueError("cylinder.radius and cylinder.length: must be > 0")
        dims = (self.radius, self.length / 2, 0.0)
        return [(KIND_CYLINDER, np.asarray(self.center, float), frame_with_z(self.axis), dims)]


@dataclass
class Sphere:
    center: Sequence[float]
    radius: float

    def rows(self):
        if not self.radius > 0:
            raise ValueError("sphere.radius: must be > 0")
        return [(KIND_SPHERE, np.asarray(self.center, float), np.eye(3), (self.radius, 0, 0))]


Primitive = Union[HalfSpace, Box, Cylinder, Sphere]


@dataclass
class Compound:
    """The union of several primitives: one obstacle with one signed distance (the minimum)."""

    parts: list

    def rows(self):
        if not self.parts:
            raise ValueError("compound.parts: needs at least one primitive")
        out = []
        for p in self.parts:
            if isinstance(p, Compound):
                raise ValueError("compound.parts: compounds cannot nest")
            out += p.rows()
        return out


Obstacle = Union[Primitive, Compound]


@dataclass
class World:
    """The ground plane (``ground=True``, at height ``ground_height``) and the obstacles."""

    obstacles: list = field(default_factory=list)
    ground: bool = True
    ground_height: float = 0.0

    def all_obstacles(self) -> list:
        """Obstacles in packed order: the ground (if any) first."""
        ground = [HalfSpace((0.0, 0.0, self.ground_height), (0.0, 0.0, 1.0))] if self.ground else []
        return ground + list(self.obstacles)


@dataclass
class PackedWorld:
    """Obstacles of a batch as arrays: ``kinds (B, P)``, ``groups (B, P)``, ``prims (B, P, 15)``.

    ``ground_group`` is the group index of the ground plane (-1 when there is none); the
    simulator ends a trial when a vertex touches it (if asked to). ``B`` may be 1 for a world
    shared by every trial.
    """

    kinds: np.ndarray
    groups: np.ndarray
    prims: np.ndarray
    n_groups: int
    ground_group: int

    @property
    def n_trials(self) -> int:
        return int(self.kinds.shape[0])

    def broadcast(self, n_trials: int):
        """The arrays repeated to ``n_trials`` rows (contiguous), for a world shared by all."""
        if self.n_trials == n_trials:
            return (np.array(self.kinds, dtype=np.int64), np.array(self.groups, dtype=np.int64),
                    np.array(self.prims, dtype=float))
        if self.n_trials != 1:
            raise ValueError(f"world has {self.n_trials} trials, cannot broadcast to {n_trials}")
        return tuple(np.repeat(a, n_trials, axis=0) for a in (self.kinds, self.groups, self.prims))


def pack(worlds: World | Sequence[World]) -> PackedWorld:
    """Pack one world (shared) or one world per trial into padded arrays.

    Every trial must agree on whether there is a ground plane; they may differ in the
    number of obstacles (missing ones are padding that never touches anything).
    """
    if isinstance(worlds, World):
        worlds = [worlds]
    if not worlds:
        raise ValueError("pack: needs at least one world")
    grounds = {w.ground for w in worlds}
    if len(grounds) != 1:
        raise ValueError("pack: all trials must agree on world.ground")
    per_trial = []
    for w in worlds:
        rows = []
        for g, ob in enumerate(w.all_obstacles()):
            rows += [(g,) + r for r in ob.rows()]
        per_trial.append((rows, len(w.all_obstacles())))
    B = len(worlds)
    P = max(1, max(len(r) for r, _ in per_trial))
    n_groups = max(1, max(n for _, n in per_trial))
    kinds = np.full((B, P), KIND_NONE, dtype=np.int64)
    groups = np.zeros((B, P), dtype=np.int64)
    prims = np.zeros((B, P, PRIM_WIDTH))
    for b, (rows, _) in enumerate(per_trial):
        for j, (g, kind, center, R, dims) in enumerate(rows):
            R = np.asarray(R, dtype=float)
            if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9):
                raise ValueError("obstacle rotation: must be a 3x3 rotation matrix")
            if not (np.isfinite(center).all() and np.isfinite(dims).all()):
                raise ValueError("obstacle: centre and dimensions must be finite")
            kinds[b, j] = kind
            groups[b, j] = g
            prims[b, j, 0:3] = center
            prims[b, j, 3:12] = R.reshape(9)
            prims[b, j, 12:15] = dims
    return PackedWorld(kinds, groups, prims, n_groups, 0 if worlds[0].ground else -1)
