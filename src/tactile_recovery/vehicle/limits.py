"""A physical-limit oracle: a provable lower bound on the altitude any controller loses.

From a state ``x0`` after the contact has ended (free flight, no drag, no further contact),
:func:`impact_limits` bounds, for EVERY motor command history, how low the centre of mass
must go. Proof sketch (the kernel follows it step by step on a grid ``t_k = k h``):

1. Motors. ``df/dt = (f_cmd - f)/tau_m`` with ``f_cmd in [fmin, fmax]`` gives
   ``f_i(t) in [lo_i(t), hi_i(t)]``, ``lo_i = fmin_i + (f_i0 - fmin_i) e^{-t/tau_m}``,
   ``hi_i = fmax_i - (fmax_i - f_i0) e^{-t/tau_m}`` (both monotone in t). On a step the
   thrusts lie in the union box ``[min lo, max hi]`` of its two ends; ``T = sum f`` lies in
   the sums. ``|(I^-1 tau(f))_xy|`` and ``|(I^-1 tau(f))_z|`` are convex in f, so their
   maxima ``alpha``, ``alpha_z`` over the box are at one of its 16 vertices.
2. Tilt. ``theta = angle(R e3, e3)``; ``d(R e3)/dt = R (omega x e3) = R (w_y, -w_x, 0)``, so
   the body z axis moves at speed ``sigma = |omega_xy|`` and ``|dtheta/dt| <= sigma``.
   Diagonal ``I``: ``dw_x = tau'_x + k1 w_z w_y``, ``dw_y = tau'_y + k2 w_z w_x``,
   ``dw_z = tau'_z + k3 w_x w_y`` with ``tau' = I^-1 tau``, ``k1 = (Iy-Iz)/Ix``,
   ``k2 = (Iz-Ix)/Iy``, ``k3 = (Ix-Iy)/Iz``. Along ``omega_xy/sigma`` the gyroscopic part is
   ``w_z (k1+k2) w_x w_y / sigma``, and ``|w_x w_y| <= sigma^2/2``, hence
   ``dsigma/dt <= alpha + |k1+k2|/2 |w_z| sigma`` and ``d|w_z|/dt <= alpha_z + |k3|/2 sigma^2``.
   Any ``I`` (eigenvalues lmin..lmax): ``omega x I omega = omega x (I - lbar) omega`` with
   ``lbar = (lmin+lmax)/2``, so ``|I^-1 (omega x I omega)| <= (lmax-lmin)/(2 lmin) |omega|^2``
   and both rates grow at most by that times ``sigma^2 + w_z^2``. The right-hand sides
   ``F(S, W)``, ``G(S, W)`` are nondecreasing in both. Step: predictor ``Sp = S + 2hF(S, W)``
   (+eps), ``S' = S + h F(Sp, Wp)`` (same for W). If ``S' < Sp`` and ``W' < Wp`` the true
   rates cannot leave ``[0, Sp] x [0, Wp]`` during the step (at a first exit they would be
   at most ``S' < Sp``), so ``sigma <= S'`` on the whole step and
   ``theta(t_k+1) >= theta_lb(t_k) - h S'``. If the check fails (near a blow-up of the
   quadratic terms) both tilt bounds are dropped (``c = 1`` from then on): still valid.
2b. The direction of the tilt. ``s = cos(theta) = e3 . R e3``; with ``g = R^T e3``,
   ``s'' = g_x (w_z w_x + dw_y) + g_y (w_z w_y - dw_x) - s sigma^2``, and
   ``|g_xy| = sin(theta)``, so ``s'' <= sigma |w_z| + |dw_xy| - s sigma^2``, where
   ``|dw_xy| <= alpha + kx |w_z| sigma`` (the gyroscopic part; ``kx = max(|k1|, |k2|)``)
   and ``-s sigma^2 <= S^2 max(0, -s_lb)``; the same below, ``s'' >= -(...) - S^2
   max(0, s_ub)``. Integrated from the true ``s(0)`` and ``s'(0) = e3 . R (w x e3)`` with
   ``|s'| <= S``, and ``s`` kept within ``[cos(theta0 + int S), cos theta_lb]``, these keep
   the way the impact left the body turning: a body tumbling away from upright must first
   turn back. A test checks the inequality on the true dynamics.
3. Vertical. ``z'' = T cos(theta)/m - g`` with ``T >= 0``, ``cos theta <= c`` (the upper
   bound of 2 and 2b at its largest on the step) gives ``T cos theta <= max(Thi c, Tlo c)``,
   so ``a_k = max(Thi_k c, Tlo_k c)/m - g``
   (``Thi_k``, ``Tlo_k``: the union box's sums) bounds ``z''`` on the whole step and
   ``v_ub += h a_k``, ``z_ub += h v_ub + h^2 a_k/2`` bound ``vz, z`` at the grid points
   exactly (the step's box makes ``a_k`` valid even for motors outside their limits, e.g.
   off, ``f0 = 0``). So ``min_t z <= min_k z_ub(t_k) = min_height``. A trial stops when
   the bound on ``s`` is 1 and not falling, ``v_ub > 0`` and
   ``sum_i min(hi_i, fmax_i)/m >= g`` (every later ``a_k >= 0``: z_ub only rises), or at
   the horizon (the minimum over it: still an upper bound of the lowest height).
   ``upright_time``: the step at which the bound on ``s`` first reaches 1.
4. Ground. Whatever the attitude, the lowest vertex is ``max_j v_j . d`` below the COM for
   the unit body-frame direction ``d = -R^T e3``, at least :func:`support_depth`
   ``= min_d max_j v_j . d``. If ``min_height <= ground + support_depth``, some vertex reaches
   the ground before the trial could stop: ``unrecoverable``.

Looseness, stated honestly: a body spinning fast can, by the bound, swing through upright
and use full thrust there at once (nothing in it asks that the spin be stopped first, which
takes the motors some 0.17 s and 240 deg at 50 rad/s), and it lets the motors give maximal
torque and extreme collective at once although they share the same four thrusts. Both
relaxations only lower the bound; for fast tumbles it is far below what any policy found
achieves (docs/envelope.md). It holds for the model's free flight:
no drag, no contact other than the ground it predicts.

The time loop is a numba kernel, one trial at a time, each stopping on its own: about 60x
faster (measured at B = 20 and 1000) than a vectorised numpy loop over the batch, which must
run to the slowest trial with ~30 array calls per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..math3d import GRAVITY, quat_to_rotmat, rotmat, tilt_angle
from ..parameters import as_array
from .dynamics import VehicleArrays, heun_step, make_workspace


def support_depth(vertices) -> float:
    """``min over unit d of max_j v_j . d``: the smallest facet offset of the convex hull (m)."""
    from scipy.spatial import ConvexHull, QhullError  # here: a fifth of the package's import

    v = np.asarray(vertices, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.isfinite(v).all():
        raise ValueError(f"vertices: expected (V >= 4, 3) finite points, got shape {v.shape}")
    try:
        eq = ConvexHull(v).equations  # rows (n, c): n . x + c = 0, n outward unit
    except QhullError as e:
        raise ValueError("vertices: their convex hull is degenerate (flat)") from e
    depth = float((-eq[:, 3]).min())  # each facet's offset from the origin
    if depth <= 0.0:
        raise ValueError("vertices: the centre of mass (origin) must lie inside their hull")
    return depth


def rate_per_thrust(vehicle) -> np.ndarray:
    """``I^-1`` times the allocation's torque rows: the body's angular acceleration per
    newton of each motor's thrust, ``(3, 4)``."""
    return np.ascontiguousarray(np.linalg.solve(vehicle.inertia, vehicle.allocation_matrix()[1:4]))


@dataclass(frozen=True)
class ImpactLimits:
    """Per trial ``(B,)``: what no controller can beat."""

    min_height: np.ndarray  # the COM's lowest height any controller can keep, at most (m, world z)
    altitude_loss: np.ndarray  # z0 - min_height, a lower bound (>= 0)
    upright_time: np.ndarray  # lower bound on the time to bring the tilt to 0 (s)
    unrecoverable: np.ndarray  # bool: min_height <= ground_height + support_depth


@njit(cache=True, error_model="numpy")
def _limits_kernel(z0, vz0, theta0, sdot0, sig0, wz0, f0, fmin, fmax, M, a1, a2, b1, b2, kx,
                   tau_m, mass, g, n_steps, h, zmin, upright):
    eps = 1e-12
    lo_s = np.empty(4)
    hi_s = np.empty(4)
    for b in range(z0.shape[0]):
        z, v, th, S, W = z0[b], vz0[b], theta0[b], sig0[b], wz0[b]
        th_hi = th  # tilt at most (step 2)
        s_ub = s_lb = math.cos(th)  # s = cos(theta) between these (step 2b) ...
        sd_ub = sd_lb = sdot0[b]  # ... and its rate
        rates_ok = True
        zmin[b] = z
        upright[b] = 0.0 if th <= 0.0 else n_steps * h
        e_start = 1.0
        for k in range(n_steps):
            t = k * h
            e_end = math.exp(-(t + h) / tau_m)
            T_lo = 0.0
            T_hi = 0.0
            hi_floor = 0.0  # sum_i min(hi_i(t_k+1), fmax_i): every later step's Thi is above
            for i in range(4):  # step 1: the union box of the step's two ends
                d_lo, d_hi = f0[b, i] - fmin[i], fmax[i] - f0[b, i]
                lo_s[i] = fmin[i] + min(d_lo * e_start, d_lo * e_end)
                hi_s[i] = fmax[i] - min(d_hi * e_start, d_hi * e_end)
                T_lo += lo_s[i]
                T_hi += hi_s[i]
                hi_floor += min(fmax[i] - d_hi * e_end, fmax[i])
            c = 1.0
            if rates_ok and (th > 0.0 or s_ub < 1.0):  # step 2: the rates, a validated step
                alpha = 0.0
                alpha_z = 0.0
                for vert in range(16):  # the box's vertices: max |(I^-1 tau)_xy|, |.._z|
                    u0 = u1 = u2 = 0.0
                    for i in range(4):
                        fi = hi_s[i] if (vert >> i) & 1 else lo_s[i]
                        u0 += M[0, i] * fi
                        u1 += M[1, i] * fi
                        u2 += M[2, i] * fi
                    alpha = max(alpha, math.sqrt(u0 * u0 + u1 * u1))
                    alpha_z = max(alpha_z, abs(u2))
                F = alpha + a1 * W * S + a2 * (S * S + W * W)  # bounds dsigma/dt
                G = alpha_z + b1 * S * S + b2 * (S * S + W * W)  # bounds d|w_z|/dt
                Sp, Wp = S + 2.0 * h * F + eps, W + 2.0 * h * G + eps
                S1 = S + h * (alpha + a1 * Wp * Sp + a2 * (Sp * Sp + Wp * Wp))
                W1 = W + h * (alpha_z + b1 * Sp * Sp + b2 * (Sp * Sp + Wp * Wp))
                if not (S1 < Sp and W1 < Wp):  # no enclosure: give the tilt bounds up
                    rates_ok = False
                    upright[b] = min(upright[b], t)
                    th = 0.0
                    s_ub = 1.0
                else:
                    th = max(th - h * S1, 0.0)  # |dtheta/dt| <= sigma <= S1 on the step
                    th_hi = min(th_hi + h * S1, math.pi)
                    # step 2b: s'' <= sin(theta) (|w_z| sigma + |dw_xy|) - s sigma^2
                    dw = alpha + kx * W1 * S1 + a2 * (S1 * S1 + W1 * W1)
                    base = S1 * W1 + dw
                    k_up = base + S1 * S1 * max(0.0, -(s_lb - h * S1))
                    k_dn = base + S1 * S1 * max(0.0, s_ub + h * S1)
                    sd_ub = min(sd_ub + h * k_up, S1)
                    sd_lb = max(sd_lb - h * k_dn, -S1)
                    s_new = s_ub + h * sd_ub
                    c = min(1.0, math.cos(th), max(s_ub, s_new))  # s at most, on the step
                    s_ub = min(1.0, math.cos(th), s_new)
                    s_lb = max(-1.0, math.cos(th_hi), s_lb + h * sd_lb)
                    if s_ub >= 1.0 and upright[b] == n_steps * h:
                        upright[b] = t  # (upright no earlier than this step)
                S, W = S1, W1
            # step 3: the vertical bound, cos(theta) at its largest on the step
            a = max(T_hi * c, T_lo * c) / mass - g
            z += h * v + 0.5 * h * h * a
            v += h * a
            zmin[b] = min(zmin[b], z)
            e_start = e_end
            if s_ub >= 1.0 and sd_ub >= 0.0 and v > 0.0 and hi_floor >= mass * g:
                break


def impact_limits(states, vehicle, ground_height=0.0, horizon=3.0, step=2e-4) -> ImpactLimits:
    """Lower bounds on the altitude loss and the time to upright from ``states`` (B, 17) or
    (17,) (layout of :mod:`tactile_recovery.vehicle.dynamics`), for any controller of
    ``vehicle`` (a :class:`~tactile_recovery.vehicle.params.VehicleParams`); see the module
    docstring for the proof."""
    x = np.array(states, dtype=float)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[1] != 17:
        raise ValueError(f"states: expected shape (B, 17) or (17,), got {np.shape(states)}")
    if not np.isfinite(x).all():
        raise ValueError("states: contains NaN or infinite values")
    qn = np.linalg.norm(x[:, 6:10], axis=1)
    if np.any(qn < 1e-9):
        raise ValueError("states: a quaternion (columns 6:10) is zero")
    if np.any(x[:, 13:17] < 0.0):
        raise ValueError("states: motor thrusts (columns 13:17) must be >= 0")
    if not np.isfinite(ground_height):
        raise ValueError(f"ground_height: must be finite, got {ground_height!r}")
    for name, val in (("horizon", horizon), ("step", step)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name}: must be finite and > 0, got {val!r}")
    q = x[:, 6:10] / qn[:, None]
    theta0 = tilt_angle(q)
    R = rotmat(q)
    sdot0 = R[:, 2, 0] * x[:, 11] - R[:, 2, 1] * x[:, 10]  # d(cos theta)/dt = e3 . R (w x e3)
    I = np.asarray(vehicle.inertia, dtype=float)
    M = rate_per_thrust(vehicle)
    if np.count_nonzero(I - np.diag(np.diag(I))) == 0:  # principal body axes: step 2's k's
        Ix, Iy, Iz = np.diag(I)
        a1, b1, a2, b2 = abs((Iy - Iz) / Ix + (Iz - Ix) / Iy) / 2, abs(Ix - Iy) / (2 * Iz), 0.0, 0.0
        kx = max(abs((Iy - Iz) / Ix), abs((Iz - Ix) / Iy))  # |gyroscopic dw_xy| <= kx |w_z| sigma
    else:  # any inertia: |I^-1 (w x I w)| <= (lmax - lmin)/(2 lmin) |w|^2
        lam = np.linalg.eigvalsh(I)
        a1, b1, a2, kx = 0.0, 0.0, (lam[-1] - lam[0]) / (2 * lam[0]), 0.0
        b2 = a2
    B = len(x)
    zmin, upright = np.empty(B), np.empty(B)
    _limits_kernel(np.ascontiguousarray(x[:, 2]), np.ascontiguousarray(x[:, 5]), theta0,
                   np.ascontiguousarray(sdot0), np.hypot(x[:, 10], x[:, 11]), np.abs(x[:, 12]),
                   np.ascontiguousarray(x[:, 13:17]), np.asarray(vehicle.thrust_min, float),
                   np.asarray(vehicle.thrust_max, float), M, a1, a2, b1, b2, kx,
                   float(vehicle.motor_time_constant), float(vehicle.mass), GRAVITY,
                   math.ceil(horizon / step - 1e-9), float(step), zmin, upright)
    depth = support_depth(vehicle.vertices)
    return ImpactLimits(min_height=zmin, altitude_loss=np.maximum(x[:, 2] - zmin, 0.0),
                        upright_time=upright, unrecoverable=zmin <= ground_height + depth)


# --- the other side: what a controller with perfect knowledge can demonstrably do ---------
#: The demonstration policies' (lead, gain, soft, top): aim lead s ahead (the motors lag, the body
#: turns meanwhile); the braked tilt-rate profile sqrt(2 gain theta), rad/s^2; within ``soft``
#: rad of upright the motors not pushing the turn stay at 60 % of their range, not at the
#: bottom (thrust while the turn ends); beyond 90 deg of tilt the motors pushing the turn go
#: to ``top`` of their range only (their thrust pushes the vehicle down there).
DEMO_POLICIES = tuple((lead, gain, soft, top) for lead in (0.0, 0.02, 0.04)
                      for gain in (100.0, 200.0, 300.0) for soft in (0.0, 0.5, 1.0)
                      for top in (1.0, 0.5, 0.25))


@njit(cache=True, error_model="numpy", inline="always")
def upright_command(g0, g1, g2, w, f, lead, gain, soft, top, M, inertia, inertia_inv, fmin,
                    fmax, f_cmd):
    """A time-optimal turn upright: bang-bang motor commands ``f_cmd`` toward the body rates
    of a braked turn (``|w_xy| = sqrt(2 gain theta)`` about the axis that rights the body),
    aimed at the attitude and rates ``lead`` s ahead (the motors lag; the attitude turned by
    the rates now, exactly, the rates by their acceleration now). ``g``: world z in the
    body frame (``R^T e3``), ``w`` the body rates, ``f`` the motor thrusts, ``M = I^-1`` times
    the allocation's torque rows. Within ``soft`` rad of upright the motors not pushing the
    turn stay at 60 % of their range; beyond 90 deg the ones pushing it go to ``top`` of it
    (their thrust points down there). Every motor full once upright and still. The recovery
    controller's braked righting flies it too (control.cascade.recovery_control), on the
    estimate and its model of the motors."""
    w0, w1, w2 = w[0], w[1], w[2]
    if g2 > math.cos(0.05) and math.hypot(w0, w1) < 1.0:
        for i in range(4):
            f_cmd[i] = fmax[i]
        return
    h0 = inertia[0, 0] * w0 + inertia[0, 1] * w1 + inertia[0, 2] * w2
    h1 = inertia[1, 0] * w0 + inertia[1, 1] * w1 + inertia[1, 2] * w2
    h2 = inertia[2, 0] * w0 + inertia[2, 1] * w1 + inertia[2, 2] * w2
    c0, c1, c2 = w1 * h2 - w2 * h1, w2 * h0 - w0 * h2, w0 * h1 - w1 * h0  # w x I w
    # the body's angular acceleration now, roll and pitch (scalars: no array per call, as
    # the recovery controller calls this every control step of a braked turn)
    dw0 = -(inertia_inv[0, 0] * c0 + inertia_inv[0, 1] * c1 + inertia_inv[0, 2] * c2)
    dw1 = -(inertia_inv[1, 0] * c0 + inertia_inv[1, 1] * c1 + inertia_inv[1, 2] * c2)
    for i in range(4):
        dw0 += M[0, i] * f[i]
    for i in range(4):
        dw1 += M[1, i] * f[i]
    p0, p1 = w0 + lead * dw0, w1 + lead * dw1  # the rates lead s ahead
    # and world z seen from the body then: g turned by -|w| lead about w (dg/dt = g x w,
    # exact for constant rates; a tumble turns the body 1-2 rad within a 40 ms lead)
    wn = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    if wn * lead > 1e-9:
        u0, u1, u2 = w0 / wn, w1 / wn, w2 / wn
        c, s = math.cos(wn * lead), math.sin(wn * lead)
        ug = u0 * g0 + u1 * g1 + u2 * g2
        q0 = g0 * c + (g1 * u2 - g2 * u1) * s + u0 * ug * (1.0 - c)
        q1 = g1 * c + (g2 * u0 - g0 * u2) * s + u1 * ug * (1.0 - c)
        q2 = g2 * c + (g0 * u1 - g1 * u0) * s + u2 * ug * (1.0 - c)
    else:
        q0, q1, q2 = g0, g1, g2
    n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
    theta = math.acos(min(max(q2 / n, -1.0), 1.0))
    a0, a1 = -q1, q0  # e3 x g: the axis that turns body z toward world z
    an = math.hypot(a0, a1)
    if an > 1e-9:
        a0, a1 = a0 / an, a1 / an
    else:
        a0, a1 = 1.0, 0.0
    want = math.sqrt(2.0 * gain * theta)
    d0, d1 = a0 * want - p0, a1 * want - p1
    low = 0.0 if theta > soft else 0.6
    high = 1.0 if g2 > 0.0 else top
    for i in range(4):
        f_cmd[i] = fmin[i] + (high if d0 * M[0, i] + d1 * M[1, i] > 0.0 else low) * (
            fmax[i] - fmin[i])


@njit(cache=True, error_model="numpy")
def upright_rollout(x, lead, gain, soft, top, h, n_steps, stop, done_cos, done_rate, scal,
                    inertia, inertia_inv, alloc, M, vertices, kinds, groups, prims, n_groups, cp,
                    fmin, fmax, ws, R, f_cmd, fa, va, fl):
    """Fly :func:`upright_command` with one policy's ``(lead, gain, soft, top)`` from the state
    ``x`` (17; advanced in place) on the simulator's own dynamics (``heun_step``, the world
    given: empty for free flight), the motors commanded every ``h`` s for up to ``n_steps``;
    return the lowest shell vertex height reached. It stops once that is at or below
    ``stop`` (the ground; or a height a caller ranking policies already has from another:
    the flight can no longer beat it) or once the body climbs within ``acos(done_cos)`` of
    upright turning slower than ``done_rate`` (roll/pitch, rad/s): the lowest point passed
    (the demonstration policies: 0.05 rad and 1 rad/s, upright and still; the predicted
    righting: half the tilt limit at a rate the braking holds within the limit). ``ws`` is a
    :func:`make_workspace` tuple, ``R`` (3, 3), ``f_cmd`` (4), ``fa`` (3), ``va`` (V, 3),
    ``fl`` (V) scratch. The demonstration policies (:func:`demonstrated_recovery`) and the
    recovery controller's predicted righting (control.cascade) fly it."""
    V = vertices.shape[0]
    low = np.inf
    quat_to_rotmat(x[6:10], R)
    for _ in range(n_steps):  # R's last row: world z in the body frame
        upright_command(R[2, 0], R[2, 1], R[2, 2], x[10:13], x[13:17], lead, gain, soft, top,
                        M, inertia, inertia_inv, fmin, fmax, f_cmd)
        heun_step(x, h, f_cmd, scal, inertia, inertia_inv, alloc, vertices, kinds, groups,
                  prims, n_groups, cp, -1, ws, fa, va, fl)
        quat_to_rotmat(x[6:10], R)
        for j in range(V):  # the lowest vertex
            low = min(low, x[2] + R[2, 0] * vertices[j, 0] + R[2, 1] * vertices[j, 1]
                      + R[2, 2] * vertices[j, 2])
        if low <= stop or (x[5] > 0.0 and R[2, 2] > done_cos
                           and math.hypot(x[10], x[11]) < done_rate):
            break  # down, or climbing and (nearly) upright and still: the lowest point passed
    return low


@njit(cache=True, error_model="numpy")
def _demo_kernel(x0, leads, gains, softs, tops, scal, inertia, inertia_inv, alloc, M, vertices, kinds, groups,
                 prims, n_groups, cp, fmin, fmax, h, n_steps, ground, lowest):
    V = vertices.shape[0]
    ws = make_workspace(V, kinds.shape[1], n_groups)
    R = np.empty((3, 3))
    f_cmd = np.empty(4)
    fa, va, fl = np.zeros(3), np.zeros((V, 3)), np.zeros(V, dtype=np.int8)
    x = np.empty(x0.shape[1])
    for b in range(x0.shape[0]):
        best = -np.inf
        for p in range(leads.shape[0]):
            x[:] = x0[b]
            low = upright_rollout(x, leads[p], gains[p], softs[p], tops[p], h, n_steps, ground,
                                  math.cos(0.05), 1.0, scal, inertia, inertia_inv, alloc, M,
                                  vertices, kinds[b], groups[b], prims[b], n_groups, cp, fmin,
                                  fmax, ws, R, f_cmd, fa, va, fl)
            best = max(best, low)
            if best > ground + 0.05:
                break
        lowest[b] = best


def demonstrated_recovery(states, vehicle, ground_height=0.0, duration=2.0, step=5e-4,
                          world=None, contact=None):
    """The other side of :func:`impact_limits`: per state (``(B,)``, m, world z) the lowest
    shell vertex height a demonstration policy (:data:`DEMO_POLICIES`, perfect knowledge of
    the state, the motors commanded every ``step``) keeps, flown for ``duration`` on the
    simulator's own dynamics (``heun_step``): the first policy found to keep 5 cm above
    ``ground_height``, else the best of them all. Above ``ground_height``, a controller
    could have recovered from that state (shown, not bounded: a better policy may exist);
    the true limit lies between this and :func:`impact_limits`.

    ``world``: the obstacles the policies fly among, a :class:`~..world.obstacles.World`
    or a :class:`~..world.obstacles.PackedWorld` of one world (shared) or one per state --
    a policy that turns upright into the pole it just hit meets it again. ``None``: free
    flight. A ground plane in it acts only within the step a flight ends in (a flight ends
    when the shell reaches ``ground_height``). ``contact``: its
    :class:`~..contact.model.ContactParams` (default: the defaults)."""
    from ..contact.model import ContactParams
    from ..world.obstacles import PackedWorld, World, pack

    x = np.array(states, dtype=float)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[1] != 17 or not np.isfinite(x).all():
        raise ValueError(f"states: expected finite rows of 17, got shape {np.shape(states)}")
    if world is None:
        world = World([], ground=False)
    if isinstance(world, World):
        world = pack(world)
    if not isinstance(world, PackedWorld) or world.n_trials not in (1, len(x)):
        raise ValueError(f"world: expected a World, or a PackedWorld of one world or one per "
                         f"state ({len(x)}), got {world!r:.80}")
    kinds, groups, prims = world.broadcast(len(x))
    arr = VehicleArrays(vehicle)
    I = arr.inertia
    M = rate_per_thrust(vehicle)
    leads, gains, softs, tops = (np.ascontiguousarray(c) for c in np.array(DEMO_POLICIES).T)
    lowest = np.empty(len(x))
    _demo_kernel(np.ascontiguousarray(x), leads, gains, softs, tops, as_array(arr.record())[0], I,
                 arr.inertia_inv, arr.alloc, M, arr.vertices, kinds, groups, prims,
                 world.n_groups, as_array((contact or ContactParams()).record())[0],
                 arr.thrust_min, arr.thrust_max, float(step), math.ceil(duration / step),
                 float(ground_height), lowest)
    return lowest
