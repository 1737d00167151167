"""Python entry points of the simulator: :func:`simulate` (whole trials, the :class:`SimLog`
it returns) and :class:`Batch` (one control step at a time)."""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass, field

import numba
import numpy as np

from .. import validate as V
from ..contact.model import ContactParams
from ..control.cascade import ControllerParams
from ..control.reflex import REFLEX_EVENT, ReflexParams, empty_events
from ..errors import ConfigError
from ..estimation.kf import EST_SIZE, HISTORY_SIZE, EstimatorParams, history_rows
from ..parameters import as_array, block, param, record
from ..planning.clearance import empty_meta
from ..planning.field import FieldParams, learn_points
from ..planning.paths import pack_paths
from ..sensing.sensors import SensorParams, trial_seeds
from ..vehicle.dynamics import MOTORS, OMEGA, POS, QUAT, STATE_SIZE, VEL, VehicleArrays
from ..vehicle.params import VehicleParams
from ..world.obstacles import PackedWorld, World, pack
from .faults import (FAULT_EVENT, FAULT_KINDS, MAX_FAULT_EVENTS, FaultParams, empty_fault_events,
                     kept_fault_events)
from .loop import (LOOP_STATE, RUNNING, STATUS_NAMES, LogArrays, ParamsKernel, RouteKernel,
                   TrialArrays, VehicleKernel, WorldKernel, init_kernel, simulate_kernel,
                   step_kernel, step_kernel_serial)

#: Largest log :func:`simulate` will allocate.
MAX_LOG_BYTES = 8 * 2**30
#: ``Batch.step`` runs a call of fewer drone-steps (trials x steps) than this on the calling
#: thread: waking the worker threads and waiting for them costs more than such a call's
#: work (measured per call, table2-wall on 2 cores: serial 1.07-1.32x faster at 4-32
#: trials x 1 step and at 1 trial x 16-64 steps, 0.59-0.73x as fast at 64-128 trials).
SERIAL_STEPS = 64


def _bounds(v, where: str) -> np.ndarray:
    b = np.array(V.matrix(v, where, 3, 2))
    if not np.all(b[0] < b[1]):
        raise ConfigError(f"{where}: must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] with "
                          "min < max")
    return b


@block("sim")
class SimOptions:
    """How the loop runs."""

    duration: float = param(3.0, "s", "simulated time of each trial, at least dt",
                            lo=0, hi=3600, lo_open=True)
    dt: float = param(0.002, "s", "control (and logging base) step; 2 ms = 500 Hz",
                      lo=0, hi=0.1, lo_open=True)
    substeps: int = param(4, "", "physics steps per control step", kind="int", lo=1, hi=1000)
    adaptive_substeps: bool = param(True, "", "one Heun step of dt for a control step in "
                                    "which no contact is possible (the step's broad phase: "
                                    "every obstacle farther from the centre than the shell "
                                    "radius plus the farthest the centre can travel in dt); "
                                    "false: always substeps", kind="bool")
    window_after_contact: float = param(
        0.0, "s", "end a trial this long after its first obstacle contact (as the metrics "
        "count it: a vertex touching anything but the ground, or the core; from the start of "
        "the log row it falls in), and a trial with none by duration less this at that time, "
        "so that every impact gets the same window; a whole number of log intervals less "
        "than duration; 0: every trial runs its duration", lo=0, hi=3600)
    log_rate: float = param(500.0, "Hz", "log rows per second; must divide the control "
                            "rate (a row aggregates the steps it covers)",
                            lo=0, hi=1e6, lo_open=True)
    end_on_ground_contact: bool = param(True, "", "end a trial when a shell vertex touches "
                                        "the ground", kind="bool")
    log_covariance: bool = param(False, "", "also log the filter's full covariance (T, B, "
                                 "12, 12) as SimLog.est_cov (Python only; not saved)",
                                 kind="bool", toml=False)
    disturbance_accel: float = param(0.0, "m/s^2/sqrt(Hz)", "white-noise gusts on the true "
                                     "vehicle's linear acceleration (a velocity kick each "
                                     "control step)", lo=0, hi=1000)
    disturbance_angular: float = param(0.0, "rad/s^2/sqrt(Hz)", "the same on its angular "
                                       "acceleration", lo=0, hi=1000)
    bounds: np.ndarray = param(np.array([[-100.0, -100.0, -10.0], [100.0, 100.0, 100.0]]),
                               "m", "the box [[xmin, ymin, zmin], [xmax, ymax, zmax]] the "
                               "centre must stay in", kind="custom", reader=_bounds,
                               range_text="min < max per axis")

    def check(self) -> None:
        if self.duration < self.dt:
            raise ConfigError(f"sim.duration: must be at least dt = {self.dt:g} s, "
                              f"got {self.duration}")
        rate = 1.0 / self.dt
        if self.log_rate > rate:
            raise ConfigError(f"sim.log_rate: at most the control rate {rate:g} Hz, "
                              f"got {self.log_rate:g}")
        ratio = rate / self.log_rate
        if abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ConfigError(
                f"sim.log_rate: {self.log_rate:g} Hz must divide the control rate {rate:g} Hz"
            )
        w = self.window_after_contact
        if w > 0.0:
            rows = w * self.log_rate  # the window in log rows: whole ones, so that it ends
            # at a row's end, the window's start being the start of a row (the loop)
            if rows < 1.0 - 1e-9 or abs(rows - round(rows)) > 1e-9 * rows or (
                    round(w / self.dt) >= self.n_steps):
                raise ConfigError(
                    f"sim.window_after_contact: must be 0 (no window) or a whole number of log "
                    f"intervals (1 / log_rate = {1.0 / self.log_rate:g} s) less than duration = "
                    f"{self.duration:g} s, got {w:g}")

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def log_every(self) -> int:
        return int(round(1.0 / (self.dt * self.log_rate)))

    def record(self, actuated: bool, use_estimator: bool) -> np.record:
        """What the loop reads: steps, the disturbance kicks' standard deviations per step."""
        return record(dt=self.dt, n_steps=self.n_steps,
                      window_steps=int(round(self.window_after_contact / self.dt)),
                      substeps=self.substeps,
                      adaptive=self.adaptive_substeps,
                      log_every=self.log_every, end_on_ground=self.end_on_ground_contact,
                      actuated=bool(actuated), use_estimator=bool(use_estimator),
                      kick_v=self.disturbance_accel * math.sqrt(self.dt),
                      kick_w=self.disturbance_angular * math.sqrt(self.dt))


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
    reflex_events: np.ndarray  # (B, E) control.reflex.REFLEX_EVENT: t, n_c, p_rec, location, ...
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
    #: (B, K) simulation.faults.FAULT_EVENT: every injected fault (t, kind, index, value);
    #: ``n_fault_events`` (B,) counts them (the first 64 are kept; K: the most any trial kept)
    fault_events: np.ndarray | None = None
    n_fault_events: np.ndarray | None = None
    #: (B, len(FAULT_KINDS)) every fault and detection counted per kind (none dropped)
    fault_counts: np.ndarray | None = None
    #: (B,) structured: what each trial drew for each ``[lo, hi]`` fault range, one field per
    #: range (``FaultParams.draws``: ``false_touch_rate``, ``motor_scale[0]``, ...); None
    #: without ranges
    fault_draws: np.ndarray | None = None

    ARRAYS = ("time", "position", "velocity", "quaternion", "omega", "motor_thrust", "acc_cmd",
              "rate_cmd", "thrust_cmd", "motor_cmd", "contact_flags", "vertex_force",
              "contact_force", "row_status", "status", "t_end", "final_state", "est_position",
              "est_velocity", "est_quaternion", "est_omega", "est_cov_diag", "tactile", "gyro",
              "accel", "contact_events", "jump", "reflex_active", "reflex_events",
              "n_reflex_events", "ref_position", "ref_velocity", "ref_yaw", "ref_tau", "path",
              "known_points", "n_known", "world_kinds", "world_groups", "world_prims",
              "vertices", "rods", "rotor_positions", "ground", "fault_events", "n_fault_events",
              "fault_counts", "fault_draws")
    #: per-trial arrays without a time axis
    PER_TRIAL = ("status", "t_end", "final_state", "reflex_events", "n_reflex_events", "path",
                 "known_points", "n_known", "world_kinds", "world_groups", "world_prims",
                 "fault_events", "n_fault_events", "fault_counts", "fault_draws")
    #: arrays shared by every trial (no trial axis)
    SHARED = ("time", "vertices", "rods", "rotor_positions")
    #: saved from and loaded into ``meta``
    META = ("ground",)
    #: added after the first logs were written: a saved log may lack them
    OPTIONAL = ("vertices", "rods", "rotor_positions", "ground", "fault_events",
                "n_fault_events", "fault_counts", "fault_draws")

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
        if self.fault_events is None:  # a log saved before faults existed: none injected
            self.fault_events = empty_fault_events(self.n_trials)
        if self.n_fault_events is None:
            self.n_fault_events = np.zeros(self.n_trials, dtype=np.int64)
        if self.fault_counts is None:
            self.fault_counts = np.zeros((self.n_trials, len(FAULT_KINDS)), dtype=np.int64)
        self.fault_events = np.asarray(self.fault_events).astype(FAULT_EVENT, copy=False)
        ev = np.asarray(self.reflex_events)
        if ev.dtype != REFLEX_EVENT:  # a log saved before the fields had names: (B, E, 13)
            self.reflex_events = np.ascontiguousarray(ev, dtype=np.float64).view(REFLEX_EVENT)[..., 0]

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

    def _view(self, rows: slice, trials: slice) -> SimLog:
        """A log of the rows ``rows`` of the trials ``trials`` (views of this one's arrays:
        time series by both, per-trial arrays by trial, shared ones whole but ``time``)."""
        kw = {}
        for name in self.ARRAYS:
            a = getattr(self, name)
            if name in self.META or a is None:  # (an optional array this log has not got)
                continue
            if name == "time":
                kw[name] = a[rows]
            elif name in self.SHARED:
                kw[name] = a
            elif name in self.PER_TRIAL:
                kw[name] = a[trials]
            else:
                kw[name] = a[rows, trials]
        if self.est_cov is not None:
            kw["est_cov"] = self.est_cov[rows, trials]
        return SimLog(**kw, meta=dict(self.meta))

    def trial(self, b: int) -> SimLog:
        """The log of trial ``b`` alone (a batch of one)."""
        return self._view(slice(None), slice(b, b + 1))

    def until(self, t: float) -> SimLog:
        """The log's rows up to time ``t`` (views; a row starting at ``t`` kept): e.g.
        ``log.until(log.t_end.max())`` drops the rows after every trial has ended (with
        ``sim.window_after_contact`` the log is sized for the longest window)."""
        k = int(np.searchsorted(self.time, t + 1e-12, side="right"))
        if k >= self.time.shape[0]:
            return self
        return self._view(slice(0, max(k, 1)), slice(None))

    def save(self, path) -> None:
        """Write the arrays (and the status names) to a compressed ``.npz``."""
        arrays = {name: np.asarray(getattr(self, name)) for name in self.ARRAYS
                  if getattr(self, name) is not None}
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
    x[POS] = position
    x[VEL] = velocity
    x[6] = math.cos(yaw / 2)
    x[9] = math.sin(yaw / 2)
    x[MOTORS] = vehicle.hover_thrust() / 4
    return x


def kernel_params(options, vehicle, controller, contact, sensors, estimator, reflex, field,
                  actuated: bool, use_estimator: bool, faults=None,
                  fault_draws=None) -> ParamsKernel:
    """Every parameter block's kernel record, at the control step ``options.dt`` (each in a
    one-element array; the faults' one per trial when ``fault_draws``, their ranges'
    draws, are given)."""
    return ParamsKernel(
        sim=as_array(options.record(actuated, use_estimator)), contact=as_array(contact.record()),
        controller=as_array(controller.record(vehicle.motor_time_constant + options.dt / 2,
                                              vehicle, options.dt)),
        sensors=as_array(sensors.record(options.dt)),
        estimator=as_array(estimator.record(options.dt, sensors)),
        reflex=as_array(reflex.record(options.dt)), field=as_array(field.record(vehicle,
                                                                                  controller)),
        faults=(faults or FaultParams()).records(options.dt, options.duration, fault_draws))


def vehicle_kernel(vehicle: VehicleParams, sensors: SensorParams,
                   faults: FaultParams | None = None) -> VehicleKernel:
    """The vehicle as the kernels read it, with the sensors' instrumented vertices and the
    faults' stuck and dead domes."""
    va = VehicleArrays(vehicle)
    instrumented = sensors.instrumented(vehicle.n_vertices)
    stuck, dead = (faults or FaultParams()).masks(instrumented)
    return VehicleKernel(as_array(va.record()), va.inertia, va.inertia_inv, va.alloc, va.alloc_inv,
                         va.thrust_min, va.thrust_max, va.vertices, va.rod_dirs,
                         instrumented, stuck, dead)


def trial_arrays(x, xe, P, rng, pr: ParamsKernel, n_vertices: int, known, known_meta,
                 n_known, hover_thrust: float, max_jitter_steps: int = 0) -> TrialArrays:
    """The per-trial arrays a batch carries from step to step, zero state (one row each);
    the outside command (controllers ``"rates"``, ``"acceleration"``) at
    ``[hover_thrust, 0, 0, 0]`` (a hover for ``"rates"`` with the hover thrust given, for
    ``"acceleration"`` with 0)."""
    B = x.shape[0]
    command = np.zeros((B, 4))
    command[:, 0] = hover_thrust
    V = n_vertices
    td = int(pr.sensors[0]["tactile_delay_steps"]) + 1
    # the motion-capture ring: a slot per step a pose can be in flight (latency + the most
    # jitter any trial can draw: the ring is the same for every batch of the scenario), each
    # the pose (7) and the step it was taken at (its stamp)
    md = int(pr.sensors[0]["mocap_delay_steps"]) + max(
        int(max_jitter_steps), int(pr.faults["jitter_steps"].max())) + 1
    return TrialArrays(
        x=x, xe=xe, P=P, rng=rng, loop=np.zeros(B, dtype=LOOP_STATE),
        status=np.zeros(B, dtype=np.int8), t_end=np.zeros(B), gyro=np.zeros((B, 3)),
        accel=np.zeros((B, 3)), command=command,
        tact_now=np.zeros((B, V), dtype=np.bool_), tact_ring=np.zeros((B, td, V), dtype=np.bool_),
        active=np.zeros((B, V), dtype=np.bool_), mocap_ring=np.zeros((B, md, 8)),
        mocap_due=np.zeros((B, md), dtype=np.bool_),
        pose_hist=np.zeros((B, history_rows(bool(pr.estimator[0]["stamped"]),
                                            int(pr.estimator[0]["delay_steps"]), md - 1),
                            HISTORY_SIZE)),
        vforce_sum=np.zeros((B, V, 3)),
        flags_max=np.zeros((B, V), dtype=np.int8),
        events=empty_events(B), n_events=np.zeros(B, dtype=np.int64),
        known=known, known_meta=known_meta, n_known=n_known,
        fault_events=np.empty((B, MAX_FAULT_EVENTS), dtype=FAULT_EVENT),  # kept_fault_events
        n_fault_events=np.zeros(B, dtype=np.int64),
        fault_counts=np.zeros((B, len(FAULT_KINDS)), dtype=np.int64),
        tact_on_steps=np.zeros((B, V), dtype=np.int64),
        tact_dropped=np.zeros((B, V), dtype=np.bool_),
        touch_set=np.zeros((B, V), dtype=np.bool_))


def log_arrays(T: int, B: int, V: int, covariance: bool = False) -> LogArrays:
    """An empty log of ``T`` rows for ``B`` trials of a ``V``-vertex vehicle."""
    return LogArrays(
        state=np.zeros((T, B, STATE_SIZE)), acc=np.zeros((T, B, 3)), rate=np.zeros((T, B, 3)),
        thrust=np.zeros((T, B)), fcmd=np.zeros((T, B, 4)),
        flags=np.zeros((T, B, V), dtype=np.uint8), vforce=np.zeros((T, B, V, 3)),
        force=np.zeros((T, B, 3)), status=np.zeros((T, B), dtype=np.int8),
        est=np.zeros((T, B, EST_SIZE)), pdiag=np.zeros((T, B, 12)),
        tact=np.zeros((T, B, V), dtype=np.uint8), gyro=np.zeros((T, B, 3)),
        accel=np.zeros((T, B, 3)), events=np.zeros((T, B), dtype=np.int16),
        jump=np.zeros((T, B, 6)),
        pfull=np.zeros((T, B, 12, 12) if covariance else (0, 1, 12, 12)),
        reflex=np.zeros((T, B), dtype=np.uint8), ref=np.zeros((T, B, 8)))


class LogBuffer:
    """Log memory kept from one :func:`simulate` call to the next (``log_buffer=``).

    A fresh log is fresh memory: on this project's 2-core virtual machine its pages cost more
    to fault in (about 440 MB/s) than the kernel takes to write them -- a fifth of a Table 2
    cell of 100 trials (83 MB at 250 Hz; docs/performance.md). A buffer hands the same arrays
    out again, zeroed, whenever the log's shape repeats (a new shape replaces them): for a
    loop of runs that reads each log before the next, such as a campaign's worker. The
    :class:`SimLog` of a run shares the buffer's memory, so it is overwritten by the next run
    through the same buffer -- copy what must outlive it."""

    def __init__(self) -> None:
        self._key = None
        self._arrays = None

    def arrays(self, T: int, B: int, V: int, covariance: bool = False) -> LogArrays:
        """Zeroed log arrays of ``T`` rows for ``B`` trials (:func:`log_arrays`)."""
        key = (T, B, V, covariance)
        if key != self._key:
            self._arrays, self._key = None, None  # (the old memory goes first)
            self._arrays, self._key = log_arrays(T, B, V, covariance), key
        else:
            for a in self._arrays:
                a.fill(0)
        return self._arrays


def check_log_size(options: SimOptions, vehicle: VehicleParams, n_trials: int,
                   log_rows: int | None = None) -> int:
    """The log's rows for ``n_trials`` (``log_rows``, or the whole run's); ``ValueError``
    in one line when the log would not fit in :data:`MAX_LOG_BYTES` -- checked before any
    per-trial work, so a request too large is refused at once whatever its size."""
    T = -(-options.n_steps // options.log_every) if log_rows is None else log_rows
    V = vehicle.n_vertices
    log_bytes = T * n_trials * (8 * (STATE_SIZE + 14 + 48) + 3 + V * 26
                                + 1152 * options.log_covariance)
    if log_bytes > MAX_LOG_BYTES:
        raise ValueError(
            f"sim.log_rate: the log of {n_trials} trials x {T} rows would take "
            f"{log_bytes / 2**30:.1f} GiB (limit {MAX_LOG_BYTES / 2**30:.0f}); lower "
            f"sim.log_rate or the trial count")
    return T


#: What :func:`_setup` builds: the parameters checked and every array a batch needs.
Setup = namedtuple("Setup", "options vehicle params vehicle_kernel world route trials rows "
                   "use_estimator fault_draws")


def _setup(initial_state, reference, vehicle, world, controller, contact, options, actuated,
           sensors, estimator, seed, first_trial, initial_estimate, reflex, path, field_params,
           known_points, max_known, log_rows=None, faults=None) -> Setup:
    """Check :func:`simulate`'s arguments and build the kernels' data (``log_rows``: the log's
    rows, default the whole run's)."""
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
    T = check_log_size(options, vehicle, B, log_rows)  # before any per-trial work
    ref = np.atleast_2d(np.asarray(reference, dtype=float))
    if ref.ndim != 2 or ref.shape[1] not in (7, 8):
        raise ValueError("reference: rows must be [p0 (3), velocity (3), yaw] or [p0, velocity, "
                         f"yaw, turn rate], got shape {ref.shape}")
    if ref.shape[1] == 7:  # no turn: a line
        ref = np.concatenate([ref, np.zeros((ref.shape[0], 1))], axis=1)
    ref = np.broadcast_to(ref, (B, 8)).copy()  # writable: numba types readonly arrays apart
    if not (np.isfinite(x).all() and np.isfinite(ref).all()):
        raise ValueError("initial_state/reference: must be finite")
    q_norm = np.linalg.norm(x[:, QUAT], axis=1)
    if np.any(q_norm < 1e-9):
        raise ValueError("initial_state: quaternion must be non-zero")
    x[:, QUAT] /= q_norm[:, None]
    if not actuated:
        x[:, MOTORS] = 0.0
    on_path = path is not None
    if on_path:
        plist = path if isinstance(path, (list, tuple)) else [path] * B
        if len(plist) != B:
            raise ValueError(f"path: one per trial expected ({B}), got {len(plist)}")
        paths = pack_paths(plist)
    else:
        paths = np.zeros((B, 1))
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
    if faults is not None and not isinstance(faults, FaultParams):
        raise TypeError(f"faults: a FaultParams, got {type(faults).__name__}")
    fault_draws = faults.draws(seed, first_trial, B) if faults is not None else None
    pr = kernel_params(options, vehicle, controller, contact, sensors,
                       estimator or EstimatorParams(), reflex, field_params or FieldParams(),
                       actuated, estimator is not None, faults, fault_draws)
    known_meta = empty_meta(B, max_known)
    if on_path:  # points known before the flight are learnt in their order
        for b in np.flatnonzero(n_known):
            learn_points(paths[b], known[b], known_meta[b], int(n_known[b]), pr.field[0])
    packed = world if isinstance(world, PackedWorld) else pack(world)
    kinds, groups, prims = packed.broadcast(B)
    use_est = estimator is not None
    est = estimator or EstimatorParams()
    xe = np.empty((B, EST_SIZE))
    xe[:, 0:13] = x[:, 0:13]
    if initial_estimate is not None:
        xe[:] = np.broadcast_to(np.asarray(initial_estimate, dtype=float), (B, EST_SIZE))
        if not np.isfinite(xe).all():
            raise ValueError("initial_estimate: must be finite")
        xe[:, QUAT] /= np.linalg.norm(xe[:, QUAT], axis=1)[:, None]
    V = vehicle.n_vertices
    veh = vehicle_kernel(vehicle, sensors, faults)
    wk = WorldKernel(kinds, groups, prims, packed.n_groups, packed.ground_group,
                     options.bounds.copy())
    route = RouteKernel(on_path, ref, paths)
    tr = trial_arrays(x, xe, np.repeat(est.initial_covariance()[None], B, axis=0),
                      trial_seeds(seed, first_trial, B), pr, V, known, known_meta, n_known,
                      vehicle.hover_thrust() if controller.type == "rates" else 0.0,
                      faults.max_jitter_steps(options.dt) if faults is not None else 0)
    return Setup(options, vehicle, pr, veh, wk, route, tr, T, use_est, fault_draws)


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
    faults: FaultParams | None = None,
    log_buffer: LogBuffer | None = None,
) -> SimLog:
    """Run a batch of closed-loop trials.

    ``initial_state``: ``(B, 17)`` (or ``(17,)``) state rows, layout of
    :mod:`tactile_recovery.vehicle.dynamics`. ``reference``: ``(B, 7)`` (or ``(7,)``) rows
    ``[p0 (3), velocity (3), yaw]``: the position reference is ``p0 + velocity * t`` (a hover
    when the velocity is zero); or ``(B, 8)`` rows with a turn rate ``w`` (rad/s, about world
    z, left positive) last: the reference turns at constant speed, its horizontal velocity
    and the yaw rotating at ``w`` (a coordinated turn, banked by the controller to
    ``atan(w |v| / g)``; :func:`~tactile_recovery.simulation.loop.turn_reference`). ``world``: one :class:`World` for all trials, a list with one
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

    ``faults``: sensor and motor faults to inject (:class:`~.faults.FaultParams`; default
    none); every injected one is in ``SimLog.fault_events``.

    ``log_buffer``: a :class:`LogBuffer` whose memory the log reuses (the returned log's
    arrays are then the buffer's until its next use); default a new log.
    """
    if log_buffer is not None and not isinstance(log_buffer, LogBuffer):
        raise TypeError(f"log_buffer: a LogBuffer, got {type(log_buffer).__name__}")
    su = _setup(initial_state, reference, vehicle, world, controller, contact, options,
                actuated, sensors, estimator, seed, first_trial, initial_estimate, reflex, path,
                field_params, known_points, max_known, faults=faults)
    options, vehicle = su.options, su.vehicle
    tr, T, log_every, use_est = su.trials, su.rows, options.log_every, su.use_estimator
    B = tr.x.shape[0]
    logs = (log_arrays if log_buffer is None else log_buffer.arrays)(
        T, B, vehicle.n_vertices, options.log_covariance)
    simulate_kernel(su.params, su.vehicle_kernel, su.world, su.route, tr, logs)
    L = logs._asdict()
    status, t_end, events, n_events = tr.status, tr.t_end, tr.events, tr.n_events
    x, paths, on_path, known, n_known = tr.x, su.route.paths, su.route.on_path, tr.known, tr.n_known
    kinds, groups, prims = su.world.kinds, su.world.groups, su.world.prims
    S = L["state"]
    E = L["est"] if use_est else S[..., 0:EST_SIZE]  # without a filter: the truth
    return SimLog(
        time=np.arange(T) * log_every * options.dt,
        position=S[..., POS],
        velocity=S[..., VEL],
        quaternion=S[..., QUAT],
        omega=S[..., OMEGA],
        motor_thrust=S[..., MOTORS],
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
        est_position=E[..., POS],
        est_velocity=E[..., VEL],
        est_quaternion=E[..., QUAT],
        est_omega=E[..., OMEGA],
        est_cov_diag=L["pdiag"] if use_est else np.zeros((T, B, 12)),
        tactile=L["tact"],
        gyro=L["gyro"],
        accel=L["accel"],
        contact_events=L["events"],
        jump=L["jump"],
        reflex_active=L["reflex"],
        reflex_events=events,
        n_reflex_events=n_events,
        fault_events=kept_fault_events(tr.fault_events, tr.n_fault_events),
        n_fault_events=tr.n_fault_events,
        fault_counts=tr.fault_counts,
        fault_draws=su.fault_draws,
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
              "ground": su.world.ground_group >= 0},
        est_cov=L["pfull"] if options.log_covariance else None,
        vertices=vehicle.vertices.copy(),
        rods=np.array(vehicle.rods, dtype=np.int64).reshape(-1, 2),
        rotor_positions=vehicle.rotor_positions.copy(),
    )


class Batch:
    """A batch of trials advanced one control step at a time, every trial together, by the
    same compiled stages as :func:`simulate` (bit-identical to it step for step), with the
    state kept in arrays between calls: for environments, fault injection and outer loops.

    >>> batch = Batch(x0, ref, vehicle, world, estimator=EstimatorParams(), reflex=reflex)
    >>> while batch.running.any():
    ...     batch.step()                  # one control step of every running trial
    ...     batch.state, batch.estimate   # (B, 17) true state, (B, 13) the filter's estimate
    ...     batch.last["tact"]            # what the step logged (row 0 of simulate's log)

    Takes :func:`simulate`'s arguments; ``options.duration`` is the trials' length (a trial
    completes after ``options.n_steps`` steps, or ``options.window_after_contact`` after its
    first obstacle contact). The arrays are the batch's own: read them,
    copy them before changing them.
    """

    def __init__(self, initial_state, reference, vehicle=None, world=None, controller=None,
                 contact=None, options=None, actuated: bool = True, sensors=None,
                 estimator=None, seed: int = 0, first_trial: int = 0, initial_estimate=None,
                 reflex=None, path=None, field_params=None, known_points=None,
                 max_known: int = 32, faults=None):
        self._su = _setup(initial_state, reference, vehicle, world, controller, contact,
                          options, actuated, sensors, estimator, seed, first_trial,
                          initial_estimate, reflex, path, field_params, known_points, max_known,
                          log_rows=1, faults=faults)
        su = self._su
        self._logs = log_arrays(1, su.trials.x.shape[0], su.vehicle.n_vertices, False)
        init_kernel(su.params, su.vehicle_kernel, su.route, su.trials)

    def step(self, n: int = 1) -> None:
        """Advance every running trial by ``n`` control steps (``last``: the last of them)."""
        n = int(n)
        if n < 1:
            raise ValueError(f"Batch.step: n must be a positive integer, got {n}")
        su = self._su
        if self.n_trials * n < SERIAL_STEPS:
            step_kernel_serial(n, su.params, su.vehicle_kernel, su.world, su.route, su.trials,
                               self._logs)
        else:
            step_kernel(n, 4 * numba.get_num_threads(), su.params, su.vehicle_kernel,
                        su.world, su.route, su.trials, self._logs)

    def replace(self, rows, other: "Batch") -> None:
        """Put the trials of ``other`` in place of the trials in ``rows`` (one of ``other``'s
        per row, in order), everything they carry: state, filter, reflex, sensors' delay
        lines, world, reference, path, fault draws, step count -- as if each row had been
        built with ``other``'s trial (stepped on, it flies that trial bit for bit). For
        resets: build ``other`` from the same scenario (``Scenario.batch(k, first)``).
        ``ValueError`` in one line when ``other`` is not a batch of the same kind (its
        parameters, vehicle, or any array's shape beyond the batch axis differ)."""
        rows = np.asarray(rows, dtype=np.int64).ravel()
        if rows.size == 0:
            return
        su, so = self._su, other._su
        B = self.n_trials
        if rows.size != other.n_trials or rows.min() < 0 or rows.max() >= B or (
                np.unique(rows).size != rows.size):
            raise ValueError(f"Batch.replace: {rows.size} distinct rows in [0, {B}) expected, "
                             f"one per trial of the other batch ({other.n_trials})")
        same = all(np.array_equal(getattr(su.params, f), getattr(so.params, f))
                   for f in su.params._fields if f != "faults")
        same = same and all(np.array_equal(a, b) for a, b in zip(su.vehicle_kernel,
                                                                  so.vehicle_kernel))
        per_trial = [(su.trials, so.trials), (su.world, so.world), (su.route, so.route)]
        pairs = [(getattr(a, f), getattr(b, f)) for a, b in per_trial for f in a._fields
                 if isinstance(getattr(a, f), np.ndarray) and getattr(a, f).ndim
                 and getattr(a, f).shape[0] == B and f != "bounds"]
        same = same and all(a.shape[1:] == b.shape[1:] and a.dtype == b.dtype for a, b in pairs)
        same = same and su.world.n_groups == so.world.n_groups and (
            su.route.on_path == so.route.on_path) and (
            su.world.ground_group == so.world.ground_group) and np.array_equal(
            su.world.bounds, so.world.bounds)
        faults_per_trial = su.fault_draws is not None  # ranges drawn: a record per trial
        same = same and (faults_per_trial or np.array_equal(su.params.faults, so.params.faults))
        if not same:
            raise ValueError("Batch.replace: the other batch is not of the same kind (build it "
                             "from the same scenario and parameters)")
        for a, b in pairs:
            a[rows] = b
        if faults_per_trial:
            su.params.faults[rows] = np.broadcast_to(so.params.faults, (rows.size,))
            su.fault_draws[rows] = so.fault_draws

    @property
    def n_trials(self) -> int:
        return int(self._su.trials.x.shape[0])

    @property
    def command(self) -> np.ndarray:
        """``(B, 4)`` the outside command: ``[thrust N, wx, wy, wz rad/s]`` for controller
        ``"rates"`` (it starts at the hover thrust), ``[ax, ay, az m/s^2, wz rad/s]`` (world
        acceleration, yaw rate) for ``"acceleration"`` (it starts at zero, a hover). Write
        into it between steps."""
        return self._su.trials.command

    @property
    def steps(self) -> np.ndarray:
        """``(B,)`` control steps each trial has taken."""
        return self._su.trials.loop["step"]

    @property
    def time(self) -> np.ndarray:
        """``(B,)`` each trial's simulated time, s."""
        return self.steps * self._su.options.dt

    @property
    def state(self) -> np.ndarray:
        """``(B, 17)`` the true states (vehicle.dynamics layout)."""
        return self._su.trials.x

    @property
    def estimate(self) -> np.ndarray:
        """``(B, 13)`` the filter's estimates ``[p, v, q, omega]`` (unused without one)."""
        return self._su.trials.xe

    @property
    def status(self) -> np.ndarray:
        """``(B,)`` status codes (:data:`~.loop.STATUS_NAMES`; 0 while running)."""
        return self._su.trials.status

    @property
    def running(self) -> np.ndarray:
        """``(B,)`` whether each trial is still running."""
        return self._su.trials.status == RUNNING

    @property
    def last(self) -> dict:
        """What the last step logged, per trial: :data:`~.loop.LOG_FIELDS` -> ``(B, ...)``."""
        return {k: v[0] for k, v in self._logs._asdict().items() if k != "pfull"}

    @property
    def reflex_events(self) -> np.ndarray:
        """``(B, MAX_EVENTS)`` the reflexes so far (``SimLog.reflex_events``)."""
        return self._su.trials.events
