"""Rotation helpers shared by every kernel.

Conventions, stated once for the whole package:

* World frame: right-handed, z up, gravity ``(0, 0, -9.81)`` m/s^2.
* Attitude: unit quaternion ``q = [w, x, y, z]`` (scalar first, Hamilton product),
  rotating body-frame vectors into the world frame: ``x_world = R(q) x_body``.
* Angular velocity ``omega`` is expressed in the body frame (Eq. 1); the impulse model of
  later issues converts it to the world frame where it needs to.
* Obstacle normals point out of the obstacle, toward free space.

All functions are ``numba.njit`` so the hot kernels can call them; they work on plain
Python floats and numpy arrays too.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

GRAVITY = 9.81


@njit(cache=True, error_model="numpy", inline="always")
def quat_to_rotmat(q, R):
    """Fill the 3x3 ``R`` with the rotation matrix of the unit quaternion ``q`` (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (x * z + w * y)
    R[1, 0] = 2.0 * (x * y + w * z)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (y * z + w * x)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True, error_model="numpy", inline="always")
def quat_normalize(q):
    """Normalise ``q`` in place and keep ``w >= 0`` (the same rotation, a unique sign)."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0.0:
        n = -n
    for i in range(4):
        q[i] /= n


@njit(cache=True, error_model="numpy", inline="always")
def quat_mul(a0, a1, a2, a3, b0, b1, b2, b3):
    """The Hamilton product ``a (x) b`` of two quaternions given as numbers, as four."""
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3, a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1, a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@njit(cache=True, error_model="numpy", inline="always")
def quat_mul_exp(q, a0, a1, a2, out):
    """``out <- q (x) Exp(a)``, renormalised: ``q`` turned by the body-frame rotation vector
    ``a``. ``out`` may be ``q`` itself."""
    ang = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if ang > 1e-12:
        sh = math.sin(0.5 * ang) / ang
        e0, e1, e2, e3 = math.cos(0.5 * ang), a0 * sh, a1 * sh, a2 * sh
    else:
        e0, e1, e2, e3 = 1.0, 0.5 * a0, 0.5 * a1, 0.5 * a2
    out[0], out[1], out[2], out[3] = quat_mul(q[0], q[1], q[2], q[3], e0, e1, e2, e3)
    quat_normalize(out)


def rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of one quaternion or of a stack ``(..., 4)`` of them (numpy)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def quat_from_euler(roll, pitch, yaw) -> np.ndarray:
    """Quaternion (w, x, y, z), ``w >= 0``, of the z-y-x (yaw, then pitch, then roll) Euler
    angles in rad; angles of any (broadcast) shape give ``shape + (4,)``."""
    roll, pitch, yaw = (np.asarray(a, dtype=float) / 2 for a in (roll, pitch, yaw))
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    q = np.stack(np.broadcast_arrays(cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy),
                 axis=-1)
    return np.where(q[..., :1] >= 0, q, -q)


def euler_from_quat(q: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (z-y-x) in rad of one quaternion or a stack ``(..., 4)``."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def tilt_angle(q: np.ndarray) -> np.ndarray:
    """Angle in rad between the body z axis and world z, for ``(..., 4)`` quaternions."""
    q = np.asarray(q, dtype=float)
    cos_tilt = 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2)
    return np.arccos(np.clip(cos_tilt, -1.0, 1.0))
