"""Python entry point of the simulator: :func:`simulate` and the :class:`SimLog` it returns."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..contact.model import ContactParams
from ..control.cascade import ControllerParams
from ..control.reflex import MAX_EVENTS, ReflexParams
from ..estimation.kf import EST_SIZE, EstimatorParams
from ..planning.field import FieldParams
from ..planning.paths import pack_paths
from ..sensing.sensors import SensorParams, trial_seeds
from ..vehicle.dynamics import STATE_SIZE, VehicleArrays
from ..vehicle.params import VehicleParams
from ..world.obstacles import PackedWorld, World, pack
from .loop import STATUS_NAMES, simulate_kernel

#: Largest log :func:`simulate` will allocate.
MAX_LOG_BYTES = 8 * 2**30


@dataclass
class SimOptions:
    """How the loop runs."""

    duration: float = 3.0
    #: Control (and logging base) step, s. 2 ms = 500 Hz.
    dt: float = 0.002
    #: Physics substeps per control step.
    substeps: int = 4
    #: Log rate, Hz; must divide the control rate. Rows aggregate the steps between them.
    log_rate: float = 500.0
    #: End a trial when a shell vertex touches the ground plane.
    end_on_ground_contact: bool = True
    #: Also log the filter's full covariance (T, B, 12, 12) as ``SimLog.est_cov``.
    log_covariance: bool = False
    #: Random disturbances on the true vehicle (gusts, unmodelled forces): white noise of
    #: this density on the linear acceleration, m/s^2/sqrt(Hz), and on the angular
    #: acceleration, rad/s^2/sqrt(Hz); applied as a velocity kick each control step.
    disturbance_accel: float = 0.0
    disturbance_angular: float = 0.0
    #: Axis-aligned box ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` the centre must stay in.
    bounds: np.ndarray = field(default_factory=lambda: np.array([[-100.0, -100.0, -10.0],
                                                                  [100.0, 100.0, 100.0]]))

    def __post_init__(self) -> None:
        self.bounds = np.asarray(self.bounds, dtype=float)
        self.validate()

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def log_every(self) -> int:
        return int(round(1.0 / (self.dt * self.log_rate)))

    def validate(self) -> None:
        if not (math.isfinite(self.dt) and 0 < self.dt <= 0.1):
            raise ValueError(f"sim.dt: must be in (0, 0.1] s, got {self.dt}")
        if not (math.isfinite(self.duration) and self.dt <= self.duration <= 3600):
            raise ValueError(f"sim.duration: must be in [dt, 3600] s, got {self.duration}")
        if not (isinstance(self.substeps, (int, np.integer)) and 1 <= self.substeps <= 1000):
            raise ValueError(f"sim.substeps: must be an integer in [1, 1000], got {self.substeps}")
        rate = 1.0 / self.dt
        if not (math.isfinite(self.log_rate) and 0 < self.log_rate <= rate):
            raise ValueError(f"sim.log_rate: must be in (0, {rate:g}] Hz, got {self.log_rate}")
        ratio = rate / self.log_rate
        if abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ValueError(
                f"sim.log_rate: {self.log_rate:g} Hz must divide the control rate {rate:g} Hz"
            )
        for key in ("disturbance_accel", "disturbance_angular"):
            v = getattr(self, key)
            if not (math.isfinite(v) and 0 <= v <= 1000):
                raise ValueError(f"sim.{key}: must be in [0, 1000], got {v}")
        if self.bounds.shape != (2, 3) or not np.all(self.bounds[0] < self.bounds[1]):
            raise ValueError("sim.bounds: must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] with min < max")


@dataclass
class SimLog:
    """What :func:`simulate` returns. Arrays have a leading time axis ``T`` then trials ``B``.

    Row ``k`` describes the log interval starting at ``time[k]``: the state at its start,
    the commands issued then, the contact flags OR-ed and the contact forces averaged over
    the interval. ``status``/``t_end`` are the final per-trial outcome.

    ``vertices``, ``rods`` and ``rotor_positions`` are the vehicle's geometry (body frame,
    shared by every trial) and ``ground`` whether the world has a ground plane: what the
    plots and animations draw. Logs saved before these were stored load with the default
    vehicle's geometry and a ground plane.
    """

    time: np.ndarray  # (T,)
    position: np.ndarray  # (T, B, 3) world, m
    velocity: np.ndarray  # (T, B, 3) world, m/s
    quaternion: np.ndarray  # (T, B, 4) w, x, y, z; body -> world
    omega: np.ndarray  # (T, B, 3) body rates, rad/s
    motor_thrust: np.ndarray  # (T, B, 4) N
    acc_cmd: np.ndarray  # (T, B, 3) m/s^2
    rate_cmd: np.ndarray  # (T, B, 3) rad/s
    thrust_cmd: np.ndarray  # (T, B) N
    motor_cmd: np.ndarray  # (T, B, 4) N
    contact_flags: np.ndarray  # (T, B, V) uint8: 0 free, 1 obstacle, 2 ground
    vertex_force: np.ndarray  # (T, B, V, 3) N, world
    contact_force: np.ndarray  # (T, B, 3) N, world
    row_status: np.ndarray  # (T, B) status at the start of each row
    status: np.ndarray  # (B,) final status code
    t_end: np.ndarray  # (B,) s
    final_state: np.ndarray  # (B, 17)
    est_position: np.ndarray  # (T, B, 3) the estimate at the row's start (truth if no filter)
    est_velocity: np.ndarray  # (T, B, 3)
    est_quaternion: np.ndarray  # (T, B, 4)
    est_omega: np.ndarray  # (T, B, 3)
    est_cov_diag: np.ndarray  # (T, B, 12) diagonal of P: p, v, attitude, rates
    tactile: np.ndarray  # (T, B, V) uint8: the tactile signal (Eq. 27), OR over the row
    gyro: np.ndarray  # (T, B, 3) rad/s, body
    accel: np.ndarray  # (T, B, 3) specific force, m/s^2, body
    contact_events: np.ndarray  # (T, B) contact events (rising tactile signal) in the row
    jump: np.ndarray  # (T, B, 6) predicted dv (world) and domega (body) applied in the row
    reflex_active: np.ndarray  # (T, B) uint8: the reflex holds the reference at the row's start
    reflex_events: np.ndarray  # (B, E, 13) per reflex: t, n_c, p_rec, location, vertices, t_end, outcome
    n_reflex_events: np.ndarray  # (B,) reflexes triggered (the first E = 16 are kept)
    ref_position: np.ndarray  # (T, B, 3) the position reference the controller was given
    ref_velocity: np.ndarray  # (T, B, 3)
    ref_yaw: np.ndarray  # (T, B) rad
    ref_tau: np.ndarray  # (T, B) tau_min of the path reference (path references only)
    path: np.ndarray  # (B, L) packed path per trial (planning.paths); (B, 0) without a path
    known_points: np.ndarray  # (B, K, 3) contact points known to the field at the end
    n_known: np.ndarray  # (B,) how many rows of known_points are used
    world_kinds: np.ndarray  # (B, P) the packed obstacles (world.obstacles.PackedWorld)
    world_groups: np.ndarray  # (B, P) obstacle index of each primitive (0: the ground, if any)
    world_prims: np.ndarray  # (B, P, 15)
    meta: dict = field(default_factory=dict)
    #: (T, B, 12, 12) full covariance, only with ``SimOptions.log_covariance`` (not saved).
    est_cov: np.ndarray | None = None
    vertices: np.ndarray | None = None  # (V, 3) shell vertices, body frame, m
    rods: np.ndarray | None = None  # (R, 2) int: the rods as vertex pairs
    rotor_positions: np.ndarray | None = None  # (4, 3) rotor centres, body frame, m

    ARRAYS = ("time", "position", "velocity", "quaternion", "omega", "motor_thrust", "acc_cmd",
              "rate_cmd", "thrust_cmd", "motor_cmd", "contact_flags", "vertex_force",
              "contact_force", "row_status", "status", "t_end", "final_state", "est_position",
              "est_velocity", "est_quaternion", "est_omega", "est_cov_diag", "tactile", "gyro",
              "accel", "contact_events", "jump", "reflex_active", "reflex_events",
              "n_reflex_events", "ref_position", "ref_velocity", "ref_yaw", "ref_tau", "path",
              "known_points", "n_known", "world_kinds", "world_groups", "world_prims",
              "vertices", "rods", "rotor_positions", "ground")
    #: per-trial arrays without a time axis
    PER_TRIAL = ("status", "t_end", "final_state", "reflex_events", "n_reflex_events", "path",
                 "known_points", "n_known", "world_kinds", "world_groups", "world_prims")
    #: arrays shared by every trial (no trial axis)
    SHARED = ("time", "vertices", "rods", "rotor_positions")
    #: saved from and loaded into ``meta``
    META = ("ground",)
    #: added after the first logs were written: a saved log may lack them
    OPTIONAL = ("vertices", "rods", "rotor_positions", "ground")

    def __post_init__(self) -> None:
        if self.vertices is None or self.rods is None or self.rotor_positions is None:
            default = VehicleParams()
            if self.vertices is None:
                self.vertices = default.vertices.copy()
            if self.rods is None:
                self.rods = np.array(default.rods, dtype=np.int64)
            if self.rotor_positions is None:
                self.rotor_positions = default.rotor_positions.copy()
        self.vertices = np.asarray(self.vertices, dtype=float).reshape(-1, 3)
        self.rods = np.asarray(self.rods, dtype=np.int64).reshape(-1, 2)
        self.rotor_positions = np.asarray(self.rotor_positions, dtype=float).reshape(-1, 3)

    @property
    def ground(self) -> bool:
        """Whether the world has a ground plane (the packed world's group 0)."""
        return bool(self.meta.get("ground", True))

    @property
    def n_trials(self) -> int:
        return int(self.status.shape[0])

    def packed_world(self) -> PackedWorld:
        """The trials' obstacles as a :class:`PackedWorld` (for SDF queries and plots)."""
        n_groups = int(self.world_groups.max()) + 1 if self.world_groups.size else 1
        return PackedWorld(self.world_kinds, self.world_groups, self.world_prims, n_groups,
                           0 if self.ground else -1)

    @property
    def status_names(self) -> list[str]:
        return [STATUS_NAMES[s] for s in self.status]

    def trial(self, b: int) -> SimLog:
        """The log of trial ``b`` alone (a batch of one)."""
        kw = {}
        for name in self.ARRAYS:
            if name in self.META:
                continue
            a = getattr(self, name)
            if name in self.SHARED:
                kw[name] = a
            elif name in self.PER_TRIAL:
                kw[name] = a[b : b + 1]
            else:
                kw[name] = a[:, b : b + 1]
        return SimLog(**kw, meta=dict(self.meta))

    def save(self, path) -> None:
        """Write the arrays (and the status names) to a compressed ``.npz``."""
        arrays = {name: np.asarray(getattr(self, name)) for name in self.ARRAYS}
        arrays["status_names"] = np.array(STATUS_NAMES)
        np.savez_compressed(path, **arrays)

    @classmethod
    def load(cls, path) -> SimLog:
        """Read a log written by :meth:`save` (older logs without the optional arrays too).

        Raises ``ValueError`` when the file is not a simulation log.
        """
        data = np.load(path)
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError("not a simulation log (a single array, not an .npz archive)")
        with data:
            files = set(data.files)
            missing = [n for n in cls.ARRAYS if n not in files and n not in cls.OPTIONAL]
            if missing:
                shown = ", ".join(missing[:4]) + (", ..." if len(missing) > 4 else "")
                raise ValueError(f"not a simulation log (no {shown})")
            kw = {n: data[n] for n in cls.ARRAYS if n in files and n not in cls.META}
            meta = {n: data[n].item() for n in cls.META if n in files}
        return cls(**kw, meta=meta)


def hover_state(vehicle: VehicleParams, position, yaw: float = 0.0, velocity=(0.0, 0.0, 0.0)):
    """A state row (17,) at ``position`` with motors at hover thrust."""
    x = np.zeros(STATE_SIZE)
    x[0:3] = position
    x[3:6] = velocity
    x[6] = math.cos(yaw / 2)
    x[9] = math.sin(yaw / 2)
    x[13:17] = vehicle.hover_thrust() / 4
    return x


def simulate(
    initial_state,
    reference,
    vehicle: VehicleParams | None = None,
    world: World | list | PackedWorld | None = None,
    controller: ControllerParams | None = None,
    contact: ContactParams | None = None,
    options: SimOptions | None = None,
    actuated: bool = True,
    sensors: SensorParams | None = None,
    estimator: EstimatorParams | None = None,
    seed: int = 0,
    first_trial: int = 0,
    initial_estimate=None,
    reflex: ReflexParams | None = None,
    path=None,
    field_params: FieldParams | None = None,
    known_points=None,
    max_known: int = 32,
) -> SimLog:
    """Run a batch of closed-loop trials.

    ``initial_state``: ``(B, 17)`` (or ``(17,)``) state rows, layout of
    :mod:`tactile_recovery.vehicle.dynamics`. ``reference``: ``(B, 7)`` (or ``(7,)``) rows
    ``[p0 (3), velocity (3), yaw]``: the position reference is ``p0 + velocity * t`` (a hover
    when the velocity is zero). ``world``: one :class:`World` for all trials, a list with one
    per trial, or an already packed world. The controller flies on the true state.
    ``actuated=False`` switches the motors off (zero thrust, the initial motor state
    ignored): a free body, for impact and drop experiments.

    ``estimator``: ``None`` flies on the true state; an :class:`EstimatorParams` flies the
    position and attitude loops on the filter's estimate and the rate loop on the gyroscope.
    ``sensors`` (default :class:`SensorParams`) are simulated either way and logged. Noise of
    trial ``k`` comes from ``(seed, first_trial + k)`` only. ``initial_estimate``: ``(B, 13)``
    rows ``[p, v, q, omega]`` to start the filter from (default: the true initial state).
    ``reflex``: the recovery reflex (Eq. 11; default none).

    ``path``: fly a path as a vector field instead (Eqs. 12-18): one
    :class:`~tactile_recovery.planning.paths.Path` (or packed array) for all trials or a list
    with one per trial; ``reference`` then only gives the initial yaw (column 6).
    ``field_params``: the field's gains and speed (default :class:`FieldParams`).
    ``known_points``: contact points known before the flight, ``(K, 3)`` for all trials or a
    list of ``(K_b, 3)``; after each reflex that succeeded its contact location joins its
    trial's points, up to ``max_known``.
    """
    vehicle = vehicle or VehicleParams()
    controller = controller or ControllerParams()
    contact = contact or ContactParams()
    options = options or SimOptions()
    sensors = sensors or SensorParams()
    reflex = reflex or ReflexParams()
    world = World() if world is None else world
    x = np.array(np.atleast_2d(initial_state), dtype=float)
    if x.shape[1] != STATE_SIZE:
        raise ValueError(f"initial_state: rows must have {STATE_SIZE} entries, got {x.shape[1]}")
    B = x.shape[0]
    ref = np.atleast_2d(np.asarray(reference, dtype=float))
    if ref.shape[1] != 7:
        raise ValueError(f"reference: rows must be [p0 (3), velocity (3), yaw], got {ref.shape[1]}")
    ref = np.broadcast_to(ref, (B, 7)).copy()  # writable: numba types readonly arrays apart
    if not (np.isfinite(x).all() and np.isfinite(ref).all()):
        raise ValueError("initial_state/reference: must be finite")
    q_norm = np.linalg.norm(x[:, 6:10], axis=1)
    if np.any(q_norm < 1e-9):
        raise ValueError("initial_state: quaternion must be non-zero")
    x[:, 6:10] /= q_norm[:, None]
    if not actuated:
        x[:, 13:17] = 0.0
    on_path = path is not None
    if on_path:
        plist = path if isinstance(path, (list, tuple)) else [path] * B
        if len(plist) != B:
            raise ValueError(f"path: one per trial expected ({B}), got {len(plist)}")
        paths = pack_paths(plist)
    else:
        paths = np.zeros((B, 1))
    fparams = field_params or FieldParams()
    if not (isinstance(max_known, (int, np.integer)) and 1 <= max_known <= 10_000):
        raise ValueError(f"max_known: must be an integer in [1, 10000], got {max_known!r}")
    known = np.zeros((B, max_known, 3))
    n_known = np.zeros(B, dtype=np.int64)
    if known_points is not None:
        klist = known_points if isinstance(known_points, list) else [known_points] * B
        if len(klist) != B:
            raise ValueError(f"known_points: one array per trial expected ({B}), got {len(klist)}")
        for b, kp in enumerate(klist):
            a = np.asarray(kp, dtype=float).reshape(-1, 3)
            if a.shape[0] > max_known or not np.isfinite(a).all():
                raise ValueError(f"known_points: at most {max_known} finite points per trial")
            known[b, : a.shape[0]] = a
            n_known[b] = a.shape[0]
    packed = world if isinstance(world, PackedWorld) else pack(world)
    kinds, groups, prims = packed.broadcast(B)
    va = VehicleArrays(vehicle)
    n_steps, log_every = options.n_steps, options.log_every
    sp = np.concatenate([sensors.as_array(options.dt, vehicle.n_vertices),
                         [options.disturbance_accel * math.sqrt(options.dt),
                          options.disturbance_angular * math.sqrt(options.dt)]])
    use_est = estimator is not None
    est = estimator or EstimatorParams()
    ep = est.as_array(options.dt, sensors)
    xe = np.empty((B, EST_SIZE))
    xe[:, 0:13] = x[:, 0:13]
    if initial_estimate is not None:
        xe[:] = np.broadcast_to(np.asarray(initial_estimate, dtype=float), (B, EST_SIZE))
        if not np.isfinite(xe).all():
            raise ValueError("initial_estimate: must be finite")
        xe[:, 6:10] /= np.linalg.norm(xe[:, 6:10], axis=1)[:, None]
    P = np.repeat(est.initial_covariance()[None], B, axis=0)
    rng = trial_seeds(seed, first_trial, B)
    T = -(-n_steps // log_every)
    V = va.vertices.shape[0]
    log_bytes = T * B * (8 * (STATE_SIZE + 14 + 48) + 3 + V * 26 + 1152 * options.log_covariance)
    if log_bytes > MAX_LOG_BYTES:
        raise ValueError(
            f"sim.log_rate: the log of {B} trials x {T} rows would take {log_bytes / 2**30:.1f} "
            f"GiB (limit {MAX_LOG_BYTES / 2**30:.0f}); lower sim.log_rate or the trial count"
        )
    L = dict(
        state=np.zeros((T, B, STATE_SIZE)),
        acc=np.zeros((T, B, 3)),
        rate=np.zeros((T, B, 3)),
        thrust=np.zeros((T, B)),
        fcmd=np.zeros((T, B, 4)),
        flags=np.zeros((T, B, V), dtype=np.uint8),
        vforce=np.zeros((T, B, V, 3)),
        force=np.zeros((T, B, 3)),
        status=np.zeros((T, B), dtype=np.int8),
        est=np.zeros((T, B, EST_SIZE)),
        pdiag=np.zeros((T, B, 12)),
        tact=np.zeros((T, B, V), dtype=np.uint8),
        gyro=np.zeros((T, B, 3)),
        accel=np.zeros((T, B, 3)),
        events=np.zeros((T, B), dtype=np.int16),
        jump=np.zeros((T, B, 6)),
        pfull=np.zeros((T, B, 12, 12) if options.log_covariance else (0, 1, 12, 12)),
        reflex=np.zeros((T, B), dtype=np.uint8),
        ref=np.zeros((T, B, 8)),
    )
    events = np.full((B, MAX_EVENTS, 13), np.nan)
    n_events = np.zeros(B, dtype=np.int64)
    status = np.zeros(B, dtype=np.int8)
    t_end = np.zeros(B)
    veh = (va.scalars(), va.inertia, va.inertia_inv, va.alloc, va.alloc_inv, va.thrust_min,
           va.thrust_max, va.vertices, va.rod_dirs)
    logs = (L["state"], L["acc"], L["rate"], L["thrust"], L["fcmd"], L["flags"], L["vforce"],
            L["force"], L["status"], L["est"], L["pdiag"], L["tact"], L["gyro"], L["accel"],
            L["events"], L["jump"], L["pfull"], L["reflex"], L["ref"])
    simulate_kernel(
        x, status, t_end, n_steps, options.dt, options.substeps, log_every, veh,
        (kinds, groups, prims, packed.n_groups), contact.as_array(), packed.ground_group,
        controller.as_array(vehicle.motor_time_constant + options.dt / 2), ref,
        options.bounds.copy(), options.end_on_ground_contact,
        actuated, use_est, sp, ep, reflex.as_array(options.dt), rng, xe, P, logs, events,
        n_events, (on_path, paths, fparams.as_array(), known, n_known),
    )
    S = L["state"]
    E = L["est"] if use_est else S[..., 0:EST_SIZE]  # without a filter: the truth
    return SimLog(
        time=np.arange(T) * log_every * options.dt,
        position=S[..., 0:3],
        velocity=S[..., 3:6],
        quaternion=S[..., 6:10],
        omega=S[..., 10:13],
        motor_thrust=S[..., 13:17],
        acc_cmd=L["acc"],
        rate_cmd=L["rate"],
        thrust_cmd=L["thrust"],
        motor_cmd=L["fcmd"],
        contact_flags=L["flags"],
        vertex_force=L["vforce"],
        contact_force=L["force"],
        row_status=L["status"],
        status=status,
        t_end=t_end,
        final_state=x,
        est_position=E[..., 0:3],
        est_velocity=E[..., 3:6],
        est_quaternion=E[..., 6:10],
        est_omega=E[..., 10:13],
        est_cov_diag=L["pdiag"] if use_est else np.zeros((T, B, 12)),
        tactile=L["tact"],
        gyro=L["gyro"],
        accel=L["accel"],
        contact_events=L["events"],
        jump=L["jump"],
        reflex_active=L["reflex"],
        reflex_events=events,
        n_reflex_events=n_events,
        ref_position=L["ref"][..., 0:3],
        ref_velocity=L["ref"][..., 3:6],
        ref_yaw=L["ref"][..., 6],
        ref_tau=L["ref"][..., 7],
        path=paths if on_path else np.zeros((B, 0)),
        known_points=known,
        n_known=n_known,
        world_kinds=kinds,
        world_groups=groups,
        world_prims=prims,
        meta={"dt": options.dt, "substeps": options.substeps, "log_rate": options.log_rate,
              "estimator": use_est, "seed": seed,
              "ground": packed.ground_group >= 0},
        est_cov=L["pfull"] if options.log_covariance else None,
        vertices=vehicle.vertices.copy(),
        rods=np.array(vehicle.rods, dtype=np.int64).reshape(-1, 2),
        rotor_positions=vehicle.rotor_positions.copy(),
    )
