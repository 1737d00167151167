"""The clearance field (``field.model = "clearance"``, the default), compiled.

The paper's idea -- attraction to the nearest point of the path, motion along it, avoidance
of the points the shell has touched, from touch alone -- rebuilt from the vehicle's limits
(docs/field.md, "The clearance model", states the design, its defaults and the theorem):

1. **A guiding vector field per metre of arc** (Kapitanyuk et al. 2017, Yao et al. 2021):
   ``u = t + r_perp / L`` normalised, ``t`` the unit tangent of the (bypassed) path at the
   nearest point, ``r_perp`` the offset to it across the path, ``L`` the capture distance
   (45 deg approach at ``d = L``). Near the path ``d`` decays at the rate ``v / L``; far
   away the reference closes in at ``v``. Every gain is a length.
2. **Known points are obstacles with extent**: a touched point ``c`` is a ball of radius
   ``clearance`` (shell radius + tracking margin) that the reference may not enter, and a
   way past at ``pass = clearance + extent`` from it (``extent``: what touch cannot tell,
   how far the obstacle reaches beyond the point). Points closer together than two pass
   distances are one obstacle (a cluster): one way past, the envelope of its points, so a
   wall learnt by touch is a surface and its points' pushes never cancel.
3. **A committed way past**: a new cluster is passed beside, on the side of the path
   (away from the point's offset; a point on the path: the outside of the curve, on a
   straight path the left) unless that is the inside of a curve the bypass would make too
   tight to fly at ``v_GF`` within half the turn limit (then the outside); a cluster touched again -- the way beside did not clear it --
   is passed over (the paper escapes its cup by climbing). The rule runs when a point is
   learnt, never while flying: passes are consistent, nothing dithers.
4. **The bypass**: the path is shifted along each cluster's way past by the least amount
   that clears its points by ``pass``, with raised-cosine ramps long enough for the
   reference's turn acceleration at ``v_GF`` (``pi v sqrt(delta / a_max)``: half the turn
   limit at most); on an open path the shift tapers to 0 over the last ramp length, so the
   path still ends at ``h(1)``.
5. **The barrier** (:func:`barrier_filter`): after the turn limit the reference's velocity
   is projected so that ``n_j . v >= -gamma b_j`` for every known point (``b_j = |p - c_j|
   - clearance``, ``n_j`` the unit vector from ``c_j``): with the Euler update ``p += dt v``
   and ``gamma dt <= 1``, ``b_j >= 0`` is invariant (the theorem in docs/field.md).

Per known point the field keeps a :data:`KNOWN_META` row, written by :func:`learn_point`
(the loop's section 3 and :class:`~tactile_recovery.planning.field.FieldReference`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .nearest import nearest_tau
from .paths import path_eval

#: What the clearance field keeps per known point: the point's ``tau`` on the path, its
#: cluster (the index of the cluster's first point), the cluster's way past (a unit world
#: vector), the shift ``delta`` of the path that clears the point by ``pass``, and the
#: length of the shift's ramps.
KNOWN_META = np.dtype([("tau", np.float64), ("cluster", np.int64), ("escape", np.float64, 3),
                       ("delta", np.float64), ("ramp", np.float64), ("over", np.bool_)])

#: Samples of the nearest-point search when a point is learnt (once per point, so generous).
LEARN_SAMPLES = 64


def empty_meta(n_trials: int, max_known: int) -> np.ndarray:
    """``(n_trials, max_known)`` :data:`KNOWN_META` rows, zero."""
    return np.zeros((n_trials, max_known), dtype=KNOWN_META)


def tracking_margin(speed: float, turn_accel: float, position_wn: float, position_zeta: float,
                    lag: float) -> float:
    """A bound of the cascade's tracking error at the reference's tightest turn, m.

    The reference turns at most ``turn_accel`` at ``speed``: a circle of radius ``R = v^2 /
    a`` at ``w = a / v``. The position loop (``wn``, ``zeta``) with the acceleration fed
    forward, and the acceleration arriving through a first-order lag ``lag`` (tilt and motor
    time constants), has the error transfer ``E / P = lag s^3 / ((1 + lag s) s^2 + 2 zeta wn
    s + wn^2)``; its gain at ``w`` times ``R`` is the error's amplitude (docs/field.md
    compares it with flights: it bounds them by a factor of 2-3).
    """
    if turn_accel <= 0.0 or speed <= 0.0:
        return 0.0
    w = turn_accel / speed
    radius = speed * speed / turn_accel
    s = 1j * w
    den = (1.0 + lag * s) * s * s + 2.0 * position_zeta * position_wn * s + position_wn ** 2
    return float(abs(lag * s ** 3 / den) * radius)


@njit(cache=True, error_model="numpy", inline="always")
def _unit(a0, a1, a2):
    n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if n < 1e-12:
        return 0.0, 0.0, 0.0, 0.0
    return a0 / n, a1 / n, a2 / n, n


@njit(cache=True, error_model="numpy")
def _point_delta(path, c, tau, e, pass_distance, h, d1, d2):
    """The shift along ``e`` (made normal to the path at ``tau``) that puts the path at
    ``pass_distance`` from ``c``; 0 when the path already passes that far."""
    path_eval(path, tau, h, d1, d2)
    t0, t1, t2, _ = _unit(d1[0], d1[1], d1[2])
    o0, o1, o2 = c[0] - h[0], c[1] - h[1], c[2] - h[2]
    ot = o0 * t0 + o1 * t1 + o2 * t2
    o0, o1, o2 = o0 - ot * t0, o1 - ot * t1, o2 - ot * t2  # the offset across the path
    et = e[0] * t0 + e[1] * t1 + e[2] * t2
    e0, e1, e2, en = _unit(e[0] - et * t0, e[1] - et * t1, e[2] - et * t2)
    if en == 0.0:
        return 0.0
    oe = o0 * e0 + o1 * e1 + o2 * e2
    q0, q1, q2 = o0 - oe * e0, o1 - oe * e1, o2 - oe * e2
    perp2 = q0 * q0 + q1 * q1 + q2 * q2
    if perp2 >= pass_distance * pass_distance:
        return 0.0
    return max(0.0, oe + math.sqrt(pass_distance * pass_distance - perp2))


@njit(cache=True, error_model="numpy")
def learn_point(path, known, meta, n, location, fp):
    """Point ``n`` (``location``) joins the field: its cluster, the cluster's way past and
    the shifts of every point of the cluster (section 3 of the module docstring). Returns
    ``n + 1``."""
    h = np.empty(3)
    d1 = np.empty(3)
    d2 = np.empty(3)
    for i in range(3):
        known[n, i] = location[i]
    c = known[n]
    m = meta[n]
    m.tau = nearest_tau(path, c, LEARN_SAMPLES, 6, h, d1, d2)  # once per point: generous
    # the cluster: every earlier point closer than two pass distances, with its cluster
    pass_distance = fp.clearance + fp.extent
    merge = 2.0 * pass_distance
    root = n
    merging = np.zeros(n + 1, dtype=np.bool_)  # the clusters the new point joins
    for j in range(n):
        dd = math.sqrt((known[j, 0] - c[0]) ** 2 + (known[j, 1] - c[1]) ** 2
                       + (known[j, 2] - c[2]) ** 2)
        if dd < merge:
            merging[meta[j].cluster] = True
            root = min(root, meta[j].cluster)
    joined = root < n
    for k in range(n):
        if merging[meta[k].cluster]:
            meta[k].cluster = root
    m.cluster = root
    # the way past: a new cluster beside, on the side of the path; one touched again, over
    path_eval(path, m.tau, h, d1, d2)
    t0, t1, t2, _ = _unit(d1[0], d1[1], d1[2])
    e0, e1, e2 = 0.0, 0.0, 0.0
    if joined:
        e0, e1, e2, en = _unit(-t2 * t0, -t2 * t1, 1.0 - t2 * t2)  # up, across the path
        if en == 0.0:
            e0, e1, e2, en = _unit(1.0 - t0 * t0, -t0 * t1, -t0 * t2)
    else:
        l0, l1, l2, ln = _unit(-t1, t0, 0.0)  # left of the path, level
        if ln == 0.0:  # a vertical path: world x across it
            l0, l1, l2, ln = _unit(1.0 - t0 * t0, -t0 * t1, -t0 * t2)
        side = (c[0] - h[0]) * l0 + (c[1] - h[1]) * l1 + (c[2] - h[2]) * l2
        # the path's signed curvature toward l (> 0: the curve bends left)
        hn2 = d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]
        bend = (d2[0] * l0 + d2[1] * l1 + d2[2] * l2) / hn2 if hn2 > 0.0 else 0.0
        if abs(side) < 1e-3:  # on the path: the outside of its curve, else the left
            side = bend if abs(bend) > 1e-9 else -1.0
        sgn = -1.0 if side > 0.0 else 1.0
        if bend * sgn > 0.0:  # beside on the inside of the curve: flyable at v_GF?
            ex = np.array((sgn * l0, sgn * l1, sgn * l2))
            d_in = _point_delta(path, c, m.tau, ex, fp.clearance + fp.extent, h, d1, d2)
            radius = 1.0 / abs(bend) - d_in  # the bypass's radius there
            if radius <= 0.0 or fp.speed * fp.speed / radius > 0.5 * fp.max_accel:
                sgn = -sgn  # no: the outside
            path_eval(path, m.tau, h, d1, d2)
        e0, e1, e2 = sgn * l0, sgn * l1, sgn * l2
    over = joined
    for k in range(n + 1):
        if meta[k].cluster != root:
            continue
        mk = meta[k]
        mk.escape[0] = e0
        mk.escape[1] = e1
        mk.escape[2] = e2
        mk.over = over
        delta = _point_delta(path, known[k], mk.tau, mk.escape, pass_distance, h, d1, d2)
        mk.delta = delta
        mk.ramp = math.pi * fp.speed * math.sqrt(delta / fp.max_accel)
    return n + 1


@njit(cache=True, error_model="numpy", inline="always")
def _ramp(s, plateau, ramp):
    """The bypass profile at arc distance ``s`` from a point (1 on the plateau, a raised
    cosine down to 0 over ``ramp``) and its derivative with respect to ``s``."""
    a = abs(s)
    if a <= plateau:
        return 1.0, 0.0
    if ramp <= 0.0 or a >= plateau + ramp:
        return 0.0, 0.0
    z = (a - plateau) / ramp
    val = 0.5 * (1.0 + math.cos(math.pi * z))
    der = -0.5 * math.pi / ramp * math.sin(math.pi * z)
    return val, (der if s > 0.0 else -der)


@njit(cache=True, error_model="numpy")
def bypass(path, tau, known, meta, n_known, fp, h, d1, t, shift, dshift, best, bestd):
    """The bypassed path at ``tau``: ``h`` shifted by ``shift`` (each cluster's envelope of
    its points' ramps along its way past, made normal to the path), ``dshift`` its
    derivative per metre of arc; ``t`` the unit tangent of the original path. ``best``,
    ``bestd``: scratch of ``n_known``."""
    hn = math.sqrt(d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2])
    for i in range(3):
        t[i] = d1[i] / hn if hn > 0.0 else 0.0
        shift[i] = 0.0
        dshift[i] = 0.0
    if n_known == 0 or hn == 0.0:
        return
    closed = path[1] != 0.0
    pass_distance = fp.clearance + fp.extent
    for j in range(n_known):
        best[j] = 0.0
        bestd[j] = 0.0
    for j in range(n_known):
        m = meta[j]
        if m.delta <= 0.0:
            continue
        dtau = tau - m.tau
        if closed:
            dtau -= math.floor(dtau + 0.5)
        val, der = _ramp(dtau * hn, pass_distance, m.ramp)
        if not closed and m.ramp > 0.0:  # an open path ends on itself: the shift tapers
            left = (1.0 - tau) * hn  # to 0 over the last ramp length
            if left < m.ramp:
                der = der * left / m.ramp - val / m.ramp
                val *= left / m.ramp
        k = m.cluster
        if m.delta * val > best[k]:
            best[k] = m.delta * val
            bestd[k] = m.delta * der
    for k in range(n_known):
        if best[k] <= 0.0 and bestd[k] == 0.0:
            continue
        e = meta[k].escape
        et = e[0] * t[0] + e[1] * t[1] + e[2] * t[2]
        e0, e1, e2, en = _unit(e[0] - et * t[0], e[1] - et * t[1], e[2] - et * t[2])
        shift[0] += best[k] * e0
        shift[1] += best[k] * e1
        shift[2] += best[k] * e2
        dshift[0] += bestd[k] * e0
        dshift[1] += bestd[k] * e1
        dshift[2] += bestd[k] * e2


@njit(cache=True, error_model="numpy")
def clearance_direction(path, x, tau, h, d1, known, meta, n_known, fp, out):
    """The clearance field's direction at ``x`` (unit, into ``out``) from the nearest point
    ``h(tau)`` and ``h'``; returns the distance to the bypassed path."""
    m = max(n_known, 1)
    buf = np.empty(9 + 2 * m)  # one allocation for the five vectors (it is every step's)
    t, shift, dshift = buf[0:3], buf[3:6], buf[6:9]
    best, bestd = buf[9:9 + m], buf[9 + m:9 + 2 * m]
    bypass(path, tau, known, meta, n_known, fp, h, d1, t, shift, dshift, best, bestd)
    # the bypassed path's point and unit tangent
    r0 = h[0] + shift[0] - x[0]
    r1 = h[1] + shift[1] - x[1]
    r2 = h[2] + shift[2] - x[2]
    u0, u1, u2, un = _unit(t[0] + dshift[0], t[1] + dshift[1], t[2] + dshift[2])
    d = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    at_end = path[1] == 0.0 and tau >= 1.0
    if at_end or un == 0.0:  # the end of an open path: straight at it
        a0, a1, a2, an = _unit(r0, r1, r2)
        out[0], out[1], out[2] = a0, a1, a2
        return d
    rt = r0 * u0 + r1 * u1 + r2 * u2
    L = fp.capture_distance
    g0 = u0 + (r0 - rt * u0) / L
    g1 = u1 + (r1 - rt * u1) / L
    g2 = u2 + (r2 - rt * u2) / L
    a0, a1, a2, an = _unit(g0, g1, g2)
    out[0], out[1], out[2] = a0, a1, a2
    return d


@njit(cache=True, error_model="numpy")
def barrier_filter(p, v, known, n_known, radius, gamma):
    """``v`` in place such that ``n_j . v >= -gamma b_j`` for every known point (``b_j =
    |p - c_j| - radius``): two rounds of projection on each violated half-space, then a
    uniform scaling (which keeps every ``b_j >= 0`` constraint once it holds: ``v = 0``
    satisfies them all). Returns how much the filter changed ``v`` (m/s)."""
    if n_known == 0:
        return 0.0
    v0, v1, v2 = v[0], v[1], v[2]
    for _ in range(2):
        for j in range(n_known):
            q0, q1, q2 = p[0] - known[j, 0], p[1] - known[j, 1], p[2] - known[j, 2]
            n0, n1, n2, qn = _unit(q0, q1, q2)
            if qn == 0.0:
                continue
            lim = -gamma * (qn - radius)
            vn = n0 * v[0] + n1 * v[1] + n2 * v[2]
            if vn < lim:
                v[0] += (lim - vn) * n0
                v[1] += (lim - vn) * n1
                v[2] += (lim - vn) * n2
    s = 1.0
    for j in range(n_known):
        q0, q1, q2 = p[0] - known[j, 0], p[1] - known[j, 1], p[2] - known[j, 2]
        n0, n1, n2, qn = _unit(q0, q1, q2)
        b = qn - radius
        if qn == 0.0 or b < 0.0:
            continue
        vn = n0 * v[0] + n1 * v[1] + n2 * v[2]
        # (a projection's rounding, ~1e-17, is not a violation: on the surface, b = 0, it
        # would stop a velocity that slides along it)
        if vn < -gamma * b - 1e-12 * (1.0 + abs(vn)):
            s = min(s, gamma * b / (-vn))
    for i in range(3):
        v[i] *= s
    return math.sqrt((v[0] - v0) ** 2 + (v[1] - v1) ** 2 + (v[2] - v2) ** 2)
