"""The path as a vector field (paper section 4.2.2, Eqs. 12-18), compiled.

``field.model`` picks the field: ``"clearance"`` (the default; :mod:`.clearance`,
docs/field.md) or ``"paper"``, Eqs. 12-18 as printed:

* :func:`~tactile_recovery.planning.nearest.nearest_tau` (Eqs. 12-13, in
  :mod:`.nearest`, re-exported here): ``n`` uniform samples, the nearest by brute force,
  then ``i`` Newton steps on ``tau`` (clamped on open paths, wrapped on closed ones).
* :func:`field_eval` (Eqs. 14-15): ``g(x) = v_GF [kp (h - x) + kv / d h' + sum_j
  g_collision,j]_norm`` with ``d = |h - x|`` and the repulsion of each known contact point
  ``kc (x - c_j) / |x - c_j|^3`` projected onto the plane normal to the field's direction
  without repulsion (Eq. 14).
* :func:`reference_step` (Eqs. 16-18): the reference ``p_des`` integrated along the field at
  the control rate, ``v_des = g``, yaw along ``v_des``.

The paper model's singular cases (docs/deviations.md), never NaN:

* on the path (``d -> 0``): the bracket is evaluated multiplied by ``d`` (same direction),
  ``kp (h - x) d + kv h' + d sum_j g_j``, whose limit is the tangent ``kv h'``; with a
  ``tangent_floor`` ``d_min > 0`` the tangent term is ``kv / max(d, d_min) h'`` and the
  bracket is multiplied by ``max(d, d_min)`` instead (finite without a limit);
* the end of an open path: once the nearest point is ``h(1)`` the tangent term is dropped
  (no spurious equilibrium past the end) and the speed falls linearly over the last
  ``stop_distance`` of path (remaining arc ``(1 - tau) |h'|`` plus the distance to the path),
  so the vehicle arrives at ``h(1)`` and hovers there;
* a contact point straight ahead (``x - c_j`` along the direction, so the projection
  vanishes): a push up (the paper escapes concave traps "using its vertical mobility"),
  blended in smoothly as the projection falls below ``tie_fraction`` of the repulsion; if
  the direction itself is vertical, the push is along world x projected likewise;
* a zero-norm sum: the field without repulsion; if that is zero too (a degenerate path), a
  zero field;
* ``x`` exactly at a contact point: that point is skipped.

Deviations from the print, documented in docs/field.md: the reference is integrated with
Heun's method by default (``integrator = "euler"`` is Eq. 16 as printed: forward Euler drifts
outward on curved paths, about a centimetre at 4 m/s on a 2 m radius), its speed ramps up at
``ramp_accel`` after take-off and after each reflex (instead of jumping from 0 to
``v_GF``), and the cascade gets the reference's acceleration as feed-forward.
"""

from __future__ import annotations

import math
import numpy as np
from numba import njit

from ..errors import ConfigError
from ..parameters import block, param, record
from .clearance import (barrier_filter, clearance_direction, empty_meta, learn_point,
                        tracking_margin)
from .nearest import nearest_tau, nearest_tau_near, track_taus  # noqa: F401 (re-exported)

#: ``field.model``: the clearance field (the default, docs/field.md) or Eqs. 12-18 as printed.
MODELS = ("clearance", "paper")
MODEL_CLEARANCE, MODEL_PAPER = 0, 1
INTEGRATORS = ("heun", "euler")
TANGENTS = ("tau", "unit")
#: With a repulsion offset, the gap ``|x - c| - offset`` is floored at this, m.
MIN_GAP = 1e-3


@block("field")
class FieldParams:
    """The path's vector field: the model, its lengths (clearance) or gains (paper, Eqs.
    12-15) and the reference's details."""

    model: str = param("clearance", "", "the field: clearance (docs/field.md) or paper "
                       "(Eqs. 12-18 as printed)", kind="choice", choices=MODELS)
    speed: float = param(1.0, "m/s", "v_GF, the field's speed", lo=0, hi=100, lo_open=True)
    capture_distance: float | None = param(None, "m", "clearance: L, the approach to the path "
                                           "is 45 deg at this distance (default v_GF^2 / "
                                           "max_accel)", lo=0, hi=1e4, lo_open=True,
                                           optional=True)
    margin: float | None = param(None, "m", "clearance: the centre keeps shell radius + this "
                                 "from every known point (default: the cascade's tracking-"
                                 "error bound at v_GF and max_accel)", lo=0, hi=100,
                                 optional=True)
    extent: float | None = param(None, "m", "clearance: how far an obstacle is assumed to "
                                 "reach beyond a touched point; the way past keeps clearance + "
                                 "this (default: 3 shell radii)", lo=0, hi=100,
                                 optional=True)
    kp: float = param(10.0, "", "Eq. 15: attraction to the nearest point", lo=0, hi=1e6,
                      lo_open=True)
    kv: float = param(0.1, "", "Eq. 15: weight of the path velocity", lo=0, hi=1e6,
                      lo_open=True)
    kc: float = param(2.5, "", "Eq. 14: repulsion of a known contact point", lo=0, hi=1e6)
    samples: int = param(10, "", "n, uniform samples of the nearest-point search (Eq. 12)",
                         kind="int", lo=2, hi=100_000)
    newton_steps: int = param(3, "", "i, Newton steps after it (Eq. 13)", kind="int",
                              lo=0, hi=100)
    integrator: str = param("heun", "", "the reference's integrator (euler: Eq. 16 as "
                            "printed)", kind="choice", choices=INTEGRATORS)
    stop_distance: float = param(1.0, "m", "an open path's reference slows down linearly "
                                 "over this much of the path's end (clearance: at least "
                                 "v_GF^2 / max_accel)", lo=0, hi=1e4, lo_open=True)
    ramp_accel: float = param(4.0, "m/s^2", "the reference's speed ramp after take-off and "
                              "after each reflex (1e9: no ramp)", lo=0, hi=1e9, lo_open=True)
    tie_fraction: float = param(0.1, "", "a contact point straight ahead: the push-up blends "
                                "in below this share of the repulsion", lo=0, hi=1,
                                hi_open=True)
    max_accel: float = param(8.0, "m/s^2", "v_des turns toward the field at most this fast "
                             "(fed forward); 0 = at once, Eq. 17 as printed", lo=0, hi=1e4)
    tangent_floor: float = param(0.0, "m", "d_min: Eq. 15's tangent as kv / max(d, d_min) h' "
                                 "(0 = as printed; docs/field.md)", lo=0, hi=1e3)
    repulsion_offset: float = param(0.0, "m", "R: repulsion kc / (|x - c| - R)^2, the point "
                                    "inflated by R (0 = Eq. 14 as printed)", lo=0, hi=1e3)
    tangent: str = param("tau", "", "Eq. 15's h' per unit tau (as printed; its length is the "
                         "path's), or the unit tangent", kind="choice", choices=TANGENTS)

    def check(self) -> None:
        """The clearance model sizes its ramps and barrier by the turn limit."""
        if self.model == "clearance" and self.max_accel == 0.0:
            raise ConfigError("field.max_accel: the clearance model needs a turn limit above "
                              "0 (its ramps and barrier are sized by it)")

    def lengths(self, vehicle=None, controller=None) -> dict:
        """The clearance model's lengths with their defaults derived from ``vehicle`` and
        ``controller`` (default: the library's): ``capture_distance``, ``margin``,
        ``clearance`` (shell radius + margin), ``extent``, ``pass_distance`` (clearance +
        extent) and the barrier's rate ``gamma = max_accel / v_GF`` (1/s)."""
        from ..control.cascade import ControllerParams
        from ..vehicle.params import VehicleParams

        vehicle = vehicle or VehicleParams()
        controller = controller or ControllerParams()
        a = self.max_accel
        shell = float(vehicle.shell_radius)
        margin = self.margin
        if margin is None:
            margin = tracking_margin(self.speed, a, controller.position_wn,
                                     controller.position_zeta,
                                     controller.attitude_tau + vehicle.motor_time_constant)
        extent = 3.0 * shell if self.extent is None else self.extent
        capture = self.capture_distance
        if capture is None:
            capture = self.speed ** 2 / a if a > 0 else 1.0
        return {"capture_distance": capture, "margin": margin, "clearance": shell + margin,
                "extent": extent, "pass_distance": shell + margin + extent,
                "gamma": a / self.speed}

    def record(self, vehicle=None, controller=None) -> np.record:
        """What the field's kernels read (the clearance lengths from :meth:`lengths`)."""
        ln = self.lengths(vehicle, controller)
        stop = self.stop_distance
        if self.model == "clearance":  # slowing down over it takes speed^2 / stop <= max_accel
            stop = max(stop, self.speed ** 2 / self.max_accel)
        return record(model=MODELS.index(self.model), kp=self.kp, kv=self.kv, kc=self.kc,
                      speed=self.speed, samples=self.samples, newton_steps=self.newton_steps,
                      heun=self.integrator == "heun", stop_distance=stop,
                      ramp_accel=self.ramp_accel, tie_fraction=self.tie_fraction,
                      max_accel=self.max_accel, tangent_floor=self.tangent_floor,
                      repulsion_offset=self.repulsion_offset, unit_tangent=self.tangent == "unit",
                      capture_distance=ln["capture_distance"], clearance=ln["clearance"],
                      extent=ln["extent"], gamma=ln["gamma"])

    def beta(self, h_max: float) -> float:
        """Eq. 26's rate ``v_GF sqrt(kp / (kv h'_max))`` (see docs/field.md for what it bounds)."""
        return self.speed * math.sqrt(self.kp / (self.kv * h_max))


@njit(cache=True, error_model="numpy", inline="always")
def field_speed(path, tau, d1, d, fp):
    """The field's speed: ``v_GF``, falling linearly over an open path's last
    ``stop_distance`` (the remaining arc plus, at the end, the distance ``d`` to it)."""
    scale = fp.speed
    if path[1] == 0.0:
        speed_d1 = np.sqrt(d1[0] ** 2 + d1[1] ** 2 + d1[2] ** 2)
        remaining = (1.0 - tau) * speed_d1 + (d if tau >= 1.0 else 0.0)
        if remaining < fp.stop_distance:
            scale *= remaining / fp.stop_distance
    return scale


@njit(cache=True, error_model="numpy")
def field_eval(path, x, known, n_known, fp, out):
    """``g(x)`` (Eq. 15) into ``out``; returns ``tau_min``. ``known`` (K, 3), the first
    ``n_known`` rows used."""
    h = np.empty(3)
    d1 = np.empty(3)
    d2 = np.empty(3)
    tau = nearest_tau(path, x, fp.samples, fp.newton_steps, h, d1, d2)
    kp, kv, kc, tie, off = fp.kp, fp.kv, fp.kc, fp.tie_fraction, fp.repulsion_offset
    r0, r1, r2 = h[0] - x[0], h[1] - x[1], h[2] - x[2]
    d = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    at_end = path[1] == 0.0 and tau >= 1.0
    tangent = 0.0 if at_end else kv
    if fp.unit_tangent:  # the unit tangent instead of h' per unit tau
        hn = np.sqrt(d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2])
        if hn > 1e-300:
            tangent /= hn
    # Eq. 15's bracket times m = d (or max(d, d_min) with a tangent floor, whose bracket has
    # kv / max(d, d_min)): the same direction, finite on the path
    m = max(d, fp.tangent_floor)
    b0 = kp * m * r0 + tangent * d1[0]
    b1 = kp * m * r1 + tangent * d1[1]
    b2 = kp * m * r2 + tangent * d1[2]
    bn = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    scale = field_speed(path, tau, d1, d, fp)
    if bn <= 1e-300:
        out[0] = 0.0
        out[1] = 0.0
        out[2] = 0.0
        return tau
    u0, u1, u2 = b0 / bn, b1 / bn, b2 / bn
    s0, s1, s2 = b0, b1, b2
    for j in range(n_known):
        q0, q1, q2 = x[0] - known[j, 0], x[1] - known[j, 1], x[2] - known[j, 2]
        qn = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
        if qn < 1e-12:
            continue
        if off > 0.0:  # the point inflated by the vehicle's radius
            gap = max(qn - off, MIN_GAP)
            c = kc / (gap * gap * qn)
        else:
            c = kc / (qn * qn * qn)
        q0, q1, q2 = c * q0, c * q1, c * q2  # point-source repulsion
        along = q0 * u0 + q1 * u1 + q2 * u2
        g0, g1, g2 = q0 - along * u0, q1 - along * u1, q2 - along * u2  # Eq. 14
        gn = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        qmag = c * qn
        if gn < tie * qmag:
            # straight ahead: blend in a push up (or along x if the direction is vertical)
            e0, e1, e2 = -u2 * u0, -u2 * u1, 1.0 - u2 * u2
            en = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            if en < 1e-6:
                e0, e1, e2 = 1.0 - u0 * u0, -u0 * u1, -u0 * u2
                en = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            w = qmag * (1.0 - gn / (tie * qmag)) / en
            g0 += w * e0
            g1 += w * e1
            g2 += w * e2
        s0 += m * g0
        s1 += m * g1
        s2 += m * g2
    sn = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    if sn <= 1e-12 * bn:  # the repulsion cancels the rest: keep the repulsion-free direction
        s0, s1, s2, sn = b0, b1, b2, bn
    out[0] = scale * s0 / sn
    out[1] = scale * s1 / sn
    out[2] = scale * s2 / sn
    return tau


#: The clearance model tracks the nearest point within this much tau of the last one.
TRACK_WINDOW = 0.05


@njit(cache=True, error_model="numpy")
def clearance_eval(path, x, tau0, known, meta, n_known, fp, out):
    """The clearance field ``g(x)`` (``v_GF`` along :func:`clearance_direction`, slowing at
    an open path's end) into ``out``; returns ``tau_min``: the nearest point tracked from
    ``tau0`` (:func:`nearest_tau_near`), or found over the whole path when ``tau0 < 0``."""
    h = np.empty(3)
    d1 = np.empty(3)
    d2 = np.empty(3)
    if tau0 < 0.0:
        tau = nearest_tau(path, x, fp.samples, fp.newton_steps, h, d1, d2)
    else:
        tau = nearest_tau_near(path, x, tau0, TRACK_WINDOW, fp.samples, fp.newton_steps,
                               h, d1, d2)
    d = clearance_direction(path, x, tau, h, d1, known, meta, n_known, fp, out)
    scale = field_speed(path, tau, d1, d, fp)
    for i in range(3):
        out[i] *= scale
    return tau


@njit(cache=True, error_model="numpy", inline="always")
def _model_eval(path, x, tau0, known, meta, n_known, fp, out):
    if fp.model == MODEL_PAPER:
        return field_eval(path, x, known, n_known, fp, out)
    return clearance_eval(path, x, tau0, known, meta, n_known, fp, out)


@njit(cache=True, error_model="numpy")
def reference_step(path, known, meta, n_known, fp, dt, p_des, v_des, yaw, speed_cap, a_ff,
                   g1, g2, xm):
    """Advance the reference one control step (Eqs. 16-18), in place.

    ``p_des`` moves along the field (Heun or Euler), ``v_des`` becomes the step's mean field
    velocity, its magnitude capped at ``speed_cap`` (the ramp after a start; returned raised
    by ``ramp_accel dt``); ``a_ff`` the change of ``v_des`` over the step (clipped);
    ``yaw[0]`` turns along ``v_des`` when it has a horizontal component. The clearance
    model tracks the nearest point from ``yaw[1]`` (the last step's; negative: search the
    whole path, as after a restart) and then passes ``v_des`` through the barrier
    (:func:`~tactile_recovery.planning.clearance.barrier_filter`) before ``p_des += dt
    v_des``. Returns the new speed cap and writes ``tau_min`` of the old ``p_des`` into
    ``yaw[1]``.
    """
    tau = _model_eval(path, p_des, yaw[1], known, meta, n_known, fp, g1)
    if fp.heun:
        for i in range(3):
            xm[i] = p_des[i] + dt * g1[i]
        _model_eval(path, xm, tau, known, meta, n_known, fp, g2)
        for i in range(3):
            g1[i] = 0.5 * (g1[i] + g2[i])
    gn = np.sqrt(g1[0] ** 2 + g1[1] ** 2 + g1[2] ** 2)
    f = 1.0
    if gn > speed_cap:
        f = speed_cap / gn
    # v_des turns toward the field at most max_accel (0: at once, Eq. 17 as printed)
    amax = fp.max_accel
    an = 0.0
    for i in range(3):
        a_ff[i] = (f * g1[i] - v_des[i]) / dt
        an += a_ff[i] * a_ff[i]
    an = np.sqrt(an)
    if amax > 0.0 and an > amax:
        for i in range(3):
            a_ff[i] *= amax / an
    for i in range(3):
        v_des[i] += dt * a_ff[i]
    if fp.model != MODEL_PAPER and n_known > 0:
        # the barrier: never into a known point's clearance ball (docs/field.md, theorem)
        for i in range(3):
            xm[i] = v_des[i]
        gamma = min(fp.gamma, 1.0 / dt)  # the theorem needs gamma dt <= 1
        if barrier_filter(p_des, v_des, known, n_known, fp.clearance, gamma) > 0.0:
            for i in range(3):  # the feed-forward stays within the turn limit
                a_ff[i] += (v_des[i] - xm[i]) / dt
            an = np.sqrt(a_ff[0] ** 2 + a_ff[1] ** 2 + a_ff[2] ** 2)
            if amax > 0.0 and an > amax:
                for i in range(3):
                    a_ff[i] *= amax / an
    for i in range(3):
        p_des[i] += dt * v_des[i]  # Eq. 16 (Eq. 17: v_des = g)
    if v_des[0] * v_des[0] + v_des[1] * v_des[1] > 1e-6:
        yaw[0] = np.arctan2(v_des[1], v_des[0])  # Eq. 18
    yaw[1] = tau
    return min(speed_cap + fp.ramp_accel * dt, fp.speed)


@njit(cache=True, error_model="numpy")
def nearest_many(path, points, n_samples, n_newton, taus, dists):
    """Batch of :func:`nearest_tau`: ``points (N, 3)`` -> ``taus (N,)`` and distances."""
    h = np.empty(3)
    d1 = np.empty(3)
    d2 = np.empty(3)
    for n in range(points.shape[0]):
        taus[n] = nearest_tau(path, points[n], n_samples, n_newton, h, d1, d2)
        dists[n] = np.sqrt((h[0] - points[n, 0]) ** 2 + (h[1] - points[n, 1]) ** 2
                           + (h[2] - points[n, 2]) ** 2)


@njit(cache=True, error_model="numpy")
def field_many(path, points, known, meta, n_known, fp, out, taus):
    """Batch of the field over ``points (N, 3)`` (for plots and tests)."""
    g = np.empty(3)
    for n in range(points.shape[0]):
        taus[n] = _model_eval(path, points[n], -1.0, known, meta, n_known, fp, g)
        out[n] = g


@njit(cache=True, error_model="numpy")
def learn_points(path, known, meta, n_points, fp):
    """The first ``n_points`` rows of ``known`` learnt in order (:func:`learn_point`)."""
    loc = np.empty(3)
    for n in range(n_points):
        for i in range(3):
            loc[i] = known[n, i]
        learn_point(path, known, meta, n, loc, fp)


def nearest(path, points, samples: int = 10, newton_steps: int = 3):
    """``(tau_min, distance)`` for each of ``points (N, 3)`` on a packed path or a Path."""
    arr = path.pack() if hasattr(path, "pack") else np.asarray(path, dtype=float)
    pts = np.ascontiguousarray(np.atleast_2d(np.asarray(points, dtype=float)))
    taus = np.empty(pts.shape[0])
    dists = np.empty(pts.shape[0])
    nearest_many(arr, pts, int(samples), int(newton_steps), taus, dists)
    return taus, dists


def _known(known):
    """``(K, 3)`` float rows of ``known`` (at least one row) and their count; a one-line
    error when they are not finite."""
    pts = np.zeros((0, 3)) if known is None else np.asarray(known, dtype=float).reshape(-1, 3)
    if not np.isfinite(pts).all():
        raise ValueError("known points must be finite")
    arr = np.zeros((max(len(pts), 1), 3))
    arr[: len(pts)] = pts
    return arr, len(pts)


def field(path, points, known=None, params: FieldParams | None = None, vehicle=None,
          controller=None):
    """The field ``g`` (N, 3) at ``points (N, 3)`` with known contact points ``known (K, 3)``
    (learnt in their order); the clearance model's lengths from ``vehicle`` and
    ``controller`` (default: the library's)."""
    params = params or FieldParams()
    fp = params.record(vehicle, controller)
    arr = path.pack() if hasattr(path, "pack") else np.asarray(path, dtype=float)
    pts = np.ascontiguousarray(np.atleast_2d(np.asarray(points, dtype=float)))
    kn, n_known = _known(known)
    meta = empty_meta(1, kn.shape[0])[0]
    learn_points(arr, kn, meta, n_known, fp)
    out = np.empty_like(pts)
    taus = np.empty(pts.shape[0])
    field_many(arr, pts, kn, meta, n_known, fp, out, taus)
    return out


class FieldReference:
    """Eqs. 16-18 for one vehicle, for use in one's own control loop.

    >>> ref = FieldReference(Ellipse(), FieldParams(speed=2.0))
    >>> ref.reset(position)              # take-off, or after a reflex
    >>> p_des, v_des, a_ff, yaw = ref.step(0.002)
    >>> ref.add_contact(location)        # after a reflex that succeeded (section 4.2.2)
    """

    def __init__(self, path, params: FieldParams | None = None, max_known: int = 64,
                 vehicle=None, controller=None):
        self.params = params or FieldParams()
        self.path = path.pack() if hasattr(path, "pack") else np.asarray(path, dtype=float)
        self._fp = self.params.record(vehicle, controller)
        self.known = np.zeros((max_known, 3))
        self.meta = empty_meta(1, max_known)[0]
        self.n_known = 0
        self.p_des = np.zeros(3)
        self.v_des = np.zeros(3)
        self.a_ff = np.zeros(3)
        self._yaw = np.array([0.0, -1.0])
        self._cap = 0.0
        self._s = np.zeros((3, 3))

    @property
    def yaw(self) -> float:
        return float(self._yaw[0])

    @property
    def tau(self) -> float:
        """``tau_min`` of the reference before the last step (-1 before the first step)."""
        return float(self._yaw[1])

    def reset(self, position, yaw: float | None = None) -> None:
        """Start the reference at ``position`` at rest (its speed ramps up again)."""
        self.p_des[:] = np.asarray(position, dtype=float)
        self.v_des[:] = 0.0
        self.a_ff[:] = 0.0
        self._cap = 0.0
        self._yaw[1] = -1.0  # the nearest point searched over the whole path first
        if yaw is not None:
            self._yaw[0] = yaw

    def add_contact(self, location) -> None:
        """A known contact point joins the field (Eq. 14)."""
        if self.n_known >= self.known.shape[0]:
            raise ValueError(f"FieldReference: at most {self.known.shape[0]} known points")
        c = np.asarray(location, dtype=float).reshape(3)
        if not np.isfinite(c).all():
            raise ValueError("FieldReference.add_contact: location must be finite")
        self.n_known = learn_point(self.path, self.known, self.meta, self.n_known, c, self._fp)

    def step(self, dt: float):
        """One control step: ``(p_des, v_des, a_ff, yaw)`` (copies)."""
        g1, g2, xm = self._s
        self._cap = reference_step(self.path, self.known, self.meta, self.n_known, self._fp,
                                   float(dt),
                                   self.p_des, self.v_des, self._yaw, self._cap, self.a_ff,
                                   g1, g2, xm)
        return self.p_des.copy(), self.v_des.copy(), self.a_ff.copy(), self.yaw
