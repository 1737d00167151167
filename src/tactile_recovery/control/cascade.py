"""Cascaded controller: position -> acceleration -> thrust and attitude -> rates -> torques -> motors.

The structure of paper section 3 ("a position reference is converted into an acceleration
reference, which is then translated into total thrust and attitude commands; these are
tracked by a rate controller"), with the Mueller-lab gains of this vehicle family
(docs/deviations.md):

1. Position: ``a_cmd = wn^2 (p_ref - p) + 2 zeta wn (v_ref - v) + a_ff``.
2. Thrust direction ``t = a_cmd + g e3``; its tilt from vertical is limited to ``max_tilt``
   and its vertical part kept >= ``min_vertical_accel``. Collective thrust
   ``T = m t . (R e3)`` (the part the current attitude can deliver), within the motors'
   collective range.
3. Reduced attitude: body rates that turn the body z axis onto ``t`` with time constant
   ``attitude_tau``; yaw separately with ``yaw_tau``. Rates limited to ``max_rate``.
4. Rates: ``tau = I ((w_des - w) / T_rate - w x w_tilt) + w x I w`` (time constants per
   axis; ``- w x w_tilt`` feeds forward how the tilt-rate command turns in a spinning body),
   the roll/pitch part turned by ``-w_z torque_lead`` about z (the motors deliver it a lag
   later, when a spinning body has turned on). Both keep the attitude after impacts that
   leave the vehicle spinning in yaw at tens of rad/s; without them it nutates and falls.
5. Mixer: motor thrusts from the vehicle's allocation matrix with priorities roll/pitch,
   then collective thrust, then yaw: roll/pitch torque is scaled down only when no
   collective thrust fits it; the collective is shifted as little as possible to make
   room; yaw gets whatever headroom is left.

The controller reads whatever state it is given: the filter's estimate in the simulator
(the truth when the estimator is off), the gyroscope for the rates.
"""

from __future__ import annotations

import math
import numpy as np
from numba import njit

from ..math3d import GRAVITY
from ..parameters import block, param, record
from ..vehicle.limits import DEMO_POLICIES, rate_per_thrust, upright_command, upright_rollout


#: The controllers ``controller.type`` selects (the contract: docs/extending.md).
CONTROLLERS = ("cascade", "rates", "acceleration")
#: How the recovery controller rights a tumbled vehicle (``controller.righting``).
RIGHTING_LAWS = ("predicted", "braked", "cascade")
RIGHTING_PREDICTED, RIGHTING_BRAKED, RIGHTING_CASCADE = 0, 1, 2
#: The predicted righting's predictions are flown for at most this long (s; a fall from the
#: envelope's 1.4 m at the motors' full thrust is decided well within it).
PREDICT_HORIZON = 1.0


@block("controller")
class ControllerParams:
    """Gains and limits of the cascade (the paper's cascade with the Mueller-lab gains of
    this vehicle family; docs/deviations.md)."""

    type: str = param("cascade", "", "the controller: the cascade (position, attitude, "
                      "rates), or \"rates\": thrust and body rates given from outside "
                      "(Batch.command), flown by the cascade's rate loop; or \"acceleration\": a world "
                      "acceleration and yaw rate given from outside, flown by the cascade "
                      "below its position loop", kind="choice",
                      choices=CONTROLLERS)
    position_wn: float = param(2.0, "rad/s", "position loop natural frequency",
                               lo=0, hi=100, lo_open=True)
    position_zeta: float = param(0.7, "", "position loop damping ratio",
                                 lo=0, hi=10, lo_open=True)
    attitude_tau: float = param(0.08, "s", "reduced-attitude (tilt) time constant",
                                lo=0, hi=10, lo_open=True)
    yaw_tau: float = param(0.3, "s", "yaw time constant", lo=0, hi=100, lo_open=True)
    rate_tau: tuple = param((0.04, 0.04, 0.14), "s", "rate loop time constants (x, y, z)",
                            kind="floats", size=3, scalar_ok=True, lo=0, hi=10, lo_open=True)
    max_tilt_deg: float = param(60.0, "deg", "tilt limit of the thrust direction",
                                lo=0, hi=90, lo_open=True, hi_open=True)
    max_rate: float = param(20.0, "rad/s", "largest commanded body rate (roll/pitch norm, "
                            "yaw)", lo=0, hi=1000, lo_open=True)
    min_vertical_accel: float = param(1.0, "m/s^2", "floor of the thrust direction's "
                                      "vertical part (keeps it defined)",
                                      lo=0, hi=100, lo_open=True)
    torque_lead: float | None = param(None, "s", "how far the roll/pitch torque is led in a "
                                      "yaw spin (default: the motor time constant + dt/2; 0: "
                                      "off)", lo=0, hi=1, optional=True)
    righting: str = param("predicted", "", "how the recovery controller (reflex.recovery = "
                          "\"upright\") rights a vehicle tipped beyond max_tilt_deg: "
                          "\"predicted\", the braked turn, its constants replaced by the best "
                          "of the demonstration family wherever a forward prediction from the "
                          "estimate (every righting_check) says it would bring a vertex "
                          "within righting_margin of the ground, begun already below the "
                          "tilt limit where the tumble could not be stopped before it "
                          "(also beyond upright), with only the collective the fall needs "
                          "near upright; "
                          "\"braked\", a time-optimal turn upright (bang-bang motors toward "
                          "the braked tilt rate sqrt(2 righting_accel tilt), aimed "
                          "righting_lead ahead; the demonstration policies' law, "
                          "docs/envelope.md); \"cascade\": the cascade's attitude and rate "
                          "loops with the thrust vertical (the recovery controller before "
                          "2026-12-20, bit-identical)",
                          kind="choice", choices=RIGHTING_LAWS)
    righting_accel: float | None = param(None, "rad/s^2", "the braked turn's deceleration "
                                         "(default: two thirds of the smallest roll/pitch "
                                         "angular acceleration the motors' range gives)",
                                         lo=0, hi=1e5, lo_open=True, optional=True)
    righting_lead: float | None = param(None, "s", "how far ahead the braked turn aims "
                                        "(default: twice the motor time constant)",
                                        lo=0, hi=1, optional=True)
    righting_margin: float = param(0.05, "m", "the predicted righting keeps the braked "
                                   "turn while it is predicted to keep the shell this far "
                                   "off the ground, else flies the best of the demonstration "
                                   "family (the estimate's height is good to ~1 cm, its "
                                   "attitude to a few deg: ~1 cm more at the shell's radius)",
                                   lo=0, hi=10)
    floor_margin: float = param(0.05, "m", "the recovery controller's floor -- where its "
                                "barrier stops a fall and the lowest recovery point -- this "
                                "far above the shell resting on the ground (the estimate's "
                                "height ~1 cm, its attitude ~1 cm at the shell's radius, and "
                                "the fall the motors' lag lets through: 0.02 s at 1-2 m/s; "
                                "0: the floor at the shell on the ground, the barrier "
                                "aiming its stops at a grazing touch, as before 2026-12-22)",
                                lo=0, hi=10)
    righting_check: float | None = param(None, "s", "how often the predicted righting checks "
                                         "its choice while braking (default: the motor time "
                                         "constant, the time a new command takes to act)",
                                         lo=0, hi=1, lo_open=True, optional=True)

    def record(self, default_lead: float = 0.0, vehicle=None, dt: float = 0.002) -> np.record:
        """What :func:`cascade_control` and :func:`recovery_control` read (``default_lead``
        when ``torque_lead`` is None); the tilt limit in radians; from ``vehicle`` (default
        the prototype) its motor lag, what the braked righting knows of it (the angular
        acceleration per newton of each motor, ``I^-1``) and the motor model's decay over
        the control step ``dt``."""
        from ..vehicle.params import VehicleParams

        veh = vehicle or VehicleParams()
        lead = default_lead if self.torque_lead is None else self.torque_lead
        tau_m = float(veh.motor_time_constant)
        M = rate_per_thrust(veh)
        fmin, fmax = np.asarray(veh.thrust_min, float), np.asarray(veh.thrust_max, float)
        # the roll and pitch acceleration the motors' box gives either way (linear in f:
        # its extremes at the box's corners, motor by motor), the smaller of the four
        authority = min(min(float(np.maximum(M[r] * fmin, M[r] * fmax).sum()),
                            -float(np.minimum(M[r] * fmin, M[r] * fmax).sum()))
                        for r in (0, 1))
        accel = (2.0 / 3.0 * authority if self.righting_accel is None
                 else float(self.righting_accel))
        r_lead = 2.0 * tau_m if self.righting_lead is None else float(self.righting_lead)
        max_tilt = math.radians(self.max_tilt_deg)
        # the braked turn's own constants first, then the demonstration family (the predicted
        # righting chooses among them): (lead, gain, soft, top)
        policies = np.array([(r_lead, accel, 0.5 * max_tilt, 1.0)] + list(DEMO_POLICIES))
        return record(kind=CONTROLLERS.index(self.type), position_wn=self.position_wn, position_zeta=self.position_zeta,
                      attitude_tau=self.attitude_tau, yaw_tau=self.yaw_tau,
                      rate_tau=np.array(self.rate_tau), max_tilt=max_tilt,
                      tan_max_tilt=math.tan(max_tilt),
                      max_rate=self.max_rate, min_vertical_accel=self.min_vertical_accel,
                      torque_lead=float(lead), motor_lag=tau_m,
                      motor_decay=math.exp(-dt / tau_m) if tau_m > 0 else 0.0,
                      tilt_authority=authority,
                      righting=RIGHTING_LAWS.index(self.righting), righting_accel=accel,
                      righting_lead=r_lead,
                      righting_exit_rate=0.5 * max_tilt / self.attitude_tau,
                      righting_policies=np.ascontiguousarray(policies),
                      righting_margin=float(self.righting_margin),
                      floor_margin=float(self.floor_margin),
                      righting_check_steps=max(1, round((tau_m if self.righting_check is None
                                                         else float(self.righting_check)) / dt)),
                      rate_per_thrust=np.ascontiguousarray(M),
                      inertia_inv=np.linalg.inv(np.asarray(veh.inertia, float)))


@njit(cache=True, error_model="numpy", inline="always")
def _wrap_pi(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, error_model="numpy")
def mix(T, tx, ty, tz, alloc_inv, fmin, fmax, out, thrust_first=False):
    """Motor thrusts for the wrench ``[T, tx, ty, tz]``: roll/pitch, then thrust, then yaw.

    ``f = a0 T' + s d_rp + s_y d_y`` with ``a0, d_rp, d_y`` the columns of the inverse
    allocation matrix, ``s`` the largest roll/pitch scale in [0, 1] for which some collective
    ``T'`` keeps every motor in its range, ``T'`` the feasible collective nearest ``T`` and
    ``s_y`` the largest yaw scale in [0, 1] left at that ``T'``. ``thrust_first``: the
    collective first (``T'`` the feasible collective nearest ``T`` with no roll/pitch), then
    roll/pitch with the largest scale that fits at it, then yaw.
    """
    n = out.shape[0]
    s = 0.0  # thrust first: the collective's range with no roll/pitch, the scale after it
    if not thrust_first:
        # roll/pitch scale s: for all motor pairs (i, j), lower_i(s) <= upper_j(s), with each
        # motor's roll/pitch share and range ends per unit collective computed once (four
        # motors)
        d = ((alloc_inv[0, 1] * tx + alloc_inv[0, 2] * ty) / alloc_inv[0, 0],
             (alloc_inv[1, 1] * tx + alloc_inv[1, 2] * ty) / alloc_inv[1, 0],
             (alloc_inv[2, 1] * tx + alloc_inv[2, 2] * ty) / alloc_inv[2, 0],
             (alloc_inv[3, 1] * tx + alloc_inv[3, 2] * ty) / alloc_inv[3, 0])
        lo_end = (fmin[0] / alloc_inv[0, 0], fmin[1] / alloc_inv[1, 0],
                  fmin[2] / alloc_inv[2, 0], fmin[3] / alloc_inv[3, 0])
        hi_end = (fmax[0] / alloc_inv[0, 0], fmax[1] / alloc_inv[1, 0],
                  fmax[2] / alloc_inv[2, 0], fmax[3] / alloc_inv[3, 0])
        s = 1.0
        for i in range(4):
            for j in range(4):
                c = d[j] - d[i]
                rhs = hi_end[j] - lo_end[i]
                if c > 1e-15 and s * c > rhs:
                    s = max(0.0, rhs / c)
    lo = -np.inf
    hi = np.inf
    for i in range(n):
        ai = alloc_inv[i, 0]
        di = s * (alloc_inv[i, 1] * tx + alloc_inv[i, 2] * ty)
        lo = max(lo, (fmin[i] - di) / ai)
        hi = min(hi, (fmax[i] - di) / ai)
    Tc = min(max(T, lo), hi)
    if thrust_first:  # the largest roll/pitch scale in [0, 1] that fits at that collective
        s = 1.0
        for i in range(n):
            di = alloc_inv[i, 1] * tx + alloc_inv[i, 2] * ty
            base = alloc_inv[i, 0] * Tc
            if di > 1e-15:
                s = min(s, max(0.0, (fmax[i] - base) / di))
            elif di < -1e-15:
                s = min(s, max(0.0, (fmin[i] - base) / di))
    for i in range(n):
        out[i] = alloc_inv[i, 0] * Tc + s * (alloc_inv[i, 1] * tx + alloc_inv[i, 2] * ty)
    # yaw scale with what is left
    sy = 1.0
    for i in range(n):
        dy = alloc_inv[i, 3] * tz
        if dy > 1e-15:
            sy = min(sy, max(0.0, (fmax[i] - out[i]) / dy))
        elif dy < -1e-15:
            sy = min(sy, max(0.0, (fmin[i] - out[i]) / dy))
    for i in range(n):
        out[i] = min(max(out[i] + sy * alloc_inv[i, 3] * tz, fmin[i]), fmax[i])


@njit(cache=True, error_model="numpy")
def shed_collective(f, alloc_inv, fmin, fmax):
    """The motor thrusts ``f`` (in place) with the least collective that keeps their roll and
    pitch torque, the yaw torque free: ``f + alpha a0 + beta a3`` (``a0``, ``a3`` the inverse
    allocation's collective and yaw columns, which move neither roll nor pitch), ``alpha`` as
    low as the motors' ranges allow with some ``beta`` -- a two-variable linear programme,
    solved at the vertices of its feasible polygon (pairs of the motors' range ends). For a
    body upside down, whose thrust pushes it toward the ground: the demonstration turn's
    motors off the turn go to the bottom of their range the same way."""
    n = f.shape[0]
    best_a, best_b = 0.0, 0.0  # alpha: the collective's change (a0 carries unit collective)
    for p in range(2 * n):
        i = p // 2
        ci = (fmax[i] if p % 2 else fmin[i]) - f[i]
        for q in range(p + 1, 2 * n):
            j = q // 2
            if j == i:
                continue
            cj = (fmax[j] if q % 2 else fmin[j]) - f[j]
            # alpha a0_i + beta a3_i = ci, alpha a0_j + beta a3_j = cj
            det = alloc_inv[i, 0] * alloc_inv[j, 3] - alloc_inv[j, 0] * alloc_inv[i, 3]
            if abs(det) < 1e-12:
                continue
            a = (ci * alloc_inv[j, 3] - cj * alloc_inv[i, 3]) / det
            b = (alloc_inv[i, 0] * cj - alloc_inv[j, 0] * ci) / det
            if a >= best_a:
                continue
            ok = True
            for k in range(n):
                fk = f[k] + a * alloc_inv[k, 0] + b * alloc_inv[k, 3]
                if fk < fmin[k] - 1e-9 or fk > fmax[k] + 1e-9:
                    ok = False
                    break
            if ok:
                best_a, best_b = a, b
    for k in range(n):
        f[k] = min(max(f[k] + best_a * alloc_inv[k, 0] + best_b * alloc_inv[k, 3], fmin[k]),
                   fmax[k])


@njit(cache=True, error_model="numpy", inline="always")
def vertical_collective(mass, a_vertical, cos_tilt):
    """The collective thrust whose vertical part gives the vertical specific thrust
    ``a_vertical`` (m/s^2) at a tilt of ``cos_tilt`` (taken as at least 0.5: beyond 60 deg
    the thrust goes mostly sideways): what the recovery controller asks for near the floor
    and in the braked turn's soft zone."""
    return mass * a_vertical / max(cos_tilt, 0.5)


@njit(cache=True, error_model="numpy", inline="always")
def clip_collective(T, fmin, fmax):
    """The collective thrust ``T`` kept within the motors' collective range."""
    T_lo = 0.0
    T_hi = 0.0
    for i in range(fmin.shape[0]):
        T_lo += fmin[i]
        T_hi += fmax[i]
    return min(max(T, T_lo), T_hi)


@njit(cache=True, error_model="numpy", inline="always")
def position_accel(p, v, p_ref, v_ref, a_ff, cpar, acc_cmd):
    """1. The position loop: ``acc_cmd = wn^2 (p_ref - p) + 2 zeta wn (v_ref - v) + a_ff``."""
    wn, zeta = cpar.position_wn, cpar.position_zeta
    for i in range(3):
        acc_cmd[i] = wn * wn * (p_ref[i] - p[i]) + 2.0 * zeta * wn * (v_ref[i] - v[i]) + a_ff[i]


@njit(cache=True, error_model="numpy", inline="always")
def tilt_error(R, z0, z1, z2):
    """3. Reduced attitude: the rotation ``(angle, axis0, axis1)`` (rad; unit axis in body
    xy) that turns body z onto the unit direction ``z`` (world) the short way."""
    b0 = R[0, 0] * z0 + R[1, 0] * z1 + R[2, 0] * z2
    b1 = R[0, 1] * z0 + R[1, 1] * z1 + R[2, 1] * z2
    b2 = R[0, 2] * z0 + R[1, 2] * z1 + R[2, 2] * z2
    sin_a = math.sqrt(b0 * b0 + b1 * b1)  # |e3 x b|, with e3 x b = (-b1, b0, 0)
    angle = math.atan2(sin_a, b2)
    if sin_a > 1e-9:
        return angle, -b1 / sin_a, b0 / sin_a
    return angle, 1.0, 0.0  # aligned (angle 0) or exactly inverted: roll about x


@njit(cache=True, error_model="numpy", inline="always")
def tilt_rates(angle, ax0, ax1, att_tau, max_rate):
    """3. The body rates ``(r0, r1)`` that turn the body by ``angle`` about ``axis`` with time
    constant ``att_tau``, at most ``max_rate``."""
    r0 = angle * ax0 / att_tau
    r1 = angle * ax1 / att_tau
    rn = math.sqrt(r0 * r0 + r1 * r1)
    if rn > max_rate:
        r0 *= max_rate / rn
        r1 *= max_rate / rn
    return r0, r1


@njit(cache=True, error_model="numpy", inline="always")
def yaw_error(R, yaw_ref):
    """3. ``yaw_ref`` less the heading of body x (``atan2(R10, R00)``), wrapped to
    [-pi, pi) (rad)."""
    return _wrap_pi(yaw_ref - math.atan2(R[1, 0], R[0, 0]))


@njit(cache=True, error_model="numpy", inline="always")
def yaw_rate_for(error, cpar):
    """3. The yaw rate that closes the yaw ``error`` with time constant ``yaw_tau``, within
    ``max_rate``."""
    return min(max(error / cpar.yaw_tau, -cpar.max_rate), cpar.max_rate)


@njit(cache=True, error_model="numpy", inline="always")
def yaw_rate(R, yaw_ref, cpar):
    """3. The yaw rate toward ``yaw_ref`` with time constant ``yaw_tau``, within ``max_rate``."""
    return yaw_rate_for(yaw_error(R, yaw_ref), cpar)


@njit(cache=True, error_model="numpy")
def cascade_control(p, v, R, w, p_ref, v_ref, a_ff, yaw_ref, cpar, mass, inertia, alloc_inv,
                    fmin, fmax, acc_cmd, rate_cmd, f_cmd):
    """One control step. Writes ``acc_cmd`` (3), ``rate_cmd`` (3) and motor ``f_cmd`` (4).

    ``R`` is the attitude's rotation matrix, ``w`` the body rates. Returns the commanded
    collective thrust (before mixing).
    """
    # 1. position loop
    position_accel(p, v, p_ref, v_ref, a_ff, cpar, acc_cmd)
    return accel_control(acc_cmd, yaw_rate(R, yaw_ref, cpar), R, w, cpar, mass, inertia,
                         alloc_inv, fmin, fmax, rate_cmd, f_cmd)


@njit(cache=True, error_model="numpy")
def accel_control(acc_cmd, r2, R, w, cpar, mass, inertia, alloc_inv, fmin, fmax, rate_cmd,
                  f_cmd):
    """Steps 2-5 of the cascade: the world acceleration ``acc_cmd`` (m/s^2, kept) flown at
    yaw rate ``r2`` (rad/s) -- thrust direction with the tilt limit, collective thrust,
    reduced attitude, rate loop, mixer. Writes ``rate_cmd`` and ``f_cmd``; returns the
    collective thrust."""
    # 2. thrust direction with tilt limit
    t0, t1, t2 = acc_cmd[0], acc_cmd[1], acc_cmd[2] + GRAVITY
    t2 = max(t2, cpar.min_vertical_accel)
    hor = math.sqrt(t0 * t0 + t1 * t1)
    hmax = t2 * cpar.tan_max_tilt
    if hor > hmax:
        t0 *= hmax / hor
        t1 *= hmax / hor
    return thrust_vector_control(t0, t1, t2, r2, cpar.max_rate, R, w, cpar, mass, inertia,
                                 alloc_inv, fmin, fmax, rate_cmd, f_cmd)


@njit(cache=True, error_model="numpy", inline="always")
def thrust_vector_control(t0, t1, t2, r2, max_tilt_rate, R, w, cpar, mass, inertia, alloc_inv,
                          fmin, fmax, rate_cmd, f_cmd, thrust_first=False, vertical=False):
    """The end of step 2 and steps 3-5 from the thrust vector ``t`` (specific thrust,
    world, m/s^2; ``t2 > 0``, its limits applied) and the yaw rate ``r2``: the collective
    thrust the current attitude delivers of it, the reduced attitude onto ``t``'s
    direction (its tilt rate at most ``max_tilt_rate``), the rate loop, the mixer. Writes
    ``rate_cmd`` and ``f_cmd``; returns the collective thrust. ``vertical``: the collective
    whose vertical part is ``m t2`` at the current tilt (:func:`vertical_collective`)
    instead of the projection ``m t . b_z``."""
    tn = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    z0, z1, z2 = t0 / tn, t1 / tn, t2 / tn
    if vertical:
        T = clip_collective(vertical_collective(mass, t2, R[2, 2]), fmin, fmax)
    else:
        T = clip_collective(mass * (t0 * R[0, 2] + t1 * R[1, 2] + t2 * R[2, 2]), fmin, fmax)
    # 3. reduced attitude: rotate body z (e3) onto the desired direction, in the body frame
    angle, ax0, ax1 = tilt_error(R, z0, z1, z2)
    r0, r1 = tilt_rates(angle, ax0, ax1, cpar.attitude_tau, max_tilt_rate)
    r2 = min(max(r2, -cpar.max_rate), cpar.max_rate)
    rate_cmd[0], rate_cmd[1], rate_cmd[2] = r0, r1, r2
    # 4. rate loop, 5. mixer
    tx, ty, tz = rate_torque(w, r0, r1, r2, cpar, inertia)
    mix(T, tx, ty, tz, alloc_inv, fmin, fmax, f_cmd, thrust_first)
    return T


@njit(cache=True, error_model="numpy")
def acceleration_control(command, R, w, cpar, mass, inertia, alloc_inv, fmin, fmax, acc_cmd,
                         rate_cmd, f_cmd):
    """Controller ``"acceleration"``: a world acceleration and a yaw rate given from outside
    (``command = [ax, ay, az (m/s^2), wz (rad/s)]``, e.g. a policy above the rate loop),
    flown by the cascade below its position loop (:func:`accel_control`: tilt limit,
    thrust, attitude, rates, mixer). The filter predicts with the acceleration commanded."""
    for i in range(3):
        acc_cmd[i] = command[i]
    return accel_control(acc_cmd, command[3], R, w, cpar, mass, inertia, alloc_inv, fmin, fmax,
                         rate_cmd, f_cmd)


#: The recovery controller's stages (:func:`recovery_control`).
STAGE_NORMAL, STAGE_RIGHTING, STAGE_ARRESTING, STAGE_BRAKING = 0, 1, 2, 3
#: A fall slower than this (m/s) counts as arrested (``righting = "braked"``): the fall left
#: would cost under a centimetre at the arrest's rate (``v_z t_lag``, ``t_lag`` ~0.1 s).
ARREST_DONE = 0.1


@njit(cache=True, error_model="numpy", inline="always")
def _floor_barrier_accel(h, vz, lag, a_top):
    """The floor's barrier (a control barrier function; ``h`` the height above the floor,
    falling at ``vz < 0``): the least vertical acceleration that keeps the stop at
    ``a_brake`` (half the largest net upward acceleration, ``a_top`` the largest specific
    thrust) above it reachable, ``b = h + v_z t_lag - v_z^2 / (2 a_brake)``,
    ``db/dt = v_z + a_z (t_lag - v_z / a_brake) >= -b / t_lag``."""
    a_brake = 0.5 * (a_top - GRAVITY)
    b = h + vz * lag - vz * vz / (2.0 * a_brake)
    return (-vz - b / lag) / (lag - vz / a_brake)


@njit(cache=True, error_model="numpy")
def recovery_control(p, v, R, w, p_ref, v_ref, a_ff, yaw_ref, cpar, mass, inertia, alloc_inv,
                     fmin, fmax, floor, stage, f_model, law, acc_cmd, rate_cmd, f_cmd):
    """The recovery controller (``reflex.recovery = "upright"``): the cascade with these
    changes for a vehicle an impact has tumbled, each from the vehicle's own limits.

    * Ground first: a barrier on ``b = h + v_z t_lag - v_z^2 / (2 a_brake)`` (a control
      barrier function; ``h = p_z - floor``, the floor the ground plus the
      shell radius plus ``controller.floor_margin`` (the simulator's loop computes it);
      ``t_lag`` the motors' and the attitude loop's lag; ``a_brake`` half the
      largest net upward acceleration): falling, the vertical acceleration is at least
      ``(|v_z| - b / t_lag) / (t_lag + |v_z| / a_brake)``, so ``db/dt >= -b / t_lag``:
      no constraint far above the floor, a growing one as the stop at ``a_brake`` stops
      fitting. While it asks for an upward acceleration the thrust vector is vertical: the
      horizontal retreat waits (turning the body toward it near the floor, the rate loop's
      torques took the collective from the mixer, which gives roll and pitch priority, and
      the barrier's stops came short), and (braked and predicted rightings) the collective
      is the one whose vertical part is the vertical thrust asked for, ``m t_z / cos(tilt)``,
      not the thrust vector's projection on body z (``cos^2(tilt)`` of it went up at the
      end of a tilted braked turn).
    * Vertical before horizontal: the thrust vector keeps its vertical part and gives the
      horizontal part only what the motors' collective range has left (and the tilt limit).
    * Stages, as in the collision-recovery literature (attitude, then the fall, then the
      position): once the body is tilted beyond the tilt limit (more than the cascade ever
      asks for: the impact did it) it is *righting* until back within half the limit: the
      thrust vector is vertical (turning toward a horizontal demand the body is far from
      is what tips a tumbling vehicle over) and the yaw rate is sent to zero (a shell's
      heading does not matter; a spin is what couples the axes). Then *arresting*, until
      it no longer falls: the vertical acceleration is at least ``-v_z / t_lag``. Then the
      cascade with the barrier. The two tilt thresholds keep it from switching back and
      forth.
    * Braking a tumble (``cpar.righting = "braked"`` or ``"predicted"``): tipped beyond the tilt
      limit *and* turning faster than the rate limit (beyond both of the cascade's limits:
      the impact did it), it is *braking* until within half the tilt limit with a tilt rate
      no faster than the attitude loop asks for there (``righting_exit_rate``), then
      arresting. It flies the demonstration policies' time-optimal turn upright
      (:func:`~tactile_recovery.vehicle.limits.upright_command`: bang-bang motors toward
      the tilt rate ``sqrt(2 a theta)`` that stops at upright) with the constants ``law``
      (lead, gain, soft, top; ``cpar.righting_policies[0]`` is the braked turn's own:
      ``righting_lead``, ``righting_accel``, half the tilt limit, 1 -- the predicted
      righting may pick another row, :func:`predict_righting`), the motors' thrusts taken
      from ``f_model``, the controller's model of them. The law commands motors, not rates:
      ``rate_cmd`` is ``w``, so the filter's rate model (Eq. 9) follows the body. A slow
      tip is righted as above. Two more rules come with it: in a yaw spin the tilt rate
      asked of the attitude loop is at most what half the motors' roll/pitch authority can
      hold in the world (``0.5 tilt_authority / |w_z|``: a world-fixed tilt rate ``r`` needs
      ``|w_z| r`` of body acceleration; asking more saturates the rate loop, the mixer
      then holds the collective mid-range and the vehicle climbs away coning), and the
      fall counts as arrested at ``-ARREST_DONE`` (the arrest only approaches 0).
      ``righting = "cascade"`` is the recovery controller as it was before these
      (bit-identical).
    * The predicted righting (``cpar.righting = "predicted"``, :func:`predict_righting`)
      adds two rules (2026-12-22): it begins braking, at any tilt, when the tumble braked at
      ``righting_accel`` from now would pass the tilt limit (turning faster than the rate
      limit, the body turns ``phi = |w_xy|^2 / (2 a)`` more about its roll/pitch rate's
      axis; world z seen from the body moves on a great circle, and its largest tilt on
      that arc is compared with the limit -- also beyond upright, for a tumble through it;
      the cascade never asks for more than the limit, so it could not hold it either); and
      within the turn's soft zone its motors keep their differential but the collective
      drops, all four alike, to what arresting the fall and the floor's barrier need (the
      turn's full and 60 % motors climb at about 2 g near upright).

    * The collective first (2026-12-24): while the floor's barrier asks for an upward
      acceleration, and (braked or predicted righting) within half the tilt limit of
      upright, the mixer keeps the collective asked for and gives roll and pitch what is
      left (:func:`mix` with ``thrust_first``). A spinning body's rate loop asks for more
      torque than the motors have (the gyroscopic terms, an intermediate axis of inertia);
      with roll and pitch first the mixer then moved the collective to wherever that torque
      fits: 0.3 m above the floor once below the weight, high up to mid-range while the
      body climbed away coning, unsettled.

    * Upside down, the least collective (2026-12-25; braked and predicted rightings): while
      righting with body z pointing below the horizon, the motors get the roll/pitch torque
      the mixer gave at the least collective their ranges allow, the yaw torque free
      (:func:`shed_collective`). The mixer, roll and pitch first, had held the motors off
      the torque's axis mid-range to fit it, and their thrust pushed the vehicle toward the
      ground.

    Otherwise the thrust vector's attitude, rate loop and mixer are the cascade's
    (:func:`thrust_vector_control`). Writes ``acc_cmd`` (the acceleration the
    thrust vector asks for), ``rate_cmd``, ``f_cmd``; returns the collective thrust and the
    stage for the next step (:data:`STAGE_NORMAL` at the reflex's start).
    """
    g = GRAVITY
    position_accel(p, v, p_ref, v_ref, a_ff, cpar, acc_cmd)
    a_top = 0.0
    for i in range(fmax.shape[0]):
        a_top += fmax[i]
    a_top /= mass  # the largest specific thrust
    vz = v[2]
    lag = cpar.motor_lag + cpar.attitude_tau
    braked = cpar.righting != RIGHTING_CASCADE
    tipped = R[2, 2] < math.cos(cpar.max_tilt)  # beyond what the cascade asks for
    tilt_rate = math.hypot(w[0], w[1])
    predicted = cpar.righting == RIGHTING_PREDICTED
    cos_tilt = min(max(R[2, 2], -1.0), 1.0)
    tilt = math.acos(cos_tilt)
    if predicted and not tipped and tilt_rate > cpar.max_rate:
        # (a braking start only: turning faster than the cascade asks for) braked at
        # righting_accel from now the body turns phi = |w_xy|^2 / (2 a) more about its
        # roll/pitch rate's axis, and world z seen from the body moves on a great circle:
        # g_z(psi) = cos(tilt) cos(psi) + c sin(psi), c = d g_z / d psi = (R20 w1 - R21 w0)
        # / |w_xy|. Past the tilt limit anywhere on that arc -- also beyond upright, for a
        # tumble through it -- the cascade (which never asks for more) cannot hold it
        phi = tilt_rate * tilt_rate / (2.0 * cpar.righting_accel)
        c = (R[2, 0] * w[1] - R[2, 1] * w[0]) / tilt_rate
        lowest = min(cos_tilt, cos_tilt * math.cos(phi) + c * math.sin(phi))
        if math.atan2(-c, -cos_tilt) % (2.0 * math.pi) <= phi:  # the arc's bottom on it
            lowest = -math.hypot(cos_tilt, c)
        tipped = lowest < math.cos(cpar.max_tilt)
    if tipped and braked and tilt_rate > cpar.max_rate:
        stage = STAGE_BRAKING  # and turning faster than it asks for: the impact did it
    elif tipped and stage != STAGE_BRAKING:
        stage = STAGE_RIGHTING
    elif R[2, 2] > math.cos(0.5 * cpar.max_tilt) and (
            stage == STAGE_RIGHTING
            or (stage == STAGE_BRAKING and tilt_rate <= cpar.righting_exit_rate)):
        stage = STAGE_ARRESTING
    if stage == STAGE_BRAKING:  # the time-optimal turn upright
        upright_command(R[2, 0], R[2, 1], R[2, 2], w, f_model, law[0], law[1], law[2], law[3],
                        cpar.rate_per_thrust, inertia, cpar.inertia_inv, fmin, fmax, f_cmd)
        T = 0.0
        for i in range(f_cmd.shape[0]):
            T += f_cmd[i]
        if predicted and tilt < law[2]:
            # within the turn's soft zone its motors keep their differential (the torque),
            # but the collective drops, all four alike, to what arresting the fall and the
            # floor's barrier need (the turn's full and 60 % motors climb at ~2 g)
            a_z = 0.0
            if vz < 0.0:
                a_z = max(-vz / lag, _floor_barrier_accel(p[2] - floor, vz, lag, a_top))
            need = vertical_collective(mass, g + a_z, cos_tilt)
            if T > need:
                shift = (T - need) / f_cmd.shape[0]
                for i in range(f_cmd.shape[0]):
                    shift = min(shift, f_cmd[i] - fmin[i])
                for i in range(f_cmd.shape[0]):
                    f_cmd[i] -= shift
                T -= shift * f_cmd.shape[0]
        for i in range(3):
            acc_cmd[i] = R[i, 2] * T / mass
            rate_cmd[i] = w[i]
        acc_cmd[2] -= GRAVITY
        return T, stage
    # arrested: no longer falling (braked: to within ARREST_DONE, what the arrest itself
    # approaches only asymptotically -- it held some trials hovering above their point)
    if stage == STAGE_ARRESTING and vz >= (-ARREST_DONE if braked else 0.0):
        stage = STAGE_NORMAL
    floor_first = False
    if vz < 0.0:
        if stage != STAGE_NORMAL:  # arrest the fall at the lag's rate
            acc_cmd[2] = max(acc_cmd[2], -vz / lag)
        a_floor = _floor_barrier_accel(p[2] - floor, vz, lag, a_top)
        floor_first = a_floor > 0.0  # the floor asks for a deceleration now
        acc_cmd[2] = max(acc_cmd[2], a_floor)
    t2 = min(max(acc_cmd[2] + g, cpar.min_vertical_accel), a_top)
    t0, t1 = acc_cmd[0], acc_cmd[1]
    hor = math.sqrt(t0 * t0 + t1 * t1)
    hmax = min(t2 * cpar.tan_max_tilt, math.sqrt(max(a_top * a_top - t2 * t2, 0.0)))
    if stage == STAGE_RIGHTING or floor_first:  # upright first; the floor first
        hmax = 0.0
    if hor > hmax:
        t0 *= hmax / hor
        t1 *= hmax / hor
    acc_cmd[0], acc_cmd[1], acc_cmd[2] = t0, t1, t2 - g
    r2 = 0.0 if stage == STAGE_RIGHTING else yaw_rate(R, yaw_ref, cpar)
    # a tilt rate held in the world needs |w_z| times it of body acceleration in a yaw spin
    # (the rate loop's -w x w_des): after a braked turn ask only for what half the motors'
    # authority can follow (more saturates the rate loop, and the mixer then holds the
    # collective mid-range: the vehicle climbs away coning)
    spin = abs(w[2])
    max_tilt_rate = cpar.max_rate
    if braked and spin * cpar.max_rate > 0.5 * cpar.tilt_authority:
        max_tilt_rate = 0.5 * cpar.tilt_authority / spin
    T = thrust_vector_control(t0, t1, t2, r2, max_tilt_rate, R, w, cpar, mass, inertia,
                              alloc_inv, fmin, fmax, rate_cmd, f_cmd,
                              floor_first or (braked and tilt < 0.5 * cpar.max_tilt),
                              braked and floor_first)
    if braked and stage == STAGE_RIGHTING and R[2, 2] < 0.0:
        # upside down the thrust pushes toward the ground, and the mixer had raised the
        # collective to where the torque fits (mid-range): the torque at the least collective
        shed_collective(f_cmd, alloc_inv, fmin, fmax)
    return T, stage


@njit(cache=True, error_model="numpy", inline="always")
def motor_model_step(f_model, f_cmd, decay):
    """The controller's model of its motors over one control step: each thrust's
    first-order lag toward the command held (``decay = exp(-dt / tau_m)``), in place."""
    for i in range(f_model.shape[0]):
        f_model[i] = f_cmd[i] + (f_model[i] - f_cmd[i]) * decay


@njit(cache=True, error_model="numpy")
def predict_righting(x0, current, cpar, ground, h, scal, inertia, inertia_inv, alloc, vertices,
                     kinds, groups, prims, cp, fmin, fmax, ws, xr, R, f_cmd, fa, va, fl):
    """The predicted righting's choice (``righting = "predicted"``): which row of
    ``cpar.righting_policies`` the braked turn flies from the state ``x0`` (17: the
    controller's estimate of position, velocity, attitude and body rates, and its model of the
    motors). Each row is flown forward on the simulator's free-flight dynamics
    (:func:`~tactile_recovery.vehicle.limits.upright_rollout`, the motors commanded every
    ``h``, for :data:`PREDICT_HORIZON` or until it climbs within half the tilt limit turning
    slowly enough for the braking to keep it within the limit): the row flown now
    (``current``; row 0, the braked turn's own constants, at the start) is kept while it is
    predicted to keep the lowest vertex ``cpar.righting_margin`` above ``ground``; else the
    row predicted to keep it highest, if that one is predicted to stay off the ground and
    higher than the current (a prediction that reaches the ground stops there: those are not
    ranked); else ``current``. ``kinds``, ``groups``, ``prims``: an empty world (free
    flight: the rollout knows the ground, not the obstacles); ``ws`` a
    ``make_workspace`` tuple, ``xr`` (17), ``R`` (3, 3), ``f_cmd`` (4), ``fa`` (3), ``va``
    (V, 3), ``fl`` (V) scratch."""
    pol = cpar.righting_policies
    M = cpar.rate_per_thrust
    n = max(1, int(round(PREDICT_HORIZON / h)))
    # each flight ends once climbing within half the tilt limit and turning slowly enough for
    # the braking to hold it within the limit (|w_xy|^2 <= 2 a max_tilt / 2): the lowest
    # point passed, the thrust's vertical part at least half of it from then on
    done_cos = math.cos(0.5 * cpar.max_tilt)
    done_rate = math.sqrt(cpar.righting_accel * cpar.max_tilt)
    best, best_low = current, ground  # another row must be predicted to keep off the ground
    for k in range(pol.shape[0] + 1):  # the current row, then the others
        j = current if k == 0 else k - 1
        if k > 0 and j == current:
            continue
        for i in range(xr.shape[0]):
            xr[i] = x0[i]
        # the others' flights stop once they fall to the best so far (they cannot beat it)
        low = upright_rollout(xr, pol[j, 0], pol[j, 1], pol[j, 2], pol[j, 3], h, n,
                              ground if k == 0 else best_low, done_cos, done_rate, scal,
                              inertia, inertia_inv, alloc, M, vertices, kinds, groups, prims, 0,
                              cp, fmin, fmax, ws, R, f_cmd, fa, va, fl)
        if k == 0:
            if low >= ground + cpar.righting_margin:
                return current
            best_low = max(low, ground)
        elif low > best_low:
            best, best_low = j, low
    return best


@njit(cache=True, error_model="numpy", inline="always")
def rate_torque(w, r0, r1, r2, cpar, inertia):
    """The rate loop: body torque ``(tx, ty, tz)`` toward the body-rate command
    ``(r0, r1, r2)`` from the body rates ``w``.

    ``tau = I (w_des - w) / T_rate + w x I w``, plus ``I dw_des/dt`` for a tilt-rate command
    fixed in the world while the body turns under it: ``dw_des/dt = -w x w_des`` (the tilt
    part ``(r0, r1, 0)`` only; it matters when an impact sets the body spinning); the
    roll/pitch part turned by ``-w_z torque_lead``.
    """
    rate_tau = cpar.rate_tau
    e0 = (r0 - w[0]) / rate_tau[0] + w[2] * r1
    e1 = (r1 - w[1]) / rate_tau[1] - w[2] * r0
    e2 = (r2 - w[2]) / rate_tau[2] - (w[0] * r1 - w[1] * r0)
    h0 = inertia[0, 0] * w[0] + inertia[0, 1] * w[1] + inertia[0, 2] * w[2]
    h1 = inertia[1, 0] * w[0] + inertia[1, 1] * w[1] + inertia[1, 2] * w[2]
    h2 = inertia[2, 0] * w[0] + inertia[2, 1] * w[1] + inertia[2, 2] * w[2]
    tx = inertia[0, 0] * e0 + inertia[0, 1] * e1 + inertia[0, 2] * e2 + (w[1] * h2 - w[2] * h1)
    ty = inertia[1, 0] * e0 + inertia[1, 1] * e1 + inertia[1, 2] * e2 + (w[2] * h0 - w[0] * h2)
    tz = inertia[2, 0] * e0 + inertia[2, 1] * e1 + inertia[2, 2] * e2 + (w[0] * h1 - w[1] * h0)
    # lead the roll/pitch torque by the motors' lag while the body spins in yaw: the torque
    # asked for now acts about torque_lead later, when the body has turned by w_z lead
    phi = -w[2] * cpar.torque_lead
    c, sn = math.cos(phi), math.sin(phi)
    tx, ty = c * tx - sn * ty, sn * tx + c * ty
    return tx, ty, tz


@njit(cache=True, error_model="numpy")
def rates_control(command, R, w, cpar, mass, inertia, alloc_inv, fmin, fmax, acc_cmd,
                  rate_cmd, f_cmd):
    """Controller ``"rates"``: a collective thrust and body rates given from outside
    (``command = [T (N), wx, wy, wz (rad/s)]``, e.g. a learnt policy), flown by the
    cascade's rate loop and mixer. The thrust is kept in the motors' collective range and
    the rates within ``max_rate``; the filter predicts with the acceleration that thrust
    gives at attitude ``R`` (``R e3 T / m - g e3``) and the commanded rates."""
    T = clip_collective(command[0], fmin, fmax)
    m = cpar.max_rate
    r0 = min(max(command[1], -m), m)
    r1 = min(max(command[2], -m), m)
    r2 = min(max(command[3], -m), m)
    for i in range(3):
        acc_cmd[i] = R[i, 2] * T / mass
    acc_cmd[2] -= GRAVITY
    rate_cmd[0], rate_cmd[1], rate_cmd[2] = r0, r1, r2
    tx, ty, tz = rate_torque(w, r0, r1, r2, cpar, inertia)
    mix(T, tx, ty, tz, alloc_inv, fmin, fmax, f_cmd)
    return T
