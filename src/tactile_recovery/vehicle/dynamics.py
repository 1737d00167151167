"""Rigid-body dynamics of the vehicle in contact (Eq. 1 with Eq. 31) and the integrator.

State of one trial, a row of the batch array ``x (B, 17)``::

    x[0:3]   p      position, world frame, m
    x[3:6]   v      velocity, world frame, m/s
    x[6:10]  q      attitude quaternion (w, x, y, z), body -> world
    x[10:13] omega  angular velocity, body frame, rad/s
    x[13:17] f      motor thrusts, N (first-order lag behind the command)

Eq. 1 with contact: ``m dv/dt = R e3 sum(f) + f_c + m g`` and
``I domega/dt = tau_M + R^T tau_c - omega x I omega``, ``dq/dt = q (x) (0, omega) / 2``,
``df/dt = (f_cmd - f) / tau_motor``. The command is clipped to the thrust limits before it
enters (saturation), so ``f`` stays inside them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..contact.model import shell_contact
from ..math3d import GRAVITY, quat_normalize, quat_to_rotmat
from ..parameters import record

STATE_SIZE = 17
#: The layout above, by name, for Python code (the kernels index literally). The filter's
#: estimate ``[p, v, q, omega]`` (13) shares the first four.
POS, VEL, QUAT, OMEGA, MOTORS = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 17)


def _c(a, dtype=float):
    """A C-contiguous, writable float copy (numba compiles readonly arrays separately)."""
    return np.array(a, dtype=dtype, order="C")


class VehicleArrays:
    """The numbers of :class:`~tactile_recovery.vehicle.params.VehicleParams` as the kernels read them."""

    def __init__(self, vp) -> None:
        self.mass = float(vp.mass)
        self.inertia = _c(vp.inertia)
        self.inertia_inv = _c(np.linalg.inv(vp.inertia))
        self.alloc = _c(vp.allocation_matrix())
        self.alloc_inv = _c(np.linalg.inv(self.alloc))
        self.vertices = _c(vp.vertices)
        self.rod_dirs = _c(vp.vertex_normals)
        self.shell_radius = float(vp.shell_radius)
        self.core_radius = float(vp.core_radius)
        self.thrust_min = _c(vp.thrust_min)
        self.thrust_max = _c(vp.thrust_max)
        self.motor_tau = float(vp.motor_time_constant)

    def record(self) -> np.record:
        """The vehicle's scalars as the kernels read them (the arrays are attributes)."""
        return record(mass=self.mass, shell_radius=self.shell_radius, core_radius=self.core_radius,
                      motor_time_constant=self.motor_tau, gravity=GRAVITY,
                      max_accel=float(self.thrust_max.sum()) / self.mass + GRAVITY)


@njit(cache=True, error_model="numpy", inline="always")
def rigid_body_derivative(x, f_cmd, scal, inertia, inertia_inv, alloc, vertices,
                          kinds, groups, prims, n_groups, cp, ground_group,
                          R, wbuf, dx, force, torque, vertex_force, flags, near, best_d, best_n):
    """Write ``dx/dt`` of one trial's state into ``dx`` (Eq. 1, Eq. 31, motor lag).

    Also writes the contact ``force``/``torque`` (world), per-vertex forces and contact
    flags; returns True when a vertex touches the ground. ``R`` (3x3) and ``wbuf`` (3) are
    scratch.
    """
    mass, shell_radius = scal.mass, scal.shell_radius
    motor_tau, g = scal.motor_time_constant, scal.gravity
    quat_to_rotmat(x[6:10], R)
    w0, w1, w2 = x[10], x[11], x[12]
    # world-frame angular velocity for the vertex velocities
    wbuf[0] = R[0, 0] * w0 + R[0, 1] * w1 + R[0, 2] * w2
    wbuf[1] = R[1, 0] * w0 + R[1, 1] * w1 + R[1, 2] * w2
    wbuf[2] = R[2, 0] * w0 + R[2, 1] * w1 + R[2, 2] * w2
    ground = shell_contact(x[0:3], R, x[3:6], wbuf, vertices, kinds, groups, prims, n_groups,
                           shell_radius, scal.core_radius, cp, ground_group, force, torque,
                           vertex_force, flags, near, best_d, best_n)
    # motor wrench from the one allocation matrix: [thrust, tau_x, tau_y, tau_z]
    thrust = 0.0
    t0 = 0.0
    t1 = 0.0
    t2 = 0.0
    for i in range(4):
        fi = x[13 + i]
        thrust += alloc[0, i] * fi
        t0 += alloc[1, i] * fi
        t1 += alloc[2, i] * fi
        t2 += alloc[3, i] * fi
    # translational (Eq. 1, plus Eq. 31's force)
    dx[0] = x[3]
    dx[1] = x[4]
    dx[2] = x[5]
    dx[3] = (R[0, 2] * thrust + force[0]) / mass
    dx[4] = (R[1, 2] * thrust + force[1]) / mass
    dx[5] = (R[2, 2] * thrust + force[2]) / mass - g
    # contact torque into the body frame: R^T tau_c
    t0 += R[0, 0] * torque[0] + R[1, 0] * torque[1] + R[2, 0] * torque[2]
    t1 += R[0, 1] * torque[0] + R[1, 1] * torque[1] + R[2, 1] * torque[2]
    t2 += R[0, 2] * torque[0] + R[1, 2] * torque[1] + R[2, 2] * torque[2]
    # rotational (Eq. 1): I dw = tau - w x I w
    h0 = inertia[0, 0] * w0 + inertia[0, 1] * w1 + inertia[0, 2] * w2
    h1 = inertia[1, 0] * w0 + inertia[1, 1] * w1 + inertia[1, 2] * w2
    h2 = inertia[2, 0] * w0 + inertia[2, 1] * w1 + inertia[2, 2] * w2
    r0 = t0 - (w1 * h2 - w2 * h1)
    r1 = t1 - (w2 * h0 - w0 * h2)
    r2 = t2 - (w0 * h1 - w1 * h0)
    dx[10] = inertia_inv[0, 0] * r0 + inertia_inv[0, 1] * r1 + inertia_inv[0, 2] * r2
    dx[11] = inertia_inv[1, 0] * r0 + inertia_inv[1, 1] * r1 + inertia_inv[1, 2] * r2
    dx[12] = inertia_inv[2, 0] * r0 + inertia_inv[2, 1] * r1 + inertia_inv[2, 2] * r2
    # attitude kinematics: dq = q (x) (0, w) / 2
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    dx[6] = 0.5 * (-qx * w0 - qy * w1 - qz * w2)
    dx[7] = 0.5 * (qw * w0 + qy * w2 - qz * w1)
    dx[8] = 0.5 * (qw * w1 + qz * w0 - qx * w2)
    dx[9] = 0.5 * (qw * w2 + qx * w1 - qy * w0)
    # first-order motor lag toward the (already saturated) command
    for i in range(4):
        dx[13 + i] = (f_cmd[i] - x[13 + i]) / motor_tau
    return ground


@njit(cache=True, error_model="numpy", inline="always")
def heun_step(x, h, f_cmd, scal, inertia, inertia_inv, alloc, vertices, kinds, groups, prims,
              n_groups, cp, ground_group, ws, force_acc, vforce_acc, flags_acc):
    """Advance one trial's state ``x`` by ``h`` with Heun's method (explicit, 2nd order).

    ``ws`` is a :func:`make_workspace` tuple. Adds ``h``-weighted contact force and
    per-vertex forces (the trapezoidal average of both stages, i.e. the impulse) into
    ``force_acc`` and ``vforce_acc`` and ORs the contact flags into ``flags_acc``. Returns
    True when a vertex touched the ground in either stage. Inlined into its callers: handing
    a call its ~25 arrays, field by field, took 23 % of the loop's own time (perf, the
    benchmark's wall-pressed batch); :func:`heun_steps` is the loop's one call a control step.
    """
    R, wbuf, k1, k2, xp, force, torque, vforce, flags, near, best_d, best_n = ws
    n = x.shape[0]
    V = vertices.shape[0]
    touched = False
    # both stages share one (inlined) copy of the derivative: stage 0 at x into k1, stage 1
    # at the predictor xp = x + h k1 into k2 (half the compile time of two call sites)
    for stage in range(2):
        xs = x if stage == 0 else xp
        ks = k1 if stage == 0 else k2
        if rigid_body_derivative(xs, f_cmd, scal, inertia, inertia_inv, alloc, vertices, kinds,
                                 groups, prims, n_groups, cp, ground_group, R, wbuf, ks, force,
                                 torque, vforce, flags, near, best_d, best_n):
            touched = True
        for i in range(3):
            force_acc[i] += 0.5 * h * force[i]
        for i in range(V):
            for j in range(3):
                vforce_acc[i, j] += 0.5 * h * vforce[i, j]
            flags_acc[i] = max(flags_acc[i], flags[i])
        if stage == 0:
            for i in range(n):
                xp[i] = x[i] + h * k1[i]
    for i in range(n):
        x[i] += 0.5 * h * (k1[i] + k2[i])
    quat_normalize(x[6:10])
    return touched


@njit(cache=True, error_model="numpy")
def heun_steps(x, n, h, f_cmd, scal, inertia, inertia_inv, alloc, vertices, kinds, groups,
               prims, n_groups, cp, ground_group, ws, force_acc, vforce_acc, flags_acc):
    """``n`` :func:`heun_step` of ``h`` with the command ``f_cmd`` held (a control step's
    substeps), in one call; accumulates as :func:`heun_step` does. Returns True when a vertex
    touched the ground in any of them."""
    touched = False
    for _ in range(n):
        if heun_step(x, h, f_cmd, scal, inertia, inertia_inv, alloc, vertices, kinds, groups,
                     prims, n_groups, cp, ground_group, ws, force_acc, vforce_acc, flags_acc):
            touched = True
    return touched


@njit(cache=True, error_model="numpy")
def make_workspace(n_vertices, n_prims, n_groups):
    """Scratch arrays for :func:`heun_step` (one set per thread/trial)."""
    return (
        np.empty((3, 3)),
        np.empty(3),
        np.empty(STATE_SIZE),
        np.empty(STATE_SIZE),
        np.empty(STATE_SIZE),
        np.empty(3),
        np.empty(3),
        np.empty((n_vertices, 3)),
        np.empty(n_vertices, dtype=np.int8),
        np.empty((n_prims, 4)),  # (shell_contact's near primitives: distance, normal)
        np.empty(n_groups),
        np.empty((n_groups, 3)),
    )
