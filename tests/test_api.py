"""The filter and reflex for one's own loop (CollisionAwareFilter, Reflex) are the simulator's:
replayed on a logged flight they give the simulator's estimate and reflex, step for step."""

import numpy as np
import pytest

from tactile_recovery.control import Reflex, ReflexParams
from tactile_recovery.estimation import CollisionAwareFilter, EstimatorParams, impulse_batch
from tactile_recovery.experiments.scenario import load_scenario

from pathlib import Path

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "table2-wall.toml"


@pytest.fixture(scope="module", params=[(0.0, 0.0), (0.004, 0.0), (0.004, 0.02)],
                ids=["no-latency", "4ms-latency", "20ms-mocap"])
def flight(request):
    sc = load_scenario(SCENARIO)  # tactile preset: collision-aware filter, tactile reflex
    sc.sensors.tactile_latency, sc.sensors.mocap_latency = request.param  # (fused that late)
    sc.sim.log_rate = 500  # one row per control step: every input of the filter is logged
    sc.sim.duration = 2.5  # the reflex settles (trial 0 of the jittered draws: ~1.9 s)
    sc.sensors.mocap_position_std = 0.0  # the pose the filter saw = the logged truth
    sc.sensors.mocap_attitude_std_deg = 0.0
    log = sc.run(1)
    assert log.n_reflex_events[0] >= 1 and log.reflex_events[0, 0]["outcome"] == 1.0  # settled
    return sc, log


def test_filter_replays_the_simulators_estimate(flight):
    sc, log = flight
    dt = sc.sim.dt
    f = CollisionAwareFilter(sc.vehicle, sc.estimator, sc.sensors, dt=dt)
    f.reset(log.position[0, 0], log.quaternion[0, 0], log.velocity[0, 0], log.omega[0, 0])
    per_step = sc.sensors.mocap_rate * dt
    n = int(round(log.t_end[0] / dt)) - 1
    worst = 0.0
    jumps = []
    lat = int(round(sc.sensors.tactile_latency / dt))
    late = int(round(sc.sensors.mocap_latency / dt))
    for s in range(n):
        if s >= 1 and log.contact_events[s, 0]:
            # read at the end of the step before, delivered lat steps late
            touched = log.tactile[s - 1 - lat, 0].astype(bool)
            jumps.append(f.contact(touched, latency_steps=lat)[0])
        if s > 0:
            f.predict(log.acc_cmd[s - 1, 0], log.rate_cmd[s - 1, 0])
        f.update_rates(log.gyro[s, 0])  # the gyroscope the step read
        c = s - late  # the pose arriving now was taken then
        if c >= 0 and np.floor(c * per_step) != np.floor((c - 1) * per_step):
            # the gate is open while the reflex runs (the log's reflex state at the step's start)
            f.update_pose(log.position[c, 0], log.quaternion[c, 0],
                          reflex_active=bool(log.reflex_active[s, 0]))
        est = np.concatenate([log.est_position[s, 0], log.est_velocity[s, 0],
                              log.est_quaternion[s, 0], log.est_omega[s, 0]])
        worst = max(worst, float(np.abs(f.x - est).max()))
    assert jumps, "the flight has a contact event"
    # the jump is the impulse model's, from the estimate before the contact
    assert np.linalg.norm(jumps[0]) > 3.0
    assert worst < 1e-9


def test_reflex_replays_the_simulators_reflex(flight):
    sc, log = flight
    dt = sc.sim.dt
    ev = log.reflex_events[0, 0]
    s = int(round(ev["t"] / dt))  # the trigger step
    reflex = Reflex(sc.reflex, sc.vehicle)
    lat = int(round(sc.sensors.tactile_latency / dt))
    touched = log.tactile[s - 1 - lat, 0].astype(bool)
    speed = np.linalg.norm(log.est_velocity[s - 1, 0])  # the estimate before the news
    assert reflex.trigger_tactile(log.est_position[s, 0], speed, log.est_quaternion[s, 0],
                                  touched)
    np.testing.assert_allclose(reflex.n_c, ev["n_c"], atol=1e-12)
    np.testing.assert_allclose(reflex.p_rec, ev["p_rec"], atol=1e-12)
    np.testing.assert_allclose(reflex.location, ev["location"], atol=1e-12)
    assert not reflex.trigger_tactile(log.est_position[s, 0], speed, [1, 0, 0, 0], touched)  # busy
    k = s
    ended = reflex.step(log.est_velocity[k, 0], log.est_quaternion[k, 0], dt,
                        log.est_position[k, 0])
    while not ended:
        k += 1
        ended = reflex.step(log.est_velocity[k, 0], log.est_quaternion[k, 0], dt,
                            log.est_position[k, 0])
    assert reflex.outcome == "settled"
    assert k * dt == pytest.approx(ev["t_end"], abs=1e-9)


def test_filter_jump_and_agnostic_filter():
    from tactile_recovery import VehicleParams

    veh = VehicleParams()
    touched = np.zeros(12, bool)
    touched[[1, 3]] = True  # the two front vertices, head-on into a wall
    f = CollisionAwareFilter(veh, EstimatorParams(jump_duration=0.0))
    f.reset([0, 0, 1], velocity=[4.0, 0, 0])
    dv, _ = f.contact(touched)
    np.testing.assert_allclose(dv, impulse_batch([4.0, 0, 0], [0, 0, 0], [1, 0, 0, 0],
                                                 touched, veh)[0][0])
    f.predict([0, 0, 0], [0, 0, 0])
    np.testing.assert_allclose(f.velocity, [4.0 + dv[0], 0, 0], atol=1e-12)  # one step: all
    g = CollisionAwareFilter(veh, EstimatorParams(collision_jump=False))
    g.reset([0, 0, 1], velocity=[4.0, 0, 0])
    assert not g.contact(touched)[0].any()
    with pytest.raises(ValueError, match="one entry per vertex"):
        f.contact([True, False])
    with pytest.raises(ValueError, match="finite"):
        f.reset([0, np.nan, 0])


def test_reflex_times_out_when_never_settled():
    r = Reflex(ReflexParams(trigger="tactile", timeout=0.1))
    touched = np.zeros(12, bool)
    touched[1] = True
    assert r.trigger_tactile([0, 0, 1], 4.0, [1, 0, 0, 0], touched)
    steps = 0
    while not r.step([1.0, 0, 0], [1, 0, 0, 0], 0.002):  # still moving: never settles
        steps += 1
    assert r.outcome == "timeout" and steps + 1 == 50
    # the loop's count when the timeout is not a whole number of steps: round(0.0029/0.002) = 1
    r = Reflex(ReflexParams(trigger="tactile", timeout=0.0029))
    assert r.trigger_tactile([0, 0, 1], 4.0, [1, 0, 0, 0], touched)
    assert r.step([1.0, 0, 0], [1, 0, 0, 0], 0.002) and r.outcome == "timeout"


def test_filter_reports_a_gated_pose():
    f = CollisionAwareFilter(params=EstimatorParams(mocap_gate=50.0))
    f.reset([0.0, 0.0, 1.0])
    assert not f.update_pose([0.5, 0.0, 1.0], [1, 0, 0, 0])  # 10 sigma off: rejected
    assert f.last_nis > 50.0 and f.position[0] == 0.0
    assert f.update_pose([0.01, 0.0, 1.0], [1, 0, 0, 0])     # accepted: the estimate moves
    assert 0.0 < f.position[0] <= 0.01


def test_filter_gate_rejects_at_most_max_rejected_in_a_row():
    """estimator.mocap_gate with mocap_max_rejected: a wild pose is rejected, but after that
    many in a row the next is taken whatever its NIS (the simulator's loop does the same)."""
    f = CollisionAwareFilter(params=EstimatorParams(mocap_gate=25.0, mocap_max_rejected=2))
    f.reset([0.0, 0.0, 1.0])
    for _ in range(50):  # settle on the true pose
        f.predict([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        assert f.update_pose([0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
    wild = [1.0, 0.0, 1.0]
    assert not f.update_pose(wild, [1.0, 0.0, 0.0, 0.0])
    assert abs(f.position[0]) < 1e-3  # rejected: the estimate did not move
    assert not f.update_pose(wild, [1.0, 0.0, 0.0, 0.0])
    assert f.update_pose(wild, [1.0, 0.0, 0.0, 0.0])  # the third in a row is taken
    assert f.position[0] > 0.1
    for _ in range(30):  # a real change: the estimate follows it
        f.predict([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        f.update_pose(wild, [1.0, 0.0, 0.0, 0.0])
    assert f.position[0] > 0.9
