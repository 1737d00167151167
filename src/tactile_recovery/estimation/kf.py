"""The collision-aware Kalman filter (paper section 4.1, Eqs. 6-10; our readings of
its misprints in docs/deviations.md).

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
  contact, ``omega + domega`` on a contact step (the printed Eq. 9 drops ``omega_k``).

``P = F P F^T + Q`` with ``F`` the error-state Jacobian; a jump also adds its own
uncertainty, ``(jump_uncertainty |dv|)^2`` to the velocity block and likewise for omega.
Update on a motion-capture pose (position and attitude, ``H`` selects ``dp`` and ``dtheta``),
then the reset of [37]: ``R <- R Exp(dtheta)``, ``P <- G P G^T`` with the attitude block of
``G`` equal to ``I - [dtheta / 2]x``, ``dtheta <- 0``.

The collision-agnostic filter of the baselines is the same filter with ``collision_jump``
off (``kappa = 0`` always).

**The covariance's block structure.** ``F`` couples each axis' position only with its own
velocity, and the attitude only with the body rates; ``Q``, the jump's noise, ``H`` (which
selects ``dp`` and ``dtheta``, so ``S`` is block-diagonal too) and the reset's ``G`` (the
attitude block) couple nothing else. From the diagonal initial covariance, ``P`` therefore
stays, exactly, three ``2 x 2`` blocks ``(p_i, v_i)`` and one ``6 x 6`` block ``(theta,
omega)``; its other 96 entries are zero. The kernels compute only the 48 entries of the
blocks (:data:`COVARIANCE_BLOCKS`), term for term the dense formulas' non-zero terms, and
need a covariance of that structure (:func:`block_structured`).
"""

from __future__ import annotations

import math
import numpy as np
from numba import njit

from ..math3d import quat_mul, quat_mul_exp, quat_normalize, quat_to_rotmat
from ..parameters import block, param, record
from ..sensing.sensors import MAX_LATENCY
from .impulse import IMPULSE_MODELS, predict_impulse

EST_SIZE = 13
N_ERR = 12
#: The error state's blocks that the covariance couples (module docstring): each axis'
#: position and velocity, then the attitude and the body rates.
COVARIANCE_BLOCKS = ((0, 3), (1, 4), (2, 5), (6, 7, 8, 9, 10, 11))
_OFF_BLOCK = np.ones((N_ERR, N_ERR), dtype=bool)  # the entries that stay zero
for _b in COVARIANCE_BLOCKS:
    _OFF_BLOCK[np.ix_(_b, _b)] = False


def block_structured(P) -> bool:
    """Whether ``P`` (12 x 12) has the filter's block structure: zero outside
    :data:`COVARIANCE_BLOCKS` (every covariance the filter itself makes has it)."""
    P = np.asarray(P)
    return P.shape == (N_ERR, N_ERR) and not np.any(P[_OFF_BLOCK])


@block("estimator")
class EstimatorParams:
    """Filter settings. Process noise as continuous-time densities; see docs/estimator.md."""

    collision_jump: bool = param(True, "", "apply the predicted collision jump (false: the "
                                 "collision-agnostic filter of the baselines)", kind="bool")
    restitution: float = param(0.8, "", "the impulse model's restitution e", lo=0, hi=1)
    friction: float = param(0.1, "", "the impulse model's friction mu", lo=0, hi=2)
    impulse_model: str = param("simultaneous", "", "or \"paper\" (Eq. 5's normalised sum)",
                               kind="choice", choices=IMPULSE_MODELS)
    omega_tau: float = param(0.04, "s", "decay of the rate estimate toward the commanded "
                             "rate (Eq. 9)", lo=0, hi=10, lo_open=True)
    accel_noise: float = param(0.3, "m/s^2/sqrt(Hz)", "process noise: acceleration",
                               lo=0, hi=1e4, lo_open=True)
    attitude_noise: float = param(0.012, "rad/sqrt(s)", "process noise: attitude",
                                  lo=0, hi=100, lo_open=True)
    rate_noise: float = param(1.4, "rad/s/sqrt(s)", "process noise: body rates",
                              lo=0, hi=1e4, lo_open=True)
    position_noise: float = param(0.0001, "m/sqrt(s)", "process noise: position",
                                  lo=0, hi=100, lo_open=True)
    jump_uncertainty: float = param(0.1, "", "relative standard deviation of a predicted "
                                    "jump, added to P", lo=0, hi=10)
    jump_duration: float = param(0.016, "s", "spread the predicted jump over this long (~ the "
                                 "shell's 16 ms contact); 0 = in one step, as the paper",
                                 lo=0, hi=0.5)
    initial_std: tuple = param((0.05, 0.2, 0.05, 0.5), "", "initial standard deviations: "
                               "position m, velocity m/s, attitude rad, rates rad/s",
                               kind="floats", size=4, lo=0, hi=100, lo_open=True)
    gyro_update: bool = param(True, "", "fuse the gyroscope: a measurement update of the "
                              "body rates every control step, so the attitude is propagated "
                              "on the rates the vehicle turns at (false: the rates predicted "
                              "from the commands alone, Eq. 9, as the paper)", kind="bool")
    mocap_gate: float = param(25.0, "", "reject a motion-capture pose whose position NIS "
                              "(3 dof) exceeds this (a 5-sigma gate, as PX4 and ArduPilot "
                              "ship; open during a predicted jump or a reflex); 0 = accept "
                              "every pose, as the paper", lo=0, hi=1e12)
    mocap_gate_in_reflex: bool = param(False, "", "apply the gate while a reflex runs too, "
                                       "as a filter that knows no reflex would (false: "
                                       "every pose accepted during a reflex)", kind="bool")
    mocap_max_rejected: int = param(1, "", "at most this many poses in a row are rejected by "
                                    "the gate, the next is accepted whatever its NIS (an "
                                    "outlier is one pose; a real change of the state is taken "
                                    "back with the next); 0 = no limit", kind="int", lo=0,
                                    hi=10**9)
    touch_confirm: float = param(0.006, "s", "a touch counts only if the accelerometer "
                                 "confirms it within this long (specific force off the "
                                 "thrust's by touch_confirm_accel; a 0.5 m/s impact does in "
                                 "~2 steps); 0 = every touch, as the paper", lo=0, hi=1)
    touch_confirm_accel: float = param(15.0, "m/s^2", "... the excess specific force that "
                                       "confirms a touch (the accelerometer trigger's)",
                                       lo=0, hi=1e4, lo_open=True)
    stuck_time: float = param(0.1, "s", "a dome on for longer than this (~5 of the shell's "
                              "contacts) is taken for stuck and left out until it reads off; "
                              "0 = never, as the paper", lo=0, hi=1e6)
    mocap_stamped: bool = param(True, "", "each motion-capture pose carries the time it was "
                                "taken (the frame's stamp) and is fused at its own age, its "
                                "latency's jitter included (false: every pose at mocap_delay)",
                                kind="bool")
    mocap_delay: float | None = param(None, "s", "how late an unstamped pose (mocap_stamped = "
                                      "false) is taken to be: it is compared with the "
                                      "filter's own estimate of that long ago and the "
                                      "correction carried to now (a delayed-horizon fusion, "
                                      "as PX4's EKF2_EV_DELAY); default: the motion capture's "
                                      "latency (sensors.mocap_latency); 0 with mocap_stamped "
                                      "= false: every pose as current, as the paper",
                                      lo=0, hi=MAX_LATENCY, optional=True)

    def record(self, dt: float, sensors) -> np.record:
        """What the filter's kernels read at control step ``dt``: discrete process noise,
        the rate decay, the jump's steps; measurement noise from ``sensors``."""
        return record(
            collision_jump=self.collision_jump, restitution=self.restitution,
            friction=self.friction, simultaneous=self.impulse_model == "simultaneous",
            dt=dt, omega_decay=math.exp(-dt / self.omega_tau),
            q_p=self.position_noise**2 * dt, q_v=self.accel_noise**2 * dt,
            q_theta=self.attitude_noise**2 * dt, q_omega=self.rate_noise**2 * dt,
            jump_uncertainty=self.jump_uncertainty,
            r_p=max(sensors.mocap_position_std, 1e-6) ** 2,
            r_theta=max(math.radians(sensors.mocap_attitude_std_deg), 1e-6) ** 2,
            gyro_update=self.gyro_update, r_omega=max(sensors.gyro_noise_std, 1e-6) ** 2,
            jump_steps=max(1, int(round(self.jump_duration / dt))),
            mocap_gate=self.mocap_gate,
            max_rejected=self.mocap_max_rejected, gate_in_reflex=self.mocap_gate_in_reflex,
            confirm_steps=int(math.ceil(self.touch_confirm / dt - 1e-9)),
            confirm_accel=self.touch_confirm_accel,
            stuck_steps=int(math.ceil(self.stuck_time / dt - 1e-9)),
            stamped=self.mocap_stamped, delay_steps=self.delay_steps(dt, sensors))

    def delay_steps(self, dt: float, sensors) -> int:
        """Control steps of ``dt`` an unstamped pose is fused late (``mocap_delay``; None:
        the motion capture's latency in ``sensors``, rounded as the sensor rounds it)."""
        d = sensors.mocap_latency if self.mocap_delay is None else self.mocap_delay
        return int(round(d / dt))

    def initial_covariance(self) -> np.ndarray:
        s = np.repeat(np.asarray(self.initial_std), 3)
        return np.diag(s**2)


#: A collision jump being applied (Eqs. 5, 7, 9): the predicted change of velocity (world)
#: and body rates, this step's share of it, and its schedule. One rule for the simulator's
#: estimate stage and :class:`~.filter.CollisionAwareFilter` (:func:`jump_start`,
#: :func:`filter_predict`).
JUMP_STATE = np.dtype([
    ("dv", np.float64, 3), ("dw_body", np.float64, 3),
    ("dv_step", np.float64, 3), ("dw_step", np.float64, 3),
    ("ramp_left", np.int64),  # steps of the jump still to apply
    ("ramp_first", np.int64),  # steps already past when the news came (their shares at once)
])


@njit(cache=True, error_model="numpy", inline="always")
def _symmetrize(P):
    """Average the blocks' mirrored entries (the entries outside them are zero)."""
    for i in range(3):
        m = 0.5 * (P[i, 3 + i] + P[3 + i, i])
        P[i, 3 + i] = m
        P[3 + i, i] = m
    for i in range(6, N_ERR):
        for j in range(i + 1, N_ERR):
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
    a = ep.omega_decay
    for i in range(3):
        if kappa:
            xe[10 + i] += dw_body[i]  # Eq. 9 on a contact step (docs/deviations.md)
        else:
            xe[10 + i] = a * xe[10 + i] + (1.0 - a) * w_cmd[i]  # Eq. 9
    # P <- F P F^T with the error-state Jacobian's block structure
    #   F = [[I, dt I, 0, 0], [0, I, 0, 0], [0, 0, A, dt I], [0, 0, 0, d I]],
    #   A = I - [w dt]x, d = a (decay) or 1 on a contact step, on P's blocks:
    #   (p_i, v_i) with F_i = [[1, dt], [0, 1]]; (theta, omega) through T = F P, then T F^T
    for i in range(3):
        ppi, pvi, vpi, vvi = P[i, i], P[i, 3 + i], P[3 + i, i], P[3 + i, 3 + i]
        t_pp, t_pv = ppi + dt * vpi, pvi + dt * vvi
        P[i, i] = t_pp + dt * t_pv
        P[i, 3 + i] = t_pv
        P[3 + i, i] = vpi + dt * vvi
        P[3 + i, 3 + i] = vvi
    d = 1.0 if kappa else a
    A00, A01, A02 = 1.0, w2 * dt, -w1 * dt
    A10, A11, A12 = -w2 * dt, 1.0, w0 * dt
    A20, A21, A22 = w1 * dt, -w0 * dt, 1.0
    for j in range(6, N_ERR):
        for i in range(3):
            T[9 + i, j] = d * P[9 + i, j]
        t0, t1, t2 = P[6, j], P[7, j], P[8, j]
        T[6, j] = A00 * t0 + A01 * t1 + A02 * t2 + dt * P[9, j]
        T[7, j] = A10 * t0 + A11 * t1 + A12 * t2 + dt * P[10, j]
        T[8, j] = A20 * t0 + A21 * t1 + A22 * t2 + dt * P[11, j]
    for i in range(6, N_ERR):
        for j in range(3):
            P[i, 9 + j] = d * T[i, 9 + j]
        t0, t1, t2 = T[i, 6], T[i, 7], T[i, 8]
        P[i, 6] = A00 * t0 + A01 * t1 + A02 * t2 + dt * T[i, 9]
        P[i, 7] = A10 * t0 + A11 * t1 + A12 * t2 + dt * T[i, 10]
        P[i, 8] = A20 * t0 + A21 * t1 + A22 * t2 + dt * T[i, 11]
    _symmetrize(P)
    for i in range(3):
        P[i, i] += ep.q_p
        P[3 + i, 3 + i] += ep.q_v
        P[6 + i, 6 + i] += ep.q_theta
        P[9 + i, 9 + i] += ep.q_omega
    if kappa:
        # the jump's own uncertainty: (jump_uncertainty |share|)^2 / share-fraction, i.e.
        # about (jump_uncertainty |jump|)^2 in all over its steps
        jr2 = ep.jump_uncertainty * ep.jump_uncertainty * ep.jump_steps
        nv = jr2 * (dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2])
        nw = jr2 * (dw_body[0] ** 2 + dw_body[1] ** 2 + dw_body[2] ** 2)
        for i in range(3):
            P[3 + i, 3 + i] += nv
            P[9 + i, 9 + i] += nw


@njit(cache=True, error_model="numpy", inline="always")
def pose_gate(ep, rejected, jumping, reflexing):
    """The NIS gate for the next motion-capture pose (for :func:`kf_update_pose`) and whether
    the limit forced it open: ``ep.mocap_gate``, or 0 -- accept the pose whatever its NIS --
    once the gate has rejected ``ep.max_rejected`` poses in a row (``rejected``), while a
    predicted jump is under way (``jumping``) and, unless ``ep.gate_in_reflex``, while a
    reflex runs (``reflexing``): contact, tumble, saturated motors change the state in ways
    the filter's model does not describe, and its covariance does not bound the error
    there (the 5-sigma gate rejected poses of a median NIS of 580 during the envelope's
    reflexes, 96 % of its rejections; docs/estimator.md)."""
    forced = ep.mocap_gate > 0.0 and 0 < ep.max_rejected <= rejected
    open_ = forced or jumping or (reflexing and not ep.gate_in_reflex)
    return (0.0 if open_ else ep.mocap_gate), forced


@njit(cache=True, error_model="numpy", inline="always")
def _cholesky3(S, o):
    """The lower Cholesky factor of the 3 x 3 block ``S[o:o+3, o:o+3]``, in place."""
    for j in range(o, o + 3):
        d = S[j, j]
        for k in range(o, j):
            d -= S[j, k] * S[j, k]
        d = math.sqrt(d)
        S[j, j] = d
        for i in range(j + 1, o + 3):
            s = S[i, j]
            for k in range(o, j):
                s -= S[i, k] * S[j, k]
            S[i, j] = s / d


@njit(cache=True, error_model="numpy", inline="always")
def _attitude_block_gain(P, S, o, row, K, y):
    """The gain of a 3-row measurement on the (theta, omega) block's columns, ``H P`` in
    rows ``row .. row + 2`` of ``P`` (a measurement of error-state entries: those rows of
    the covariance itself): ``K[c, o:o+3] = P[row:row+3, c]^T S_3^-1`` for ``c = 6..11``,
    through the factor in ``S[o:o+3, o:o+3]`` (:func:`_cholesky3`; forward then back
    substitution). ``y``: scratch, indexed ``o .. o + 2``."""
    for c in range(6, N_ERR):
        for i in range(o, o + 3):
            s = P[row - o + i, c]
            for k in range(o, i):
                s -= S[i, k] * y[k]
            y[i] = s / S[i, i]
        for i in range(o + 2, o - 1, -1):
            s = y[i]
            for k in range(i + 1, o + 3):
                s -= S[k, i] * K[c, k]
            K[c, i] = s / S[i, i]


@njit(cache=True, error_model="numpy", inline="always")
def _nis3(S, o, r, u, nis):
    """``nis`` plus ``r^T S_3^-1 r`` over the residual's entries ``o .. o + 2``, through the
    factor in ``S[o:o+3, o:o+3]`` (``u``: its forward substitution, written there)."""
    for i in range(o, o + 3):
        s = r[i]
        for k in range(o, i):
            s -= S[i, k] * u[k]
        u[i] = s / S[i, i]
        nis += u[i] * u[i]
    return nis


@njit(cache=True, error_model="numpy", inline="always")
def _attitude_block_downdate(P, K, k0, HP, row, mat):
    """``P <- P - K H P`` on the (theta, omega) block for a 3-row measurement, ``H P`` in
    rows ``row .. row + 2`` of ``HP`` (a measurement of error-state entries: those rows of
    ``P`` itself), its gain in ``K``'s columns ``k0 .. k0 + 2``. ``mat``: (12, 12) scratch
    (``HP`` may be ``mat`` with ``row`` 0)."""
    Psel = mat[0:3]
    for a in range(3):
        for j in range(6, N_ERR):
            Psel[a, j] = HP[row + a, j]
    for i in range(6, N_ERR):
        for j in range(6, N_ERR):
            s = 0.0
            for a in range(3):
                s += K[i, k0 + a] * Psel[a, j]
            P[i, j] -= s


@njit(cache=True, error_model="numpy", inline="always")
def attitude_reset(xe, P, dx, mat):
    """Inject an update's attitude error ``dx[6:9]`` into the nominal attitude,
    ``R <- R Exp(dtheta)``, and reset the covariance, ``P <- G P G^T`` (the attitude block of
    ``G`` is ``I - [dtheta / 2]x``, on the (theta, omega) block). ``mat``: (12, 12) scratch."""
    q = xe[6:10]
    quat_mul_exp(q, dx[6], dx[7], dx[8], q)
    # reset: P <- G P G^T, G's attitude block I - [dtheta / 2]x (on the attitude block)
    h0, h1, h2 = 0.5 * dx[6], 0.5 * dx[7], 0.5 * dx[8]
    G = ((1.0, h2, -h1), (-h2, 1.0, h0), (h1, -h0, 1.0))  # (no allocation)
    rows = mat[6:9]
    for a in range(3):
        for j in range(6, N_ERR):
            s = 0.0
            for b in range(3):
                s += G[a][b] * P[6 + b, j]
            rows[a, j] = s
    for a in range(3):
        for j in range(6, N_ERR):
            P[6 + a, j] = rows[a, j]
    cols = mat[9:12]  # cols[a, i]: column a of the product
    for i in range(6, N_ERR):
        for a in range(3):
            s = 0.0
            for b in range(3):
                s += P[i, 6 + b] * G[a][b]
            cols[a, i] = s
    for i in range(6, N_ERR):
        for a in range(3):
            P[i, 6 + a] = cols[a, i]


@njit(cache=True, error_model="numpy")
def kf_update_rates(xe, P, gyro, ep, S, K, dx, mat):
    """Gyroscope update on ``gyro`` (body rates + noise of variance ``ep.r_omega``; ``H``
    selects ``domega``), then the attitude reset. Through the covariance's coupling of the
    attitude with the rates it corrects the attitude too. Returns the NIS (3 dof).

    ``S`` (6, 6), ``K`` (12, 6), ``dx`` (12) and ``mat`` (12, 12) are scratch; only the
    (theta, omega) block of ``P`` is read and changed (the others do not couple to it)."""
    # S = P_ww + R (3 x 3) and its Cholesky factor L (in S[0:3, 0:3], lower)
    for i in range(3):
        for j in range(3):
            S[i, j] = P[9 + i, 9 + j]
        S[i, i] += ep.r_omega
    _cholesky3(S, 0)
    _attitude_block_gain(P, S, 0, 9, K, S[3, 0:3])  # K = P[:, w] S^-1 (S's row 3: scratch)
    # innovation and its NIS (through the factor)
    r = S[4, 0:3]
    for i in range(3):
        r[i] = gyro[i] - xe[10 + i]
    nis = _nis3(S, 0, r, S[5, 0:3], 0.0)
    for i in range(6, N_ERR):
        s = 0.0
        for a in range(3):
            s += K[i, a] * r[a]
        dx[i] = s
    _attitude_block_downdate(P, K, 0, P, 9, mat)  # P <- P - K H P (H P: the rates' rows)
    _symmetrize(P)
    for i in range(3):
        xe[10 + i] += dx[9 + i]
    attitude_reset(xe, P, dx, mat)
    return nis


@njit(cache=True, error_model="numpy")
def kf_update_pose(xe, P, z, ep, S, K, dx, gate=-1.0, lag=0.0):
    """Motion-capture update on ``z = [p (3), q (4)]`` then the reset. Returns the NIS,
    negated when the motion-capture gate rejected the pose (nothing is then changed).
    ``gate``: the NIS gate to apply (default ``ep.mocap_gate``; 0 accepts the pose whatever
    its NIS: after ``mocap_max_rejected`` rejected in a row, and while a predicted jump is
    under way). ``lag`` (s): ``z`` is the pose the estimate predicts ``lag`` ago, carried to
    now by the estimate's own motion (:func:`kf_update_pose_delayed`), so it measures
    ``p - lag v`` and ``theta - lag omega``: ``H = [I, -lag I]`` on each ``(p_i, v_i)`` and
    on ``(theta, omega)`` (0: the pose of now, ``H`` selects ``dp`` and ``dtheta``).

    ``S`` (6, 6), ``K`` (12, 6) and ``dx`` (12) are scratch.
    """
    # scratch: one allocation each for the vectors and the matrices (measured: an
    # allocation costs about what the update's arithmetic does; 6.5 us with 18 of them)
    vec = np.empty(18)
    r, y6, u = vec[0:6], vec[6:12], vec[12:18]
    mat = np.empty((12, N_ERR))
    c = -lag
    # residual: position, and the body-frame rotation vector Log(q_hat^-1 z_q)
    for i in range(3):
        r[i] = z[i] - xe[i]
    e0, e1, e2, e3 = quat_mul(xe[6], -xe[7], -xe[8], -xe[9], z[3], z[4], z[5], z[6])
    if e0 < 0.0:
        e0, e1, e2, e3 = -e0, -e1, -e2, -e3
    vn = math.sqrt(e1 * e1 + e2 * e2 + e3 * e3)
    if vn > 1e-12:
        s = 2.0 * math.atan2(vn, e0) / vn
    else:
        s = 2.0
    r[3], r[4], r[5] = s * e1, s * e2, s * e3
    # H P on the blocks: each position's row (its two columns, in mat[3 + i, i] and
    # mat[3 + i, 3 + i]) and the attitude's three rows on the (theta, omega) columns (mat[0:3])
    for i in range(3):
        mat[3 + i, i] = P[i, i] + c * P[3 + i, i]
        mat[3 + i, 3 + i] = P[i, 3 + i] + c * P[3 + i, 3 + i]
    for a in range(3):
        for j in range(6, N_ERR):
            mat[a, j] = P[6 + a, j] + c * P[9 + a, j]
    # S = H P H^T + R is block-diagonal: the positions' variances, then the attitude's 3 x 3.
    # Its Cholesky factor L (in S, lower): sqrt of the first, a 3 x 3 factor of the second
    for i in range(3):
        S[i, i] = math.sqrt(mat[3 + i, i] + c * mat[3 + i, 3 + i] + ep.r_p)
        for j in range(3):
            S[3 + i, 3 + j] = mat[i, 6 + j] + c * mat[i, 9 + j]
        S[3 + i, 3 + i] += ep.r_theta
    _cholesky3(S, 3)
    # K = P H^T S^-1 on the blocks: K[c, i] for (p_i, v_i)'s columns c and position i; for
    # the attitude block's columns c = 6..11 and the attitude's rows of S
    for i in range(3):
        for col in (i, 3 + i):
            K[col, i] = mat[3 + i, col] / S[i, i] / S[i, i]
    _attitude_block_gain(mat, S, 3, 0, K, y6)
    # normalised innovation squared r^T S^-1 r (via the same factor)
    nis = 0.0
    for i in range(3):
        u[i] = r[i] / S[i, i]
        nis += u[i] * u[i]
    nis_p = nis  # the position block comes first
    nis = _nis3(S, 3, r, u, nis)
    if gate < 0.0:
        gate = ep.mocap_gate
    if gate > 0.0 and nis_p > gate:
        return -nis  # a position outlier: rejected (the pose is not used)
    for i in range(3):
        dx[i] = K[i, i] * r[i]
        dx[3 + i] = K[3 + i, i] * r[i]
    for i in range(6, N_ERR):
        s = 0.0
        for a in range(3, 6):
            s += K[i, a] * r[a]
        dx[i] = s
    # P <- P - K H P on the blocks
    for i in range(3):
        hp_p, hp_v = mat[3 + i, i], mat[3 + i, 3 + i]
        for col in (i, 3 + i):
            P[col, i] -= K[col, i] * hp_p
            P[col, 3 + i] -= K[col, i] * hp_v
    _attitude_block_downdate(P, K, 3, mat, 0, mat)
    _symmetrize(P)
    # inject the error into the nominal state
    for i in range(3):
        xe[i] += dx[i]
        xe[3 + i] += dx[3 + i]
        xe[10 + i] += dx[9 + i]
    attitude_reset(xe, P, dx, mat)
    return nis


#: The filter's history for a late pose (``estimator.mocap_stamped``, ``mocap_delay``): per
#: control step of the last :func:`history_rows`, its position (3) and attitude (4) before that
#: step's pose.
HISTORY_SIZE = 7


def history_rows(stamped: bool, delay_steps: int, oldest: int) -> int:
    """The control steps of estimate the filter keeps for late poses (the history's rows):
    a stamped pose is at most ``oldest`` steps old (the motion capture's latency and its
    largest jitter), an unstamped one is fused ``delay_steps`` late
    (:meth:`EstimatorParams.delay_steps`); 1 -- no history -- when every pose is fused as
    current."""
    return 1 + max(0, int(oldest) if stamped else int(delay_steps))


@njit(cache=True, error_model="numpy", inline="always")
def pose_history_store(hist, s, xe):
    """Keep the estimate's position and attitude of control step ``s`` (before its pose)
    in ``hist`` (``(history_rows, HISTORY_SIZE)``, a ring), for the poses taken now and
    fused later (:func:`kf_update_pose_delayed`)."""
    row = hist[s % hist.shape[0]]
    for i in range(3):
        row[i] = xe[i]
    for i in range(4):
        row[3 + i] = xe[6 + i]


@njit(cache=True, error_model="numpy")
def kf_update_pose_delayed(xe, P, z, hist, s, age, began, ep, S, K, dx, zd, R, gate=-1.0):
    """The motion-capture update at control step ``s`` of a pose taken ``age`` steps
    earlier (a delayed-horizon fusion; a history of one row, ``hist.shape[0] == 1``:
    :func:`kf_update_pose` on the pose as it is, every pose as current). The pose is
    carried forward by the estimate's own motion since it was taken -- ``p_z + (p_now -
    p_then)``, ``q_z (x) q_then^-1 (x) q_now``, the estimate's then from ``hist``
    (:func:`pose_history_store`; ``age`` at most its length) -- so the innovation is the
    pose against the estimate of its own time, in the body frame of now (the measurement
    extrapolation of Larsen et al. 1998), and it measures the state of now as
    ``H = [I, -lag I]`` (the gain from the current covariance): ``lag`` is the pose's age,
    or the time since the step ``began`` the last contact began if that is shorter -- a
    velocity error the contact's jump brought does not move a position of before it. An
    accepted update's correction is carried back over the whole history as that ``H``
    says (positions by ``dp - dv age``, attitudes by ``dtheta - domega age`` turned into
    the world, ``age`` likewise at most the contact's), so the poses still in flight are
    compared with the corrected past. Returns the NIS as :func:`kf_update_pose`; ``zd``
    (7) and ``R`` (3, 3) are scratch."""
    n = hist.shape[0]
    if n == 1:
        return kf_update_pose(xe, P, z, ep, S, K, dx, gate)
    kept = min(s, n - 1)  # the history's oldest row
    age = min(max(age, 0), kept)
    then = hist[(s - age) % n]
    q = xe[6:10]
    if age == 0:  # a pose of now (its "then" is the estimate itself): the pose as it is
        for i in range(7):
            zd[i] = z[i]
    else:
        for i in range(3):
            zd[i] = z[i] + xe[i] - then[i]
        c0, c1, c2, c3 = quat_mul(z[3], z[4], z[5], z[6], then[3], -then[4], -then[5], -then[6])
        zd[3], zd[4], zd[5], zd[6] = quat_mul(c0, c1, c2, c3, q[0], q[1], q[2], q[3])
    quat_to_rotmat(q, R)  # the attitude before the correction
    since = max(s - began, 0)  # steps since the last contact began
    nis = kf_update_pose(xe, P, zd, ep, S, K, dx, gate, min(age, since) * ep.dt)
    if nis < 0.0:
        return nis
    e = zd[0:4]
    for k in range(kept + 1):
        # the estimate of k steps ago moves by the correction less k dt of its rate part
        # (what H = [I, -lag I] says it predicts): positions in the world, attitudes by the
        # world-frame rotation of the body-frame dtheta - k dt domega
        row = hist[(s - k) % n]
        back = min(k, since) * ep.dt
        for i in range(3):
            row[i] += dx[i] - back * dx[3 + i]
        d0, d1, d2 = dx[6] - back * dx[9], dx[7] - back * dx[10], dx[8] - back * dx[11]
        e[0], e[1], e[2], e[3] = 1.0, 0.0, 0.0, 0.0
        quat_mul_exp(e, R[0, 0] * d0 + R[0, 1] * d1 + R[0, 2] * d2,
                     R[1, 0] * d0 + R[1, 1] * d1 + R[1, 2] * d2,
                     R[2, 0] * d0 + R[2, 1] * d1 + R[2, 2] * d2, e)  # Exp of it, world frame
        qr = row[3:7]
        qr[0], qr[1], qr[2], qr[3] = quat_mul(e[0], e[1], e[2], e[3], qr[0], qr[1], qr[2], qr[3])
        quat_normalize(qr)
    return nis


@njit(cache=True, error_model="numpy")
def jump_start(js, xe, active, vertices, rod_dirs, mass, inertia_inv, ep, latency_steps, Re,
               w_world, dw_world):
    """A contact event on the ``active`` vertices: the impulse model's jump (Eq. 5) from the
    pre-collision estimate ``xe``, to be spread over the next ``ep.jump_steps`` predictions
    (1: all at once, as the paper). The contact began about one step plus the tactile
    latency (``latency_steps``) ago: the shares of those steps come at once. ``Re``,
    ``w_world``, ``dw_world``: scratch (left at the estimate's attitude, its world rates and
    the jump's world rates)."""
    quat_to_rotmat(xe[6:10], Re)
    for i in range(3):
        w_world[i] = Re[i, 0] * xe[10] + Re[i, 1] * xe[11] + Re[i, 2] * xe[12]
    predict_impulse(xe[3:6], w_world, Re, active, vertices, rod_dirs, mass, inertia_inv,
                    ep.restitution, ep.friction, ep.simultaneous, js.dv, dw_world)
    for i in range(3):
        js.dw_body[i] = Re[0, i] * dw_world[0] + Re[1, i] * dw_world[1] + Re[2, i] * dw_world[2]
    js.ramp_left = ep.jump_steps
    js.ramp_first = min(latency_steps + 1, ep.jump_steps - 1)


@njit(cache=True, error_model="numpy", inline="always")
def filter_predict(xe, P, js, a_cmd, w_cmd, ep, dt, T):
    """One prediction step (Eqs. 6-10) on the previous step's commands, with this step's
    share of a pending jump ``js`` (``kappa = 1`` while one is pending)."""
    if js.ramp_left > 0:
        share, used = jump_share(ep.jump_steps, js.ramp_left, js.ramp_first)
        js.ramp_left -= used - 1  # and the one below, after the prediction
        for i in range(3):
            js.dv_step[i] = share * js.dv[i]
            js.dw_step[i] = share * js.dw_body[i]
    kf_predict(xe, P, a_cmd, w_cmd, js.ramp_left > 0, js.dv_step, js.dw_step, ep, dt, T)
    if js.ramp_left > 0:
        js.ramp_left -= 1
