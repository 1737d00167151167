"""The recovery reflex (paper section 4.2.1, Eq. 11) and the three controller presets.

On a trigger the position reference jumps to ``p_rec = p - alpha n_c`` with
``alpha = alpha_gain * sqrt(|v|)`` (Eq. 11; ``p`` the controller's position estimate at the
trigger, ``|v|`` its speed estimate just before the step that brought the news, i.e. the
collision speed rather than a velocity the collision jump has begun to reverse) and
``n_c`` the direction from the vehicle toward the contact, and is held, with zero velocity
reference, until the vehicle has settled: speed below ``settle_speed`` and
tilt below ``settle_tilt_deg`` for ``settle_time`` (or ``timeout`` passed). Then the reflex
ends and is reported (time, touched vertices, contact location); with ``after = "hold"``
the reference stays at ``p_rec``, with ``"resume"`` control returns to the path. With
``level_retreat`` a side contact (``|n_c,z|`` below its horizontal part) backs off level:
``n_c`` loses its vertical part (the one reported).

Triggers (SPEC section 2):

* ``"tactile"``: a contact event -- any instrumented vertex's signal rising (after the
  sensors' latency); ``n_c`` is the mean of the touched vertices' rod directions.
* ``"accelerometer"``: the measured specific force departs from the commanded one
  (collective thrust along body z) by more than ``accel_threshold``; ``n_c`` is opposite
  the measured excess.
* ``"none"``: no reflex.

Presets (:data:`PRESETS`): ``agnostic`` (the collision-agnostic filter, no reflex),
``accelerometer`` (agnostic filter, accelerometer-triggered reflex), ``tactile``
(collision-inclusive filter, tactile-triggered reflex: the paper's method).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .._checks import require_finite

TRIGGERS = ("none", "tactile", "accelerometer")
AFTER = ("hold", "resume")
#: preset -> (estimator.collision_jump, reflex.trigger)
PRESETS = {
    "agnostic": (False, "none"),
    "accelerometer": (False, "accelerometer"),
    "tactile": (True, "tactile"),
}
MAX_EVENTS = 16


@dataclass
class ReflexParams:
    """Reflex trigger, back-off and settling (SI units)."""

    trigger: str = "none"
    #: Excess specific force that triggers the accelerometer reflex, m/s^2.
    accel_threshold: float = 15.0
    #: alpha = alpha_gain * sqrt(|v|) (Eq. 11 has 1).
    alpha_gain: float = 1.0
    settle_speed: float = 0.3
    settle_tilt_deg: float = 10.0
    settle_time: float = 0.2
    timeout: float = 3.0
    after: str = "hold"
    #: A side contact (``n_c`` more horizontal than vertical) backs off level, ``n_c`` with
    #: its vertical part dropped: a banked body tilts the rods' directions, so a vertical
    #: surface reads as partly above or below and Eq. 11 would climb or dive (by up to
    #: ``alpha``, 2 m at 4 m/s). False = Eq. 11 as printed.
    level_retreat: bool = False

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if self.trigger not in TRIGGERS:
            raise ValueError(f"reflex.trigger: {self.trigger!r} is not one of {list(TRIGGERS)}")
        if self.after not in AFTER:
            raise ValueError(f"reflex.after: {self.after!r} is not one of {list(AFTER)}")
        require_finite(self, "reflex", positive=("accel_threshold", "alpha_gain", "settle_speed",
                                                 "settle_time", "timeout"))
        if not isinstance(self.level_retreat, (bool, np.bool_)):
            raise ValueError(f"reflex.level_retreat: must be true or false, got {self.level_retreat!r}")
        if not 0 < self.settle_tilt_deg < 90:
            raise ValueError(f"reflex.settle_tilt_deg: must be in (0, 90), got {self.settle_tilt_deg}")

    def as_array(self, dt: float) -> np.ndarray:
        """``[trigger, accel_thr, alpha_gain, settle_speed, cos(settle_tilt), settle_steps,
        timeout_steps, resume, level_retreat]``."""
        return np.array([
            TRIGGERS.index(self.trigger), self.accel_threshold, self.alpha_gain,
            self.settle_speed, math.cos(math.radians(self.settle_tilt_deg)),
            max(1, round(self.settle_time / dt)), max(1, round(self.timeout / dt)),
            1.0 if self.after == "resume" else 0.0,
            1.0 if self.level_retreat else 0.0,
        ])


# --- the reflex's equations, compiled: used by the simulator's loop and by :class:`Reflex` ---
@njit(cache=True, error_model="numpy", inline="always")
def tactile_direction(Re, rod_dirs, active, n_c):
    """Tactile trigger: ``n_c`` (unnormalised, world) = the sum of the touched vertices' rod
    directions rotated by ``Re`` (body -> world)."""
    for i in range(3):
        n_c[i] = 0.0
    for j in range(rod_dirs.shape[0]):
        if active[j]:
            for i in range(3):
                n_c[i] += Re[i, 0] * rod_dirs[j, 0] + Re[i, 1] * rod_dirs[j, 1] + Re[i, 2] * rod_dirs[j, 2]


@njit(cache=True, error_model="numpy", inline="always")
def accel_excess_direction(Re, accel, thrust_accel, threshold, n_c):
    """Accelerometer trigger: the measured specific force ``accel`` (body) departs from the
    commanded one (``thrust_accel`` along body z) by more than ``threshold``? Then ``n_c``
    (unnormalised, world) is opposite the excess. Returns whether it fired."""
    e0, e1, e2 = accel[0], accel[1], accel[2] - thrust_accel
    if e0 * e0 + e1 * e1 + e2 * e2 <= threshold * threshold:
        return False
    for i in range(3):
        n_c[i] = -(Re[i, 0] * e0 + Re[i, 1] * e1 + Re[i, 2] * e2)
    return True


@njit(cache=True, error_model="numpy", inline="always")
def recovery_point(p, speed, n_c, alpha_gain, level, p_rec):
    """Eq. 11: normalise ``n_c`` in place and set ``p_rec = p - alpha_gain sqrt(speed) n_c``.
    With ``level`` a side contact (``|n_c,z|`` below its horizontal part) backs off level:
    ``n_c`` loses its vertical part first. Returns False (nothing set) when ``n_c`` has no
    direction."""
    nn = np.sqrt(n_c[0] * n_c[0] + n_c[1] * n_c[1] + n_c[2] * n_c[2])
    if nn <= 1e-9:
        return False
    alpha = alpha_gain * np.sqrt(speed)
    for i in range(3):
        n_c[i] /= nn
    nh = np.sqrt(n_c[0] * n_c[0] + n_c[1] * n_c[1])
    if level and abs(n_c[2]) < nh:
        n_c[0] /= nh
        n_c[1] /= nh
        n_c[2] = 0.0
    for i in range(3):
        p_rec[i] = p[i] - alpha * n_c[i]
    return True


@njit(cache=True, error_model="numpy", inline="always")
def contact_location(p, Re, vertices, active, shell_radius, n_c, out):
    """Where the contact is (world): the mean of the touched vertices, or -- no vertex known,
    e.g. the accelerometer trigger -- the shell's edge along ``n_c``."""
    cnt = 0
    for j in range(vertices.shape[0]):
        if active[j]:
            cnt += 1
    for i in range(3):
        loc = 0.0
        if cnt > 0:
            for j in range(vertices.shape[0]):
                if active[j]:
                    loc += Re[i, 0] * vertices[j, 0] + Re[i, 1] * vertices[j, 1] + Re[i, 2] * vertices[j, 2]
            out[i] = p[i] + loc / cnt
        else:
            out[i] = p[i] + shell_radius * n_c[i]


@njit(cache=True, error_model="numpy", inline="always")
def settle_count(v, Re, settle_speed, cos_settle_tilt, count):
    """Steps in a row the vehicle has been settled: speed below ``settle_speed`` and tilt
    (body z against world z, ``Re[2, 2]``) below the settle tilt."""
    speed = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if speed < settle_speed and Re[2, 2] > cos_settle_tilt:
        return count + 1
    return 0


class Reflex:
    """The recovery reflex (Eq. 11) for one vehicle, for one's own loop; the simulator runs
    the same compiled functions in its batched loop.

    >>> reflex = Reflex(ReflexParams(trigger="tactile"), vehicle)
    >>> if reflex.trigger_tactile(p_est, speed_before, q_est, touched):   # a contact event
    ...     hold(reflex.p_rec)                                               # zero velocity
    >>> if reflex.active and reflex.step(v_est, q_est, dt):                 # every step after
    ...     field.add_contact(reflex.location) if reflex.outcome == "settled" else None

    ``q_est``: the attitude estimate, quaternion ``[w, x, y, z]`` body -> world;
    ``speed_before``: the speed estimate before the step that brought the news (the
    collision speed).
    """

    def __init__(self, params: ReflexParams | None = None, vehicle=None):
        from ..vehicle.params import VehicleParams

        self.params = params or ReflexParams(trigger="tactile")
        veh = vehicle or VehicleParams()
        self._vertices = np.ascontiguousarray(veh.vertices, dtype=float)
        self._rods = np.ascontiguousarray(veh.vertex_normals, dtype=float)
        self._shell = float(veh.shell_radius)
        self.active = False
        self.p_rec = np.zeros(3)
        self.n_c = np.zeros(3)
        self.location = np.zeros(3)
        self.outcome = None  # "settled" | "timeout" once a reflex has ended
        self._settle = 0
        self._steps = 0

    def _start(self, p, speed, Re, touched) -> bool:
        if not recovery_point(np.asarray(p, dtype=float), float(speed), self.n_c,
                              self.params.alpha_gain, bool(self.params.level_retreat), self.p_rec):
            return False
        contact_location(np.asarray(p, dtype=float), Re, self._vertices, touched, self._shell,
                         self.n_c, self.location)
        self.active, self.outcome, self._settle, self._steps = True, None, 0, 0
        return True

    def _rot(self, q) -> np.ndarray:
        from ..math3d import quat_to_rotmat

        qa = np.asarray(q, dtype=float).reshape(-1)
        n = float(np.linalg.norm(qa)) if qa.shape == (4,) else 0.0
        if not (np.isfinite(qa).all() and n > 1e-9):
            raise ValueError(f"Reflex: the attitude must be a quaternion [w, x, y, z], got {q!r}")
        Re = np.empty((3, 3))
        quat_to_rotmat(qa / n, Re)
        return Re

    def trigger_tactile(self, p, speed_before, q, touched) -> bool:
        """A contact event on the ``touched`` vertices (bool per vertex): start the reflex
        (unless one is running). Returns whether it started; then ``p_rec``, ``n_c`` and
        ``location`` (the touched vertices' mean, world) are set."""
        if self.active:
            return False
        Re = self._rot(q)
        active = np.asarray(touched, dtype=bool).reshape(-1)
        if active.shape != (self._vertices.shape[0],):
            raise ValueError(f"Reflex.trigger_tactile: touched must have one entry per vertex "
                             f"({self._vertices.shape[0]}), got {active.shape}")
        tactile_direction(Re, self._rods, active, self.n_c)
        return self._start(p, speed_before, Re, active)

    def trigger_accelerometer(self, p, speed_before, q, accel, thrust, mass) -> bool:
        """The accelerometer trigger: ``accel`` the measured specific force (body), ``thrust``
        the commanded collective thrust (N) of the step before."""
        if self.active:
            return False
        Re = self._rot(q)
        if not accel_excess_direction(Re, np.asarray(accel, dtype=float), thrust / mass,
                                      self.params.accel_threshold, self.n_c):
            return False
        return self._start(p, speed_before, Re, np.zeros(self._vertices.shape[0], dtype=bool))

    def step(self, v, q, dt: float) -> bool:
        """One control step of a running reflex; returns True when it ends (``outcome``:
        "settled" after ``settle_time`` slow and level, else "timeout")."""
        if not self.active:
            return False
        Re = self._rot(q)
        self._steps += 1
        self._settle = settle_count(np.asarray(v, dtype=float), Re, self.params.settle_speed,
                                    math.cos(math.radians(self.params.settle_tilt_deg)),
                                    self._settle)
        # the loop's counts (ReflexParams.as_array): steps slow and level, steps in all
        settled = self._settle >= max(1, round(self.params.settle_time / dt))
        if settled or self._steps >= max(1, round(self.params.timeout / dt)):
            self.active = False
            self.outcome = "settled" if settled else "timeout"
            return True
        return False
