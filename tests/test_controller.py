"""The cascade settles a position step within its limits; the mixer keeps its priorities."""

import math

import numpy as np
import pytest

from tactile_recovery import (
    ControllerParams,
    SimOptions,
    VehicleParams,
    World,
    hover_state,
    simulate,
)
from tactile_recovery.control import mix
from tactile_recovery.math3d import tilt_angle

VEH = VehicleParams()
A = VEH.allocation_matrix()
A_INV = np.linalg.inv(A)


@pytest.mark.parametrize("step", [[1.0, 0.0, 0.0], [0.0, -2.0, 0.5], [0.3, 0.3, -0.5]])
def test_position_step_settles_without_overshooting_limits(step):
    ctrl = ControllerParams()
    x0 = hover_state(VEH, [0.0, 0.0, 1.5])
    target = np.array([0.0, 0.0, 1.5]) + step
    log = simulate(x0, [*target, 0, 0, 0, 0.0], VEH, World(), ctrl,
                   options=SimOptions(duration=8.0))
    p = log.position[:, 0]
    err = np.linalg.norm(p - target, axis=1)
    size = np.linalg.norm(step)
    # second-order response with zeta = 0.7: overshoot ~5 %, settled (2 %) after ~3 s
    along = (p - p[0]) @ (np.asarray(step) / size)
    assert along.max() < 1.10 * size
    settled = log.time > 4.0
    assert err[settled].max() < 0.02 * size
    assert err[-1] < 1e-3
    # within the limits all the way
    assert np.degrees(tilt_angle(log.quaternion[:, 0])).max() < ctrl.max_tilt_deg
    assert log.motor_thrust.min() >= VEH.thrust_min.min() - 1e-12
    assert log.motor_thrust.max() <= VEH.thrust_max.max() + 1e-12
    assert log.status_names == ["completed"]


def test_large_step_saturates_tilt_and_recovers():
    ctrl = ControllerParams(max_tilt_deg=30.0)
    x0 = hover_state(VEH, [0.0, 0.0, 2.0])
    log = simulate(x0, [10.0, 0, 2.0, 0, 0, 0, 0], VEH, World(), ctrl,
                   options=SimOptions(duration=10.0))
    tilt = np.degrees(tilt_angle(log.quaternion[:, 0]))
    assert 25.0 < tilt.max() < 33.0  # rides the limit, the attitude loop's lag aside
    assert np.abs(log.position[:, 0, 2] - 2.0).max() < 0.5  # height held while tilted
    assert np.linalg.norm(log.final_state[0, 0:3] - [10.0, 0, 2.0]) < 0.05


def _mix(T, tx, ty, tz):
    out = np.empty(4)
    mix(T, tx, ty, tz, A_INV, VEH.thrust_min, VEH.thrust_max, out)
    return out, A @ out


def test_mixer_is_exact_when_feasible():
    f, wrench = _mix(4.0, 0.01, -0.02, 0.003)
    np.testing.assert_allclose(wrench, [4.0, 0.01, -0.02, 0.003], atol=1e-12)


def test_mixer_sacrifices_yaw_first():
    f, wrench = _mix(8.0, 0.02, 0.0, 0.5)  # far more yaw than the motors can give
    np.testing.assert_allclose(wrench[:3], [8.0, 0.02, 0.0], atol=1e-12)
    assert 0 < wrench[3] < 0.5
    assert np.all(f >= VEH.thrust_min - 1e-12) and np.all(f <= VEH.thrust_max + 1e-12)
    assert np.isclose(f, VEH.thrust_max).any()  # used all the headroom


def test_mixer_keeps_roll_pitch_by_shifting_the_collective():
    # near full thrust, a roll torque that fits only if the collective comes down
    f, wrench = _mix(10.3, 0.1, 0.0, 0.0)
    np.testing.assert_allclose(wrench[1:3], [0.1, 0.0], atol=1e-12)
    assert wrench[0] < 10.3
    # more roll/pitch than any collective allows: scaled down, direction kept
    f, wrench = _mix(5.0, 0.5, 0.5, 0.0)
    assert wrench[1] == pytest.approx(wrench[2])
    assert 0 < wrench[1] < 0.5
    assert np.all(f >= VEH.thrust_min - 1e-12) and np.all(f <= VEH.thrust_max + 1e-12)


def test_the_mixer_with_the_thrust_first_keeps_the_collective_and_scales_roll_pitch():
    """``thrust_first``: the collective asked for, then as much of the roll/pitch torque as
    fits at it (direction kept), then yaw; the default keeps the torque and moves the
    collective instead."""
    def mixed(T, tx, ty, tz, first):
        out = np.empty(4)
        mix(T, tx, ty, tz, A_INV, VEH.thrust_min, VEH.thrust_max, out, first)
        assert np.all(out >= VEH.thrust_min - 1e-12) and np.all(out <= VEH.thrust_max + 1e-12)
        return A @ out
    # near full thrust with a roll torque that fits only at a lower collective
    first, default = mixed(9.5, 0.1, -0.05, 0.01, True), mixed(9.5, 0.1, -0.05, 0.01, False)
    assert first[0] == pytest.approx(9.5, abs=1e-12) and default[0] < 9.4
    assert 0.0 < first[1] < 0.1 and first[2] / first[1] == pytest.approx(-0.5)
    np.testing.assert_allclose(default[1:3], [0.1, -0.05], atol=1e-12)
    # near the bottom of the range alike; and what fits is exact either way
    assert mixed(0.5, 0.05, 0.0, 0.0, True)[0] == pytest.approx(0.5, abs=1e-12)
    for first_ in (True, False):
        np.testing.assert_allclose(mixed(4.0, 0.01, -0.02, 0.003, first_),
                                   [4.0, 0.01, -0.02, 0.003], atol=1e-12)
    # beyond the collective range: its end, no torque left
    np.testing.assert_allclose(mixed(20.0, 0.1, 0.0, 0.0, True)[:3],
                               [VEH.thrust_max.sum(), 0.0, 0.0], atol=1e-12)


def test_shedding_the_collective_keeps_roll_and_pitch_at_the_least_collective():
    """``shed_collective`` (the recovery controller's righting upside down): the same roll
    and pitch torque, every motor in its range, and the least collective any motor command
    with that torque has -- checked against scipy's linear programme over all four motors."""
    from scipy.optimize import linprog

    from tactile_recovery.control.cascade import shed_collective

    rng = np.random.default_rng(11)
    lo, hi = VEH.thrust_min, VEH.thrust_max
    for _ in range(300):
        f = rng.uniform(lo, hi)
        if rng.random() < 0.3:  # some motors at an end, as the mixer leaves them
            k = rng.integers(4)
            f[k] = lo[k] if rng.random() < 0.5 else hi[k]
        g = f.copy()
        shed_collective(g, A_INV, lo, hi)
        before, after = A @ f, A @ g
        np.testing.assert_allclose(after[1:3], before[1:3], atol=1e-9)
        assert np.all(g >= lo - 1e-12) and np.all(g <= hi + 1e-12)
        # the least collective with this roll and pitch torque: min sum(f) s.t. A[1:3] f = tau
        lp = linprog(np.ones(4), A_eq=A[1:3], b_eq=before[1:3], bounds=list(zip(lo, hi)))
        assert lp.status == 0
        assert after[0] == pytest.approx(lp.fun, abs=1e-7)
        assert after[0] <= before[0] + 1e-12


def test_allocation_matrix_derives_from_rotor_geometry():
    # the front-left rotor pushes the left side up (+roll) and the nose up (-pitch about y)
    assert A[1, 0] > 0 and A[2, 0] < 0
    np.testing.assert_allclose(A[0], 1.0)
    np.testing.assert_allclose(np.abs(A[3]), VEH.yaw_torque_coeff)
    assert A[3].sum() == 0  # two spin each way


def test_yaw_is_tracked():
    x0 = hover_state(VEH, [0.0, 0.0, 1.0])
    log = simulate(x0, [0, 0, 1.0, 0, 0, 0, math.radians(90)], VEH, World(),
                   options=SimOptions(duration=4.0))
    q = log.final_state[0, 6:10]
    yaw = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
    assert yaw == pytest.approx(math.radians(90), abs=1e-3)
