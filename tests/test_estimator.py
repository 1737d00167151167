"""Sensors and the collision-aware filter: convergence, consistency, reset, jumps."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import binomtest, chi2

from tactile_recovery import HalfSpace, SimOptions, VehicleParams, World, hover_state, simulate
from tactile_recovery.estimation.kf import EstimatorParams
from tactile_recovery.sensing import SensorParams, tactile_false_positive_rate

VEH = VehicleParams()
WALL = World([HalfSpace([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0])])


def error_state(log):
    """[dp, dv, dtheta (body, R = R_hat Exp(dtheta)), domega], (T, B, 12)."""
    q, qe = log.quaternion, log.est_quaternion
    Rt = Rotation.from_quat(q[..., [1, 2, 3, 0]].reshape(-1, 4))
    Re = Rotation.from_quat(qe[..., [1, 2, 3, 0]].reshape(-1, 4))
    dth = (Re.inv() * Rt).as_rotvec().reshape(q.shape[:-1] + (3,))
    return np.concatenate([log.position - log.est_position, log.velocity - log.est_velocity,
                           dth, log.omega - log.est_omega], axis=-1)


def wall_flight(estimator, n=1, speed=4.0, duration=0.5, sensors=None, seed=0):
    x0 = np.array([hover_state(VEH, [-0.6, 0.0, 1.0], velocity=[speed, 0, 0])] * n)
    ref = np.column_stack([x0[:, 0:3], x0[:, 3:6], np.zeros(n)])
    return simulate(x0, ref, VEH, WALL, options=SimOptions(duration=duration),
                    estimator=estimator, sensors=sensors, seed=seed)


def test_filter_converges_from_a_wrong_initial_state():
    x0 = hover_state(VEH, [0.0, 0.0, 1.5])
    wrong = np.concatenate([[0.3, -0.2, 1.3], [0.5, 0.4, -0.3],
                            Rotation.from_euler("xyz", [8, -6, 10], degrees=True).as_quat()[[3, 0, 1, 2]],
                            [0.5, -0.5, 0.2]])
    log = simulate(x0, [0, 0, 1.5, 0, 0, 0, 0], VEH, World(), options=SimOptions(duration=3.0),
                   estimator=EstimatorParams(), initial_estimate=wrong, seed=3)
    e = error_state(log)[:, 0]
    assert np.linalg.norm(e[0, 3:6]) > 0.5  # one pose fix cannot tell the velocity
    late = log.time > 2.0
    assert np.abs(e[late, 0:3]).max() < 0.005
    assert np.abs(e[late, 3:6]).max() < 0.1
    assert np.degrees(np.abs(e[late, 6:9]).max()) < 1.0
    assert log.status_names == ["completed"]  # and it flew on that estimate


@pytest.mark.parametrize("gyro", [True, False], ids=["gyroscope", "paper"])
def test_filter_is_consistent_in_free_flight(gyro):
    """NEES over 100 seeds, cruising at 0.5 m/s, with the truth disturbed by the white
    noise the filter's process model assumes (SimOptions.disturbance_*). The paper's filter
    (rates from the commands, Eq. 9) is consistent in every block. Fusing the gyroscope,
    the attitude is propagated on measured rates, and the attitude noise density (tuned
    for the printed rate model) overstates its error: that block is conservative, by about
    half, the others consistent."""
    B = 100
    est = EstimatorParams(gyro_update=gyro)
    x0 = np.array([hover_state(VEH, [0, 0, 1.5], velocity=[0.5, 0, 0])] * B)
    ref = np.tile([0.0, 0.0, 1.5, 0.5, 0.0, 0.0, 0.0], (B, 1))
    opts = SimOptions(duration=3.0, log_rate=50, log_covariance=True,
                      disturbance_accel=est.accel_noise, disturbance_angular=1.0)
    log = simulate(x0, ref, VEH, World(), options=opts, estimator=est, seed=5)
    e = error_state(log)[10:]
    P = log.est_cov[10:]
    nees = np.einsum("tbi,tbij,tbj->tb", e, np.linalg.inv(P), e)
    lo, hi = chi2.ppf([0.025, 0.975], 12 * B) / B
    assert (lo if not gyro else 0.0) < nees.mean(axis=1).mean() < hi
    for blk in (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)):
        eb, Pb = e[..., blk], P[..., blk, blk]
        per_dim = np.einsum("tbi,tbij,tbj->tb", eb, np.linalg.inv(Pb), eb).mean() / 3
        low = 0.3 if gyro and blk.start == 6 else 0.7
        assert low < per_dim < 1.3, (blk, per_dim)
    if gyro:  # and the rates are the gyroscope's: their error is its noise
        rms = np.sqrt((e[..., 9:12] ** 2).mean())
        assert rms < 1.5 * SensorParams().gyro_noise_std


def test_the_filter_stays_consistent_with_the_motion_capture_30_ms_late():
    """The free-flight consistency run of the test above with every pose 30 ms late: fused
    at its own time (the default) each block's NEES stays where it is without latency
    (position 0.6, velocity 0.8, attitude 0.6, rates 1.0 per dof measured); fused as current
    (mocap_delay = 0, unstamped) the filter believes poses of where the vehicle was and its
    position error is hundreds of times what its covariance says (282 measured)."""
    B = 100
    x0 = np.array([hover_state(VEH, [0, 0, 1.5], velocity=[0.5, 0, 0])] * B)
    ref = np.tile([0.0, 0.0, 1.5, 0.5, 0.0, 0.0, 0.0], (B, 1))
    per_dim = {}
    for late in (True, False):
        est = EstimatorParams(mocap_stamped=late, mocap_delay=None if late else 0.0)
        opts = SimOptions(duration=3.0, log_rate=50, log_covariance=True,
                          disturbance_accel=est.accel_noise, disturbance_angular=1.0)
        log = simulate(x0, ref, VEH, World(), options=opts, estimator=est,
                       sensors=SensorParams(mocap_latency=0.03), seed=5)
        e, P = error_state(log)[10:], log.est_cov[10:]
        per_dim[late] = [np.einsum("tbi,tbij,tbj->tb", e[..., b], np.linalg.inv(P[..., b, b]),
                                   e[..., b]).mean() / 3
                         for b in (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12))]
    assert all(0.3 < v < 1.3 for v in per_dim[True]), per_dim[True]
    assert per_dim[False][0] > 30.0 and per_dim[False][2] > 3.0, per_dim[False]


def test_reset_keeps_the_attitude_a_unit_quaternion():
    log = wall_flight(EstimatorParams(), duration=1.0)
    norms = np.linalg.norm(log.est_quaternion[:, 0], axis=1)
    assert np.abs(norms - 1).max() < 1e-12


def test_jump_is_applied_once_per_contact_event_and_never_by_the_agnostic_filter():
    log = wall_flight(EstimatorParams(), duration=1.0)
    events = np.flatnonzero(log.contact_events[:, 0])
    assert len(events) >= 1
    jumped = np.flatnonzero(np.abs(log.jump[:, 0]).sum(axis=1) > 0)
    np.testing.assert_array_equal(jumped, events)  # one jump per event, none while it lasts
    # the first event: one row, while the tactile signal stays on for several
    k = events[0]
    assert log.tactile[k:k + 5, 0].any(axis=1).all()
    assert log.jump[k, 0, 0] < -5.0  # about -(1 + e) 4 m/s
    agnostic = wall_flight(EstimatorParams(collision_jump=False), duration=1.0)
    assert not agnostic.jump.any()
    assert agnostic.contact_events.sum() >= 1  # it saw the contacts, and ignored them


def test_velocity_error_after_an_impact_is_far_smaller_with_the_jump():
    errs = {}
    for name, est in (("incl", EstimatorParams()), ("agn", EstimatorParams(collision_jump=False))):
        log = wall_flight(est, n=5, seed=1)
        k = int(np.argmax((log.contact_flags[:, 0] == 1).any(axis=1)))
        errs[name] = np.linalg.norm(log.est_velocity[k + 10] - log.velocity[k + 10], axis=1)
    assert errs["incl"].max() < errs["agn"].min() / 3


def test_prototype_sensors_only_report_their_vertices_and_arrive_late():
    proto = SensorParams(tactile_vertices=(1, 3), tactile_latency=0.006)
    log = wall_flight(None, sensors=proto)
    on = log.tactile[:, 0].any(axis=0)
    assert np.flatnonzero(on).tolist() == [1, 3]
    ideal = wall_flight(None)  # the same truth (the controller flies on it): 3 steps later
    first = lambda lg: int(np.argmax(lg.tactile[:, 0].any(axis=1)))  # noqa: E731
    np.testing.assert_array_equal(ideal.position, log.position)
    assert first(log) == first(ideal)  # the signal itself is not late ...
    ev = lambda lg: int(np.flatnonzero(lg.contact_events[:, 0])[0])  # noqa: E731
    assert ev(log) - ev(ideal) == 3  # ... the estimator sees it 6 ms later


def test_tactile_false_positives_happen_at_the_predicted_rate():
    sens = SensorParams(tactile_noise_std=0.2, tactile_threshold=0.8)
    p = tactile_false_positive_rate(0.8, 0.2)
    assert 1e-4 < p < 1e-2
    x0 = hover_state(VEH, [0, 0, 2.0])
    log = simulate(np.tile(x0, (20, 1)), [0, 0, 2.0, 0, 0, 0, 0], VEH, World(),
                   options=SimOptions(duration=2.0), sensors=sens, seed=9)
    fired = int(log.tactile.sum())
    samples = log.tactile.size
    assert binomtest(fired, samples, p).pvalue > 1e-3


def test_accelerometer_feels_the_contact_and_gravity_not():
    log = wall_flight(None)
    hover = log.accel[: 5, 0]
    np.testing.assert_allclose(hover[:, 2], 9.81, atol=0.5)  # thrust, no gravity
    k = int(np.argmax((log.contact_flags[:, 0] == 1).any(axis=1)))
    assert log.accel[k + 1: k + 8, 0, 0].min() < -100.0  # the wall's push, > 10 g


def test_noise_of_a_trial_depends_on_seed_and_index_only():
    x0 = np.tile(hover_state(VEH, [0, 0, 1.0]), (6, 1))
    ref = [0, 0, 1.0, 0, 0, 0, 0]
    opts = SimOptions(duration=0.3)
    full = simulate(x0, ref, VEH, World(), options=opts, estimator=EstimatorParams(), seed=4)
    tail = simulate(x0[4:], ref, VEH, World(), options=opts, estimator=EstimatorParams(),
                    seed=4, first_trial=4)
    np.testing.assert_array_equal(full.gyro[:, 4:], tail.gyro)
    np.testing.assert_array_equal(full.est_position[:, 4:], tail.est_position)
    assert not np.array_equal(full.gyro[:, 0], full.gyro[:, 1])


@pytest.mark.parametrize("bad, match", [
    (dict(restitution=1.5), "estimator.restitution"),
    (dict(impulse_model="guess"), "estimator.impulse_model"),
    (dict(jump_duration=-0.1), "estimator.jump_duration"),
    (dict(mocap_delay=0.5), "estimator.mocap_delay"),
    (dict(mocap_stamped="yes"), "estimator.mocap_stamped"),
])
def test_bad_estimator_parameters_are_rejected(bad, match):
    with pytest.raises(ValueError, match=match):
        EstimatorParams(**bad)


def test_mocap_gate_rejects_position_outliers_only_when_on():
    """estimator.mocap_gate: a pose whose position innovation NIS exceeds the gate leaves the
    estimate and covariance untouched; the same pose is used without the gate or when its
    innovation is ordinary."""
    from tactile_recovery.estimation.kf import EST_SIZE, N_ERR, kf_update_pose

    def update(gate, offset):
        est = EstimatorParams(mocap_gate=gate)
        ep = est.record(0.002, SensorParams())
        xe = np.zeros(EST_SIZE)
        xe[6] = 1.0
        P = est.initial_covariance()
        z = np.array([offset, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
        x0, P0 = xe.copy(), P.copy()
        nis = kf_update_pose(xe, P, z, ep, np.empty((6, 6)), np.empty((N_ERR, 6)),
                             np.empty(N_ERR))
        return xe, P, x0, P0, nis

    # 0.5 m off with a 5 cm prior: position NIS = 0.5^2 / (0.05^2 + 0.001^2) ~ 100
    xe, P, x0, P0, nis = update(50.0, 0.5)
    assert nis < -50.0  # rejected: the NIS, negated
    assert np.array_equal(xe, x0) and np.array_equal(P, P0)
    for gate, offset in ((0.0, 0.5), (500.0, 0.5), (50.0, 0.05)):
        xe, P, x0, P0, nis = update(gate, offset)
        assert nis > 0.0
        assert xe[0] > 0.9 * offset  # the pose was used: the estimate moved to it
        assert P[0, 0] < P0[0, 0]


def test_the_gate_is_open_while_a_reflex_runs_unless_asked_otherwise():
    """CollisionAwareFilter.update_pose: a 0.5 m outlier is rejected in free flight, used
    while the caller's reflex runs (the filter's covariance does not bound its error then),
    and rejected again with mocap_gate_in_reflex -- the loop's rule, kf.pose_gate."""
    from tactile_recovery import VehicleParams
    from tactile_recovery.estimation.filter import CollisionAwareFilter

    def outlier_used(reflex_active, in_reflex=False):
        f = CollisionAwareFilter(VehicleParams(), EstimatorParams(
            mocap_gate=25.0, mocap_gate_in_reflex=in_reflex, mocap_max_rejected=0))
        p = f.position
        return f.update_pose(p + np.array([0.5, 0.0, 0.0]), f.quaternion,
                             reflex_active=reflex_active)

    assert not outlier_used(False)
    assert outlier_used(True)
    assert not outlier_used(True, in_reflex=True)


def test_the_filter_refuses_a_covariance_its_block_kernels_cannot_carry():
    """CollisionAwareFilter.P may be set, within the filter's block structure (each axis'
    position with its velocity, the attitude with the rates); an entry coupling two blocks
    is refused in one line, never flown on silently."""
    from tactile_recovery.estimation.filter import CollisionAwareFilter

    f = CollisionAwareFilter(VehicleParams())
    f.reset((0.0, 0.0, 1.0))
    f.P[0, 3] = f.P[3, 0] = 1e-3  # position x with velocity x: one block
    f.P[6, 10] = f.P[10, 6] = 1e-3  # roll with pitch rate: the attitude block
    f.predict(np.zeros(3), np.zeros(3))
    assert f.update_pose(f.position, f.quaternion)
    for i, j in ((0, 1), (3, 6), (2, 11)):
        g = CollisionAwareFilter(VehicleParams())
        g.P[i, j] = g.P[j, i] = 1e-4
        with pytest.raises(ValueError, match="blocks"):
            g.predict(np.zeros(3), np.zeros(3))
        with pytest.raises(ValueError, match="blocks"):
            g.update_pose(g.position, g.quaternion)
    g = CollisionAwareFilter(VehicleParams())
    g.P = np.eye(12, dtype=np.float32)
    with pytest.raises(ValueError, match="12 x 12 float"):
        g.predict(np.zeros(3), np.zeros(3))


def test_normal_draws_follow_the_standard_normal_into_the_tails():
    """sensors.rand_normal (the ziggurat): 4 million draws of two streams against N(0, 1):
    a chi-square over 200 bins of equal probability, the mass beyond the ziggurat's base
    edge r (the tail's own sampler) and beyond 4, mean and variance."""
    from numba import njit
    from scipy.stats import norm

    from tactile_recovery.sensing.sensors import _ZIG_R, rand_normal

    @njit(cache=False)
    def draws(n, s):
        out = np.empty(n)
        for i in range(n):
            out[i] = rand_normal(s)
        return out

    n = 2_000_000
    z = np.concatenate([draws(n, np.array([s0, s1], dtype=np.uint64))
                        for s0, s1 in ((1, 2), (0x9E3779B97F4A7C15, 7))])
    counts = np.bincount(np.minimum((norm.cdf(z) * 200).astype(int), 199), minlength=200)
    e = z.size / 200
    stat = ((counts - e) ** 2 / e).sum()
    assert chi2.sf(stat, 199) > 1e-4
    for c in (_ZIG_R, 4.0):
        assert binomtest(int((np.abs(z) > c).sum()), z.size, 2 * norm.sf(c)).pvalue > 1e-4
    assert abs(z.mean()) < 5 / np.sqrt(z.size)
    assert abs(z.var() - 1.0) < 5 * np.sqrt(2 / z.size)


def test_the_gyroscope_keeps_the_attitude_through_a_tumble():
    """Banked impacts into a thin pole (the envelope's trial, 6 m/s, 45 deg of bank) tumble
    the vehicle at tens of rad/s. The filter fusing the gyroscope (the default) keeps its
    attitude within a few degrees over the 0.3 s after the contact; the paper's filter,
    whose rates are predicted from the commands alone (Eq. 9), is off by many degrees."""
    import copy
    import tomllib

    from tactile_recovery.experiments.bundled import SCENARIO_DIR
    from tactile_recovery.experiments.scenario import scenario_from_dict

    doc = tomllib.loads((SCENARIO_DIR / "impact-envelope.toml").read_text())
    doc["reference"].update(speed=6.0, bank_deg=45.0)
    doc["obstacles"] = [{"type": "cylinder", "center": [0.05, 0.0, 1.5], "radius": 0.05,
                         "length": 3.0}]
    doc["sim"].update(duration=1.0, window_after_contact=0.0)
    errs = {}
    for gyro in (True, False):
        d = copy.deepcopy(doc)
        d["estimator"] = {"gyro_update": gyro}
        log = scenario_from_dict(d).run(trials=12)
        # the angle between the true and the estimated attitude (rows after a trial's end
        # hold zeros: left out below)
        cos_half = np.abs((log.quaternion * log.est_quaternion).sum(axis=-1))
        att_err = np.degrees(2 * np.arccos(np.clip(cos_half, 0.0, 1.0)))
        med, worst, rate = [], [], []
        for b in range(log.n_trials):
            hits = np.flatnonzero((log.contact_flags[:, b] == 1).any(axis=1))
            if hits.size == 0:
                continue
            ks = np.arange(hits[0], min(hits[0] + 150, log.time.size))
            ks = ks[log.row_status[ks, b] == 0]
            att = att_err[ks, b]
            med.append(np.median(att))
            worst.append(att.max())
            rate.append(np.linalg.norm(log.omega[ks, b], axis=-1).max())
        assert len(med) >= 8 and np.median(rate) > 20.0  # they met the pole and tumbled
        errs[gyro] = (np.median(med), np.median(worst))
    assert errs[True][0] < 1.0 and errs[True][1] < 6.0
    assert errs[False][0] > 3 * errs[True][0] and errs[False][1] > 2 * errs[True][1]


@pytest.mark.parametrize("fused_late", [True, False], ids=["delayed-fusion", "as-current"])
def test_a_late_pose_is_fused_against_the_estimate_of_its_own_time(fused_late):
    """The motion capture 30 ms late (sensors.mocap_latency), the vehicle cruising at 2 m/s
    and spinning about its z axis at 30 rad/s (the yaw spin an impact leaves): the filter
    fusing each pose against its estimate of 30 ms before (estimator.mocap_delay, by
    default the latency) keeps position and attitude within the poses' noise. Fused as if
    current (mocap_delay = 0) each pose drags the estimate back toward where the vehicle
    was: centimetres behind, and the heading tens of degrees behind (30 rad/s x 30 ms is
    52 deg)."""
    from tactile_recovery.estimation.filter import CollisionAwareFilter

    dt, lag, rate, speed = 0.002, 0.030, 30.0, 2.0
    sensors = SensorParams(mocap_latency=lag)
    est = EstimatorParams(mocap_delay=None if fused_late else 0.0)
    f = CollisionAwareFilter(VehicleParams(), est, sensors, dt=dt)
    D = int(round(lag / dt))
    rng = np.random.default_rng(7)

    def truth(s):
        t = s * dt
        yaw = rate * t
        return (np.array([speed * t, 0.0, 1.0]),
                np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]))

    p0, q0 = truth(0)
    f.reset(p0, q0, velocity=[speed, 0.0, 0.0], omega=[0.0, 0.0, rate])
    per_step = sensors.mocap_rate * dt
    pos_err, att_err = [], []
    for s in range(500):
        if s > 0:
            f.predict([0.0, 0.0, 0.0], [0.0, 0.0, rate])
        f.update_rates(np.array([0.0, 0.0, rate]) + rng.normal(0.0, sensors.gyro_noise_std, 3))
        sc = s - D  # the step the pose arriving now was taken at
        if sc >= 0 and np.floor(sc * per_step) != np.floor((sc - 1) * per_step):
            p, q = truth(sc)
            noise = Rotation.from_rotvec(rng.normal(0.0, np.radians(0.5), 3))
            qn = (Rotation.from_quat(q[[1, 2, 3, 0]]) * noise).as_quat()[[3, 0, 1, 2]]
            f.update_pose(p + rng.normal(0.0, sensors.mocap_position_std, 3), qn)
        if s >= 250:  # after the start's transient
            p, q = truth(s)
            pos_err.append(np.linalg.norm(f.position - p))
            att_err.append(2 * np.degrees(np.arccos(min(1.0, abs(float(f.quaternion @ q))))))
    if fused_late:  # (measured: 4 mm and 0.4 deg at worst)
        assert max(pos_err) < 0.01 and max(att_err) < 2.0
    else:  # (measured: 6 cm and 52 deg, the whole lag)
        assert np.median(pos_err) > 0.03 and np.median(att_err) > 30.0


@pytest.mark.parametrize("stamped", [True, False], ids=["stamped", "unstamped"])
def test_a_pose_of_varying_age_is_fused_at_its_stamp(stamped):
    """The motion capture's latency varying pose by pose, 0-30 ms (faults.mocap_jitter's
    kind), cruising at 2 m/s and spinning at 30 rad/s: a filter that reads each pose's stamp
    (estimator.mocap_stamped, the default) fuses it at its own age and stays within the
    poses' noise; without stamps it can only assume the nominal latency (here 0) and lags by
    the jitter's mean."""
    from tactile_recovery.estimation.filter import CollisionAwareFilter

    dt, rate, speed = 0.002, 30.0, 2.0
    sensors = SensorParams()
    f = CollisionAwareFilter(VehicleParams(), EstimatorParams(mocap_stamped=stamped),
                             sensors, dt=dt)
    rng = np.random.default_rng(11)

    def truth(s):
        t = s * dt
        return (np.array([speed * t, 0.0, 1.0]),
                np.array([np.cos(rate * t / 2), 0.0, 0.0, np.sin(rate * t / 2)]))

    p0, q0 = truth(0)
    f.reset(p0, q0, velocity=[speed, 0.0, 0.0], omega=[0.0, 0.0, rate])
    per_step = sensors.mocap_rate * dt
    arrivals, last = {}, -1  # arrival step -> capture step, in order (as the loop's jitter)
    for c in range(500):
        if np.floor(c * per_step) != np.floor((c - 1) * per_step):
            last = max(c + int(rng.integers(0, 16)), last + 1)
            arrivals[last] = c
    pos_err, att_err = [], []
    for s in range(500):
        if s > 0:
            f.predict([0.0, 0.0, 0.0], [0.0, 0.0, rate])
        f.update_rates(np.array([0.0, 0.0, rate]) + rng.normal(0.0, sensors.gyro_noise_std, 3))
        if s in arrivals:
            p, q = truth(arrivals[s])
            f.update_pose(p + rng.normal(0.0, sensors.mocap_position_std, 3), q,
                          age=(s - arrivals[s]) * dt)
        if s >= 250:
            p, q = truth(s)
            pos_err.append(np.linalg.norm(f.position - p))
            att_err.append(2 * np.degrees(np.arccos(min(1.0, abs(float(f.quaternion @ q))))))
    if stamped:  # (measured: 5 mm and 0.02 deg at worst)
        assert max(pos_err) < 0.01 and max(att_err) < 2.0
    else:  # (measured: a median 4.5 cm and 40 deg behind)
        assert np.median(pos_err) > 0.02 and np.median(att_err) > 20.0


@pytest.mark.parametrize("age", [-0.01, 0.3, float("nan")])
def test_a_pose_age_outside_the_latency_range_is_refused(age):
    from tactile_recovery.estimation.filter import CollisionAwareFilter

    f = CollisionAwareFilter(VehicleParams())
    f.reset([0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="update_pose: age must be in"):
        f.update_pose([0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0], age=age)


def test_a_late_pose_in_a_tumble_about_all_three_axes():
    """The attitude's frames (quaternion order, body against world) show only when the
    rotation within the latency does not commute with itself: tumbling at (8, -12, 20)
    rad/s (2.5 rad in the 100 ms the poses are late), starting 20 deg and 0.6 m/s off, with
    noisy poses, the filter fusing each pose at its own time converges to within 1 deg and
    1.5 cm (0.3 deg and 6 mm measured; with the pose carried and the history shifted on the
    other side, a variant that holds at 30 ms, it ends 170 deg off); fused as current it
    stays tens of degrees off (142 measured)."""
    from tactile_recovery.estimation.filter import CollisionAwareFilter

    dt, lag, n = 0.002, 0.1, 600
    w, v = np.array([8.0, -12.0, 20.0]), np.array([2.0, -1.0, 0.5])
    att = [Rotation.identity()]
    for _ in range(n):
        att.append(att[-1] * Rotation.from_rotvec(w * dt))

    def quat(r):
        return r.as_quat()[[3, 0, 1, 2]]

    worst = {}
    for late in (True, False):
        sensors = SensorParams(mocap_latency=lag)
        f = CollisionAwareFilter(VehicleParams(), EstimatorParams(
            mocap_stamped=late, mocap_delay=None if late else 0.0), sensors, dt=dt)
        rng = np.random.default_rng(3)
        f.reset([0.0, 0.0, 1.0], quat(att[0] * Rotation.from_rotvec([0.35, 0.0, 0.0])),
                velocity=v + [0.5, -0.3, 0.2], omega=w)
        D, per = int(round(lag / dt)), sensors.mocap_rate * dt
        pos, ang = [], []
        for s in range(n):
            if s > 0:
                f.predict([0.0, 0.0, 0.0], w)
            f.update_rates(w + rng.normal(0.0, sensors.gyro_noise_std, 3))
            c = s - D
            if c >= 0 and np.floor(c * per) != np.floor((c - 1) * per):
                noisy = att[c] * Rotation.from_rotvec(rng.normal(0.0, np.radians(0.5), 3))
                f.update_pose(np.array([0.0, 0.0, 1.0]) + v * c * dt
                              + rng.normal(0.0, sensors.mocap_position_std, 3), quat(noisy),
                              age=D * dt)
            if s >= 250:
                pos.append(np.linalg.norm(f.position - ([0.0, 0.0, 1.0] + v * s * dt)))
                ang.append(np.degrees((Rotation.from_quat(f.quaternion[[1, 2, 3, 0]]).inv()
                                       * att[s]).magnitude()))
        worst[late] = (max(pos), max(ang))
    assert worst[True][0] < 0.015 and worst[True][1] < 1.0, worst[True]
    assert worst[False][1] > 10.0, worst[False]


def test_the_loop_reads_each_pose_stamp():
    """The simulator's loop: the motion capture 10 ms late plus a jitter of 0-20 ms
    (faults.mocap_jitter), cruising at 2 m/s with disturbances. Reading each pose's stamp
    (the default) the estimate's position error stays at a few mm; taking every pose for
    the nominal 10 ms (mocap_stamped = false) it is several times larger (7 against 29 mm,
    medians, measured)."""
    from tactile_recovery.simulation.faults import FaultParams

    B = 20
    x0 = np.array([hover_state(VEH, [0, 0, 1.5], velocity=[2.0, 0, 0])] * B)
    ref = np.tile([0.0, 0.0, 1.5, 2.0, 0.0, 0.0, 0.0], (B, 1))
    err = {}
    for stamped in (True, False):
        opts = SimOptions(duration=2.0, log_rate=100, disturbance_accel=1.0,
                          disturbance_angular=3.0)
        log = simulate(x0, ref, VEH, World(), options=opts,
                       estimator=EstimatorParams(mocap_stamped=stamped),
                       sensors=SensorParams(mocap_latency=0.01),
                       faults=FaultParams(mocap_jitter=0.02), seed=2)
        err[stamped] = np.median(np.linalg.norm(log.est_position - log.position, axis=-1)[50:])
    assert err[True] < 0.012 and err[False] > 2.5 * err[True], err
