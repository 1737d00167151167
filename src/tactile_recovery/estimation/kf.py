"""The collision-aware Kalman filter (paper section 4.1, Eqs. 6-10; SPEC section 2).

An error-state Kalman filter. Nominal state per trial ``xe = [p (3), v (3), q (4), omega
(3)]`` (world position and velocity, attitude quaternion w-x-y-z, body rates); error state
``[dp, dv, dtheta, domega]`` (12) with the attitude error a body-frame rotation vector,
``R = R_hat Exp(dtheta)``; covariance ``P`` (12 x 12).

Prediction over one control step ``dt`` from the controller's commanded acceleration
``a_cmd`` (world) and body rates ``omega_cmd``, with ``kappa = 1`` while a contact event's
jump is being applied (Eq. 10) and ``(dv, domega)`` the impulse model's prediction (Eq. 5)
-- all of it on the event's step when ``jump_duration`` is 0 (the paper), else spread
evenly over ``jump_duration`` (our default, ~ the contact's length; see the class):

* Eq. 6: ``p += v dt + a_cmd dt^2 / 2``
* Eq. 7: ``v += (1 - kappa) a_cmd dt + kappa dv``
* Eq. 8: ``R = R Exp(omega dt)``
* Eq. 9: ``omega = a omega + (1 - a) omega_cmd`` (``a = exp(-dt / tau_omega)``) without
  contact, ``omega + domega`` on a contact step (SPEC's reading).

``P = F P F^T + Q`` with ``F`` the error-state Jacobian; a jump also adds its own
uncertainty, ``(jump_uncertainty |dv|)^2`` to the velocity block and likewise for omega.
Update on a motion-capture pose (position and attitude, ``H`` selects ``dp`` and ``dtheta``),
then the reset of [37]: ``R <- R Exp(dtheta)``, ``P <- G P G^T`` with the attitude block of
``G`` equal to ``I - [dtheta / 2]x``, ``dtheta <- 0``.

The collision-agnostic filter of the baselines is the same filter with ``collision_jump``
off (``kappa = 0`` always).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .._checks import require_finite
from ..math3d import quat_mul_exp
from .impulse import IMPULSE_MODELS

EST_SIZE = 13
N_ERR = 12


@dataclass
class EstimatorParams:
    """Filter settings. Process noise as continuous-time densities; see docs/estimator.md."""

    #: Apply the predicted collision jump (False: the collision-agnostic baseline filter).
    collision_jump: bool = True
    #: The impulse model's restitution and friction (SPEC section 3).
    restitution: float = 0.8
    friction: float = 0.1
    impulse_model: str = "simultaneous"
    #: Decay of the rate estimate toward the commanded rate, s (Eq. 9).
    omega_tau: float = 0.04
    #: Process noise densities: acceleration (m/s^2/sqrt(Hz)), attitude (rad/sqrt(s)),
    #: body-rate (rad/s/sqrt(s)), position (m/sqrt(s)).
    accel_noise: float = 0.3
    attitude_noise: float = 0.012
    rate_noise: float = 1.4
    position_noise: float = 0.0001
    #: Relative standard deviation of a predicted jump, added to P on a jump.
    jump_uncertainty: float = 0.1
    #: Spread the predicted jump evenly over this long, s: the shell's contact lasts about
    #: 16 ms (docs/contact.md), and a jump all at once leaves the position estimate ahead
    #: of the truth for the whole contact. 0 applies it in one step, as the paper does.
    jump_duration: float = 0.016
    #: Initial standard deviations: position m, velocity m/s, attitude rad, rates rad/s.
    initial_std: tuple = (0.05, 0.2, 0.05, 0.5)
    #: Reject a motion-capture pose whose position innovation is an outlier: normalised
    #: innovation squared (3 dof) above this; 0 = accept every pose (the default). A
    #: rejected pose is never re-accepted later by special rule (see docs/estimator.md).
    mocap_gate: float = 0.0

    def __post_init__(self) -> None:
        self.initial_std = tuple(float(s) for s in self.initial_std)
        self.validate()

    def validate(self) -> None:
        if not isinstance(self.collision_jump, (bool, np.bool_)):
            raise ValueError("estimator.collision_jump: must be true or false")
        if not (math.isfinite(self.restitution) and 0 <= self.restitution <= 1):
            raise ValueError(f"estimator.restitution: must be in [0, 1], got {self.restitution}")
        if not (math.isfinite(self.friction) and 0 <= self.friction <= 2):
            raise ValueError(f"estimator.friction: must be in [0, 2], got {self.friction}")
        if self.impulse_model not in IMPULSE_MODELS:
            raise ValueError(
                f"estimator.impulse_model: {self.impulse_model!r} is not one of {list(IMPULSE_MODELS)}"
            )
        require_finite(self, "estimator", positive=("omega_tau", "accel_noise", "attitude_noise",
                                                    "rate_noise", "position_noise"),
                       non_negative=("jump_uncertainty", "mocap_gate"))
        if not (math.isfinite(self.jump_duration) and 0 <= self.jump_duration <= 0.5):
            raise ValueError(f"estimator.jump_duration: must be in [0, 0.5] s, got {self.jump_duration}")
        if len(self.initial_std) != 4 or not all(math.isfinite(s) and s > 0 for s in self.initial_std):
            raise ValueError("estimator.initial_std: must be 4 numbers > 0 (p, v, attitude, rates)")

    def as_array(self, dt: float, sensors) -> np.ndarray:
        """Packed for the kernel (see :data:`EST_LAYOUT`); measurement noise from ``sensors``."""
        return np.array([
            1.0 if self.collision_jump else 0.0, self.restitution, self.friction,
            1.0 if self.impulse_model == "simultaneous" else 0.0,
            math.exp(-dt / self.omega_tau),
            self.position_noise**2 * dt, self.accel_noise**2 * dt, self.attitude_noise**2 * dt,
            self.rate_noise**2 * dt, self.jump_uncertainty,
            max(sensors.mocap_position_std, 1e-6) ** 2,
            max(math.radians(sensors.mocap_attitude_std_deg), 1e-6) ** 2,
            max(1, round(self.jump_duration / dt)),
            self.mocap_gate,
        ])

    def initial_covariance(self) -> np.ndarray:
        s = np.repeat(np.asarray(self.initial_std), 3)
        return np.diag(s**2)


EST_LAYOUT = ("jump", "e", "mu", "simultaneous", "omega_decay", "q_p", "q_v", "q_theta",
              "q_omega", "jump_rel", "r_p", "r_theta", "jump_steps", "mocap_gate")


@njit(cache=True, error_model="numpy", inline="always")
def _symmetrize(P):
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            m = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = m
            P[j, i] = m


@njit(cache=True, error_model="numpy", inline="always")
def jump_share(jump_steps, left, first):
    """The share of a collision jump (Eq. 7/9) this prediction step applies, when the jump is
    spread over ``jump_steps`` steps and ``left`` of them remain: a half-sine profile, like
    the force of a spring-damper contact (shares sum to 1; one step: all of it). On the
    jump's first step the shares of the ``first`` steps already past (the contact began
    about one step plus the tactile latency ago) come at once. Returns ``(share, steps)``,
    ``steps`` the number of the schedule's steps this one consumes."""
    i0 = jump_steps - left
    i1 = i0 + 1
    if i0 == 0:
        i1 += first
    share = 0.5 * (np.cos(np.pi * i0 / jump_steps) - np.cos(np.pi * i1 / jump_steps))
    return share, i1 - i0


@njit(cache=True, error_model="numpy")
def kf_predict(xe, P, a_cmd, w_cmd, kappa, dv, dw_body, ep, dt, T):
    """One prediction step (Eqs. 6-10) of ``xe``, ``P`` in place. ``T``: 12x12 scratch.

    ``dv``, ``dw_body``: this step's share of the jump, used when ``kappa``.
    """
    w0, w1, w2 = xe[10], xe[11], xe[12]
    for i in range(3):
        xe[i] += xe[3 + i] * dt + 0.5 * a_cmd[i] * dt * dt  # Eq. 6
        if kappa:
            xe[3 + i] += dv[i]  # Eq. 7 on a contact step
        else:
            xe[3 + i] += a_cmd[i] * dt  # Eq. 7
    q = xe[6:10]
    quat_mul_exp(q, w0 * dt, w1 * dt, w2 * dt, q)  # Eq. 8
    a = ep[4]
    for i in range(3):
        if kappa:
            xe[10 + i] += dw_body[i]  # Eq. 9 on a contact step (SPEC)
        else:
            xe[10 + i] = a * xe[10 + i] + (1.0 - a) * w_cmd[i]  # Eq. 9
    # P <- F P F^T with the error-state Jacobian's block structure
    #   F = [[I, dt I, 0, 0], [0, I, 0, 0], [0, 0, A, dt I], [0, 0, 0, d I]],
    #   A = I - [w dt]x, d = a (decay) or 1 on a contact step.  T = F P, then T F^T.
    d = 1.0 if kappa else a
    A00, A01, A02 = 1.0, w2 * dt, -w1 * dt
    A10, A11, A12 = -w2 * dt, 1.0, w0 * dt
    A20, A21, A22 = w1 * dt, -w0 * dt, 1.0
    for j in range(N_ERR):
        for i in range(3):
            T[i, j] = P[i, j] + dt * P[3 + i, j]
            T[3 + i, j] = P[3 + i, j]
            T[9 + i, j] = d * P[9 + i, j]
        t0, t1, t2 = P[6, j], P[7, j], P[8, j]
        T[6, j] = A00 * t0 + A01 * t1 + A02 * t2 + dt * P[9, j]
        T[7, j] = A10 * t0 + A11 * t1 + A12 * t2 + dt * P[10, j]
        T[8, j] = A20 * t0 + A21 * t1 + A22 * t2 + dt * P[11, j]
    for i in range(N_ERR):
        for j in range(3):
            P[i, j] = T[i, j] + dt * T[i, 3 + j]
            P[i, 3 + j] = T[i, 3 + j]
            P[i, 9 + j] = d * T[i, 9 + j]
        t0, t1, t2 = T[i, 6], T[i, 7], T[i, 8]
        P[i, 6] = A00 * t0 + A01 * t1 + A02 * t2 + dt * T[i, 9]
        P[i, 7] = A10 * t0 + A11 * t1 + A12 * t2 + dt * T[i, 10]
        P[i, 8] = A20 * t0 + A21 * t1 + A22 * t2 + dt * T[i, 11]
    _symmetrize(P)
    for i in range(3):
        P[i, i] += ep[5]
        P[3 + i, 3 + i] += ep[6]
        P[6 + i, 6 + i] += ep[7]
        P[9 + i, 9 + i] += ep[8]
    if kappa:
        # the jump's own uncertainty: (jump_uncertainty |share|)^2 / share-fraction, i.e.
        # about (jump_uncertainty |jump|)^2 in all over its steps
        jr2 = ep[9] * ep[9] * ep[12]
        nv = jr2 * (dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2])
        nw = jr2 * (dw_body[0] ** 2 + dw_body[1] ** 2 + dw_body[2] ** 2)
        for i in range(3):
            P[3 + i, 3 + i] += nv
            P[9 + i, 9 + i] += nw


@njit(cache=True, error_model="numpy")
def kf_update_pose(xe, P, z, ep, S, K, dx):
    """Motion-capture update on ``z = [p (3), q (4)]`` then the reset. Returns the NIS,
    negated when the motion-capture gate rejected the pose (nothing is then changed).

    ``S`` (6, 6), ``K`` (12, 6) and ``dx`` (12) are scratch.
    """
    # residual: position, and the body-frame rotation vector Log(q_hat^-1 z_q)
    r = np.empty(6)
    for i in range(3):
        r[i] = z[i] - xe[i]
    w, x, y, zz = xe[6], -xe[7], -xe[8], -xe[9]  # conjugate of q_hat
    a0, a1, a2, a3 = z[3], z[4], z[5], z[6]
    e0 = w * a0 - x * a1 - y * a2 - zz * a3
    e1 = w * a1 + x * a0 + y * a3 - zz * a2
    e2 = w * a2 - x * a3 + y * a0 + zz * a1
    e3 = w * a3 + x * a2 - y * a1 + zz * a0
    if e0 < 0.0:
        e0, e1, e2, e3 = -e0, -e1, -e2, -e3
    vn = math.sqrt(e1 * e1 + e2 * e2 + e3 * e3)
    if vn > 1e-12:
        s = 2.0 * math.atan2(vn, e0) / vn
    else:
        s = 2.0
    r[3], r[4], r[5] = s * e1, s * e2, s * e3
    sel = (0, 1, 2, 6, 7, 8)
    for a in range(6):
        for b in range(6):
            S[a, b] = P[sel[a], sel[b]]
        S[a, a] += ep[10] if a < 3 else ep[11]
    # Cholesky of S (in place, lower), then K^T = S^-1 P[sel, :]
    for j in range(6):
        d = S[j, j]
        for k in range(j):
            d -= S[j, k] * S[j, k]
        d = math.sqrt(d)
        S[j, j] = d
        for i in range(j + 1, 6):
            s = S[i, j]
            for k in range(j):
                s -= S[i, k] * S[j, k]
            S[i, j] = s / d
    for c in range(N_ERR):  # column c of P[sel, :] -> row c of K
        y6 = np.empty(6)
        for i in range(6):
            s = P[sel[i], c]
            for k in range(i):
                s -= S[i, k] * y6[k]
            y6[i] = s / S[i, i]
        for i in range(5, -1, -1):
            s = y6[i]
            for k in range(i + 1, 6):
                s -= S[k, i] * K[c, k]
            K[c, i] = s / S[i, i]
    # normalised innovation squared r^T S^-1 r (via the same factor)
    u = np.empty(6)
    nis = 0.0
    nis_p = 0.0
    for i in range(6):
        s = r[i]
        for k in range(i):
            s -= S[i, k] * u[k]
        u[i] = s / S[i, i]
        nis += u[i] * u[i]
        if i == 2:
            nis_p = nis  # the position block comes first in the Cholesky order
    if ep[13] > 0.0 and nis_p > ep[13]:
        return -nis  # a position outlier: rejected (the pose is not used)
    for i in range(N_ERR):
        s = 0.0
        for a in range(6):
            s += K[i, a] * r[a]
        dx[i] = s
    # P <- P - K P[sel, :]
    Psel = np.empty((6, N_ERR))
    for a in range(6):
        for j in range(N_ERR):
            Psel[a, j] = P[sel[a], j]
    for i in range(N_ERR):
        for j in range(N_ERR):
            s = 0.0
            for a in range(6):
                s += K[i, a] * Psel[a, j]
            P[i, j] -= s
    _symmetrize(P)
    # inject the error into the nominal state
    for i in range(3):
        xe[i] += dx[i]
        xe[3 + i] += dx[3 + i]
        xe[10 + i] += dx[9 + i]
    q = xe[6:10]
    quat_mul_exp(q, dx[6], dx[7], dx[8], q)
    # reset: P <- G P G^T, G's attitude block I - [dtheta / 2]x
    h0, h1, h2 = 0.5 * dx[6], 0.5 * dx[7], 0.5 * dx[8]
    G = np.zeros((3, 3))
    G[0, 0] = 1.0
    G[1, 1] = 1.0
    G[2, 2] = 1.0
    G[0, 1] = h2
    G[0, 2] = -h1
    G[1, 0] = -h2
    G[1, 2] = h0
    G[2, 0] = h1
    G[2, 1] = -h0
    rows = np.empty((3, N_ERR))
    for a in range(3):
        for j in range(N_ERR):
            s = 0.0
            for b in range(3):
                s += G[a, b] * P[6 + b, j]
            rows[a, j] = s
    for a in range(3):
        for j in range(N_ERR):
            P[6 + a, j] = rows[a, j]
    cols = np.empty((N_ERR, 3))
    for i in range(N_ERR):
        for a in range(3):
            s = 0.0
            for b in range(3):
                s += P[i, 6 + b] * G[a, b]
            cols[i, a] = s
    for i in range(N_ERR):
        for a in range(3):
            P[i, 6 + a] = cols[i, a]
    return nis
