"""The collision-aware Kalman filter (section 4.1) for one vehicle, for one's own loop.

The simulator's estimate stage runs the same compiled functions (:func:`~.kf.jump_start`,
:func:`~.kf.filter_predict`, :func:`~.kf.kf_update_rates`, :func:`~.kf.kf_update_pose_delayed`) on
every trial of its batch; this class holds one vehicle's state (its pending jump a
:data:`~.kf.JUMP_STATE` record) and scratch arrays around them. Frames as everywhere:
world z up, quaternion ``[w, x, y, z]`` body -> world, body rates.
"""

from __future__ import annotations

import numpy as np

from ..sensing.sensors import MAX_LATENCY, SensorParams
from ..vehicle.dynamics import OMEGA, POS, QUAT, VEL
from ..vehicle.params import VehicleParams
from .kf import (EST_SIZE, HISTORY_SIZE, JUMP_STATE, N_ERR, EstimatorParams, block_structured,
                 filter_predict, history_rows, jump_start, kf_update_pose_delayed,
                 kf_update_rates, pose_gate, pose_history_store)


def _vec(x, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.isfinite(a).all():
        raise ValueError(f"CollisionAwareFilter: {name} must be {n} finite numbers, got {x!r}")
    return a


class CollisionAwareFilter:
    """Error-state KF on position, velocity, attitude and body rates (Eqs. 6-10), with the
    impulse model's jump on a contact (Eq. 5).

    >>> f = CollisionAwareFilter(VehicleParams(), dt=0.002)
    >>> f.reset(position, quaternion)
    >>> # every control step, in this order (the simulator's):
    >>> dv, dw = f.contact(touched)          # if a touch sensor started to fire
    >>> f.predict(acc_cmd, rate_cmd)         # the previous step's commands
    >>> f.update_rates(gyro)                 # the gyroscope (params.gyro_update)
    >>> f.update_pose(p_mocap, q_mocap)      # if a motion-capture pose arrived

    ``params.collision_jump = False`` gives the collision-agnostic filter of the baselines
    (:meth:`contact` then predicts nothing); ``params.gyro_update = False`` the paper's,
    which propagates the attitude on rates predicted from the commands alone (Eq. 9;
    :meth:`update_rates` then changes nothing). ``sensors`` sets the motion-capture and
    gyroscope noise, and its latency the age of a pose given without one
    (``params.mocap_delay``'s default): each pose is compared with the estimate of the time
    it was taken, as the simulator's loop does -- call :meth:`update_pose` in the step the
    pose arrives, with its ``age`` when it carries a stamp.
    ``P`` (12 x 12, error state ``[dp, dv, dtheta, domega]``) may be read and set; it keeps
    the filter's block structure (``kf.COVARIANCE_BLOCKS``: each axis' position with its
    velocity, the attitude with the rates), and one set outside it is refused.
    """

    def __init__(self, vehicle: VehicleParams | None = None, params: EstimatorParams | None = None,
                 sensors: SensorParams | None = None, dt: float = 0.002):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"CollisionAwareFilter: dt must be a positive number, got {dt!r}")
        self.vehicle = vehicle or VehicleParams()
        self.params = params or EstimatorParams()
        self.dt = float(dt)
        self._ep = self.params.record(self.dt, sensors or SensorParams())
        self._vertices = np.ascontiguousarray(self.vehicle.vertices, dtype=float)
        self._rods = np.ascontiguousarray(self.vehicle.vertex_normals, dtype=float)
        self._inertia_inv = np.linalg.inv(self.vehicle.inertia)
        self.x = np.zeros(EST_SIZE)
        self.x[6] = 1.0
        self.P = self.params.initial_covariance()
        self._T = np.empty((N_ERR, N_ERR))
        self._S, self._K, self._dx = np.empty((6, 6)), np.empty((N_ERR, 6)), np.empty(N_ERR)
        self._R = np.empty((3, 3))
        self._w, self._dw_world = np.empty(3), np.empty(3)
        self._jump = np.zeros(1, dtype=JUMP_STATE).view(np.recarray)
        # the estimate of the last control steps (kf.pose_history_store): as far back as the
        # oldest pose it takes
        self._hist = np.zeros((history_rows(self.params.mocap_stamped, self._ep.delay_steps,
                                            int(round(MAX_LATENCY / self.dt))), HISTORY_SIZE))
        self._zd = np.empty(7)
        self._step, self._stored, self._began = 0, False, 0
        self.last_nis = float("nan")
        self._rejected = 0  # poses the gate rejected in a row (params.mocap_max_rejected)

    # the estimate (views of the state vector)
    position = property(lambda self: self.x[POS].copy())
    velocity = property(lambda self: self.x[VEL].copy())
    quaternion = property(lambda self: self.x[QUAT].copy())
    omega = property(lambda self: self.x[OMEGA].copy())

    def reset(self, position, quaternion=(1.0, 0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
              omega=(0.0, 0.0, 0.0)) -> None:
        """Start from this state with the initial covariance (``params.initial_std``)."""
        q = _vec(quaternion, 4, "quaternion")
        self.x[POS] = _vec(position, 3, "position")
        self.x[VEL] = _vec(velocity, 3, "velocity")
        self.x[QUAT] = q / np.linalg.norm(q)
        self.x[OMEGA] = _vec(omega, 3, "omega")
        self.P[:] = self.params.initial_covariance()
        self._jump.ramp_left[0] = 0
        self._rejected = 0
        self._step, self._stored, self._began = 0, False, 0

    def predict(self, acc_cmd, rate_cmd) -> None:
        """One step of ``dt`` (Eqs. 6-10) on the previous step's commands: the world-frame
        acceleration and the body-rate command; a pending contact jump applies its share."""
        self._check_covariance()
        self._store()  # the step that ends (the loop keeps it before any pose of its own)
        self._step += 1
        self._stored = False
        filter_predict(self.x, self.P, self._jump[0], _vec(acc_cmd, 3, "acc_cmd"),
                       _vec(rate_cmd, 3, "rate_cmd"), self._ep, self.dt, self._T)

    def update_rates(self, gyro) -> float:
        """Gyroscope update on a body-rate reading (rad/s, body frame), every control step
        after :meth:`predict`, as the simulator's loop does; through the covariance it
        corrects the attitude too. Returns the normalised innovation squared (3 dof);
        NaN, and nothing changed, when ``params.gyro_update`` is off."""
        w = _vec(gyro, 3, "gyro")
        if not self._ep.gyro_update:
            return float("nan")
        self._check_covariance()
        return float(kf_update_rates(self.x, self.P, w, self._ep, self._S, self._K, self._dx,
                                     self._T))

    def update_pose(self, position, quaternion, reflex_active: bool = False,
                    age: float | None = None) -> bool:
        """Motion-capture update on a pose. Returns False when ``params.mocap_gate`` rejected
        it as an outlier (``last_nis`` holds its normalised innovation squared); after
        ``params.mocap_max_rejected`` rejected in a row, while a contact's predicted jump is
        under way, or while the caller's reflex runs (``reflex_active``: pass
        ``Reflex.active``; unless ``params.mocap_gate_in_reflex``), a pose is accepted
        whatever its NIS, as in the simulator's loop. ``age`` (s, in ``[0, MAX_LATENCY]``):
        how long ago the pose was taken (now minus its stamp), used when
        ``params.mocap_stamped``; without it, or unstamped, the pose is taken to be
        ``params.mocap_delay`` old (the sensors' latency by default). It is compared with
        the estimate of that time, at most as far back as the last :meth:`reset`
        (:func:`~.kf.kf_update_pose_delayed`)."""
        z = np.concatenate([_vec(position, 3, "position"), _vec(quaternion, 4, "quaternion")])
        steps = int(self._ep.delay_steps)
        if age is not None:
            a = float(age)
            if not (np.isfinite(a) and 0.0 <= a <= MAX_LATENCY):
                raise ValueError(f"CollisionAwareFilter.update_pose: age must be in "
                                 f"[0, {MAX_LATENCY}] s, got {age!r}")
            if self.params.mocap_stamped:  # (an unstamped filter takes every pose as
                steps = int(round(a / self.dt))  # mocap_delay old, as the loop does)
        self._check_covariance()
        gate, _ = pose_gate(self._ep, self._rejected, self._jump.ramp_left[0] > 0,
                            bool(reflex_active))
        self._store()
        nis = float(kf_update_pose_delayed(self.x, self.P, z, self._hist, self._step, steps,
                                           self._began, self._ep, self._S, self._K, self._dx,
                                           self._zd, self._R, gate))
        self.last_nis = abs(nis)
        self._rejected = 0 if nis >= 0.0 else self._rejected + 1
        return nis >= 0.0

    def _store(self) -> None:
        """This step's estimate into the history, once, before any pose of the step."""
        if not self._stored and self._hist.shape[0] > 1:
            pose_history_store(self._hist, self._step, self.x)
        self._stored = True

    def _check_covariance(self) -> None:
        P = self.P
        if not (isinstance(P, np.ndarray) and P.dtype == np.float64 and P.flags.c_contiguous
                and block_structured(P)):
            raise ValueError("CollisionAwareFilter: P must be a 12 x 12 float array, zero "
                             "outside the filter's blocks (kf.COVARIANCE_BLOCKS: each axis' "
                             "position with its velocity, the attitude with the rates)")

    def contact(self, touched, latency_steps: int = 0):
        """A contact event: the ``touched`` vertices (bool, one per vertex) started to fire.
        Predicts the jump of velocity (world) and body rates (Eq. 5) from the current
        estimate and spreads it over the next ``params.jump_duration``; ``latency_steps``:
        steps the news is late (their shares of the jump come at once). Returns
        ``(dv, dw_body)``; zeros for the collision-agnostic filter."""
        active = np.asarray(touched, dtype=bool).reshape(-1)
        if active.shape != (self._vertices.shape[0],):
            raise ValueError(f"CollisionAwareFilter.contact: touched must have one entry per "
                             f"vertex ({self._vertices.shape[0]}), got {active.shape}")
        if not self._ep.collision_jump:
            return np.zeros(3), np.zeros(3)
        js = self._jump[0]
        jump_start(js, self.x, active, self._vertices, self._rods, self.vehicle.mass,
                   self._inertia_inv, self._ep, int(latency_steps), self._R, self._w,
                   self._dw_world)
        # the step the contact began, as the loop counts it: the news is a step plus the
        # latency late, and this step (predict comes next) is self._step + 1
        self._began = self._step - int(latency_steps)
        return js.dv.copy(), js.dw_body.copy()
