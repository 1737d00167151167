"""The physical-limit oracle (vehicle.limits): exact where the answer is known, never beaten
by brute-force bang-bang policies, a greedy feedback policy or the package's own controller."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from tactile_recovery.math3d import GRAVITY
from tactile_recovery.simulation.simulator import SimOptions, hover_state, simulate
from tactile_recovery.vehicle.limits import impact_limits, support_depth
from tactile_recovery.vehicle.params import VehicleParams
from tactile_recovery.world.obstacles import World

VEH = VehicleParams()
H_RK4 = 1e-4
SWITCH = (0.0, 0.05, 0.1, 0.2)  # the open-loop policies' switching times
COS_HALF_DEG = math.cos(math.radians(0.5))  # "upright" for a simulated policy


# -- an independent model of the true dynamics (numpy, RK4) -------------------------------------
def _cross(a, b):
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], 1)


def _model(veh):
    A = veh.allocation_matrix()
    return (veh.mass, A[0], A[1:].T.copy(), veh.inertia.T.copy(), np.linalg.inv(veh.inertia).T.copy(),
            veh.thrust_min, veh.thrust_max, veh.motor_time_constant)


def _deriv(x, f_cmd, model):
    m, a_T, A_tau, I_T, Iinv_T, fmin, fmax, tau_m = model
    v, q, w, f = x[:, 3:6], x[:, 6:10], x[:, 10:13], x[:, 13:17]
    qw, qx, qy, qz = q.T
    d = np.empty_like(x)
    d[:, 0:3] = v
    T = (f @ a_T) / m  # R e3 * T / m - g e3
    d[:, 3] = 2 * (qx * qz + qw * qy) * T
    d[:, 4] = 2 * (qy * qz - qw * qx) * T
    d[:, 5] = (1 - 2 * (qx * qx + qy * qy)) * T - GRAVITY
    wx, wy, wz = w.T
    d[:, 6] = -0.5 * (qx * wx + qy * wy + qz * wz)  # q (x) (0, w) / 2
    d[:, 7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    d[:, 8] = 0.5 * (qw * wy + qz * wx - qx * wz)
    d[:, 9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    d[:, 10:13] = (f @ A_tau - _cross(w, w @ I_T)) @ Iinv_T  # I^-1 (tau - w x I w)
    d[:, 13:17] = (np.clip(f_cmd, fmin, fmax) - f) / tau_m
    return d


def _fly(x0, policy, duration=2.0, veh=VEH):
    """Integrate (RK4, commands held over each step); return each row's z0 - min z and the
    first time its tilt is below 0.5 deg (inf if never)."""
    x = np.array(x0, dtype=float)
    zmin, t_up = x[:, 2].copy(), np.full(len(x), np.inf)
    model = _model(veh)
    for k in range(round(duration / H_RK4)):
        u = policy(k * H_RK4, x)
        k1 = _deriv(x, u, model)
        k2 = _deriv(x + 0.5 * H_RK4 * k1, u, model)
        k3 = _deriv(x + 0.5 * H_RK4 * k2, u, model)
        k4 = _deriv(x + H_RK4 * k3, u, model)
        x = x + H_RK4 / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)
        np.minimum(zmin, x[:, 2], out=zmin)
        t_up[np.isinf(t_up) & (1 - 2 * (x[:, 7] ** 2 + x[:, 8] ** 2) > COS_HALF_DEG)] = (k + 1) * H_RK4
    return x0[:, 2] - zmin, t_up


def _greedy(x, lead, gain, model):
    """Torque toward upright: per row the motor box's best vertex for a braked rate profile
    (``gain`` rad/s^2), aimed at the attitude and rates predicted ``lead`` s ahead (the motors
    lag, the body yaws); all motors full once nearly upright and still."""
    _, _, A_tau, I_T, Iinv_T, fmin, fmax, _ = model
    q, w, f = x[:, 6:10], x[:, 10:13], x[:, 13:17]
    qw, qx, qy, qz = q.T
    g_b = np.stack([2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx**2 + qy**2)], 1)
    w_pred = w + lead[:, None] * ((f @ A_tau - _cross(w, w @ I_T)) @ Iinv_T)
    g_pred = g_b - lead[:, None] * _cross(w, g_b)  # R^T e3 seen from the turning body
    g_pred /= np.linalg.norm(g_pred, axis=1, keepdims=True)
    theta = np.arccos(np.clip(g_pred[:, 2], -1, 1))
    axis = np.stack([-g_pred[:, 1], g_pred[:, 0]], 1)  # e3 x g: turns body z toward world z
    n = np.linalg.norm(axis, axis=1, keepdims=True)
    axis = np.where(n > 1e-9, axis / np.maximum(n, 1e-12), [1.0, 0.0])
    d = axis * np.sqrt(2 * gain * theta)[:, None] - w_pred[:, :2]
    cmd = np.where(d @ (A_tau @ Iinv_T)[:, :2].T > 0, fmax, fmin)
    still = (g_b[:, 2] > math.cos(0.05)) & (np.hypot(w[:, 0], w[:, 1]) < 1.0)
    return np.where(still[:, None], fmax, cmd)


GREEDY = [(lead, gain) for lead in (0.0, 0.02, 0.04) for gain in (100.0, 200.0)]


def _random_states(n, rng, veh=VEH):
    x = np.zeros((n, 17))
    x[:, 2] = 10.0
    x[:, 5] = rng.uniform(-5, 2, n)
    tilt, phi, yaw = rng.uniform(0, np.pi, n), rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)
    qt = np.stack([np.cos(tilt / 2), np.sin(tilt / 2) * np.cos(phi), np.sin(tilt / 2) * np.sin(phi),
                   np.zeros(n)], 1)
    c, s = np.cos(yaw / 2), np.sin(yaw / 2)  # qt (x) q_z(yaw): the same tilt
    x[:, 6:10] = np.stack([qt[:, 0] * c - qt[:, 3] * s, qt[:, 1] * c + qt[:, 2] * s,
                           qt[:, 2] * c - qt[:, 1] * s, qt[:, 3] * c + qt[:, 0] * s], 1)
    d = rng.normal(size=(n, 3))
    x[:, 10:13] = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0, 40, (n, 1))
    x[:, 13:17] = rng.uniform(veh.thrust_min, veh.thrust_max, (n, 4))
    return x


def _tilt(x):
    return np.degrees(np.arccos(np.clip(1 - 2 * (x[:, 7] ** 2 + x[:, 8] ** 2), -1, 1)))


# -- tests ---------------------------------------------------------------------------------------
def test_support_depth_is_the_min_over_directions():
    d = np.random.default_rng(1).normal(size=(400_000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    brute = (d @ VEH.vertices.T).max(axis=1).min()
    depth = support_depth(VEH.vertices)
    assert depth <= brute + 1e-12
    assert brute - depth < 1e-3
    cube = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    assert support_depth(cube * [1, 2, 3]) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="vertices"):
        support_depth(cube + 5)  # the origin outside the hull


def test_level_hover_at_rest_loses_nothing():
    lim = impact_limits(hover_state(VEH, [0, 0, 1.0]), VEH)
    assert lim.altitude_loss.shape == (1,)
    assert lim.altitude_loss[0] < 1e-3
    assert lim.upright_time[0] == 0.0
    assert not lim.unrecoverable[0]


def test_level_fall_matches_the_analytic_stop_distance():
    v0, z0 = -4.0, 1.0
    x = hover_state(VEH, [0, 0, z0], velocity=[0, 0, v0])
    T0, Tmax, tau, m = VEH.hover_thrust(), VEH.thrust_max.sum(), VEH.motor_time_constant, VEH.mass
    a_inf = Tmax / m - GRAVITY  # all motors full from t = 0: T = Tmax - (Tmax - T0) e^{-t/tau}
    def vel(t):
        return v0 + a_inf * t - (Tmax - T0) / m * tau * (1 - math.exp(-t / tau))
    def height(t):
        return (z0 + v0 * t + 0.5 * a_inf * t * t
                - (Tmax - T0) / m * tau * (t - tau * (1 - math.exp(-t / tau))))
    true_loss = z0 - height(brentq(vel, 1e-6, 1.0))
    lim = impact_limits(x, VEH)
    assert lim.altitude_loss[0] <= true_loss
    assert lim.altitude_loss[0] >= 0.9 * true_loss
    assert lim.altitude_loss[0] == pytest.approx(true_loss, rel=2e-3)  # no tilt: nearly exact
    assert lim.unrecoverable.tolist() == [False]
    low = impact_limits(hover_state(VEH, [0, 0, 0.3], velocity=[0, 0, v0]), VEH, ground_height=0.0)
    assert low.unrecoverable.tolist() == [True]  # 0.3 m - ~0.42 m is below the shell's depth


@pytest.mark.parametrize("rates", [[0.0, 0.0, 0.0], [30.0, -20.0, 40.0]])
def test_inverted_is_finite_and_positive(rates):
    x = hover_state(VEH, [0, 0, 5.0])
    x[6:10] = [0.0, 1.0, 0.0, 0.0]  # 180 deg about body x
    x[10:13] = rates
    lim = impact_limits(x, VEH)
    for a in (lim.min_height, lim.altitude_loss, lim.upright_time):
        assert np.isfinite(a).all()
    assert lim.altitude_loss[0] > 0.01 and lim.upright_time[0] > 0.0


def test_upright_time_is_never_beaten():
    x0 = hover_state(VEH, [0, 0, 10.0])
    x0[6:10] = [0.0, 1.0, 0.0, 0.0]  # inverted at rest
    gains = np.array([150.0, 200.0, 300.0, 400.0])  # the greedy policy, no lead (the fastest)
    model = _model(VEH)
    _, t_up = _fly(np.repeat(x0[None], len(gains), axis=0),
                   lambda t, x: _greedy(x, np.zeros(len(gains)), gains, model), 0.3)
    bound = impact_limits(x0, VEH).upright_time[0]
    # reaching 0.5 deg instead of 0 saves at most 0.5 deg / sigma_bar (~50 rad/s): < 1 ms
    assert t_up.min() >= bound - 1e-3
    assert bound >= 0.8 * t_up.min()  # and the bound is close: ~0.92 here


def test_inverted_without_torque_falls_as_the_analytic_bound():
    """Rotors (nearly) at the centre: no torque, so the vehicle stays inverted and the best it
    can do is all motors at minimum, pushing it down least (the Tlo branch of step 3)."""
    veh = VehicleParams(rotor_positions=(VEH.rotor_positions * 1e-6).tolist(), yaw_torque_coeff=1e-9)
    x0 = hover_state(veh, [0, 0, 10.0])
    x0[6:10] = [0.0, 1.0, 0.0, 0.0]
    T0, Tmin, tau, m, t = veh.hover_thrust(), veh.thrust_min.sum(), veh.motor_time_constant, veh.mass, 1.0
    # z'' = -T/m - g with T = Tmin + (T0 - Tmin) e^{-t/tau}
    true_loss = 0.5 * (GRAVITY + Tmin / m) * t * t + (T0 - Tmin) / m * tau * (t - tau * (1 - math.exp(-t / tau)))
    lim = impact_limits(x0, veh, horizon=t)
    assert lim.altitude_loss[0] <= true_loss
    assert lim.altitude_loss[0] == pytest.approx(true_loss, rel=1e-3)
    assert lim.upright_time[0] == pytest.approx(t)  # never upright within the horizon


def test_the_bound_is_never_beaten():
    rng = np.random.default_rng(7)
    x0 = _random_states(14, rng)
    x0 = np.concatenate([x0, [hover_state(VEH, [0, 0, 10.0], velocity=[0, 0, -4.0])]])
    inv = hover_state(VEH, [0, 0, 10.0])
    inv[6:10] = [0.0, 1.0, 0.0, 0.0]
    x0 = np.concatenate([x0, [inv]])
    S, P = len(x0), 48  # states; open-loop policies per state (46 random, all full, all min)
    bits = rng.integers(0, 2, size=(S, P, len(SWITCH), 4)).astype(bool)
    bits[:, 0], bits[:, 1] = True, False
    cmd = np.where(bits, VEH.thrust_max, VEH.thrust_min).reshape(S * P, len(SWITCH), 4)
    G = len(GREEDY)
    rows = np.concatenate([np.repeat(x0, P, axis=0), np.tile(x0, (G, 1))])  # open loop, greedy
    n_open = S * P

    lead, gain = (np.repeat(np.array(GREEDY)[:, i], S) for i in (0, 1))
    model = _model(VEH)

    def policy(t, x):
        seg = np.searchsorted(SWITCH, t, side="right") - 1
        return np.concatenate([cmd[:, seg], _greedy(x[n_open:], lead, gain, model)])

    loss, _ = _fly(rows, policy)
    bound = impact_limits(x0, VEH).altitude_loss
    per_state = np.concatenate([loss[:n_open].reshape(S, P), loss[n_open:].reshape(G, S).T], axis=1)
    assert np.all(per_state >= bound[:, None] - 1e-6), (per_state.min(1), bound)
    best = per_state.min(axis=1)
    moved = best > 1e-3  # the ratio where the best policy lost more than a millimetre
    ratio = bound[moved] / best[moved]
    greedy_won = np.mean(per_state[:, P:].min(1) <= per_state[:, :P].min(1))
    print(f"\nbound / best brute-force loss: median {np.median(ratio):.3f}, min {ratio.min():.3f}"
          f"\ntilt  {np.round(_tilt(x0)).tolist()}\nbound {np.round(bound, 3).tolist()}\n"
          f"best  {np.round(best, 3).tolist()}\ngreedy best in {greedy_won:.0%} of the states")
    assert bound[-2] / best[-2] > 0.99  # level fall: all motors full is optimal and the bound exact


def test_the_cascade_controller_never_beats_the_bound():
    x0 = _random_states(24, np.random.default_rng(11))
    x0[:, 2] = 50.0
    ref = np.concatenate([x0[:, 0:3], np.zeros((len(x0), 4))], axis=1)  # hover where it starts
    log = simulate(x0, ref, VEH, World([], ground=False), options=SimOptions(duration=2.0),
                   actuated=True, estimator=None)
    loss = x0[:, 2] - log.position[:, :, 2].min(axis=0)
    bound = impact_limits(x0, VEH).altitude_loss
    assert np.all(loss >= bound - 1e-6), (loss, bound)
    ratio = bound[loss > 1e-3] / loss[loss > 1e-3]
    print(f"\nbound / cascade loss: median {np.median(ratio):.3f}, min {ratio.min():.3f}")


def test_non_diagonal_inertia_bound_holds():
    c, s = math.cos(0.5), math.sin(0.5)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    veh = VehicleParams(inertia=(Rz @ VEH.inertia @ Rz.T).tolist())
    rng = np.random.default_rng(3)
    x0 = _random_states(6, rng)
    P = 16
    cmd = np.where(rng.integers(0, 2, size=(6 * P, len(SWITCH), 4)) > 0, veh.thrust_max, veh.thrust_min)
    loss, _ = _fly(np.repeat(x0, P, axis=0),
                   lambda t, x: cmd[:, np.searchsorted(SWITCH, t, side="right") - 1], 1.0, veh)
    lim_gen = impact_limits(x0, veh)
    assert np.all(loss.reshape(6, P) >= lim_gen.altitude_loss[:, None] - 1e-6)
    # the general gyroscopic bound is looser than the diagonal one (a tiny product of inertia
    # switches it on, the torques barely change)
    nudged = VEH.inertia + np.array([[0, 1e-13, 0], [1e-13, 0, 0], [0, 0, 0]])
    general = impact_limits(x0, VehicleParams(inertia=nudged.tolist())).altitude_loss
    diagonal = impact_limits(x0, VEH).altitude_loss
    assert np.all(general <= diagonal + 1e-9) and np.any(general < diagonal - 1e-4)


@pytest.mark.parametrize("bad", [np.full(17, np.nan), np.zeros(3), np.zeros((2, 16))])
def test_invalid_input_raises(bad):
    with pytest.raises(ValueError, match="states"):
        impact_limits(bad, VEH)


def test_invalid_options_raise():
    x = hover_state(VEH, [0, 0, 1.0])
    with pytest.raises(ValueError, match="horizon"):
        impact_limits(x, VEH, horizon=0.0)
    with pytest.raises(ValueError, match="ground_height"):
        impact_limits(x, VEH, ground_height=np.nan)


def test_the_time_optimal_turn_aims_at_the_attitude_its_rates_turn_the_body_to():
    """``upright_command`` aims ``lead`` s ahead: world z seen from the body turned by
    ``-|w| lead`` about the rates (exact for constant rates -- a 40 rad/s tumble turns the
    body 1.6 rad in a 40 ms lead, where a first-order step is off by tens of degrees). With
    the rates about a principal axis and the motors alike (no angular acceleration), its
    command with the lead is its command without one at that turned attitude."""
    from tactile_recovery.vehicle.limits import rate_per_thrust, upright_command

    I = np.asarray(VEH.inertia, float)
    I_inv, M = np.linalg.inv(I), rate_per_thrust(VEH)
    f = np.full(4, 1.2)
    rng = np.random.default_rng(11)
    lead = 0.04
    differ = 0
    for k in range(90):
        w = np.zeros(3)
        w[k % 3] = rng.choice([-1.0, 1.0]) * rng.uniform(10.0, 60.0)
        tilt, az = rng.uniform(0.2, 3.0), rng.uniform(-math.pi, math.pi)
        g = np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az),
                      math.cos(tilt)])
        u = w / np.linalg.norm(w)

        def turned(t):  # g after t s at the rates w: Rodrigues, by -|w| t about u
            a = -np.linalg.norm(w) * t
            return g * math.cos(a) + np.cross(u, g) * math.sin(a) + u * (u @ g) * (1 - math.cos(a))

        # dg/dt = g x w (g = R^T e3, dR/dt = R [w]x): the turn's sense checked
        np.testing.assert_allclose((turned(1e-6) - turned(-1e-6)) / 2e-6, np.cross(g, w),
                                   atol=1e-6)
        g_lead = turned(lead)
        ahead, now = np.empty(4), np.empty(4)
        upright_command(*g, w, f, lead, 200.0, 0.5, 1.0, M, I, I_inv, VEH.thrust_min,
                        VEH.thrust_max, ahead)
        upright_command(*g_lead, w, f, 0.0, 200.0, 0.5, 1.0, M, I, I_inv, VEH.thrust_min,
                        VEH.thrust_max, now)
        np.testing.assert_array_equal(ahead, now)
        plain = np.empty(4)
        upright_command(*g, w, f, 0.0, 200.0, 0.5, 1.0, M, I, I_inv, VEH.thrust_min,
                        VEH.thrust_max, plain)
        differ += not np.array_equal(plain, ahead)
    assert differ > 20  # the lead matters: without it the command is another in many states
