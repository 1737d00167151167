"""The filter's hand-unrolled linear algebra against dense numpy, and its Jacobians against
finite differences of the nominal model (slow reference twins, here only)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tactile_recovery.estimation.kf import (COVARIANCE_BLOCKS, EST_SIZE, N_ERR,
                                            EstimatorParams, block_structured, kf_predict,
                                            kf_update_pose, kf_update_rates)
from tactile_recovery.sensing.sensors import SensorParams

DT = 0.002
EST = EstimatorParams()
EP = EST.record(DT, SensorParams())
#: The dense update's and prediction's matrices: H selects dp and dtheta; R, Q diagonal.
H = np.zeros((6, N_ERR))
H[0:3, 0:3] = np.eye(3)
H[3:6, 6:9] = np.eye(3)
R = np.diag(np.repeat([EP.r_p, EP.r_theta], 3))
Q = np.diag(np.repeat([EP.q_p, EP.q_v, EP.q_theta, EP.q_omega], 3))
#: The gyroscope's: H selects domega; R its noise.
H_W = np.zeros((3, N_ERR))
H_W[:, 9:12] = np.eye(3)
R_W = EP.r_omega * np.eye(3)


def _quat(rotvec) -> np.ndarray:
    x, y, z, w = Rotation.from_rotvec(rotvec).as_quat()
    return np.array([w, x, y, z])


def _rot(q) -> Rotation:
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def _state(rng) -> np.ndarray:
    xe = np.zeros(EST_SIZE)
    xe[0:3] = rng.normal(0, 1, 3)
    xe[3:6] = rng.normal(0, 2, 3)
    xe[6:10] = _quat(rng.normal(0, 0.8, 3))
    xe[10:13] = rng.normal(0, 3, 3)
    return xe


def _spd(rng, n=N_ERR) -> np.ndarray:
    a = rng.normal(0, 0.1, (n, n))
    return a @ a.T + 0.01 * np.eye(n)


def _spd_blocks(rng) -> np.ndarray:
    """A random covariance of the filter's block structure (kf.COVARIANCE_BLOCKS)."""
    P = np.zeros((N_ERR, N_ERR))
    for b in COVARIANCE_BLOCKS:
        P[np.ix_(b, b)] = _spd(rng, len(b))
    return P


def _skew(w) -> np.ndarray:
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def _predict(xe, a_cmd, w_cmd, kappa=False, dv=np.zeros(3), dw=np.zeros(3)):
    x, P = xe.copy(), np.eye(N_ERR)
    kf_predict(x, P, a_cmd, w_cmd, kappa, dv, dw, EP, DT, np.empty((N_ERR, N_ERR)))
    return x


def _error(x, ref) -> np.ndarray:
    """Error state of ``x`` about ``ref``: dp, dv, dtheta (body, R = R_ref Exp(dtheta)), dw."""
    dth = (_rot(ref[6:10]).inv() * _rot(x[6:10])).as_rotvec()
    return np.concatenate([x[0:3] - ref[0:3], x[3:6] - ref[3:6], dth, x[10:13] - ref[10:13]])


def _perturbed(xe, d) -> np.ndarray:
    x = xe.copy()
    x[0:3] += d[0:3]
    x[3:6] += d[3:6]
    x[6:10] = _quat((_rot(xe[6:10]) * Rotation.from_rotvec(d[6:9])).as_rotvec())
    x[10:13] += d[9:12]
    return x


def _F(xe, kappa=False) -> np.ndarray:
    """The error-state Jacobian of Eqs. 6-9 (the kernel's block structure, written densely)."""
    w = xe[10:13]
    d = 1.0 if kappa else EP.omega_decay
    F = np.eye(N_ERR)
    F[0:3, 3:6] = DT * np.eye(3)
    F[6:9, 6:9] = np.eye(3) - _skew(w * DT)
    F[6:9, 9:12] = DT * np.eye(3)
    F[9:12, 9:12] = d * np.eye(3)
    return F


@pytest.mark.parametrize("kappa", [False, True])
def test_covariance_prediction_is_F_P_Ft_plus_Q(kappa):
    rng = np.random.default_rng(1)
    for _ in range(5):
        xe, P = _state(rng), _spd_blocks(rng)
        dv, dw = rng.normal(0, 1, 3), rng.normal(0, 1, 3)
        F = _F(xe, kappa)
        want = F @ P @ F.T + Q
        if kappa:
            jr2 = EP.jump_uncertainty**2 * EP.jump_steps
            want[3:6, 3:6] += jr2 * (dv @ dv) * np.eye(3)
            want[9:12, 9:12] += jr2 * (dw @ dw) * np.eye(3)
        got = P.copy()
        kf_predict(xe.copy(), got, rng.normal(0, 3, 3), rng.normal(0, 3, 3), kappa, dv, dw, EP,
                   DT, np.empty((N_ERR, N_ERR)))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


def test_prediction_jacobian_matches_finite_differences_of_the_nominal_model():
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(5):
        xe = _state(rng)
        a_cmd, w_cmd = rng.normal(0, 3, 3), rng.normal(0, 3, 3)
        base = _predict(xe, a_cmd, w_cmd)
        J = np.empty((N_ERR, N_ERR))
        for j in range(N_ERR):
            d = np.zeros(N_ERR)
            d[j] = h
            plus = _error(_predict(_perturbed(xe, d), a_cmd, w_cmd), base)
            minus = _error(_predict(_perturbed(xe, -d), a_cmd, w_cmd), base)
            J[:, j] = (plus - minus) / (2 * h)
        # F is the first-order (in dt) Jacobian: the attitude block's exact value differs by
        # O((|w| dt)^2) ~ 1e-4 at |w| ~ 5 rad/s
        np.testing.assert_allclose(J, _F(xe), atol=2e-4 * max(1.0, np.abs(xe[10:13]).max() / 5))


def test_pose_residual_jacobian_is_the_selection_H():
    """The residual [z_p - p, Log(q^-1 z_q)] changes with the error state as -H, H the rows
    of dp and dtheta (what kf_update_pose uses implicitly)."""
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(5):
        xe = _state(rng)
        z = np.concatenate([xe[0:3], xe[6:10]])  # the pose itself: zero residual

        def residual(x):
            return np.concatenate([z[0:3] - x[0:3],
                                   (_rot(x[6:10]).inv() * _rot(z[3:7])).as_rotvec()])

        J = np.empty((6, N_ERR))
        for j in range(N_ERR):
            d = np.zeros(N_ERR)
            d[j] = h
            J[:, j] = (residual(_perturbed(xe, d)) - residual(_perturbed(xe, -d))) / (2 * h)
        np.testing.assert_allclose(J, -H, atol=1e-8)


@pytest.mark.parametrize("lag", [0.0, 0.03])
def test_pose_update_is_the_dense_kalman_update_and_reset(lag):
    """The pose update with the dense formulas; with a ``lag`` (a late pose carried to now,
    ``kf_update_pose_delayed``) the measurement is of ``p - lag v`` and ``theta - lag
    omega``: ``H = [I, -lag I]`` on each block."""
    rng = np.random.default_rng(4)
    H = np.zeros((6, N_ERR))
    for i in range(3):
        H[i, i], H[i, 3 + i], H[3 + i, 6 + i], H[3 + i, 9 + i] = 1.0, -lag, 1.0, -lag
    for _ in range(5):
        xe, P = _state(rng), _spd_blocks(rng)
        z = np.concatenate([xe[0:3] + rng.normal(0, 0.05, 3),
                            _quat((_rot(xe[6:10]) * Rotation.from_rotvec(rng.normal(0, 0.05, 3)))
                                  .as_rotvec())])
        r = np.concatenate([z[0:3] - xe[0:3], (_rot(xe[6:10]).inv() * _rot(z[3:7])).as_rotvec()])
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        dx = K @ r
        P_want = (np.eye(N_ERR) - K @ H) @ P
        G = np.eye(N_ERR)
        G[6:9, 6:9] = np.eye(3) - _skew(0.5 * dx[6:9])
        P_want = G @ P_want @ G.T
        x_want = _perturbed(xe, dx)
        x, Pk = xe.copy(), P.copy()
        nis = kf_update_pose(x, Pk, z, EP, np.empty((6, 6)), np.empty((N_ERR, 6)),
                             np.empty(N_ERR), -1.0, lag)
        assert nis == pytest.approx(r @ np.linalg.solve(S, r), rel=1e-9)
        np.testing.assert_allclose(Pk, 0.5 * (P_want + P_want.T), rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(x[0:6], x_want[0:6], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(x[10:13], x_want[10:13], rtol=1e-12, atol=1e-12)
        assert np.abs(_error(x, x_want)[6:9]).max() < 1e-12


def _dense_rate_update(xe, P, gyro):
    """The dense Kalman update on a gyroscope reading, then the reset: (x, P, NIS)."""
    r = gyro - xe[10:13]
    S = H_W @ P @ H_W.T + R_W
    K = P @ H_W.T @ np.linalg.inv(S)
    dx = K @ r
    G = np.eye(N_ERR)
    G[6:9, 6:9] = np.eye(3) - _skew(0.5 * dx[6:9])
    P_want = G @ (np.eye(N_ERR) - K @ H_W) @ P @ G.T
    return _perturbed(xe, dx), 0.5 * (P_want + P_want.T), float(r @ np.linalg.solve(S, r))


def test_gyroscope_update_is_the_dense_kalman_update_and_reset():
    """kf_update_rates: through the attitude-rate covariance it corrects the attitude as
    well as the rates, exactly as the dense update and reset do."""
    rng = np.random.default_rng(7)
    for _ in range(5):
        xe, P = _state(rng), _spd_blocks(rng)
        gyro = xe[10:13] + rng.normal(0, 2.0, 3)
        x_want, P_want, nis_want = _dense_rate_update(xe, P, gyro)
        x, Pk = xe.copy(), P.copy()
        nis = kf_update_rates(x, Pk, gyro, EP, np.full((6, 6), np.nan),
                              np.full((N_ERR, 6), np.nan), np.empty(N_ERR),
                              np.full((N_ERR, N_ERR), np.nan))
        assert nis == pytest.approx(nis_want, rel=1e-9)
        np.testing.assert_allclose(Pk, P_want, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(x[0:6], xe[0:6], rtol=0, atol=0)  # p, v: not coupled
        np.testing.assert_allclose(x[10:13], x_want[10:13], rtol=1e-12, atol=1e-12)
        assert np.abs(_error(x, x_want)[6:9]).max() < 1e-12
        assert np.abs(_error(x, xe)[6:9]).max() > 1e-6  # the attitude moved
        assert block_structured(Pk)
        # the rates' variance after: below both the prior's and the gyroscope's
        assert (np.diag(Pk)[9:12] < np.minimum(np.diag(P)[9:12], EP.r_omega)).all()


def test_the_dense_filter_keeps_the_covariance_block_structured():
    """Why the kernels may compute only the blocks: the dense prediction F P F^T + Q (with a
    jump's noise) and the dense update (I - K H) P with the reset G P G^T of a covariance
    of the block structure have it again -- every entry outside the blocks is zero -- and a
    full covariance (which the kernels do not take) has no such structure to keep."""
    rng = np.random.default_rng(5)
    jump = np.diag(np.repeat([0.0, 0.3, 0.0, 2.0], 3))
    P = EST.initial_covariance()
    assert block_structured(P)
    for _ in range(50):
        xe = _state(rng)
        F = _F(xe, kappa=bool(rng.integers(2)))
        P = F @ P @ F.T + Q + jump
        assert block_structured(P)
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        dtheta = rng.normal(0, 0.05, 3)
        G = np.eye(N_ERR)
        G[6:9, 6:9] = np.eye(3) - _skew(0.5 * dtheta)
        P = G @ (np.eye(N_ERR) - K @ H) @ P @ G.T
        assert block_structured(P)
    assert not block_structured(_spd(rng))


def test_the_block_kernels_compute_what_the_dense_ones_do_on_a_run_of_steps():
    """Many predictions with contact jumps and pose updates in a row, the kernels against
    the dense formulas carried alongside: the same covariance and estimate throughout, and
    the entries outside the blocks never written."""
    rng = np.random.default_rng(6)
    jr2 = EP.jump_uncertainty**2 * EP.jump_steps
    xe = _state(rng)
    P = EST.initial_covariance()
    want = P.copy()
    T = np.full((N_ERR, N_ERR), np.nan)  # scratch: whatever it holds must not matter
    S, K6, dx = np.full((6, 6), np.nan), np.full((N_ERR, 6), np.nan), np.empty(N_ERR)
    for k in range(300):
        kappa = k % 40 < 3
        dv, dw = rng.normal(0, 1, 3), rng.normal(0, 5, 3)
        F = _F(xe, kappa)
        want = F @ want @ F.T + Q
        if kappa:
            want[3:6, 3:6] += jr2 * (dv @ dv) * np.eye(3)
            want[9:12, 9:12] += jr2 * (dw @ dw) * np.eye(3)
        kf_predict(xe, P, rng.normal(0, 3, 3), rng.normal(0, 3, 3), kappa, dv, dw, EP, DT, T)
        np.testing.assert_allclose(P, want, rtol=1e-9, atol=1e-14)
        if k % 2:  # a gyroscope reading every other step
            gyro = xe[10:13] + rng.normal(0, 0.5, 3)
            x_want, want, _ = _dense_rate_update(xe, want, gyro)
            kf_update_rates(xe, P, gyro, EP, S, K6, dx, T)
            np.testing.assert_allclose(P, want, rtol=1e-9, atol=1e-14)
            np.testing.assert_allclose(xe[10:13], x_want[10:13], rtol=1e-12, atol=1e-12)
        if k % 5 == 4:  # a pose every fifth step (the default 100 Hz at 500 Hz)
            z = np.concatenate([xe[0:3] + rng.normal(0, 0.01, 3), _quat(
                (_rot(xe[6:10]) * Rotation.from_rotvec(rng.normal(0, 0.02, 3))).as_rotvec())])
            Kd = want @ H.T @ np.linalg.inv(H @ want @ H.T + R)
            r = np.concatenate([z[0:3] - xe[0:3],
                                (_rot(xe[6:10]).inv() * _rot(z[3:7])).as_rotvec()])
            d = Kd @ r
            G = np.eye(N_ERR)
            G[6:9, 6:9] = np.eye(3) - _skew(0.5 * d[6:9])
            want = G @ (np.eye(N_ERR) - Kd @ H) @ want @ G.T
            want = 0.5 * (want + want.T)
            x_want = _perturbed(xe, d)
            assert kf_update_pose(xe, P, z, EP, S, K6, dx, 0.0) > 0.0
            np.testing.assert_allclose(P, want, rtol=1e-9, atol=1e-14)
            np.testing.assert_allclose(xe[0:6], x_want[0:6], rtol=1e-12, atol=1e-12)
        assert block_structured(P)
        np.testing.assert_allclose(P, P.T, rtol=1e-12, atol=1e-18)
