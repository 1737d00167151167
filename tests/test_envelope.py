"""The impact envelope: the turn reference, the recovery controller (stable from any attitude,
within the motors' limits), the two sides of the physical-limit oracle, the experiment's
records and `reproduce envelope`."""

import json
import math

import numpy as np
import pytest

from tactile_recovery.cli import main
from tactile_recovery.contact.model import ContactParams
from tactile_recovery.control.cascade import (STAGE_BRAKING, STAGE_NORMAL, STAGE_RIGHTING,
                                              ControllerParams,
                                              motor_model_step, predict_righting,
                                              recovery_control)
from tactile_recovery.errors import ConfigError
from tactile_recovery.experiments.envelope import (OUTCOMES, failure_rate_upper,
                                                   obstacle_label, shortfall_p_value,
                                                   turn_radius)
from tactile_recovery.experiments.scenario import scenario_from_dict, turn_start
from tactile_recovery.math3d import GRAVITY, quat_from_euler, quat_to_rotmat, rotmat
from tactile_recovery.parameters import as_array
from tactile_recovery.simulation.loop import turn_reference
from tactile_recovery.simulation.simulator import hover_state
from tactile_recovery.vehicle.dynamics import VehicleArrays, heun_step, make_workspace
from tactile_recovery.vehicle.limits import (DEMO_POLICIES, demonstrated_recovery, impact_limits,
                                             rate_per_thrust, support_depth, upright_rollout)
from tactile_recovery.vehicle.params import VehicleParams
from tactile_recovery.world.obstacles import World, pack

VEH = VehicleParams()


def _turn_doc(**ref):
    return {"preset": "tactile", "trials": 4, "sim": {"duration": 1.0, "log_rate": 500},
            "reference": {"type": "turn", "target": [0.0, 0.0, 1.5], "heading_deg": 0.0,
                          "speed": 4.0, "bank_deg": 30.0, **ref},
            "reflex": {"after": "hold"}}


# --- the turn -------------------------------------------------------------------------------
def test_turn_reference_is_a_circle_flown_at_constant_speed():
    row = np.array([1.0, 2.0, 1.5, 3.0, -1.0, 0.0, 0.0, 0.8])
    p, v, a = np.empty(3), np.empty(3), np.empty(3)
    ts = np.linspace(0.0, 5.0, 501)
    P, Vv, A = [], [], []
    for t in ts:
        turn_reference(row, t, p, v, a)
        P.append(p.copy()), Vv.append(v.copy()), A.append(a.copy())
    P, Vv, A = map(np.array, (P, Vv, A))
    speed, w = math.hypot(3.0, -1.0), 0.8
    assert np.allclose(np.linalg.norm(Vv, axis=1), speed)
    centre = P[0, :2] + np.array([-row[4], row[3]]) / w  # left of the velocity, at v / w
    assert np.allclose(np.linalg.norm(P[:, :2] - centre, axis=1), speed / w)
    # the velocity and acceleration are the position's derivatives
    assert np.allclose(np.gradient(P, ts, axis=0)[1:-1], Vv[1:-1], atol=2e-3)
    assert np.allclose(np.gradient(Vv, ts, axis=0)[1:-1], A[1:-1], atol=3e-3)
    assert np.allclose(np.linalg.norm(A, axis=1), speed * w)


@pytest.mark.parametrize("bank", [0.0, 20.0, -45.0, 60.0])
def test_turn_start_is_the_steady_banked_turn_through_the_target(bank):
    target, v = np.array([0.3, -0.2, 1.2]), 5.0
    row, x = turn_start(target, 0.4, v, math.radians(bank), lead_time=0.5,
                        mass=VEH.mass)
    w = row[7]
    assert math.isclose(w, GRAVITY * math.tan(math.radians(bank)) / v, abs_tol=1e-12)
    t0 = 0.5 if w == 0 else min(0.5, (math.pi / 2) / abs(w))
    p, vv, a = np.empty(3), np.empty(3), np.zeros(3)
    if w == 0:
        p, vv = row[0:3] + row[3:6] * t0, row[3:6]
    else:
        turn_reference(row, t0, p, vv, a)
    assert np.allclose(p, target, atol=1e-9)  # reaches the target after the lead
    assert np.allclose(vv, v * np.array([math.cos(0.4), math.sin(0.4), 0.0]), atol=1e-9)
    R = rotmat(x[6:10])
    tilt = math.degrees(math.acos(R[2, 2]))
    assert math.isclose(tilt, abs(bank), abs_tol=1e-6)  # the bank of the turn
    a0 = np.zeros(3) if w == 0 else np.array([-w * x[4], w * x[3], 0.0])
    thrust_dir = (a0 + [0, 0, GRAVITY]) / np.linalg.norm(a0 + [0, 0, GRAVITY])
    assert np.allclose(R[:, 2], thrust_dir, atol=1e-9)
    assert np.allclose(x[10:13], R.T @ [0, 0, w])  # the turning frame's rate
    assert math.isclose(x[13:17].sum(), VEH.mass * math.hypot(abs(v * w), GRAVITY))


def test_the_controller_flies_the_turn_at_its_bank():
    doc = _turn_doc(lead_time=2.0, lead_deg=180.0)
    doc["reference"]["target"] = [0.0, 0.0, 1.5]
    log = scenario_from_dict(doc).run()
    tilt = np.degrees(np.arccos(np.clip(rotmat(log.quaternion)[..., 2, 2], -1, 1)))
    late = log.time > 0.3
    assert np.all(np.abs(tilt[late] - 30.0) < 3.0), (tilt[late].min(), tilt[late].max())
    speed = np.linalg.norm(log.velocity, axis=-1)
    assert np.all(np.abs(speed[late] - 4.0) < 0.25)


def test_a_held_reflex_stops_the_turns_yaw():
    """After an impact out of a turn the reflex holds the recovery point, and the yaw the
    turn had at the trigger: the vehicle ends at rest, not turning at the turn's rate."""
    import tomllib

    from tactile_recovery.experiments.bundled import SCENARIO_DIR

    d = tomllib.loads((SCENARIO_DIR / "impact-envelope.toml").read_text())
    d.update(trials=4, seed=2)
    d["reference"].update(speed=3.0, bank_deg=45.0)
    log = scenario_from_dict(d).run()
    done = log.status == 1
    assert done.sum() >= 3 and (log.n_reflex_events[done] >= 1).all()
    # the reference's yaw stops turning at the trigger (the turn's rate is 3.3 rad/s) ...
    for b in np.flatnonzero(done):
        t0 = log.reflex_events[b, 0]["t"]
        held = log.ref_yaw[(log.time > t0 + 0.01) & (log.time < log.t_end[b]), b]
        assert np.ptp(held) < 1e-9
    # ... and the vehicles end at rest in yaw -- but for an impact that leaves a fast yaw
    # spin the cascade does not arrest (1 of these 4: 17.7 rad/s to the end; the impact
    # envelope issue's controller failures)
    assert (np.abs(log.final_state[done, 12]) < 0.2).sum() >= 3


def test_a_turn_rejects_what_it_sets_and_needs_its_keys():
    doc = _turn_doc()
    doc["initial"] = {"position": [0, 0, 1]}
    with pytest.raises(ConfigError, match=r"initial.position: a turn sets it"):
        scenario_from_dict(doc)
    doc = _turn_doc()
    del doc["reference"]["bank_deg"]
    with pytest.raises(ConfigError, match=r"reference.bank_deg: missing"):
        scenario_from_dict(doc)
    with pytest.raises(ConfigError, match=r"reference.bank_deg"):
        scenario_from_dict(_turn_doc(bank_deg=85.0))
    with pytest.raises(ConfigError, match=r"reference: unknown key 'spin'"):
        scenario_from_dict(_turn_doc(spin=1.0))
    with pytest.raises(ConfigError, match=r"turns at .* rad/s, more than controller.max_rate"):
        scenario_from_dict(_turn_doc(speed=0.1, bank_deg=60.0))


def test_labels_and_turn_radius():
    assert obstacle_label('{"type": "cylinder", "radius": 0.05}') == "pole r=0.05"
    assert obstacle_label({"type": "wall"}) == "wall"
    assert turn_radius(4.0, 0.0) == math.inf
    assert math.isclose(turn_radius(4.0, 45.0), 16.0 / GRAVITY)


# --- the recovery controller, in its own loop on the simulator's dynamics ---------------------
def _free_flight():
    """``step(x, f, h)``: one heun_step of the prototype's state ``x`` with motor commands
    ``f``, no obstacle, no ground."""
    arr = VehicleArrays(VEH)
    scal = as_array(arr.record())[0]
    cp = as_array(ContactParams().record())[0]
    world = pack(World([], ground=False))
    kinds, groups, prims = (a[0] for a in world.broadcast(1))
    ws = make_workspace(12, kinds.shape[0], world.n_groups)
    fa, va, fl = np.zeros(3), np.zeros((12, 3)), np.zeros(12, dtype=np.int8)

    def step(x, f, h):
        heun_step(x, h, f, scal, arr.inertia, arr.inertia_inv, arr.alloc, arr.vertices, kinds,
                  groups, prims, world.n_groups, cp, -1, ws, fa, va, fl)
    return step


def _fly_recovery(x0, duration=3.0, dt=0.002, substeps=4, controller=None):
    """Fly the recovery controller (``controller``, default ControllerParams()) on the true
    state from ``x0`` (rows), no contact, no ground: hold the start position. Returns the
    states (steps, B, 17) and every motor command."""
    arr = VehicleArrays(VEH)
    cpar = as_array((controller or ControllerParams()).record(VEH.motor_time_constant + dt / 2,
                                                              VEH, dt))[0]
    step = _free_flight()
    R = np.empty((3, 3))
    acc, rate, f = np.zeros(3), np.zeros(3), np.zeros(4)
    out, cmds = [], []
    for x in np.array(x0, dtype=float):
        p_ref = x[0:3].copy()
        f_model = x[13:17].copy()  # the controller's model of its motors
        traj = []
        stage = 0
        for _ in range(round(duration / dt)):
            quat_to_rotmat(x[6:10], R)
            _, stage = recovery_control(
                x[0:3], x[3:6], R, x[10:13], p_ref, np.zeros(3), np.zeros(3), 0.0, cpar,
                VEH.mass, arr.inertia, arr.alloc_inv, arr.thrust_min, arr.thrust_max, -np.inf,
                stage, f_model, cpar["righting_policies"][0], acc, rate, f)
            motor_model_step(f_model, f, cpar["motor_decay"])
            cmds.append(f.copy())
            for _ in range(substeps):
                step(x, f, dt / substeps)
            traj.append(x.copy())
        out.append(traj)
    return np.array(out).transpose(1, 0, 2), np.array(cmds)


def _recovery_once(righting, roll_deg, roll_rate, vz=0.0, stage=STAGE_NORMAL, floor=-np.inf,
                   axis_deg=0.0):
    """One call of recovery_control on a body rolled ``roll_deg`` and rolling at
    ``roll_rate`` (rad/s) about the horizontal body axis ``axis_deg`` from body x (0: a
    roll), motors at hover: (collective, stage, motor commands)."""
    dt = 0.002
    arr = VehicleArrays(VEH)
    cpar = as_array(ControllerParams(righting=righting).record(
        VEH.motor_time_constant + dt / 2, VEH, dt))[0]
    x = hover_state(VEH, [0.0, 0.0, 1.0], velocity=[0.0, 0.0, vz])
    a, h = math.radians(axis_deg), math.radians(roll_deg) / 2
    u = np.array([math.cos(a), math.sin(a), 0.0])
    x[6:10] = [math.cos(h), *(math.sin(h) * u)]
    x[10:13] = roll_rate * u
    return _recovery_call(cpar, arr, x, stage, floor)


def _recovery_call(cpar, arr, x, stage=STAGE_NORMAL, floor=-np.inf):
    """One call of recovery_control from the true state ``x``, holding its position, motors
    as they are: (collective, stage, motor commands)."""
    R = np.empty((3, 3))
    quat_to_rotmat(x[6:10], R)
    acc, rate, f = np.zeros(3), np.zeros(3), np.zeros(4)
    T, st = recovery_control(x[0:3], x[3:6], R, x[10:13], x[0:3].copy(), np.zeros(3),
                             np.zeros(3), 0.0, cpar, VEH.mass, arr.inertia, arr.alloc_inv,
                             arr.thrust_min, arr.thrust_max, floor, stage, x[13:17].copy(),
                             cpar["righting_policies"][0], acc, rate, f)
    return T, st, f


def test_righting_upside_down_gives_the_torque_at_the_least_collective():
    """A slow tip (under the rate limit) righted upside down: the thrust points toward the
    ground, so the motors get the roll/pitch torque the rate loop asks for at the least
    collective any command with that torque has (scipy's linear programme over the four
    motors); right way up, and with the ``"cascade"`` righting, the mixer's own command."""
    from scipy.optimize import linprog

    A = VEH.allocation_matrix()
    bounds = list(zip(VEH.thrust_min, VEH.thrust_max))

    def once(righting, tilt_deg, rate, axis_deg):
        _, st, f = _recovery_once(righting, tilt_deg, rate, stage=STAGE_RIGHTING,
                                  axis_deg=axis_deg)
        return f, st

    gain = []
    for tilt, rate, axis in ((110.0, 10.0, 45.0), (100.0, -15.0, 30.0), (135.0, 5.0, 0.0),
                             (95.0, 19.0, 60.0), (120.0, 8.0, -45.0)):
        f, st = once("predicted", tilt, rate, axis)
        assert st == STAGE_RIGHTING
        w = A @ f
        lp = linprog(np.ones(4), A_eq=A[1:3], b_eq=w[1:3], bounds=bounds)
        assert lp.status == 0 and w[0] == pytest.approx(lp.fun, abs=1e-7)
        f_cascade, _ = once("cascade", tilt, rate, axis)
        np.testing.assert_allclose((A @ f_cascade)[1:3], w[1:3], atol=1e-12)  # same torque
        assert f.sum() <= f_cascade.sum() + 1e-12
        gain.append(f_cascade.sum() - f.sum())
    assert max(gain) > 1.0  # off a motor pair's axis the mixer held some motors mid-range
    # right way up the mixer's command stands
    np.testing.assert_array_equal(once("predicted", 70.0, 10.0, 45.0)[0],
                                  once("cascade", 70.0, 10.0, 45.0)[0])


def test_the_predicted_righting_brakes_a_tumble_the_cascade_cannot_hold():
    """At 40 deg (below the 60 deg limit) rolling away at 30 rad/s, braking from now at
    righting_accel (183 rad/s^2) turns it 30^2 / 366 rad = 141 deg more: the predicted
    righting brakes; the fixed turn (``"braked"``) waits for the limit. Rolling back toward
    upright at 30 rad/s the same arc carries it 101 deg beyond upright: it brakes too; at
    21 rad/s the arc (69 deg) ends at 29 deg on the other side, and slower than the rate
    limit it is the cascade's whatever the arc."""
    assert _recovery_once("predicted", 40.0, 30.0)[1] == STAGE_BRAKING
    assert _recovery_once("braked", 40.0, 30.0)[1] == STAGE_NORMAL
    assert _recovery_once("predicted", 40.0, -30.0)[1] == STAGE_BRAKING
    assert _recovery_once("braked", 40.0, -30.0)[1] == STAGE_NORMAL
    assert _recovery_once("predicted", 40.0, -21.0)[1] == STAGE_NORMAL
    assert _recovery_once("predicted", 20.0, 30.0)[1] == STAGE_BRAKING
    assert _recovery_once("predicted", 40.0, 15.0)[1] == STAGE_NORMAL  # < max_rate
    assert _recovery_once("predicted", 70.0, 30.0)[1] == STAGE_BRAKING  # past it, as before


def test_the_predicted_rightings_entry_is_the_braked_arcs_largest_tilt():
    """Random attitudes and body rates: the predicted righting starts braking exactly when
    the body, turned on about its roll/pitch rate's axis by |w_xy|^2 / (2 righting_accel)
    (the arc braking at righting_accel from now sweeps), passes the tilt limit somewhere on
    that arc -- the arc sampled here by rotating world z seen from the body (Rodrigues) --
    and turns faster than the rate limit. States within 0.5 deg of the limit are skipped."""
    dt = 0.002
    arr = VehicleArrays(VEH)
    cpar = as_array(ControllerParams().record(VEH.motor_time_constant + dt / 2, VEH, dt))[0]
    a, limit = cpar["righting_accel"], cpar["max_tilt"]
    rng = np.random.default_rng(11)
    R = np.empty((3, 3))
    seen = {True: 0, False: 0}
    for _ in range(400):
        x = hover_state(VEH, [0.0, 0.0, 1.0])
        x[6:10] = quat_from_euler(*rng.uniform(-1.0, 1.0, 2) * math.radians(55.0),
                                  rng.uniform(-math.pi, math.pi))
        x[10:13] = rng.normal(0.0, 1.0, 3) * rng.uniform(0.0, 50.0)
        quat_to_rotmat(x[6:10], R)
        g = R[2].copy()  # world z in the body frame
        w_xy = math.hypot(x[10], x[11])
        u = np.array([x[10], x[11], 0.0]) / max(w_xy, 1e-12)
        psi = np.linspace(0.0, w_xy ** 2 / (2.0 * a), 20001)[:, None]
        # g turned by -psi about u (the body turns by +psi)
        arc = g * np.cos(psi) + np.cross(g, u) * np.sin(psi) + u * (u @ g) * (1.0 - np.cos(psi))
        worst = np.degrees(np.arccos(np.clip(arc[:, 2].min(), -1.0, 1.0)))
        if abs(worst - math.degrees(limit)) < 0.5:
            continue
        expected = worst > math.degrees(limit) and w_xy > cpar["max_rate"]
        stage = _recovery_call(cpar, arr, x)[1]
        assert (stage == STAGE_BRAKING) == expected, (worst, w_xy)
        seen[expected] += 1
    assert min(seen.values()) > 50  # both sides exercised


def test_near_upright_the_predicted_righting_keeps_the_torque_with_the_collective_it_needs():
    """Braking at 10 deg, rolling back at 8 rad/s (the turn's soft zone now and at its lead),
    not falling: the same motor pattern as the fixed turn's, all four shifted down alike to
    m g / cos(tilt). Falling fast toward the floor, the arrest needs more than the pattern
    gives, and nothing is taken; nor where the pattern's low motors are at the bottom of
    their range (the lead state beyond the soft zone: every bit of the torque is wanted)."""
    hover = VEH.mass * GRAVITY / math.cos(math.radians(10.0))
    T_b, st_b, f_b = _recovery_once("braked", 10.0, -8.0, stage=STAGE_BRAKING)
    T_p, st_p, f_p = _recovery_once("predicted", 10.0, -8.0, stage=STAGE_BRAKING)
    assert st_b == st_p == STAGE_BRAKING
    assert T_b > 2.0 * hover  # the fixed turn's full and 60 % motors: twice the hover thrust
    assert T_p == pytest.approx(hover, rel=1e-9)
    np.testing.assert_allclose(f_b - f_p, (T_b - T_p) / 4, rtol=0, atol=1e-12)
    assert np.all(f_p >= VEH.thrust_min - 1e-12)
    for kw in ({"vz": -3.0, "floor": 0.5, "roll_rate": -8.0}, {"roll_rate": 10.0}):
        rr = kw.pop("roll_rate")
        _, _, f_b = _recovery_once("braked", 10.0, rr, stage=STAGE_BRAKING, **kw)
        _, _, f_p = _recovery_once("predicted", 10.0, rr, stage=STAGE_BRAKING, **kw)
        np.testing.assert_array_equal(f_p, f_b)


def test_recovery_controller_returns_to_hover_from_any_attitude_up_to_90_deg():
    rng = np.random.default_rng(5)
    x0 = []
    for _ in range(12):
        x = hover_state(VEH, [0.0, 0.0, 20.0])
        tilt, az, yaw = rng.uniform(0, math.pi / 2), rng.uniform(0, 2 * math.pi), rng.uniform(-3, 3)
        x[6:10] = quat_from_euler(tilt * math.cos(az), tilt * math.sin(az), yaw)
        d = rng.normal(size=3)
        x[10:13] = d / np.linalg.norm(d) * rng.uniform(0, ControllerParams().max_rate)
        x[3:6] = rng.uniform(-2, 2, 3)
        x0.append(x)
    traj, cmds = _fly_recovery(x0, duration=5.0)
    assert np.isfinite(traj).all()
    assert np.all(cmds >= VEH.thrust_min - 1e-12) and np.all(cmds <= VEH.thrust_max + 1e-12)
    end = traj[-1]
    assert np.all(np.linalg.norm(end[:, 3:6], axis=1) < 0.1)  # at rest ...
    assert np.all(rotmat(end[:, 6:10])[:, 2, 2] > math.cos(math.radians(3)))  # ... level ...
    assert np.all(np.linalg.norm(end[:, 0:3] - np.array(x0)[:, 0:3], axis=1) < 0.1)  # ... home


def test_recovery_controller_rights_an_inverted_vehicle_without_nan():
    x = hover_state(VEH, [0.0, 0.0, 20.0])
    x[6:10] = [0.0, 1.0, 0.0, 0.0]  # exactly 180 deg, no rate: the reduced attitude's edge
    y = x.copy()
    y[6:10] = [0.0, 0.0, 1.0, 0.0]
    z = x.copy()  # exactly inverted and tumbling on at 40 rad/s: the braked turn's edge
    z[10] = 40.0
    traj, cmds = _fly_recovery([x, y, z], duration=3.0)
    assert np.isfinite(traj).all() and np.isfinite(cmds).all()
    assert np.all(rotmat(traj[-1][:, 6:10])[:, 2, 2] > math.cos(math.radians(3)))


def _tumbles(n, seed):
    """States like those an impact leaves (docs/envelope.md): 60-100 deg of tilt, turning
    at 30-60 rad/s about a random axis, falling up to 1 m/s, motors anywhere in range."""
    rng = np.random.default_rng(seed)
    x0 = []
    for _ in range(n):
        x = hover_state(VEH, [0.0, 0.0, 20.0])
        tilt, az = math.radians(rng.uniform(60, 100)), rng.uniform(0, 2 * math.pi)
        x[6:10] = quat_from_euler(tilt * math.cos(az), tilt * math.sin(az), rng.uniform(-3, 3))
        d = rng.normal(size=3)
        x[10:13] = d / np.linalg.norm(d) * rng.uniform(30, 60)
        x[5] = rng.uniform(-1, 0)
        x[13:17] = rng.uniform(VEH.thrust_min, VEH.thrust_max)
        x0.append(x)
    return np.array(x0)


def test_the_braked_righting_loses_less_height_from_fast_tumbles_than_the_cascades_loops():
    """The default righting (controller.righting = "braked", the time-optimal turn upright)
    against the cascade's attitude and rate loops with the thrust vertical ("cascade", the
    law before it), from the same fast tumbles (yaw spins up to 60 rad/s among them): less
    altitude lost on average and in the worst tumble, the motors within their limits, and
    the braked law back at hover, level, where it started, from every tumble whose yaw rate
    is within the rate limit. (Faster yaw spins can leave either law coning for seconds:
    docs/envelope.md.)"""
    x0 = _tumbles(24, seed=21)
    lost = {}
    for law in ("braked", "cascade"):
        traj, cmds = _fly_recovery(x0, duration=8.0, controller=ControllerParams(righting=law))
        assert np.isfinite(traj).all()
        assert np.all(cmds >= VEH.thrust_min - 1e-12) and np.all(cmds <= VEH.thrust_max + 1e-12)
        lost[law] = x0[:, 2] - traj[:, :, 2].min(axis=0)
        if law == "braked":
            slow = np.abs(x0[:, 12]) <= ControllerParams().max_rate
            end = traj[-1][slow]
            assert slow.sum() >= 8
            assert np.all(rotmat(end[:, 6:10])[:, 2, 2] > math.cos(math.radians(3)))
            assert np.all(np.linalg.norm(end[:, 3:6], axis=1) < 0.1)
            assert np.all(np.linalg.norm(end[:, 0:3] - x0[slow, 0:3], axis=1) < 0.1)
    assert lost["braked"].mean() < lost["cascade"].mean()
    assert lost["braked"].max() < lost["cascade"].max()


def test_the_braked_rightings_defaults_come_from_the_vehicle():
    """righting_accel: two thirds of the smallest roll or pitch acceleration the motors'
    range gives either way (checked on the 16 corners of the thrust box); righting_lead:
    twice the motor time constant; both may be set."""
    import itertools

    rec = ControllerParams().record(vehicle=VEH)
    M = np.linalg.solve(VEH.inertia, VEH.allocation_matrix()[1:4])
    corners = np.array(list(itertools.product(*zip(VEH.thrust_min, VEH.thrust_max))))
    acc = corners @ M[:2].T  # (16, 2): roll and pitch accelerations
    authority = min(acc.max(axis=0).min(), -acc.min(axis=0).max())
    assert math.isclose(rec.righting_accel, 2 / 3 * authority, rel_tol=1e-12)
    assert math.isclose(rec.righting_lead, 2 * VEH.motor_time_constant)
    heavy = VehicleParams(inertia=2 * VEH.inertia)
    assert math.isclose(ControllerParams().record(vehicle=heavy).righting_accel,
                        rec.righting_accel / 2, rel_tol=1e-12)
    own = ControllerParams(righting_accel=120.0, righting_lead=0.01).record(vehicle=VEH)
    assert (own.righting_accel, own.righting_lead) == (120.0, 0.01)
    with pytest.raises(ConfigError, match="righting"):
        scenario_from_dict({"controller": {"righting": "sideways"}})


def test_the_predicted_rightings_rows_and_check_period_come_from_the_controller():
    """Row 0 of the rows the predicted righting chooses among is the braked turn's own
    (righting_lead, righting_accel, half the tilt limit, full top), the others the
    demonstration family; it checks its choice every motor time constant unless told."""
    rec = ControllerParams().record(vehicle=VEH, dt=0.002)
    rows = rec.righting_policies
    assert np.array_equal(rows[0], [rec.righting_lead, rec.righting_accel, rec.max_tilt / 2, 1])
    assert np.array_equal(rows[1:], np.array(DEMO_POLICIES))
    assert rec.righting_check_steps == round(VEH.motor_time_constant / 0.002)
    six_ms = ControllerParams(righting_check=0.006).record(vehicle=VEH, dt=0.002)
    assert six_ms.righting_check_steps == 3
    with pytest.raises(ConfigError, match="righting_margin"):
        scenario_from_dict({"controller": {"righting_margin": -0.1}})


def _rollout_args():
    arr = VehicleArrays(VEH)
    V = arr.vertices.shape[0]
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 15)))
    return (as_array(arr.record())[0], arr.inertia, arr.inertia_inv, arr.alloc, arr.vertices,
            *empty, as_array(ContactParams().record())[0], arr.thrust_min, arr.thrust_max,
            make_workspace(V, 0, 0), np.empty(17), np.empty((3, 3)), np.empty(4), np.zeros(3),
            np.zeros((V, 3)), np.zeros(V, dtype=np.int8))


def test_the_predicted_righting_keeps_its_row_where_it_clears_and_else_takes_the_best():
    """predict_righting against a brute-force flight of every row (upright_rollout, the
    demonstration policies' own flight): from tumbles high above the ground the current row
    is kept; from tumbles close to it, where the braked turn's own row is predicted to come
    within the margin, the row chosen is the one whose flight keeps the shell highest (and
    above the ground), or the current one when no row keeps it off."""
    cpar = as_array(ControllerParams().record(vehicle=VEH, dt=0.002))[0]
    args = _rollout_args()
    scal, inertia, inertia_inv, alloc, vertices, kinds, groups, prims, cp, fmin, fmax = args[:11]
    M = rate_per_thrust(VEH)
    rows = cpar["righting_policies"]

    def low(x, j):
        y = x.copy()
        return upright_rollout(y, *rows[j], 0.002, 500, 0.0, math.cos(cpar["max_tilt"] / 2),
                               math.sqrt(cpar["righting_accel"] * cpar["max_tilt"]), scal,
                               inertia, inertia_inv, alloc,
                               M, vertices, kinds, groups, prims, 0, cp, fmin, fmax,
                               *args[11:12], *args[13:])

    high = _tumbles(6, seed=3)
    for x in high:
        assert predict_righting(x, 0, cpar, 0.0, 0.002, *args) == 0
        assert predict_righting(x, 17, cpar, 0.0, 0.002, *args) == 17
    near = _tumbles(160, seed=4)
    near[:, 2] = np.random.default_rng(4).uniform(0.3, 1.2, len(near))
    switched = 0
    for x in near:
        lows = np.array([low(x, j) for j in range(len(rows))])
        j = predict_righting(x, 0, cpar, 0.0, 0.002, *args)
        if lows[0] >= cpar["righting_margin"]:
            assert j == 0
        elif lows.max() > max(lows[0], 0.0):
            assert lows[j] == lows.max()
            switched += 1
        else:
            assert j == 0
    assert switched >= 5  # the test reaches the rule it is about


def test_the_predicted_righting_fails_less_than_the_braked_turn_on_a_hard_cell():
    """The envelope's thin pole at 7 m/s and 45 deg of bank, 300 impacts flown on the
    estimate by either righting (same draws): choosing among the demonstration family by
    prediction leaves fewer controller failures (docs/envelope.md) and recovers at least as
    many. (With the vehicle's core, 2026-12-22: 267 recovered and no failure against 260
    and 8; on the vertices alone it was 255 and 2 against 249 and 13, the first 100 alone
    recovering 88 against 89.)"""
    from tactile_recovery.experiments.envelope import envelope_records
    from tactile_recovery.experiments.scenario import load_scenario

    pole = {"type": "cylinder", "center": [0.05, 0.0, 1.5], "radius": 0.05, "length": 3.0}
    out = {}
    for law in ("braked", "predicted"):
        sc = load_scenario("impact-envelope", {"reference.speed": 7.0, "reference.bank_deg": 45.0,
                                               "obstacles[0]": pole, "seed": 7,
                                               "controller.righting": law})
        rows = envelope_records(sc.run(300), sc)
        out[law] = [r["outcome"] for r in rows]
    n = {law: {k: o.count(k) for k in OUTCOMES} for law, o in out.items()}
    assert n["braked"]["controller failure"] > 0
    assert n["predicted"]["controller failure"] < n["braked"]["controller failure"]
    assert n["predicted"]["recovered"] >= n["braked"]["recovered"]


def test_a_thin_pole_that_meets_only_the_core_is_an_impact():
    """A 0.05 m pole passes between the shell's vertices (a face's are 0.075 m from its
    centre) and meets the core, which has no dome and so no contact flag: the envelope
    still counts it an impact (its force is the contact force the vertices do not carry),
    and "no impact" is left to trials in which nothing touched the pole at all; the
    trial's own metrics (first contact, contact steps) read the same contact."""
    from tactile_recovery.experiments.envelope import envelope_records
    from tactile_recovery.experiments.metrics import core_contact_rows
    from tactile_recovery.experiments.scenario import load_scenario

    pole = {"type": "cylinder", "center": [0.05, 0.0, 1.5], "radius": 0.05, "length": 3.0}
    sc = load_scenario("impact-envelope", {"reference.speed": 6.0, "reference.bank_deg": 0.0,
                                           "obstacles[0]": pole, "seed": 7})
    log = sc.run(60)
    rows = envelope_records(log, sc)
    core = core_contact_rows(log)
    vertex = (log.contact_flags == 1).any(axis=2)
    core_only = [b for b in range(60) if core[:, b].any() and not vertex[:, b].any()]
    assert core_only  # the case exercised: the pole met the core alone
    for b, r in enumerate(rows):
        touched = core[:, b].any() or vertex[:, b].any()
        assert (r["outcome"] != "no impact") == touched, b
        if b in core_only:
            assert r["core_touched"] and r["n_vertices_touched"] == 0
            assert np.isfinite(r["collision_time"]) and r["collision_time"] > 0.0
            # the trial's own metrics read the same contact (metrics.obstacle_contact_rows)
            assert r["first_contact_time"] is not None and r["contact_steps"] > 0
    # without the core, the vertices' forces are the whole contact force
    sc0 = load_scenario("impact-envelope", {"reference.speed": 6.0, "reference.bank_deg": 0.0,
                                            "obstacles[0]": pole, "seed": 7,
                                            "vehicle.core_radius": 0.0})
    assert not core_contact_rows(sc0.run(60)).any()


def test_past_a_thin_pole_the_side_retreat_settles_more_and_hits_it_again_no_more():
    """The envelope's thin pole at 8 m/s, level (the same draws either way): a shell that
    glances off it passes it; flying back to Eq. 11's point crosses the pole, so with
    ``reflex.side_retreat`` (the retreat mirrored to the side the vehicle is on) more have
    settled by the end and no more touch it again (on this seed 59 -> 77 settled, 2 -> 1
    touching it again, 100 recovered either way; before the vehicle had its core, 40 -> 75
    and 14 -> 8, docs/envelope.md)."""
    from tactile_recovery.experiments.envelope import envelope_records
    from tactile_recovery.experiments.scenario import load_scenario

    pole = {"type": "cylinder", "center": [0.05, 0.0, 1.5], "radius": 0.05, "length": 3.0}
    out = {}
    for side in (False, True):
        sc = load_scenario("impact-envelope", {"reference.speed": 8.0, "reference.bank_deg": 0.0,
                                               "obstacles[0]": pole, "seed": 11,
                                               "reflex.side_retreat": side})
        rows = envelope_records(sc.run(100), sc)
        out[side] = (sum(bool(r["recontact"]) for r in rows),
                     sum(np.isfinite(r["settle_time"]) for r in rows),
                     sum(r["outcome"] == "recovered" for r in rows))
    assert out[True][0] <= out[False][0]
    assert out[True][1] >= out[False][1] + 10
    assert out[True][2] >= out[False][2]


def _ceiling_bounce(floor_margin):
    """Straight up at 2 m/s from 0.3 m into a ceiling at 0.6 m, the reflex on the truth:
    Eq. 11 puts the recovery point below the ground, so the floor decides it."""
    from tactile_recovery import HalfSpace, SimOptions, World, simulate
    from tactile_recovery.control.reflex import ReflexParams

    x0 = hover_state(VEH, [0.0, 0.0, 0.3], velocity=[0.0, 0.0, 2.0])
    ref = np.array([0.0, 0.0, 0.3, 0.0, 0.0, 2.0, 0.0])
    world = World([HalfSpace([0.0, 0.0, 0.6], [0.0, 0.0, -1.0])], ground=True)
    return simulate(x0, ref, VEH, world, controller=ControllerParams(floor_margin=floor_margin),
                    options=SimOptions(duration=2.5), reflex=ReflexParams(trigger="tactile"))


def test_the_recovery_floor_is_the_shell_on_the_ground_plus_the_margin_and_the_fall_stops_there():
    """A reflex whose Eq. 11 point is underground holds at the floor: the ground plus the
    shell radius plus ``controller.floor_margin``; the barrier stops the rebound's fall above
    it (the margin's worth higher than without one) and the shell never touches the ground."""
    R = np.empty((3, 3))
    lowest = {}
    for margin in (0.0, 0.05, 0.1):
        log = _ceiling_bounce(margin)
        assert log.status[0] == 1 and log.n_reflex_events[0] >= 1  # completed
        ev = log.reflex_events[0, 0]
        assert ev["p_rec"][2] == pytest.approx(VEH.shell_radius + margin, abs=1e-12)
        after = log.time >= ev["t"]
        z = log.position[after, 0, 2]
        assert z.min() > VEH.shell_radius + margin - 0.01  # the barrier's stop
        assert abs(z[-1] - (VEH.shell_radius + margin)) < 0.01  # holding the point
        low = []
        for q, p in zip(log.quaternion[after, 0], log.position[after, 0]):
            quat_to_rotmat(q, R)
            low.append(p[2] + (VEH.vertices @ R.T)[:, 2].min())
        lowest[margin] = min(low)
    assert lowest[0.0] > 0.0
    assert lowest[0.05] - lowest[0.0] > 0.04 and lowest[0.1] - lowest[0.05] > 0.04


def test_while_the_floor_asks_for_a_deceleration_the_thrust_is_vertical():
    """Falling at 1.5 m/s with the recovery point 1 m to the side: 0.3 m up (the floor's
    barrier asks for an upward acceleration) the thrust vector is vertical and the retreat
    waits; 2 m up (the barrier is free) the horizontal demand is granted as before."""
    dt = 0.002
    arr = VehicleArrays(VEH)
    cpar = as_array(ControllerParams().record(VEH.motor_time_constant + dt / 2, VEH, dt))[0]
    floor = VEH.shell_radius + ControllerParams().floor_margin
    R = np.eye(3)
    for z, vertical in ((0.3, True), (2.0, False)):
        x = hover_state(VEH, [0.0, 0.0, z], velocity=[0.0, 0.0, -1.5])
        acc, rate, f = np.zeros(3), np.zeros(3), np.zeros(4)
        recovery_control(x[0:3], x[3:6], R, x[10:13], np.array([1.0, 0.0, z]), np.zeros(3),
                         np.zeros(3), 0.0, cpar, VEH.mass, arr.inertia, arr.alloc_inv,
                         arr.thrust_min, arr.thrust_max, floor, STAGE_NORMAL, x[13:17].copy(),
                         cpar["righting_policies"][0], acc, rate, f)
        assert acc[2] > 0.0  # braking the fall either way
        if vertical:
            assert acc[0] == 0.0 and acc[1] == 0.0
        else:
            assert acc[0] > 1.0


def test_near_the_floor_or_near_upright_the_recovery_keeps_the_collective_before_the_torque():
    """A vehicle spinning at 30 rad/s in yaw, its roll/pitch torque demand beyond the motors:
    falling at 1.5 m/s 0.3 m up (the floor's barrier asks for a deceleration) at 20 or 40 deg
    of tilt, or high up within half the tilt limit, the motors deliver the collective the
    controller asks for and the torque gets what is left (the mixer's thrust first). High up
    at 40 deg (beyond half the limit, the floor free) the torque keeps its priority."""
    dt = 0.002
    arr = VehicleArrays(VEH)
    ctl = ControllerParams()
    cpar = as_array(ctl.record(VEH.motor_time_constant + dt / 2, VEH, dt))[0]
    floor = VEH.shell_radius + ctl.floor_margin
    R = np.empty((3, 3))
    A = VEH.allocation_matrix()
    for z, tilt_deg, first in ((0.3, 20.0, True), (0.3, 40.0, True), (3.0, 20.0, True),
                               (3.0, 40.0, False)):
        x = hover_state(VEH, [0.0, 0.0, z], velocity=[0.0, 0.0, -1.5])
        x[6:10] = quat_from_euler(math.radians(tilt_deg), 0.0, 0.0)
        x[10:13] = [8.0, -6.0, 30.0]
        quat_to_rotmat(x[6:10], R)
        acc, rate, f = np.zeros(3), np.zeros(3), np.zeros(4)
        T, _ = recovery_control(x[0:3], x[3:6], R, x[10:13], np.array([0.0, 0.0, z]),
                                np.zeros(3), np.zeros(3), 0.0, cpar, VEH.mass, arr.inertia,
                                arr.alloc_inv, arr.thrust_min, arr.thrust_max, floor,
                                STAGE_NORMAL, x[13:17].copy(), cpar["righting_policies"][0],
                                acc, rate, f)
        assert np.all(f >= VEH.thrust_min - 1e-12) and np.all(f <= VEH.thrust_max + 1e-12)
        saturated = np.isclose(f, VEH.thrust_min).any() or np.isclose(f, VEH.thrust_max).any()
        assert saturated  # the torque asked for does not fit
        if first:
            assert (A @ f)[0] == pytest.approx(T, abs=1e-9)
        else:
            assert abs((A @ f)[0] - T) > 0.1


def test_near_the_floor_the_collective_gives_the_vertical_thrust_the_floor_asks_for():
    """Falling toward the floor tilted (the end of a braked turn, the floor's barrier asking
    for a deceleration): the braked and predicted rightings' collective is the one whose
    vertical part is the vertical specific thrust asked for (``m t_z / cos(tilt)``, within
    the motors' range) -- the cascade's projection of the thrust vector on body z gave
    ``cos^2(tilt)`` of it; the ``"cascade"`` righting keeps the projection."""
    dt = 0.002
    arr = VehicleArrays(VEH)
    R = np.empty((3, 3))
    top = float(np.sum(VEH.thrust_max))
    seen = 0
    for righting in ("predicted", "braked", "cascade"):
        ctl = ControllerParams(righting=righting)
        cpar = as_array(ctl.record(VEH.motor_time_constant + dt / 2, VEH, dt))[0]
        floor = VEH.shell_radius + ctl.floor_margin
        for z, vz, tilt_deg in ((0.35, -0.8, 25.0), (0.30, -0.6, 15.0), (0.4, -1.2, 28.0)):
            x = hover_state(VEH, [0.0, 0.0, z], velocity=[0.0, 0.0, vz])
            x[6:10] = quat_from_euler(math.radians(tilt_deg), 0.0, 0.0)
            quat_to_rotmat(x[6:10], R)
            acc, rate, f = np.zeros(3), np.zeros(3), np.zeros(4)
            T, _ = recovery_control(x[0:3], x[3:6], R, x[10:13], np.array([0.0, 0.0, z]),
                                    np.zeros(3), np.zeros(3), 0.0, cpar, VEH.mass, arr.inertia,
                                    arr.alloc_inv, arr.thrust_min, arr.thrust_max, floor,
                                    STAGE_NORMAL, x[13:17].copy(),
                                    cpar["righting_policies"][0], acc, rate, f)
            assert acc[0] == 0.0 and acc[1] == 0.0 and acc[2] > 0.0  # the floor first
            vertical = VEH.mass * (acc[2] + GRAVITY)
            if righting == "cascade":
                assert T == pytest.approx(vertical * R[2, 2], rel=1e-12)
            else:
                assert T == pytest.approx(min(vertical / R[2, 2], top), rel=1e-12)
                seen += T < top - 1e-9
    assert seen >= 2  # not only the clipped case


def test_the_controllers_motor_model_follows_the_motors_lag():
    """motor_model_step (the controller's model of its motors) against the dynamics' own
    first-order lag, integrated by heun_step over bang-bang commands: within a part in
    10^4 of the thrust range after 40 control steps."""
    dt, substeps = 0.002, 4
    cpar = ControllerParams().record(vehicle=VEH, dt=dt)
    step = _free_flight()
    x = hover_state(VEH, [0.0, 0.0, 20.0])
    f_model = x[13:17].copy()
    rng = np.random.default_rng(2)
    for _ in range(40):
        f = np.where(rng.random(4) < 0.5, VEH.thrust_min, VEH.thrust_max)
        for _ in range(substeps):
            step(x, f, dt / substeps)
        motor_model_step(f_model, f, cpar["motor_decay"])
    assert np.allclose(f_model, x[13:17], atol=1e-4 * (VEH.thrust_max - VEH.thrust_min).max())


# --- the oracle's two sides ---------------------------------------------------------------
def test_demonstrated_recovery_never_beats_the_bound():
    """What a policy shows possible can never be better than what the bound allows: its
    lowest vertex is at most the bound's lowest centre height less the support depth."""
    rng = np.random.default_rng(3)
    x = np.zeros((40, 17))
    x[:, 2] = rng.uniform(0.6, 1.5, 40)
    x[:, 5] = rng.uniform(-3, 1, 40)
    for k in range(40):
        x[k, 6:10] = quat_from_euler(*rng.uniform(-math.pi, math.pi, 3))
    x[:, 10:13] = rng.normal(size=(40, 3)) * 20
    x[:, 13:17] = rng.uniform(VEH.thrust_min, VEH.thrust_max, (40, 4))
    lim = impact_limits(x, VEH)
    low = demonstrated_recovery(x, VEH)
    assert np.all(low <= lim.min_height - support_depth(VEH.vertices) + 1e-6)
    # a level hover keeps its height; the oracle's classes agree with each other
    assert math.isclose(demonstrated_recovery(hover_state(VEH, [0, 0, 1.0]), VEH)[0],
                        1.0 + VEH.vertices[:, 2].min(), abs_tol=1e-3)
    assert not np.any(lim.unrecoverable & (low > 0))


def test_the_demonstration_policies_fly_among_the_obstacles_they_are_given():
    """demonstrated_recovery(world=...): an obstacle far away changes nothing, bit for bit;
    one in the way is met. Inverted and falling at 4 m/s 0.6 m up, no policy keeps the shell
    off the ground in free flight; a platform 0.3 m up (an obstacle, not the ground) stops
    the fall, and the flights keep it above the ground: the policies felt the platform."""
    from tactile_recovery.world.obstacles import Box, HalfSpace

    x = hover_state(VEH, [0.0, 0.0, 0.6], velocity=[0.0, 0.0, -4.0])
    x[6:10] = quat_from_euler(math.pi, 0.0, 0.0)
    far = World([HalfSpace([100.0, 0.0, 0.0], [-1.0, 0.0, 0.0])], ground=False)
    free = demonstrated_recovery(x, VEH)
    assert free[0] < 0.0
    assert demonstrated_recovery(x, VEH, world=far)[0] == free[0]
    platform = World([Box([0.0, 0.0, 0.15], [2.0, 2.0, 0.3])], ground=False)
    on = demonstrated_recovery(np.array([x, x]), VEH, world=pack(platform))
    assert np.all(on > 0.2)
    # one world per state: the first state flies over the platform, the second in the open
    per_state = pack([platform, World([], ground=False)])
    both = demonstrated_recovery(np.array([x, x]), VEH, world=per_state)
    assert both[0] == on[0] and both[1] == free[0]
    with pytest.raises(ValueError, match="world"):
        demonstrated_recovery(np.array([x, x, x]), VEH, world=per_state)


def test_the_tilt_rate_bound_holds_on_the_true_dynamics():
    """The second-order tilt bound of impact_limits: d2(cos theta)/dt2 <= sin(theta)
    (|w_z| sigma + |dw_xy/dt|) - cos(theta) sigma^2, on random states and motor thrusts."""
    rng = np.random.default_rng(9)
    arr = VehicleArrays(VEH)
    A = VEH.allocation_matrix()
    for _ in range(200):
        q = quat_from_euler(*rng.uniform(-math.pi, math.pi, 3))
        w = rng.normal(size=3) * 25
        f = rng.uniform(VEH.thrust_min, VEH.thrust_max)
        dw = arr.inertia_inv @ (A[1:4] @ f - np.cross(w, arr.inertia @ w))

        def s_of(t, w=w, dw=dw, q=q):  # cos(theta) along the motion, to second order in t
            wt = w + dw * t
            ang = w * t + 0.5 * dw * t * t
            n = np.linalg.norm(ang)
            Rq = rotmat(q)
            if n > 0:
                k = np.array([[0, -ang[2], ang[1]], [ang[2], 0, -ang[0]], [-ang[1], ang[0], 0]]) / n
                Rq = Rq @ (np.eye(3) + math.sin(n) * k + (1 - math.cos(n)) * k @ k)
            return Rq[2, 2], wt

        h = 1e-5
        s_dd = (s_of(h)[0] - 2 * s_of(0)[0] + s_of(-h)[0]) / h**2
        s, sig = rotmat(q)[2, 2], math.hypot(w[0], w[1])
        bound = math.sqrt(max(0.0, 1 - s * s)) * (abs(w[2]) * sig + math.hypot(dw[0], dw[1])) \
            - s * sig * sig
        assert s_dd <= bound + 1e-3 * (1 + abs(bound)), (s_dd, bound)


# --- the experiment -----------------------------------------------------------------------
CAMPAIGN = """name = "env-test"
scenario = "{scenario}"
seed = 4
trials = 3
chunk = 3
[grid]
recovery = {{ paths = ["reflex.recovery"], values = ["upright", "paper"] }}
speed = {{ paths = ["reference.speed"], values = [1.0, 6.0] }}
bank_deg = {{ paths = ["reference.bank_deg"], values = [0.0, 45.0] }}
obstacle = {{ paths = ["obstacles[0]"], values = [
    {{ type = "wall", point = [0.0, 0.0, 0.0], normal = [-1.0, 0.0, 0.0] }},
    {{ type = "cylinder", center = [0.1, 0.0, 1.5], radius = 0.1, length = 3.0 }},
] }}
"""


def test_reproduce_envelope_writes_its_tables_heat_maps_and_summary(tmp_path):
    import pyarrow.parquet as pq

    from tactile_recovery.experiments.bundled import SCENARIO_DIR
    from tactile_recovery.reproduce import reproduce_envelope

    camp = tmp_path / "env.toml"
    camp.write_text(CAMPAIGN.format(scenario=SCENARIO_DIR / "impact-envelope.toml"))
    out = tmp_path / "env"
    s = reproduce_envelope(out, campaign=camp, workers=1)
    for f in ("trials.parquet", "envelope.csv", "envelope.md", "envelope.png", "summary.json"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0
    on_disk = json.loads((out / "summary.json").read_text())
    for key in ("recovered_of_recoverable", "recoverable_rate", "trials", "wall_s"):
        assert key in on_disk
    assert on_disk["trials"] == 2 * 2 * 2 * 2 * 3
    assert "recovered_of_recoverable" in on_disk["printed_reflex"]
    for rec in on_disk["recovery"].values():  # a cell short with evidence is below 99.5 %
        assert 0 <= rec["cells_short_at_95"] <= rec["cells"] - rec["cells_at_995"]
        u = rec["failure_rate_upper_95"]
        assert u is None or (1.0 - rec["recovered_of_recoverable"]) <= u <= 1.0
    t = pq.read_table(out / "trials.parquet")
    outcome = t.column("outcome").to_pylist()
    assert set(outcome) <= set(OUTCOMES)
    ok = np.array(t.column("success_paper").to_pylist())
    assert all((o == "recovered") == k for o, k in zip(outcome, ok) if o != "no impact")
    # what the oracle proves unrecoverable was never recovered
    proved = np.array(t.column("proved_unrecoverable").to_pylist())
    assert not np.any(proved & ok)
    # the bank at the impact is the turn's
    bank = np.array(t.column("bank_deg").to_pylist())
    at = np.array(t.column("bank_at_impact_deg").to_pylist(), dtype=float)
    hit = np.isfinite(at) & (np.array(t.column("speed").to_pylist()) == 6.0)
    assert np.all(np.abs(at[hit] - bank[hit]) < 5.0)
    for v in (s["recovered_of_recoverable"], s["recoverable_rate"]):
        assert v is None or 0.0 <= v <= 1.0
    assert "not flyable" in (out / "envelope.md").read_text()  # 1 m/s at 45 deg: too tight
    # the outcome classes of every impact campaign: a fall is a fall in both vocabularies
    cls = t.column("outcome_class").to_pylist()
    fell = {"fell_upright", "slid_down", "flipped"}
    assert all((c in fell) == (o not in ("recovered", "no impact"))
               for c, o in zip(cls, outcome) if o != "no impact" and c != "out_of_bounds")
    for rec in s["recovery"].values():
        rates = [r for r in rec["outcome_rates"].values() if r is not None]
        assert not rates or abs(sum(rates) - 1.0) < 1e-9


def _binom_cdf(k, n, q):
    """P(X <= k), X ~ Binomial(n, q), summed term by term (the oracle for scipy's)."""
    return sum(math.comb(n, i) * q ** i * (1.0 - q) ** (n - i) for i in range(k + 1))


def test_a_cells_shortfall_is_an_exact_binomial_test_and_the_bound_a_clopper_pearson_one():
    """The p-value is P(at least F failures | N, 0.5 %), summed term by term; the pooled
    upper bound u solves P(X <= F | N, u) = 5 % (found by bisection); both behave at the
    edges, and one failure in 100 is no evidence of a shortfall where five are."""
    for n, f in ((90, 1), (90, 2), (90, 3), (100, 5), (13720, 22), (50, 0)):
        p = shortfall_p_value(f, n)
        assert p == pytest.approx(1.0 - _binom_cdf(f - 1, n, 0.005) if f else 1.0, rel=1e-9)
        lo, hi = 0.0, 1.0
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _binom_cdf(f, n, mid) > 0.05 else (lo, mid)
        assert failure_rate_upper(f, n) == pytest.approx(lo, rel=1e-6, abs=1e-12)
    assert shortfall_p_value(1, 100) > 0.05 > shortfall_p_value(5, 100)
    assert shortfall_p_value(0, 0) is None and failure_rate_upper(0, 0) is None
    assert failure_rate_upper(3, 3) == 1.0
    assert failure_rate_upper(0, 598) == pytest.approx(0.005, rel=0.01)  # the rule of three's


def test_an_envelope_campaign_without_its_grid_columns_is_one_clear_error(tmp_path, capsys):
    from tactile_recovery.experiments.bundled import SCENARIO_DIR

    camp = tmp_path / "bad.toml"
    camp.write_text(f'scenario = "{SCENARIO_DIR / "impact-envelope.toml"}"\ntrials = 1\n'
                    '[grid]\nspeed = { paths = ["reference.speed"], values = [2.0] }\n')
    from tactile_recovery.reproduce import reproduce_envelope

    with pytest.raises(ConfigError, match=r"grid: the impact envelope needs the columns"):
        reproduce_envelope(tmp_path / "o", campaign=camp, workers=1)
    assert turn_radius(4.0, -45.0) == turn_radius(4.0, 45.0)  # either way round


def test_cli_reproduce_envelope_runs_the_shipped_campaign(tmp_path, capsys):
    out = tmp_path / "e"
    assert main(["reproduce", "envelope", "--out", str(out), "--trials", "1", "--workers", "2",
                 "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["trials"] == 320  # 8 speeds x 5 banks x 4 obstacles x 2 controllers
    assert "impact envelope" in capsys.readouterr().out.lower()
