"""Batching: a trial is the same alone or in a crowd, and each trial ends on its own."""

import numpy as np
import pytest

from tactile_recovery import (
    HalfSpace,
    SimOptions,
    Sphere,
    VehicleParams,
    World,
    hover_state,
    simulate,
)
from tactile_recovery.simulation import STATUS_NAMES

VEH = VehicleParams()


def test_a_trial_is_bit_identical_alone_and_in_a_batch_of_1000():
    rng = np.random.default_rng(7)
    B = 1000
    x0 = np.array([hover_state(VEH, [-1.0, 0, 1.0], velocity=[v, 0, 0])
                   for v in rng.uniform(2.5, 6.0, B)])
    x0[:, 1] += rng.uniform(-0.3, 0.3, B)
    x0[:, 10:13] = rng.normal(0, 1.0, (B, 3))
    ref = np.column_stack([x0[:, 0:3], x0[:, 3:6], np.zeros(B)])
    # every trial with its own wall placement and a sphere
    worlds = [World([HalfSpace([w, 0, 0], [-1, 0, 0]), Sphere([0, y, 1.5], 0.3)])
              for w, y in zip(rng.uniform(0.0, 0.5, B), rng.uniform(-1, 1, B))]
    opts = SimOptions(duration=0.8, log_rate=100)
    batch = simulate(x0, ref, VEH, worlds, options=opts)
    assert batch.contact_flags.any(axis=(0, 2)).sum() > 900  # the walls were hit
    for k in (0, 1, 417, 999):
        alone = simulate(x0[k], ref[k], VEH, [worlds[k]], options=opts)
        one = batch.trial(k)
        for name in ("position", "velocity", "quaternion", "omega", "motor_thrust",
                     "contact_flags", "vertex_force", "final_state", "status", "t_end"):
            np.testing.assert_array_equal(getattr(one, name), getattr(alone, name), err_msg=name)


def test_each_trial_ends_on_its_own_with_an_explicit_status():
    x0 = np.array([
        hover_state(VEH, [0, 0, 1.0]),  # completes
        hover_state(VEH, [0, 0, 0.5], velocity=[0, 0, -6.0]),  # hits the ground
        hover_state(VEH, [0, 0, 1.0], velocity=[30.0, 0, 0]),  # leaves the bounds
        hover_state(VEH, [0, 0, 1.0], velocity=[1e308, 0, 0]),  # overflows
    ])
    x0[3, 3] = 1e308
    ref = np.array([[0, 0, 1.0, 0, 0, 0, 0]] * 4)
    opts = SimOptions(duration=1.0, bounds=[[-5, -5, -1], [5, 5, 10]])
    log = simulate(x0, ref, VEH, World(), options=opts)
    assert [STATUS_NAMES[s] for s in log.status] == [
        "completed", "ground_contact", "out_of_bounds", "non_finite"]
    assert log.t_end[0] == 1.0
    assert 0.05 < log.t_end[1] < 0.2
    assert np.isfinite(log.final_state).all()  # the last finite state is kept
    # the trial that completed is unaffected by its neighbours' ends
    alone = simulate(x0[0], ref[0], VEH, World(), options=opts)
    np.testing.assert_array_equal(alone.position[:, 0], log.position[:, 0])
    # rows after a trial's end repeat its final state and carry its status
    k = np.searchsorted(log.time, log.t_end[1]) + 1
    assert (log.row_status[k:, 1] == 2).all()
    np.testing.assert_array_equal(log.position[k:, 1], np.broadcast_to(log.final_state[1, 0:3],
                                                                        log.position[k:, 1].shape))
    # the ground hit is flagged as ground contact on the bottom vertices
    assert (log.contact_flags[:, 1] == 2).any()


def test_ground_contact_can_be_a_surface_instead_of_an_end():
    x0 = hover_state(VEH, [0, 0, 0.5], velocity=[0, 0, -3.0])
    log = simulate(x0, np.zeros(7), VEH, World(), actuated=False,
                   options=SimOptions(duration=0.5, end_on_ground_contact=False))
    assert log.status_names == ["completed"]
    assert log.velocity[:, 0, 2].max() > 1.0  # bounced


def _log_arrays(log):
    """Every array field of a SimLog, by name."""
    return {k: v for k, v in vars(log).items() if isinstance(v, np.ndarray)}


def test_a_log_buffer_gives_the_fresh_logs_own_values_and_reuses_its_memory():
    """simulation.LogBuffer: a run through a buffer another run has dirtied logs what a
    fresh log holds, every array bit for bit -- the rows after a trial's end too (zero) --
    in the same memory when the shape repeats and in new memory when it does not."""
    from tactile_recovery.simulation import LogBuffer

    world = World([HalfSpace([0.0, 0, 0], [-1, 0, 0])], ground=True)
    opts = SimOptions(duration=0.6, log_rate=100)

    def flights(B, seed, speed, sink=0.0):
        x0 = np.array([hover_state(VEH, [-0.8, 0, z], velocity=[speed, 0, -sink])
                       for z in np.linspace(0.15, 1.0, B)])
        return x0, np.column_stack([x0[:, 0:3], x0[:, 3:6], np.zeros(B)]), seed

    buf = LogBuffer()
    # first a run that fills every row (slow, high: all complete), then one whose low
    # trials hit the ground early -- their later rows must not keep the first run's values
    x0, ref, seed = flights(8, 1, 0.5)
    first = simulate(x0, ref, VEH, world, options=opts, seed=seed, log_buffer=buf)
    assert (first.status == STATUS_NAMES.index("completed")).all()
    kept = first.position
    x0, ref, seed = flights(8, 2, 6.0, sink=3.0)
    fresh = simulate(x0, ref, VEH, world, options=opts, seed=seed)
    reused = simulate(x0, ref, VEH, world, options=opts, seed=seed, log_buffer=buf)
    assert (fresh.status == STATUS_NAMES.index("ground_contact")).any()
    assert np.shares_memory(reused.position, kept)  # the same memory, overwritten
    a, b = _log_arrays(fresh), _log_arrays(reused)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        assert a[k].tobytes() == b[k].tobytes(), k  # bit for bit (NaN's too)
    other = simulate(x0[:5], ref[:5], VEH, world, options=opts, seed=seed, log_buffer=buf)
    assert not np.shares_memory(other.position, kept)  # another shape: new arrays
    assert np.array_equal(other.position, fresh.position[:, :5])
    with pytest.raises(TypeError, match="log_buffer"):
        simulate(x0, ref, VEH, world, options=opts, log_buffer=np.zeros(3))
