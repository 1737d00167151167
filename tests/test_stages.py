"""The loop's stages serve two drivers: a batch stepped one control step at a time equals the
whole-trial kernel step for step, and the controller seam (controller.type) reaches the
filter's prediction."""

import numpy as np
import pytest

from tactile_recovery import HalfSpace, SimOptions, VehicleParams, World, hover_state
from tactile_recovery.control.cascade import ControllerParams
from tactile_recovery.control.reflex import ReflexParams
from tactile_recovery.estimation.kf import EstimatorParams
from tactile_recovery.experiments.scenario import load_scenario
from tactile_recovery.sensing.sensors import SensorParams
from tactile_recovery.simulation import Batch, simulate
from tactile_recovery.simulation.loop import LOG_FIELDS

VEH = VehicleParams()


def _wall_flight(n=3):
    x0 = np.array([hover_state(VEH, [-0.6, 0.1 * k, 1.0], velocity=[3.0 + k, 0, 0])
                   for k in range(n)])
    ref = np.column_stack([x0[:, 0:3], x0[:, 3:6], np.zeros(n)])
    world = World([HalfSpace([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0])])
    kw = dict(options=SimOptions(duration=0.6), estimator=EstimatorParams(),
              sensors=SensorParams(tactile_latency=0.004, mocap_latency=0.004),
              reflex=ReflexParams(trigger="tactile"), seed=5)
    return x0, ref, world, kw


def _log_row(log, name):
    """The SimLog array that holds kernel log field ``name`` (state, est: joined columns)."""
    if name == "state":
        return np.concatenate([log.position, log.velocity, log.quaternion, log.omega,
                               log.motor_thrust], axis=-1)
    if name == "est":
        return np.concatenate([log.est_position, log.est_velocity, log.est_quaternion,
                               log.est_omega], axis=-1)
    if name == "ref":
        return np.concatenate([log.ref_position, log.ref_velocity, log.ref_yaw[..., None],
                               log.ref_tau[..., None]], axis=-1)
    names = {"acc": "acc_cmd", "rate": "rate_cmd", "thrust": "thrust_cmd", "fcmd": "motor_cmd",
             "flags": "contact_flags", "vforce": "vertex_force", "force": "contact_force",
             "status": "row_status", "pdiag": "est_cov_diag", "tact": "tactile",
             "gyro": "gyro", "accel": "accel", "events": "contact_events", "jump": "jump",
             "reflex": "reflex_active"}
    return getattr(log, names[name])


def test_a_stepped_batch_equals_the_whole_trial_kernel_step_for_step():
    x0, ref, world, kw = _wall_flight()
    log = simulate(x0, ref, VEH, world, **kw)
    batch = Batch(x0, ref, VEH, world, **kw)
    assert log.n_reflex_events.min() >= 1  # the flight has impacts, jumps and reflexes
    n = log.time.shape[0]
    for k in range(n):
        batch.step()
        last = batch.last
        for name in LOG_FIELDS:
            if name == "pfull":
                continue
            want = _log_row(log, name)[k]
            got = last[name]
            assert np.array_equal(got, want), (name, k)
    np.testing.assert_array_equal(batch.state, log.final_state)
    np.testing.assert_array_equal(batch.status, log.status)
    assert np.array_equal(batch.reflex_events.view(np.float64), log.reflex_events.view(np.float64),
                          equal_nan=True)
    assert not batch.running.any()
    np.testing.assert_allclose(batch.time, log.t_end)
    batch.step()  # every trial has ended: nothing changes
    np.testing.assert_array_equal(batch.state, log.final_state)


def test_a_stepped_path_scenario_equals_its_run():
    sc = load_scenario("fig6-concave")
    sc.sim = SimOptions(duration=1.0, log_rate=500.0, dt=sc.sim.dt)
    log = sc.run(trials=2)
    batch = sc.batch(trials=2)
    batch.step(log.time.shape[0])
    np.testing.assert_array_equal(batch.state, log.final_state)
    np.testing.assert_array_equal(batch.last["est"][:, 0:3], log.est_position[-1])
    np.testing.assert_array_equal(batch.steps, [log.time.shape[0]] * 2)
    np.testing.assert_array_equal(batch.last["ref"][:, 0:3], log.ref_position[-1])


def test_rates_controller_holds_what_it_is_given_and_the_filter_predicts_with_it():
    """controller.type = "rates": the thrust and body rates of Batch.command are flown by the
    rate loop; the acceleration and rate commands it returns are what the filter predicts
    with (acc = R e3 T / m - g e3)."""
    x0 = hover_state(VEH, [0.0, 0.0, 2.0])
    kw = dict(controller=ControllerParams(type="rates"), estimator=EstimatorParams(),
              options=SimOptions(duration=1.0))
    batch = Batch(np.tile(x0, (2, 1)), [0, 0, 2.0, 0, 0, 0, 0], VEH, World(ground=False), **kw)
    batch.command[1] = [VEH.hover_thrust() * 1.2, 0.0, 0.0, 1.0]  # climb, yaw at 1 rad/s
    batch.step(250)  # 0.5 s
    hover, climb = batch.state
    assert np.abs(hover[0:3] - [0, 0, 2.0]).max() < 0.01  # hover thrust, zero rates: stays
    assert climb[2] > 2.0 + 0.5 * 0.2 * 9.81 * 0.5**2 * 0.8  # 0.2 g up for 0.5 s
    assert climb[12] == pytest.approx(1.0, abs=0.05)  # the yaw rate it was given
    last = batch.last
    np.testing.assert_allclose(last["rate"][1], [0.0, 0.0, 1.0])
    assert last["acc"][1, 2] == pytest.approx(0.2 * 9.81, rel=0.02)
    # the filter's velocity follows the commanded acceleration between mocap updates
    assert batch.estimate[1, 5] == pytest.approx(climb[5], abs=0.05)


def test_unknown_controller_type_is_one_line():
    from tactile_recovery.errors import ConfigError

    with pytest.raises(ConfigError, match=r"controller.type: 'pid' is not one of"):
        ControllerParams(type="pid")


def test_acceleration_controller_flies_the_acceleration_it_is_given():
    """controller.type = "acceleration": Batch.command's world acceleration and yaw rate are
    flown by the cascade below its position loop (the same steps 2-5 as the cascade: a
    trial given the cascade's own position-loop output flies the cascade's trajectory), and
    the filter predicts with the acceleration commanded."""
    x0 = hover_state(VEH, [0.0, 0.0, 2.0])
    kw = dict(controller=ControllerParams(type="acceleration"), estimator=EstimatorParams(),
              options=SimOptions(duration=1.0))
    batch = Batch(np.tile(x0, (2, 1)), [0, 0, 2.0, 0, 0, 0, 0], VEH, World(ground=False), **kw)
    np.testing.assert_array_equal(batch.command, 0.0)  # a hover
    batch.command[1] = [1.0, 0.0, 0.5, 0.5]  # 1 m/s^2 forward, 0.5 up, yaw at 0.5 rad/s
    batch.step(250)  # 0.5 s
    hover, moved = batch.state
    assert np.abs(hover[0:3] - [0, 0, 2.0]).max() < 0.01
    # x = a t^2 / 2 less the attitude loop's lag (~0.1 s of it): 0.125 m at most
    assert 0.08 < moved[0] < 0.126 and 2.0 + 0.04 < moved[2] < 2.0 + 0.0626
    assert moved[12] == pytest.approx(0.5, abs=0.05)
    last = batch.last
    np.testing.assert_allclose(last["acc"][1], [1.0, 0.0, 0.5])
    assert last["rate"][1, 2] == pytest.approx(0.5)
    assert batch.estimate[1, 3] == pytest.approx(moved[3], abs=0.05)


def test_acceleration_controller_given_the_position_loop_is_the_cascade():
    from tactile_recovery.control.cascade import position_accel

    x0 = hover_state(VEH, [0.0, 0.0, 1.0])
    x0[3] = 1.5  # moving off a hover reference
    ref = [0.5, 0.0, 1.2, 0.0, 0.0, 0.0, 0.3]
    opts = SimOptions(duration=0.4)
    cas = Batch(x0, ref, VEH, World(ground=False), options=opts)
    acc = Batch(x0, ref, VEH, World(ground=False), options=opts,
                controller=ControllerParams(type="acceleration"))
    rec = ControllerParams().record()
    for _ in range(200):
        x = acc.state[0]
        a = np.empty(3)
        position_accel(x[0:3], x[3:6], np.array(ref[0:3]), np.zeros(3), np.zeros(3), rec, a)
        R = quat_to_rotmat_np(x[6:10])
        yaw = np.arctan2(R[1, 0], R[0, 0])
        wz = ((ref[6] - yaw + np.pi) % (2 * np.pi) - np.pi) / ControllerParams().yaw_tau
        acc.command[0] = [*a, wz]
        acc.step()
        cas.step()
    np.testing.assert_allclose(acc.state, cas.state, atol=1e-9)


def quat_to_rotmat_np(q):
    from tactile_recovery.math3d import quat_to_rotmat

    R = np.empty((3, 3))
    quat_to_rotmat(np.asarray(q, dtype=float), R)
    return R


def test_a_stepped_batch_larger_than_its_chunks_equals_simulate():
    """More trials than step_kernel's chunks (4 per thread): each chunk's one set of
    scratch arrays serves several trials in turn, and every trial is still simulate's."""
    import numba

    sc = load_scenario("table2-wall")
    n = 4 * numba.get_num_threads() + 3
    log = sc.run(n)
    batch = sc.batch(n)
    batch.step(sc.sim.n_steps)
    np.testing.assert_array_equal(batch.state, log.final_state)
    np.testing.assert_array_equal(batch.status, log.status)


def test_small_calls_on_the_calling_thread_fly_what_the_parallel_kernel_flies():
    """Batch.step runs calls of fewer than SERIAL_STEPS drone-steps serially: the same
    trials stepped one step at a time (serial) and in calls of 100 (parallel) agree bit for
    bit, impacts, jumps and reflexes included."""
    from tactile_recovery.simulation.simulator import SERIAL_STEPS

    x0, ref, world, kw = _wall_flight()
    assert x0.shape[0] * 1 < SERIAL_STEPS <= x0.shape[0] * 100
    small, large = Batch(x0, ref, VEH, world, **kw), Batch(x0, ref, VEH, world, **kw)
    for _ in range(3):
        for _ in range(100):
            small.step(1)
        large.step(100)
        np.testing.assert_array_equal(small.state, large.state)
        np.testing.assert_array_equal(small.estimate, large.estimate)
    assert (small.reflex_events["t"][:, 0] > 0).all()  # every trial met the wall by now
