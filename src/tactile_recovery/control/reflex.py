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

Triggers (the paper's section 6.1.2 baselines as docs/deviations.md reads them):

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

import numpy as np
from numba import njit

from ..parameters import block, param, record
from ..sensing.touch import specific_force_excess

TRIGGERS = ("none", "tactile", "accelerometer")
#: What flies the reflex: the recovery controller with a level retreat (docs/envelope.md),
#: or Eq. 11 and the cascade as printed.
RECOVERIES = ("upright", "paper")
AFTER = ("hold", "resume")
#: preset -> (estimator.collision_jump, reflex.trigger)
PRESETS = {
    "agnostic": (False, "none"),
    "accelerometer": (False, "accelerometer"),
    "tactile": (True, "tactile"),
}
MAX_EVENTS = 16
#: One reflex as the simulator records it (``SimLog.reflex_events``, (B, MAX_EVENTS)): the
#: trigger time, n_c, p_rec, the contact location (world), the touched vertices as bits, the
#: end time and the outcome (0 running, 1 settled, 2 timed out); NaN where no reflex was.
#: Thirteen float64 in a row, so a log saved before the fields had names loads by a view.
REFLEX_EVENT = np.dtype([("t", np.float64), ("n_c", np.float64, 3), ("p_rec", np.float64, 3),
                         ("location", np.float64, 3), ("vertices", np.float64),
                         ("t_end", np.float64), ("outcome", np.float64)])


def empty_events(n_trials: int) -> np.ndarray:
    """``(n_trials, MAX_EVENTS)`` reflex events, every field NaN."""
    events = np.zeros((n_trials, MAX_EVENTS), dtype=REFLEX_EVENT)
    events.view(np.float64)[:] = np.nan
    return events


@block("reflex")
class ReflexParams:
    """Reflex trigger, back-off and settling (SI units)."""

    trigger: str = param("none", "", "what starts the reflex", kind="choice", choices=TRIGGERS)
    accel_threshold: float = param(15.0, "m/s^2", "excess specific force that triggers the "
                                   "accelerometer reflex", lo=0, hi=1e4, lo_open=True)
    alpha_gain: float = param(1.0, "", "p_rec = p - alpha_gain sqrt(|v|) n_c (Eq. 11 has 1)",
                              lo=0, hi=100, lo_open=True)
    settle_speed: float = param(0.3, "m/s", "settled: speed below this ...",
                                lo=0, hi=100, lo_open=True)
    settle_tilt_deg: float = param(10.0, "deg", "... and tilt below this ...",
                                   lo=0, hi=90, lo_open=True, hi_open=True)
    settle_time: float = param(0.2, "s", "... for this long", lo=0, hi=100, lo_open=True)
    timeout: float = param(3.0, "s", "the reflex ends unsettled after this long",
                           lo=0, hi=3600, lo_open=True)
    after: str = param("hold", "", "hold p_rec afterwards, or resume the path", kind="choice",
                       choices=AFTER)
    level_retreat: bool = param(False, "", "a side contact backs off level (n_c's vertical "
                                "part dropped: a banked body tilts the rods, so a vertical "
                                "surface reads as partly above or below); false = Eq. 11 as "
                                "printed", kind="bool")
    min_height: float = param(0.0, "m", "p_rec is never lower than this (nor than the "
                              "vehicle at the trigger, if it was lower): a banked body's "
                              "upper rod can put Eq. 11's point in the ground; 0 = as printed",
                              lo=0, hi=1e4)
    recovery: str = param("upright", "", "what flies the reflex: \"upright\", the recovery "
                          "controller (upright, then the fall, then the position; a barrier "
                          "above the ground; implies level_retreat and keeps p_rec above the "
                          "ground), or \"paper\": Eq. 11 and the cascade as printed",
                          kind="choice", choices=RECOVERIES)
    side_retreat: bool = param(True, "", "with recovery = \"upright\": once the shell has "
                               "passed the plane of the contact (its centre a shell radius "
                               "beyond it: the vehicle went around a narrow obstacle), p_rec "
                               "is mirrored across that plane, so the retreat is on the side "
                               "the vehicle is on instead of back through the obstacle; "
                               "false = the point of Eq. 11 held", kind="bool")

    def record(self, dt: float) -> np.record:
        """What the reflex stage reads at control step ``dt``: the trigger's index in
        :data:`TRIGGERS`, the settle tilt as a cosine, times as step counts."""
        return record(
            trigger=TRIGGERS.index(self.trigger), accel_threshold=self.accel_threshold,
            alpha_gain=self.alpha_gain, settle_speed=self.settle_speed,
            cos_settle_tilt=math.cos(math.radians(self.settle_tilt_deg)),
            settle_steps=max(1, int(round(self.settle_time / dt))),
            timeout_steps=max(1, int(round(self.timeout / dt))),
            resume=self.after == "resume",
            level_retreat=self.level_retreat or self.recovery == "upright",
            min_height=self.min_height, recovery=RECOVERIES.index(self.recovery),
            side_retreat=self.side_retreat and self.recovery == "upright")


#: A reflex's state: running, holding ``p_rec`` afterwards, steps settled in a row and in
#: all, the recovery point, the direction toward the contact and the contact's location
#: (world, :func:`contact_location`). One rule for the
#: simulator's reflex stage and :class:`Reflex` (:func:`reflex_trigger`,
#: :func:`reflex_progress`).
REFLEX_STATE = np.dtype([
    ("reflex_on", np.bool_), ("holding", np.bool_),
    ("settle", np.int64), ("reflex_steps", np.int64),
    ("p_rec", np.float64, 3), ("n_c", np.float64, 3), ("location", np.float64, 3),
])
#: What :func:`reflex_progress` returns.
REFLEX_RUNNING, REFLEX_SETTLED, REFLEX_TIMEOUT = 0, 1, 2


# --- the reflex's equations, compiled: used by the simulator's loop and by :class:`Reflex` ---
@njit(cache=True, error_model="numpy", inline="always")
def add_rotated_rows(Re, rows, active, out):
    """``out += sum of Re @ rows[j]`` over the ``active`` rows (body vectors into world)."""
    for j in range(rows.shape[0]):
        if active[j]:
            for i in range(3):
                out[i] += Re[i, 0] * rows[j, 0] + Re[i, 1] * rows[j, 1] + Re[i, 2] * rows[j, 2]


@njit(cache=True, error_model="numpy", inline="always")
def tactile_direction(Re, rod_dirs, vertices, active, n_c):
    """Tactile trigger: ``n_c`` (unnormalised, world) = the sum of the touched vertices' rod
    directions rotated by ``Re`` (body -> world). Where those cancel -- both ends of one rod
    touched at once, a thin pole along the rod, which Eq. 11 as printed leaves without a
    direction -- the sum of the touched vertices' positions instead (from the centre toward
    the touched rod)."""
    for i in range(3):
        n_c[i] = 0.0
    add_rotated_rows(Re, rod_dirs, active, n_c)
    if n_c[0] * n_c[0] + n_c[1] * n_c[1] + n_c[2] * n_c[2] <= 1e-12:
        add_rotated_rows(Re, vertices, active, n_c)


@njit(cache=True, error_model="numpy", inline="always")
def accel_excess_direction(Re, accel, thrust_accel, threshold, n_c):
    """Accelerometer trigger: the measured specific force ``accel`` (body) departs from the
    commanded one (``thrust_accel`` along body z) by more than ``threshold``? Then ``n_c``
    (unnormalised, world) is opposite the excess. Returns whether it fired."""
    if specific_force_excess(accel, thrust_accel) <= threshold * threshold:
        return False
    e0, e1, e2 = accel[0], accel[1], accel[2] - thrust_accel
    for i in range(3):
        n_c[i] = -(Re[i, 0] * e0 + Re[i, 1] * e1 + Re[i, 2] * e2)
    return True


@njit(cache=True, error_model="numpy", inline="always")
def recovery_point(p, speed, n_c, alpha_gain, level, lowest, p_rec):
    """Eq. 11: normalise ``n_c`` in place and set ``p_rec = p - alpha_gain sqrt(speed) n_c``.
    With ``level`` a side contact (``|n_c,z|`` below its horizontal part) backs off level:
    ``n_c`` loses its vertical part first. ``p_rec`` is never lower than ``lowest`` (world
    z; ``-inf``: as printed), nor than ``p`` if that was lower. Returns False (nothing set)
    when ``n_c`` has no direction."""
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
    p_rec[2] = max(p_rec[2], min(p[2], lowest))
    return True


@njit(cache=True, error_model="numpy", inline="always")
def contact_location(p, Re, vertices, active, tactile, shell_radius, n_c, out):
    """Where the contact is (world): with ``tactile`` the mean of the ``active`` (touched)
    vertices, or -- no vertex known (``tactile`` false, e.g. the accelerometer trigger, or
    none active) -- the shell's edge along ``n_c``."""
    cnt = 0
    if tactile:
        for j in range(vertices.shape[0]):
            if active[j]:
                cnt += 1
    if cnt > 0:
        for i in range(3):
            out[i] = 0.0
        add_rotated_rows(Re, vertices, active, out)
        for i in range(3):
            out[i] = p[i] + out[i] / cnt
    else:
        for i in range(3):
            out[i] = p[i] + shell_radius * n_c[i]


@njit(cache=True, error_model="numpy", inline="always")
def settle_count(v, Re, settle_speed, cos_settle_tilt, count):
    """Steps in a row the vehicle has been settled: speed below ``settle_speed`` and tilt
    (body z against world z, ``Re[2, 2]``) below the settle tilt."""
    speed = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if speed < settle_speed and Re[2, 2] > cos_settle_tilt:
        return count + 1
    return 0


@njit(cache=True, error_model="numpy", inline="always")
def reflex_trigger(rs, rp, trigger, event, active, Re, rod_dirs, vertices, shell_radius, accel,
                   thrust_accel, p, speed, floor):
    """Start a reflex (Eq. 11) unless one is running: ``trigger`` 1 (tactile) fires on a
    contact ``event`` of the ``active`` vertices, 2 (accelerometer) on the specific force
    ``accel`` (body) departing from ``thrust_accel`` along body z. ``p``, ``speed``: the
    position estimate and the speed before the news. ``floor``: the lowest the centre may
    go (the ground plus the shell radius plus ``controller.floor_margin``; ``-inf`` if
    unknown), which the recovery controller's recovery point keeps above. ``rs.location``:
    where the contact is (:func:`contact_location`; the accelerometer knows no vertex).
    Returns whether it started."""
    if rs.reflex_on:
        return False
    fire = False
    if trigger == 1 and event:
        tactile_direction(Re, rod_dirs, vertices, active, rs.n_c)
        fire = True
    elif trigger == 2:
        fire = accel_excess_direction(Re, accel, thrust_accel, rp.accel_threshold, rs.n_c)
    lowest = rp.min_height if rp.min_height > 0.0 else -np.inf  # (0: Eq. 11 as printed)
    if rp.recovery == 0:  # the recovery controller: never into the ground
        lowest = max(lowest, floor)
    if fire and recovery_point(p, speed, rs.n_c, rp.alpha_gain, rp.level_retreat, lowest,
                               rs.p_rec):
        contact_location(p, Re, vertices, active, trigger == 1, shell_radius, rs.n_c,
                         rs.location)
        rs.reflex_on = True
        rs.holding = not rp.resume
        rs.settle = 0
        rs.reflex_steps = 0
        return True
    return False


@njit(cache=True, error_model="numpy", inline="always")
def retreat_side(rs, p, margin):
    """The retreat on the side the vehicle is on (``reflex.side_retreat``): a level retreat
    (``n_c`` horizontal) whose vehicle at ``p`` is more than ``margin`` (the shell radius)
    beyond the vertical plane through the contact's location facing ``n_c`` has gone around
    what it touched -- against a wall the shell cannot get there --, so flying back to
    ``p_rec`` would cross the obstacle: ``p_rec`` is mirrored across that plane and ``n_c``
    turned round (the retreat from the far side, Eq. 11's distance kept). Returns whether it
    turned."""
    if rs.n_c[2] != 0.0:
        return False
    beyond = (p[0] - rs.location[0]) * rs.n_c[0] + (p[1] - rs.location[1]) * rs.n_c[1]
    if not beyond > margin:  # (NaN: no position known)
        return False
    back = (rs.location[0] - rs.p_rec[0]) * rs.n_c[0] + (rs.location[1] - rs.p_rec[1]) * rs.n_c[1]
    for i in range(2):
        rs.p_rec[i] += 2.0 * back * rs.n_c[i]
        rs.n_c[i] = -rs.n_c[i]
    return True


@njit(cache=True, error_model="numpy", inline="always")
def reflex_progress(rs, rp, p, v, Re, margin):
    """One control step of a running reflex: with ``rp.side_retreat`` the retreat turns to the
    side the vehicle (at ``p``) is on (:func:`retreat_side`, ``margin`` the shell radius);
    count the steps settled (speed ``v`` and tilt below the settle thresholds) and in all;
    it ends settled after ``settle_steps`` in a row, or timed out. Returns
    :data:`REFLEX_SETTLED` or :data:`REFLEX_TIMEOUT` on the step it ends, else
    :data:`REFLEX_RUNNING`."""
    if not rs.reflex_on:
        return REFLEX_RUNNING
    if rp.side_retreat:
        retreat_side(rs, p, margin)
    rs.reflex_steps += 1
    rs.settle = settle_count(v, Re, rp.settle_speed, rp.cos_settle_tilt, rs.settle)
    settled = rs.settle >= rp.settle_steps
    if settled or rs.reflex_steps >= rp.timeout_steps:
        rs.reflex_on = False
        return REFLEX_SETTLED if settled else REFLEX_TIMEOUT
    return REFLEX_RUNNING


class Reflex:
    """The recovery reflex (Eq. 11) for one vehicle, for one's own loop; the simulator runs
    the same compiled functions in its batched loop.

    >>> reflex = Reflex(ReflexParams(trigger="tactile"), vehicle)
    >>> if reflex.trigger_tactile(p_est, speed_before, q_est, touched):   # a contact event
    ...     hold(reflex.p_rec)                                               # zero velocity
    >>> if reflex.active and reflex.step(v_est, q_est, dt, p_est):          # every step after
    ...     field.add_contact(reflex.location) if reflex.outcome == "settled" else None

    ``q_est``: the attitude estimate, quaternion ``[w, x, y, z]`` body -> world;
    ``speed_before``: the speed estimate before the step that brought the news (the
    collision speed).
    """

    def __init__(self, params: ReflexParams | None = None, vehicle=None):
        from ..vehicle.params import VehicleParams

        self.params = params or ReflexParams(trigger="tactile")
        veh = vehicle or VehicleParams()
        self._dt = 0.002
        self._rp = self.params.record(self._dt)
        self._vertices = np.ascontiguousarray(veh.vertices, dtype=float)
        self._rods = np.ascontiguousarray(veh.vertex_normals, dtype=float)
        self._shell = float(veh.shell_radius)
        self._state = np.zeros(1, dtype=REFLEX_STATE).view(np.recarray)
        self.outcome = None  # "settled" | "timeout" once a reflex has ended

    # the reflex's state (copies)
    active = property(lambda self: bool(self._state.reflex_on[0]))
    p_rec = property(lambda self: self._state.p_rec[0].copy())
    n_c = property(lambda self: self._state.n_c[0].copy())
    location = property(lambda self: self._state.location[0].copy())

    def _rot(self, q) -> np.ndarray:
        from ..math3d import quat_to_rotmat

        qa = np.asarray(q, dtype=float).reshape(-1)
        n = float(np.linalg.norm(qa)) if qa.shape == (4,) else 0.0
        if not (np.isfinite(qa).all() and n > 1e-9):
            raise ValueError(f"Reflex: the attitude must be a quaternion [w, x, y, z], got {q!r}")
        Re = np.empty((3, 3))
        quat_to_rotmat(qa / n, Re)
        return Re

    def _trigger(self, kind, p, speed, q, touched, accel, thrust_accel) -> bool:
        Re = self._rot(q)
        p = np.asarray(p, dtype=float)
        if not reflex_trigger(self._state[0], self._rp, kind, True, touched, Re, self._rods,
                              self._vertices, self._shell, accel, thrust_accel, p, float(speed),
                              -np.inf):
            return False
        self.outcome = None
        return True

    def trigger_tactile(self, p, speed_before, q, touched) -> bool:
        """A contact event on the ``touched`` vertices (bool per vertex): start the reflex
        (unless one is running). Returns whether it started; then ``p_rec``, ``n_c`` and
        ``location`` (the touched vertices' mean, world) are set."""
        active = np.asarray(touched, dtype=bool).reshape(-1)
        if active.shape != (self._vertices.shape[0],):
            raise ValueError(f"Reflex.trigger_tactile: touched must have one entry per vertex "
                             f"({self._vertices.shape[0]}), got {active.shape}")
        return self._trigger(1, p, speed_before, q, active, np.zeros(3), 0.0)

    def trigger_accelerometer(self, p, speed_before, q, accel, thrust, mass) -> bool:
        """The accelerometer trigger: ``accel`` the measured specific force (body), ``thrust``
        the commanded collective thrust (N) of the step before."""
        return self._trigger(2, p, speed_before, q, np.zeros(self._vertices.shape[0], dtype=bool),
                             np.asarray(accel, dtype=float), thrust / mass)

    def step(self, v, q, dt: float, p=None) -> bool:
        """One control step ``dt`` of a running reflex; returns True when it ends
        (``outcome``: "settled" after ``settle_time`` slow and level, else "timeout").
        ``p``: the position estimate, which ``side_retreat`` (on by default with the upright
        recovery) needs to turn the retreat to the side the vehicle is on (``p_rec`` and
        ``n_c`` then change); without it the retreat stays as triggered."""
        if not self.active:
            return False
        if dt != self._dt:
            if not (np.isfinite(dt) and dt > 0):
                raise ValueError(f"Reflex.step: dt must be a positive number, got {dt!r}")
            self._dt, self._rp = float(dt), self.params.record(float(dt))
        pa = np.full(3, np.nan) if p is None else np.asarray(p, dtype=float).reshape(-1)
        if pa.shape != (3,) or (p is not None and not np.isfinite(pa).all()):
            raise ValueError(f"Reflex.step: p must be a finite position [x, y, z], got {p!r}")
        outcome = reflex_progress(self._state[0], self._rp, pa, np.asarray(v, dtype=float),
                                  self._rot(q), self._shell)
        if outcome == REFLEX_RUNNING:
            return False
        self.outcome = "settled" if outcome == REFLEX_SETTLED else "timeout"
        return True
