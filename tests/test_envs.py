"""The Gymnasium environments: Gymnasium's own checks, next-step autoreset, seeding, the
action modes' limits, bad configuration, and that the environment is the simulator."""

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import tactile_recovery.envs  # noqa: F401  (registers the ids)
from tactile_recovery.envs import RecoveryEnv, RecoveryVectorEnv, ReflexPolicy, action_bounds
from tactile_recovery.errors import ConfigError
from tactile_recovery.experiments.scenario import load_scenario

SHORT = {"sim.duration": 0.03}  # 15 steps: episodes that end within a test


def test_single_env_passes_gymnasiums_checker():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("tactile_recovery/WallImpact-v0", overrides=SHORT)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=1)
    assert obs.shape == env.observation_space.shape and obs.dtype == np.float32
    assert info["trial"] == 0


def test_make_vec_builds_the_batched_env_and_gymnasiums_vector_wrappers_accept_it():
    from gymnasium.vector.utils import batch_space
    from gymnasium.wrappers.vector import NormalizeObservation, RecordEpisodeStatistics

    envs = gymnasium.make_vec("tactile_recovery/WallImpact-v0", num_envs=3, overrides=SHORT)
    assert isinstance(envs.unwrapped, RecoveryVectorEnv) and envs.num_envs == 3
    assert envs.observation_space == batch_space(envs.single_observation_space, 3)
    assert envs.action_space == batch_space(envs.single_action_space, 3)
    wrapped = RecordEpisodeStatistics(NormalizeObservation(envs))
    obs, _ = wrapped.reset(seed=0)
    assert obs in wrapped.observation_space
    wrapped.action_space.seed(0)
    episodes = 0
    for _ in range(40):
        obs, rew, term, trunc, info = wrapped.step(wrapped.action_space.sample())
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        episodes += int(np.sum(term | trunc))
    assert episodes >= 3  # every drone ended one 15-step episode at least
    assert "episode" in info or episodes


def test_next_step_autoreset_starts_the_next_trial_of_the_scenario():
    """An episode ends at step t; at t + 1 its drone returns the first observation of the
    scenario's next trial (reward 0, neither flag, its action ignored) -- the observation a
    fresh env shows for that trial."""
    n = 2
    env = RecoveryVectorEnv(n, "table2-wall", overrides=SHORT)
    obs0, info = env.reset(seed=5)
    np.testing.assert_array_equal(info["trial"], [0, 1])
    hover = np.zeros((n, 4))
    hover[:, 0] = 2 * env.scenario.vehicle.hover_thrust() / np.sum(
        env.scenario.vehicle.thrust_max) - 1  # roughly the hover thrust, normalised
    for _ in range(15):
        obs, rew, term, trunc, info = env.step(hover)
    assert trunc.all() and not term.any()
    assert info["_is_success"].all() and info["is_success"].all()
    obs, rew, term, trunc, info = env.step(np.full((n, 4), 0.7))  # ignored
    np.testing.assert_array_equal(rew, 0.0)
    assert not (term | trunc).any()
    np.testing.assert_array_equal(info["trial"], [2, 3])
    fresh = RecoveryVectorEnv(4, "table2-wall", overrides=SHORT)
    obs4, _ = fresh.reset(seed=5)
    np.testing.assert_array_equal(obs, obs4[2:4])
    np.testing.assert_array_equal(obs0, obs4[0:2])


def test_seeded_resets_repeat_and_seeds_differ():
    env = RecoveryVectorEnv(3, "table2-wall", privileged=True)
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    c, _ = env.reset(seed=12)
    np.testing.assert_array_equal(a, b)
    ts = env.obs_index["true_state"]
    assert not np.allclose(a[:, ts], c[:, ts])  # the start's jitter comes from the seed
    # a trial is the same whatever the batch: trial 1 alone is row 1 of the batch
    single = RecoveryEnv("table2-wall", privileged=True)
    single.reset(seed=11)
    o1, info = single.reset()  # the next trial of seed 11
    assert info["trial"] == 1
    np.testing.assert_array_equal(o1, a[1])


def test_frame_stack_keeps_the_last_k_observations_oldest_first():
    env = RecoveryVectorEnv(2, "table2-wall", frame_stack=3)
    obs, _ = env.reset(seed=0)
    D = env.single_observation_space.shape[0] // 3
    np.testing.assert_array_equal(obs[:, 0:D], obs[:, 2 * D:])  # filled at the reset
    a = np.zeros((2, 4))
    o1, *_ = env.step(a)
    o2, *_ = env.step(a)
    np.testing.assert_array_equal(o2[:, D:2 * D], o1[:, 2 * D:])
    np.testing.assert_array_equal(o2[:, 0:D], o1[:, D:2 * D])


def test_actions_are_clipped_and_non_finite_ones_refused_before_anything_moves():
    env = RecoveryVectorEnv(2, "table2-wall", privileged=True)
    env.reset(seed=0)
    inside, *_ = env.step(np.array([[1.0, 1.0, -1.0, 0.0]] * 2))
    env.reset(seed=0)
    outside, *_ = env.step(np.array([[5.0, 3.0, -9.0, 0.0]] * 2))
    np.testing.assert_array_equal(inside, outside)
    before = env._batch.state.copy()
    with pytest.raises(ValueError, match=r"non-finite action for env\(s\) \[1\]"):
        env.step(np.array([[0.0] * 4, [np.nan, 0, 0, 0]]))
    np.testing.assert_array_equal(env._batch.state, before)
    with pytest.raises(ValueError, match=r"shape \(2, 4\)"):
        env.step(np.zeros(4))


def test_action_bounds_come_from_the_vehicle_and_the_controller():
    sc = load_scenario("table2-wall")
    veh, ctl = sc.vehicle, sc.controller
    lo, hi = action_bounds(sc, "rates")
    assert lo[0] == pytest.approx(veh.thrust_min.sum()) and hi[0] == pytest.approx(
        veh.thrust_max.sum())
    np.testing.assert_allclose(hi[1:], ctl.max_rate)
    lo, hi = action_bounds(sc, "acceleration")
    top = veh.thrust_max.sum() / veh.mass
    assert hi[2] == pytest.approx(top - 9.81, abs=0.01)
    assert hi[0] == pytest.approx(top * np.sin(np.radians(ctl.max_tilt_deg)))
    # the rates mode flies the thrust it is given: +1 climbs, -1 falls
    env = RecoveryVectorEnv(2, "hover", action_mode="rates", privileged=True)
    env.reset(seed=0)
    a = np.array([[1.0, 0, 0, 0], [-1.0, 0, 0, 0]])
    for _ in range(50):
        obs, *_ = env.step(a)
    vz = obs[:, env.obs_index["true_state"]][:, 5]
    assert vz[0] > 0.1 * 0.8 * (top - 9.81) * 0.8 and vz[1] < -0.5


@pytest.mark.parametrize("kwargs, message", [
    (dict(action_mode="torques"), r"action_mode: 'torques' is not one of rates, acceleration"),
    (dict(num_envs=0), r"num_envs: expected an integer >= 1, got 0"),
    (dict(frame_stack=0), r"frame_stack: expected an integer in \[1, 1000\]"),
    (dict(overrides={"sim.actuated": False}), r"sim.actuated = false \(a free body\) has no "
                                                r"reference"),
    (dict(reward={"speed": 1.0}), r"reward: unknown key 'speed'"),
    (dict(scenario="no-such-scenario"), r"no-such-scenario: no such scenario file"),
    (dict(overrides={"sim.dt": -1.0}), r"sim.dt"),
])
def test_bad_configuration_is_one_clear_line(kwargs, message):
    with pytest.raises(ConfigError, match=message) as exc:
        RecoveryVectorEnv(**{"num_envs": 1, **kwargs})
    assert "\n" not in str(exc.value)


def test_step_before_reset_and_after_the_end_say_what_to_do():
    env = RecoveryEnv("hover", overrides={"sim.duration": 0.004})
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(4))
    env.reset(seed=0)
    env.step(np.zeros(4))
    _, _, term, trunc, info = env.step(np.zeros(4))
    assert trunc and not term and info["is_success"]
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(4))


def test_the_reflex_as_a_policy_flies_the_simulators_trajectory():
    """Acceleration mode with the cascade's own position loop as the policy, the reflex's
    recovery point as the reference: the simulator's trial with the printed recovery
    (``reflex.recovery = "paper"``), one step of lag apart -- the same impacts, the same
    recovery, positions within centimetres."""
    over = {"initial.speed": 2.0, "reference.speed": 2.0, "reflex.recovery": "paper",
            "sim.duration": 1.5}
    n = 4
    env = RecoveryVectorEnv(n, "table2-wall", action_mode="acceleration", privileged=True,
                            overrides=over, autoreset=False)
    policy = ReflexPolicy(env)
    obs, _ = env.reset(seed=3)
    reflexed = np.zeros(n, dtype=bool)
    ended = np.zeros(n, dtype=bool)
    success = np.zeros(n, dtype=bool)
    while not ended.all():
        obs, _, term, trunc, info = env.step(policy(obs))
        reflexed |= info["reflex_active"]
        if "is_success" in info:
            success[info["_is_success"]] = info["is_success"][info["_is_success"]]
        ended |= term | trunc
    sc = load_scenario("table2-wall", over)
    from dataclasses import replace

    log = replace(sc, seed=3).run(n)
    assert reflexed.all() and (log.n_reflex_events > 0).all()
    np.testing.assert_array_equal(success, log.status == 1)
    final = obs[:, env.obs_index["true_state"]][:, 0:3]
    np.testing.assert_allclose(final, log.final_state[:, 0:3], atol=0.05)


def test_the_compiled_observation_is_its_documented_parts():
    """The kernel's rows against the parts computed here, one by one (obs_index's slices)."""
    from tactile_recovery.math3d import rotmat

    env = RecoveryVectorEnv(3, "table2-wall", privileged=True, overrides={"initial.speed": 6.0})
    obs, _ = env.reset(seed=2)
    for _ in range(260):  # into the wall: contact, the reflex, the jump
        obs, _, term, trunc, info = env.step(np.zeros((3, 4)))
    ix, tr = env.obs_index, env._batch._su.trials
    x, est, ref = tr.x, tr.xe, env._ref
    R = rotmat(est[:, 6:10])
    yaw_err = (ref[:, 6] - np.arctan2(R[:, 1, 0], R[:, 0, 0]) + np.pi) % (2 * np.pi) - np.pi
    expect = {"position_error": ref[:, 0:3] - est[:, 0:3], "velocity": est[:, 3:6],
              "velocity_error": ref[:, 3:6] - est[:, 3:6], "attitude": R.reshape(-1, 9),
              "yaw_error": yaw_err[:, None], "rates": tr.gyro, "gyro": tr.gyro,
              "accel": tr.accel, "tactile": tr.tact_now.astype(float),
              "reflex": tr.loop["reflex_on"][:, None].astype(float), "true_state": x[:, 0:13]}
    assert set(expect) == set(ix) and env._obs_size == obs.shape[1]
    for name, want in expect.items():
        np.testing.assert_allclose(obs[:, ix[name]], want, rtol=1e-6, atol=1e-6, err_msg=name)
    assert info["obstacle_contact"].any() or info["reflex_active"].any() or tr.n_events.any()


def test_reflex_policy_reaches_through_gymnasiums_wrappers_and_refuses_the_rates_mode():
    env = gymnasium.make("tactile_recovery/WallImpact-v0", action_mode="acceleration")
    policy = ReflexPolicy(env)
    obs, _ = env.reset(seed=0)
    a = policy(obs)
    assert a.shape == (4,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
    obs, *_ = env.step(a)
    with pytest.raises(ConfigError, match="needs action_mode"):
        ReflexPolicy(RecoveryVectorEnv(1, "table2-wall"))


def test_the_tactile_bits_are_what_the_next_step_delivers_to_the_estimator():
    """With a tactile latency of 2 steps (fig8's 4 ms), the observation's domes after a step
    are the ones the loop hands the estimator at the next step (``active``)."""
    env = RecoveryVectorEnv(2, "table2-wall", overrides={"sensors.tactile_latency": 0.004,
                                                         "initial.speed": 5.0,
                                                         "reference.speed": 5.0})
    obs, _ = env.reset(seed=0)
    tact = env.obs_index["tactile"]
    seen = 0
    for _ in range(400):
        before = obs[:, tact].copy()
        obs, *_ = env.step(np.zeros((2, 4)))
        running = env._batch.running
        np.testing.assert_array_equal(before[running],
                                      env._batch._su.trials.active[running].astype(np.float32))
        seen += int(before.sum())
    assert seen > 0  # the wall was met: the comparison saw touches


def test_autoreset_with_a_jitter_range_and_resets_without_a_seed_go_on():
    """A scenario whose faults draw a latency jitter from a range restarts its drones (the
    ring is sized for the range, not for one batch's draws); reset() without a seed flies
    the next trials, reset(seed) trials 0 .. N-1 again."""
    over = {**SHORT, "faults.mocap_jitter": [0.0, 0.02]}
    env = RecoveryVectorEnv(2, "table2-wall", overrides=over)
    env.reset(seed=4)
    for _ in range(17):
        _, _, _, _, info = env.step(np.zeros((2, 4)))
    assert sorted(info["trial"]) == [2, 3]
    _, info = env.reset()
    np.testing.assert_array_equal(info["trial"], [4, 5])
    _, info = env.reset(seed=4)
    np.testing.assert_array_equal(info["trial"], [0, 1])


def test_disabled_autoreset_restarts_the_masked_drones_only():
    env = RecoveryVectorEnv(3, "table2-wall", autoreset=False, privileged=True,
                            overrides={"sim.duration": 0.01})
    from gymnasium.vector import AutoresetMode

    assert env.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    env.reset(seed=0)
    for _ in range(5):
        obs, rew, term, trunc, info = env.step(np.zeros((3, 4)))
    assert trunc.all()
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros((3, 4)))
    obs2, info = env.reset(options={"reset_mask": np.array([True, False, True])})
    np.testing.assert_array_equal(info["trial"], [3, 1, 4])
    np.testing.assert_array_equal(obs2[1], obs[1])  # untouched
    obs3, rew, term, trunc, _ = env.step(np.zeros((3, 4)))
    assert rew[1] == 0.0 and rew[0] != 0.0
    with pytest.raises(ConfigError, match="unknown option"):
        env.reset(options={"mask": 1})
    with pytest.raises(ConfigError, match="autoreset: expected true or false"):
        RecoveryVectorEnv(1, autoreset="no")


def test_hover_action_hovers_and_costs_no_effort():
    for mode in ("rates", "acceleration"):
        env = RecoveryVectorEnv(1, "hover", action_mode=mode, privileged=True,
                                overrides={"sim.duration": 1.0})
        obs, _ = env.reset(seed=0)
        a = np.tile(env.hover_action, (1, 1))
        for _ in range(250):
            obs, rew, *_ = env.step(a)
        ts = env._batch.state[0]  # (the observation's copy is float32)
        assert np.linalg.norm(ts[3:6]) < 0.05, mode  # still (the rates loop holds the attitude)
        assert rew[0] == pytest.approx(env.dt * (1.0 - np.linalg.norm(
            env._ref[0, 0:3] - ts[0:3]) - 0.5 * np.arccos(min(1.0, 1 - 2 * (ts[7] ** 2 + ts[8] ** 2)))
            - 0.02 * np.linalg.norm(ts[10:13])), rel=1e-4, abs=1e-9)


def test_reflex_policy_is_the_cascades_position_and_yaw_loops_normalised():
    """On random observations: ``a = wn^2 e_p + 2 zeta wn e_v``, ``wz = e_yaw / yaw_tau``
    within max_rate, mapped onto [-1, 1] by the action bounds (clipped)."""
    env = RecoveryVectorEnv(1, "table2-wall", action_mode="acceleration", frame_stack=2)
    c, ix = env.scenario.controller, env.obs_index
    obs = np.random.default_rng(0).normal(0.0, 2.0, (50, env.single_observation_space.shape[0]))
    obs = obs.astype(np.float32)
    new = obs[:, env._obs_size:].astype(float)  # the newest frame
    wn, zeta = c.position_wn, c.position_zeta
    cmd = np.column_stack([wn ** 2 * new[:, ix["position_error"]]
                           + 2 * zeta * wn * new[:, ix["velocity_error"]],
                           np.clip(new[:, ix["yaw_error"]] / c.yaw_tau, -c.max_rate, c.max_rate)])
    lo, hi = action_bounds(env.scenario, "acceleration")
    want = np.clip(2 * (cmd - lo) / (hi - lo) - 1, -1, 1)
    np.testing.assert_allclose(ReflexPolicy(env)(obs), want, atol=1e-6)
    assert (np.abs(want) < 1).any() and (np.abs(want) == 1).any()  # inside and clipped
