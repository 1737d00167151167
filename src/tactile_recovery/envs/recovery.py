"""Gymnasium environments on the batched simulator: a vector env that steps N trials
together through the compiled loop (``simulation.Batch``; no Python loop over trials), and a
single env for one drone. The contract -- observation, action, reward, termination, reset --
is documented in docs/envs.md; this module is its one implementation.

One env-step is one control step (``sim.dt``, 2 ms by default) of one drone: the action is
written into the batch's outside command, the compiled loop runs the sense, estimate,
reflex, reference, control and physics stages once, and the observation is read from the
arrays the loop keeps.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from numba import njit

from ..control.cascade import ControllerParams, position_accel, yaw_error, yaw_rate_for
from ..errors import ConfigError
from ..experiments.scenario import Scenario, load_scenario
from ..math3d import GRAVITY, quat_to_rotmat
from ..simulation.loop import COMPLETED, GROUND, NON_FINITE, OUT_OF_BOUNDS, STATUS_NAMES

#: What an action commands (``action_mode``): ``"rates"``, a collective thrust and body
#: rates ``[T, wx, wy, wz]`` flown by the cascade's rate loop (the standard of agile-flight
#: learning); ``"acceleration"``, a world acceleration and a yaw rate ``[ax, ay, az, wz]``
#: flown by the cascade below its position loop (a policy above our attitude loop).
ACTION_MODES = ("rates", "acceleration")
#: The observation's parts, in order, with their sizes (``V``: the shell's vertices).
OBS_PARTS = (("position_error", 3), ("velocity", 3), ("velocity_error", 3), ("attitude", 9),
             ("yaw_error", 1), ("rates", 3), ("gyro", 3), ("accel", 3), ("tactile", "V"),
             ("reflex", 1))
#: Appended with ``privileged=True``: the true state ``[p, v, q (w, x, y, z), omega]``.
PRIVILEGED_PART = ("true_state", 13)
#: The statuses that terminate an episode (``sim.duration``, or ``sim.window_after_contact``
#: after the first obstacle contact, truncates: ``COMPLETED``).
TERMINAL = (GROUND, OUT_OF_BOUNDS, NON_FINITE)
_IS_TERMINAL = np.isin(np.arange(len(STATUS_NAMES)), TERMINAL)  # by status code
_STATUS = np.array(STATUS_NAMES)


@dataclass(frozen=True)
class RewardWeights:
    """The default reward, per step of ``dt`` seconds, from the true state:
    ``dt * (alive - position |p_ref - p| - tilt * tilt - rate * |omega| - effort * |a - a_h|^2)``
    minus ``crash`` once on a termination (ground contact, out of bounds); ``a`` is the
    normalised action, ``a_h`` the one that hovers (``env.hover_action``). Units: per
    second (``position`` per metre, ``tilt`` per radian, ``rate`` per rad/s); ``crash`` is a
    one-off."""

    alive: float = 1.0
    position: float = 1.0
    tilt: float = 0.5
    rate: float = 0.02
    effort: float = 0.02
    crash: float = 10.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ConfigError(f"reward.{f.name}: expected a finite number, got {v!r}")


def action_bounds(scenario: Scenario, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """The physical command ``[lo, hi]`` that actions -1 and +1 map to, from the vehicle and
    the controller's limits (docs/envs.md):

    * ``"rates"``: thrust from the motors' collective range ``[sum thrust_min,
      sum thrust_max]`` (N), each body rate within ``+-controller.max_rate`` (rad/s);
    * ``"acceleration"``: horizontal ``+-(sum thrust_max / m) sin(max_tilt)`` (the most the
      motors give at the tilt limit), vertical ``[min_vertical_accel - g,
      sum thrust_max / m - g]`` (m/s^2), yaw rate ``+-max_rate``.
    """
    veh, ctl = scenario.vehicle, scenario.controller
    t_lo, t_hi = float(np.sum(veh.thrust_min)), float(np.sum(veh.thrust_max))
    r = ctl.max_rate
    if mode == "rates":
        return np.array([t_lo, -r, -r, -r]), np.array([t_hi, r, r, r])
    a_top = t_hi / veh.mass
    a_h = a_top * math.sin(math.radians(ctl.max_tilt_deg))
    return (np.array([-a_h, -a_h, ctl.min_vertical_accel - GRAVITY, -r]),
            np.array([a_h, a_h, a_top - GRAVITY, r]))


def normalised_action(command, lo, hi):
    """The normalised action (-1 at ``lo``, +1 at ``hi``) of a physical command: the inverse
    of :func:`apply_actions`' map, unclipped."""
    return 2.0 * (command - lo) / (hi - lo) - 1.0


@njit(cache=True, error_model="numpy")
def observe(x, est, rates, gyro, accel, tactile, reflex_on, ref, privileged, out):
    """The observation rows ``out (B, D)`` in :data:`OBS_PARTS` order (docs/envs.md) from the
    true states ``x``, the estimates ``est`` ``[p, v, q, omega]``, the rates the controller
    flies on, the IMU, the tactile bits, the reflex flags and the references ``ref`` rows
    ``[p, v, yaw, ...]``."""
    R = np.empty((3, 3))
    V = tactile.shape[1]
    for b in range(x.shape[0]):
        e, o = est[b], out[b]
        for i in range(3):
            o[i] = ref[b, i] - e[i]
            o[3 + i] = e[3 + i]
            o[6 + i] = ref[b, 3 + i] - e[3 + i]
        quat_to_rotmat(e[6:10], R)
        for i in range(3):
            for j in range(3):
                o[9 + 3 * i + j] = R[i, j]
        o[18] = yaw_error(R, ref[b, 6])
        for i in range(3):
            o[19 + i] = rates[b, i]
            o[22 + i] = gyro[b, i]
            o[25 + i] = accel[b, i]
        for i in range(V):
            o[28 + i] = 1.0 if tactile[b, i] else 0.0
        o[28 + V] = 1.0 if reflex_on[b] else 0.0
        if privileged:
            for i in range(13):
                o[29 + V + i] = x[b, i]


@njit(cache=True, error_model="numpy")
def reward(x, ref, a, a_hover, stepped, terminated, dt, alive, w_pos, w_tilt, w_rate,
           w_effort, crash, out):
    """:class:`RewardWeights`' reward of each drone's step into ``out (B,)`` (0 for a
    drone that did not step); the effort is the action's distance from ``a_hover``."""
    for b in range(x.shape[0]):
        if not stepped[b]:
            out[b] = 0.0
            continue
        xb = x[b]
        e_p = math.sqrt((ref[b, 0] - xb[0]) ** 2 + (ref[b, 1] - xb[1]) ** 2
                        + (ref[b, 2] - xb[2]) ** 2)
        r22 = 1.0 - 2.0 * (xb[7] * xb[7] + xb[8] * xb[8])
        tilt = math.acos(min(max(r22, -1.0), 1.0))
        rate = math.sqrt(xb[10] ** 2 + xb[11] ** 2 + xb[12] ** 2)
        effort = 0.0
        for i in range(4):
            effort += (a[b, i] - a_hover[i]) ** 2
        out[b] = dt * (alive - w_pos * e_p - w_tilt * tilt - w_rate * rate - w_effort * effort)
        if terminated[b]:
            out[b] -= crash


@njit(cache=True, error_model="numpy")
def apply_actions(actions, ignored, lo, hi, clipped, command):
    """The normalised ``actions (B, 4)`` into the batch's ``command``: each clipped to
    [-1, 1] (into ``clipped``; 0 where ``ignored``) and mapped to ``[lo, hi]``. Returns the
    number of drones whose action is not finite (and not ignored); if any, nothing is
    written."""
    bad = 0
    for b in range(actions.shape[0]):
        if not ignored[b]:
            for i in range(4):
                if not math.isfinite(actions[b, i]):
                    bad += 1
                    break
    if bad:
        return bad
    for b in range(actions.shape[0]):
        for i in range(4):
            a = 0.0 if ignored[b] else min(max(actions[b, i], -1.0), 1.0)
            clipped[b, i] = a
            command[b, i] = lo[i] + 0.5 * (a + 1.0) * (hi[i] - lo[i])
    return 0


@njit(cache=True, error_model="numpy")
def step_results(status, stepped, is_terminal, ref_logged, flags, ref, terminated, truncated,
                 contact):
    """After a step of the drones that ``stepped``: their references (what the step logged,
    ``ref_logged``), whether their episode terminated (a status of ``is_terminal``) or was
    truncated (``COMPLETED``: the scenario's duration, or its window after the first
    obstacle contact), and whether an obstacle touched
    them (a vertex's contact flag 1)."""
    for b in range(status.shape[0]):
        terminated[b] = stepped[b] and is_terminal[status[b]]
        truncated[b] = stepped[b] and status[b] == COMPLETED
        touched = False
        if stepped[b]:
            for i in range(ref.shape[1]):
                ref[b, i] = ref_logged[b, i]
            for i in range(flags.shape[1]):
                touched = touched or flags[b, i] == 1
        contact[b] = touched


@njit(cache=True, error_model="numpy")
def policy_command(obs, at_position, at_velocity, at_yaw, cpar, out):
    """The cascade's own position and yaw loops (``control.cascade.position_accel``,
    ``yaw_rate_for``) on observation rows ``obs (B, D)``: from the position and velocity
    errors to the reference at columns ``at_position`` and ``at_velocity`` (3 each) and the
    yaw error at ``at_yaw``, the command ``out (B, 4) = [a (m/s^2, world), wz (rad/s)]`` of
    :class:`ReflexPolicy`."""
    zero = np.zeros(3)
    e_p, e_v, a = np.empty(3), np.empty(3), np.empty(3)
    for b in range(obs.shape[0]):
        for i in range(3):
            e_p[i] = obs[b, at_position + i]
            e_v[i] = obs[b, at_velocity + i]
        position_accel(zero, zero, e_p, e_v, zero, cpar, a)  # the errors as the reference
        for i in range(3):
            out[b, i] = a[i]
        out[b, 3] = yaw_rate_for(obs[b, at_yaw], cpar)


def _prepare(scenario, overrides, action_mode: str) -> Scenario:
    """The scenario the env flies: loaded (a path or bundled name), its controller the
    action mode's, a ground contact ending the trial."""
    if action_mode not in ACTION_MODES:
        raise ConfigError(f"action_mode: {action_mode!r} is not one of "
                          f"{', '.join(ACTION_MODES)}")
    if isinstance(scenario, Scenario):
        if overrides:
            raise ConfigError("overrides: only for a scenario given by name or path")
        sc = scenario
    else:
        sc = load_scenario(scenario, overrides)
    if not sc.actuated:
        raise ConfigError(f"scenario {sc.name}: sim.actuated = false (a free body) has no "
                          "reference to fly; the environment needs a flown vehicle")
    controller = dataclasses.replace(sc.controller, type=action_mode)
    sim = dataclasses.replace(sc.sim, end_on_ground_contact=True)
    return dataclasses.replace(sc, controller=controller, sim=sim)


class RecoveryVectorEnv(VectorEnv):
    """``num_envs`` drones of one scenario stepped together by the compiled loop.

    ``scenario``: a scenario file, a bundled name (default ``"table2-wall"``) or a
    :class:`~tactile_recovery.experiments.scenario.Scenario`; ``overrides``: dotted paths
    set in the scenario file first (``{"initial.speed": 6.0, "reference.speed": 6.0}``).
    ``action_mode``: one of :data:`ACTION_MODES`. ``privileged``: append the true state to
    the observation. ``frame_stack``: observations of the last ``k`` steps, oldest first.
    ``reward``: :class:`RewardWeights` (or a dict of them). Episodes end as the scenario's
    trials do (``sim.duration`` truncates, and ``sim.window_after_contact`` after the first
    obstacle contact; ground contact, leaving ``sim.bounds`` and a
    non-finite state terminate). Autoreset: Gymnasium's next-step mode, or with
    ``autoreset=False`` its disabled mode (``reset(options={"reset_mask": m})`` restarts
    the drones of ``m``). Every episode is a new trial of the scenario (its jitter, noise
    and fault draws), numbered from 0 after each seeded reset; ``seed`` replaces the
    scenario's seed.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, scenario="table2-wall", action_mode: str = "rates",
                 privileged: bool = False, frame_stack: int = 1, reward=None,
                 overrides: dict | None = None, autoreset: bool = True):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or (
                num_envs < 1):
            raise ConfigError(f"num_envs: expected an integer >= 1, got {num_envs!r}")
        if isinstance(frame_stack, bool) or not isinstance(frame_stack, (int, np.integer)) or (
                not 1 <= frame_stack <= 1000):
            raise ConfigError(f"frame_stack: expected an integer in [1, 1000], got "
                              f"{frame_stack!r}")
        if not isinstance(privileged, bool):
            raise ConfigError(f"privileged: expected true or false, got {privileged!r}")
        if reward is None:
            reward = RewardWeights()
        elif isinstance(reward, dict):
            names = {f.name for f in dataclasses.fields(RewardWeights)}
            unknown = sorted(set(reward) - names)
            if unknown:
                raise ConfigError(f"reward: unknown key {unknown[0]!r} (known: "
                                  f"{', '.join(sorted(names))})")
            reward = RewardWeights(**reward)
        elif not isinstance(reward, RewardWeights):
            raise ConfigError(f"reward: expected RewardWeights or a dict, got "
                              f"{type(reward).__name__}")
        self.scenario = _prepare(scenario, overrides, action_mode)
        self.num_envs = int(num_envs)
        self.action_mode = action_mode
        self.privileged = privileged
        self.frame_stack = int(frame_stack)
        self.reward_weights = reward
        if not isinstance(autoreset, bool):
            raise ConfigError(f"autoreset: expected true or false, got {autoreset!r}")
        self.autoreset = autoreset
        if not autoreset:  # Gymnasium's disabled mode: reset(options={"reset_mask": m})
            self.metadata = {**type(self).metadata, "autoreset_mode": AutoresetMode.DISABLED}
        self.dt = self.scenario.sim.dt
        self._lo, self._hi = action_bounds(self.scenario, action_mode)
        hover = np.zeros(4)  # the command that hovers: hover thrust (rates) or no acceleration
        if action_mode == "rates":
            hover[0] = self.scenario.vehicle.hover_thrust()
        #: The normalised action that hovers (the effort term's zero; docs/envs.md).
        self.hover_action = normalised_action(hover, self._lo, self._hi)
        V = self.scenario.vehicle.n_vertices
        parts = OBS_PARTS + ((PRIVILEGED_PART,) if privileged else ())
        self.obs_index, k = {}, 0
        for name, size in parts:
            n = V if size == "V" else size
            self.obs_index[name] = slice(k, k + n)
            k += n
        self._obs_size = k
        D = k * self.frame_stack
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (D,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.observation_space = gymnasium.vector.utils.batch_space(
            self.single_observation_space, self.num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space,
                                                               self.num_envs)
        self._batch = None
        self._seed = None
        self._np_random = None

    # --- the observation ----------------------------------------------------------------
    def _observe(self, dtype=np.float64) -> np.ndarray:
        """``(B, obs)`` of the current step (the frame stack is kept apart)."""
        su = self._batch._su
        tr = su.trials
        x = tr.x
        est = tr.xe if su.use_estimator else x[:, 0:13]
        rates = tr.gyro if su.use_estimator else x[:, 10:13]
        o = np.empty((x.shape[0], self._obs_size), dtype=dtype)
        observe(x, est, rates, tr.gyro, tr.accel, self._tactile(), tr.loop["reflex_on"],
                self._ref, self.privileged, o)
        return o

    def _observation(self, fresh) -> np.ndarray:
        """The observation returned (float32): this step's, or the frame stack with it
        pushed in (``fresh`` rows: filled with it)."""
        if self.frame_stack == 1:
            return self._observe(np.float32)
        return self._stacked(self._observe(), fresh)

    def _tactile(self) -> np.ndarray:
        """``(B, V)`` the domes' bits as the next step delivers them to the estimator (after
        ``sensors.tactile_latency``; a stuck or dead dome as its fault makes it)."""
        tr = self._batch._su.trials
        d = tr.tact_ring.shape[1] - 1
        if d == 0:
            return tr.tact_now
        s = tr.loop["step"] - d  # the next step n delivers the slot written at step n - d
        slot = np.mod(s, d + 1)
        out = tr.tact_ring[np.arange(slot.size), slot]
        out[s < 0] = False
        return out

    def _stacked(self, obs: np.ndarray, fresh) -> np.ndarray:
        """Push ``obs`` into the frame stack (``fresh`` rows: filled with it)."""
        st = self._stack
        st[:, :-1] = st[:, 1:]
        st[:, -1] = obs
        if np.any(fresh):
            st[fresh] = obs[fresh][:, None, :]
        return st.reshape(st.shape[0], -1).astype(np.float32)

    def _start_reference(self, rows) -> None:
        """The reference at a trial's start (the loop logs it from its first step on)."""
        su = self._batch._su
        if su.route.on_path:
            st = su.trials.loop[rows]
            self._ref[rows, 0:3] = st["p_des"]
            self._ref[rows, 3:6] = st["v_des"]
            self._ref[rows, 6] = st["yaw_tau"][:, 0]
        else:
            self._ref[rows, 0:7] = su.route.ref[rows, 0:7]

    # --- reset and step -------------------------------------------------------------------
    def _trials(self, k: int):
        """The next ``k`` trials of the scenario (numbered from 0 since the seeded reset)."""
        first = self._next_trial
        self._next_trial += k
        return self._scenario_seeded.batch(k, first), np.arange(first, first + k)

    def _restart(self, rows) -> None:
        """New episodes in ``rows``: the scenario's next trials in their place."""
        rows = np.asarray(rows, dtype=np.int64)
        other, numbers = self._trials(rows.size)
        self._batch.replace(rows, other)
        self._trial_no[rows] = numbers
        self._start_reference(rows)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start ``num_envs`` new episodes: with ``seed`` (an int), trials ``0 .. num_envs - 1``
        of the scenario with that seed; without, the next ``num_envs`` trials of the last
        seed (the first time, one drawn at random). ``options={"reset_mask": m}`` (``m``:
        ``num_envs`` booleans) restarts only the envs of ``m``, on the next trials, and
        leaves the others as they are (Gymnasium's disabled-autoreset protocol)."""
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ConfigError(f"reset: unknown option(s) {sorted(options)} (known: reset_mask)")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                                 or not 0 <= seed < 2**63):
            raise ConfigError(f"reset: seed must be an integer in [0, 2^63), got {seed!r}")
        if mask is not None:
            m = np.asarray(mask)
            if m.shape != (self.num_envs,) or m.dtype != np.bool_:
                raise ConfigError(f"reset: reset_mask must be {self.num_envs} booleans")
            if self._batch is None or seed is not None:
                raise ConfigError("reset: reset_mask restarts some envs of a running batch "
                                  "(reset without it first; no seed with it)")
            rows = np.flatnonzero(m)
            self._restart(rows)
            self._done[rows] = False
            obs = self._observation(m)
            return obs, self._info()
        if seed is not None:
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(int(seed))
            self._seed = int(seed)
            self._next_trial = 0
        elif self._seed is None:
            self._np_random, s = gymnasium.utils.seeding.np_random(None)
            self._np_random_seed = s
            self._seed = int(s % 2**63)
            self._next_trial = 0
        # without a seed, the next trials of the same one (Gymnasium: the stream goes on)
        self._scenario_seeded = dataclasses.replace(self.scenario, seed=self._seed)
        self._batch, self._trial_no = self._trials(self.num_envs)
        B = self.num_envs
        self._ref = np.zeros((B, 8))
        self._start_reference(np.arange(B))
        self._done = np.zeros(B, dtype=bool)
        self._stack = np.zeros((B, self.frame_stack, self._obs_size))
        obs = self._observation(np.ones(B, dtype=bool))
        return obs, self._info()

    def step(self, actions):
        """One control step of every drone (next-step autoreset: a drone whose episode
        ended in the last call starts a new one now, its action ignored, reward 0).
        Actions outside [-1, 1] are clipped; a NaN or infinite action is refused
        (``ValueError``), never flown."""
        if self._batch is None:
            raise RuntimeError("step: call reset() first")
        a = np.ascontiguousarray(actions, dtype=np.float64)
        B = self.num_envs
        if a.shape != (B, 4):
            raise ValueError(f"step: actions must have shape ({B}, 4), got {a.shape}")
        starting = self._done
        if starting.all() and not self.autoreset:
            raise RuntimeError("step: every episode has ended; call reset()")
        batch = self._batch
        a_used = np.empty((B, 4))  # (ignored actions, of envs starting anew: 0)
        if apply_actions(a, starting, self._lo, self._hi, a_used, batch.command):
            bad = ~np.isfinite(a).all(axis=1) & ~starting
            raise ValueError(f"step: non-finite action for env(s) {np.flatnonzero(bad)[:8].tolist()}"
                             " (actions must be finite; values outside [-1, 1] are clipped)")
        stepped = batch.running  # (a new array)
        batch.step(1)
        status = batch.status
        terminated, truncated = np.empty(B, dtype=bool), np.empty(B, dtype=bool)
        contact = np.empty(B, dtype=bool)
        logs = batch._logs
        step_results(status, stepped, _IS_TERMINAL, logs.ref[0], logs.flags[0], self._ref,
                     terminated, truncated, contact)
        rewards = self._reward(a_used, stepped, terminated)
        fresh = np.zeros(B, dtype=bool)
        if self.autoreset and starting.any():
            rows = np.flatnonzero(starting)
            self._restart(rows)
            fresh[rows] = True
        obs = self._observation(fresh)
        ended = terminated | truncated
        self._done = ended | (starting & ~fresh)
        return obs, rewards, terminated, truncated, self._info(ended, contact)

    def _reward(self, a, stepped, terminated) -> np.ndarray:
        w = self.reward_weights
        out = np.empty(self.num_envs)
        reward(self._batch.state, self._ref, a, self.hover_action, stepped, terminated,
               self.dt, w.alive, w.position, w.tilt, w.rate, w.effort, w.crash, out)
        return out

    def _info(self, ended=None, contact=None) -> dict:
        """Per drone: time, status, reflex and contact now (``contact``: an obstacle touched it
        in the step it took); at an episode's end (``ended``) ``is_success`` -- the paper's
        criterion, Table 2's: the trial ran its duration without a ground contact -- with its
        Gymnasium mask ``_is_success``. Without them (a reset): no episode ended, no contact."""
        b = self._batch
        status = b.status
        every = np.ones(self.num_envs, dtype=bool)
        if ended is None:
            ended, contact = np.zeros(self.num_envs, dtype=bool), np.zeros(self.num_envs, dtype=bool)
        info = {
            "time": b.time, "_time": every,
            "status": _STATUS[status], "_status": every,
            "reflex_active": b._su.trials.loop["reflex_on"].copy(), "_reflex_active": every,
            "obstacle_contact": contact, "_obstacle_contact": every,
            "trial": self._trial_no.copy(), "_trial": every,
        }
        if ended.any():
            info["is_success"] = ended & (status == COMPLETED)
            info["_is_success"] = ended.copy()
        return info

    def close(self, **kwargs):
        self._batch = None
        self._seed = None  # a reset after close starts afresh
        super().close(**kwargs)


class RecoveryEnv(gymnasium.Env):
    """One drone: :class:`RecoveryVectorEnv` with ``num_envs = 1`` and no autoreset (call
    :meth:`reset` after an episode ends). Same arguments, observations and rewards."""

    metadata = {"render_modes": []}

    def __init__(self, scenario="table2-wall", action_mode: str = "rates",
                 privileged: bool = False, frame_stack: int = 1, reward=None,
                 overrides: dict | None = None):
        self._vec = RecoveryVectorEnv(1, scenario, action_mode, privileged, frame_stack, reward,
                                      overrides, autoreset=False)
        self.observation_space = self._vec.single_observation_space
        self.action_space = self._vec.single_action_space
        self.obs_index = self._vec.obs_index
        self.scenario = self._vec.scenario
        self._ended = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None and self._vec._seed is None:  # drawn from Gymnasium's generator
            seed = int(self.np_random.integers(0, 2**62))
        if seed is not None:
            obs, info = self._vec.reset(seed=seed, options=options)
        else:  # the next trial of the same seed
            vec = self._vec
            if options:
                raise ConfigError(f"reset: options are not used, got {sorted(options)}")
            vec._restart([0])
            vec._done[:] = False
            obs = vec._observation(np.ones(1, dtype=bool))
            info = vec._info()
        self._ended = False
        return obs[0], _scalar_info(info)

    def step(self, action):
        if self._ended:
            raise RuntimeError("step: the episode has ended (or not begun); call reset()")
        obs, r, term, trunc, info = self._vec.step(np.asarray(action, dtype=np.float64)[None])
        self._ended = bool(term[0] or trunc[0])
        return obs[0], float(r[0]), bool(term[0]), bool(trunc[0]), _scalar_info(info)

    def close(self):
        self._vec.close()


def _scalar_info(info: dict) -> dict:
    return {k: v[0].item() if hasattr(v[0], "item") else v[0] for k, v in info.items()
            if not k.startswith("_") and info.get("_" + k, [True])[0]}


class ReflexPolicy:
    """The simulator's own controller as a policy, for ``action_mode = "acceleration"``:
    the cascade's position loop ``a = wn^2 e_p + 2 zeta wn e_v`` and yaw loop
    ``wz = e_yaw / yaw_tau`` (:func:`policy_command`) on the observation's errors to the
    reference -- which is the
    reflex's recovery point while the scenario's reflex holds one -- normalised to the
    action range. With ``reflex.recovery = "paper"`` in the scenario it flies what the
    simulator flies (one step later: it acts on the last step's observation)."""

    def __init__(self, env):
        inner = getattr(env, "unwrapped", env)  # through Gymnasium's wrappers
        vec = getattr(inner, "_vec", inner)  # a single env's vector env
        if getattr(vec, "action_mode", None) != "acceleration":
            raise ConfigError("ReflexPolicy: needs action_mode = \"acceleration\"")
        c: ControllerParams = vec.scenario.controller
        self._cpar = c.record()
        self.lo, self.hi = vec._lo, vec._hi
        ix = vec.obs_index
        self._at = (ix["position_error"].start, ix["velocity_error"].start, ix["yaw_error"].start)
        self.offset = vec._obs_size * (vec.frame_stack - 1)  # the newest frame

    def __call__(self, obs) -> np.ndarray:
        o = np.ascontiguousarray(np.atleast_2d(np.asarray(obs, dtype=np.float64))[:, self.offset:])
        a = np.empty((o.shape[0], 4))
        policy_command(o, *self._at, self._cpar, a)
        act = np.clip(normalised_action(a, self.lo, self.hi), -1.0, 1.0)
        return act.astype(np.float32) if np.ndim(obs) > 1 else act[0].astype(np.float32)
