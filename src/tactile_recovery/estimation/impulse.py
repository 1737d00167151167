"""The impulse model: the jump in velocity and body rate a touch predicts (Eqs. 2-5).

Given the pre-collision velocity ``v`` (world), angular velocity, attitude ``R`` and the set
of touched vertices, predict ``(dv, domega)`` for a restitution ``e`` and friction ``mu``.
The estimator does not know the surface: at a touched vertex ``i`` it assumes the contact
direction ``n_c`` is the rod direction through that vertex (paper section 3), so the
obstacle's outward normal is ``n = -R d_i`` (docs/deviations.md, "Eqs. 4/11 normal").

Per touched vertex, with ``r = R r_i`` and ``v_i = v + omega x r`` (Eq. 2), only a vertex
that approaches (``n . v_i < 0``) takes an impulse:

* normal impulse (Eq. 4, textbook denominator):
  ``j_n = -(1 + e) (n . v_i) / (1/m + n . ((I_w^-1 (r x n)) x r))``, ``I_w = R I R^T``;
* friction (Eq. 4's ``mu t`` with ``t = -v_t / |v_t|``): ``j_t = mu j_n``, capped at the
  impulse that would stop the slip, and scaled down further if the friction of several
  vertices together would add kinetic energy;

and the two ways of combining several touched vertices:

* ``"paper"`` (Eq. 5 read dimensionally; docs/deviations.md): the normalised sum over the ``k`` approaching
  vertices, ``dv = (1/k) sum j_i / m``, ``domega = (1/k) sum I_w^-1 (r_i x j_i)``. Each
  ``j_i`` is computed as if its vertex were alone, so a symmetric two-vertex impact (a
  face-on hit) gets about half the true jump: each single-point effective mass includes a
  rotation that the pair cancels.
* ``"simultaneous"`` (default): the normal impulses of all approaching vertices solve the
  coupled restitution conditions ``K lambda = -(1 + e) v_n`` with ``lambda >= 0``
  (projected Gauss-Seidel), ``K_ab = n_a . (n_b / m + (I_w^-1 (r_b x n_b)) x r_a)``; friction
  as above; the impulses are summed. For one vertex both models agree exactly.

Both conserve or lose kinetic energy for ``e <= 1``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..math3d import quat_to_rotmat

IMPULSE_MODELS = ("simultaneous", "paper")


@njit(cache=True, error_model="numpy")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, error_model="numpy")
def _mat3(M, x0, x1, x2):
    return (M[0, 0] * x0 + M[0, 1] * x1 + M[0, 2] * x2,
            M[1, 0] * x0 + M[1, 1] * x1 + M[1, 2] * x2,
            M[2, 0] * x0 + M[2, 1] * x1 + M[2, 2] * x2)


@njit(cache=True, error_model="numpy")
def _response(Iw_inv, mass, r, d, a):
    """Velocity change at point ``a`` per unit impulse ``d`` applied at point ``r``."""
    c0, c1, c2 = _cross(r[0], r[1], r[2], d[0], d[1], d[2])
    u0, u1, u2 = _mat3(Iw_inv, c0, c1, c2)
    s0, s1, s2 = _cross(u0, u1, u2, a[0], a[1], a[2])
    return d[0] / mass + s0, d[1] / mass + s1, d[2] / mass + s2


@njit(cache=True, error_model="numpy")
def predict_impulse(v, w_world, R, active, vertices, rod_dirs, mass, inertia_inv_body, e, mu,
                    simultaneous, dv, dw):
    """Write the predicted jumps ``dv`` (world) and ``dw`` (world) for the ``active`` vertices.

    ``v``, ``w_world``: pre-collision velocity and angular velocity (world frame); ``R``:
    attitude; ``active`` (V,) bool; ``rod_dirs`` (V, 3) outward rod direction per vertex
    (body). Returns the number of vertices that took an impulse.
    """
    V = vertices.shape[0]
    Iw_inv = R @ inertia_inv_body @ R.T
    r = np.empty((V, 3))
    n = np.empty((V, 3))
    vn = np.empty(V)
    idx = np.empty(V, dtype=np.int64)
    k = 0
    for i in range(V):
        if not active[i]:
            continue
        ri = R @ vertices[i]
        ni = -(R @ rod_dirs[i])  # the obstacle's outward normal: against the rod
        c0, c1, c2 = _cross(w_world[0], w_world[1], w_world[2], ri[0], ri[1], ri[2])
        vni = (v[0] + c0) * ni[0] + (v[1] + c1) * ni[1] + (v[2] + c2) * ni[2]
        if vni < 0.0:  # approaching: this vertex takes an impulse
            r[k] = ri
            n[k] = ni
            vn[k] = vni
            idx[k] = i
            k += 1
    for i in range(3):
        dv[i] = 0.0
        dw[i] = 0.0
    if k == 0:
        return 0
    lam = np.zeros(k)
    if simultaneous:
        K = np.empty((k, k))
        for a in range(k):
            for b in range(k):
                q0, q1, q2 = _response(Iw_inv, mass, r[b], n[b], r[a])
                K[a, b] = n[a, 0] * q0 + n[a, 1] * q1 + n[a, 2] * q2
        for _ in range(50):  # projected Gauss-Seidel on K lam = -(1 + e) vn, lam >= 0
            for a in range(k):
                res = -(1.0 + e) * vn[a]
                for b in range(k):
                    res -= K[a, b] * lam[b]
                lam[a] = max(0.0, lam[a] + res / K[a, a])
    else:
        for a in range(k):
            q0, q1, q2 = _response(Iw_inv, mass, r[a], n[a], r[a])
            lam[a] = -(1.0 + e) * vn[a] / (n[a, 0] * q0 + n[a, 1] * q1 + n[a, 2] * q2)  # Eq. 4
    Jn = np.zeros(3)  # normal impulses and their moments
    Ln = np.zeros(3)
    Jt = np.zeros(3)  # friction impulses and their moments
    Lt = np.zeros(3)
    t = np.empty(3)
    for a in range(k):
        # friction opposite the vertex's tangential (slip) velocity, capped to stop the slip
        c0, c1, c2 = _cross(w_world[0], w_world[1], w_world[2], r[a, 0], r[a, 1], r[a, 2])
        vi0, vi1, vi2 = v[0] + c0, v[1] + c1, v[2] + c2
        t0 = vi0 - vn[a] * n[a, 0]
        t1 = vi1 - vn[a] * n[a, 1]
        t2 = vi2 - vn[a] * n[a, 2]
        vt = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        jt = 0.0
        t[0], t[1], t[2] = 0.0, 0.0, 0.0
        if vt > 1e-9 and mu > 0.0:
            t[0], t[1], t[2] = -t0 / vt, -t1 / vt, -t2 / vt
            q0, q1, q2 = _response(Iw_inv, mass, r[a], t, r[a])
            jt = min(mu * lam[a], vt / (t[0] * q0 + t[1] * q1 + t[2] * q2))
        for i in range(3):
            Jn[i] += lam[a] * n[a, i]
            Jt[i] += jt * t[i]
        m0, m1, m2 = _cross(r[a, 0], r[a, 1], r[a, 2], lam[a] * n[a, 0], lam[a] * n[a, 1],
                            lam[a] * n[a, 2])
        Ln[0] += m0
        Ln[1] += m1
        Ln[2] += m2
        m0, m1, m2 = _cross(r[a, 0], r[a, 1], r[a, 2], jt * t[0], jt * t[1], jt * t[2])
        Lt[0] += m0
        Lt[1] += m1
        Lt[2] += m2
    scale = 1.0 if simultaneous else 1.0 / k  # Eq. 5's normalisation
    dvn = np.empty(3)
    dwn = np.empty(3)
    dvt = np.empty(3)
    dwt = np.empty(3)
    u0, u1, u2 = _mat3(Iw_inv, Ln[0], Ln[1], Ln[2])
    dwn[0], dwn[1], dwn[2] = scale * u0, scale * u1, scale * u2
    u0, u1, u2 = _mat3(Iw_inv, Lt[0], Lt[1], Lt[2])
    dwt[0], dwt[1], dwt[2] = scale * u0, scale * u1, scale * u2
    for i in range(3):
        dvn[i] = scale * Jn[i] / mass
        dvt[i] = scale * Jt[i] / mass
    # friction may only take energy away: the normal impulses alone never add any (e <= 1),
    # and friction's share is scaled down where several capped slips together would
    Iw = np.linalg.inv(Iw_inv)
    lin = 0.0
    quad = 0.0
    for i in range(3):
        hw_t = Iw[i, 0] * dwt[0] + Iw[i, 1] * dwt[1] + Iw[i, 2] * dwt[2]
        lin += mass * (v[i] + dvn[i]) * dvt[i] + (w_world[i] + dwn[i]) * hw_t
        quad += 0.5 * (mass * dvt[i] * dvt[i] + dwt[i] * hw_t)
    f = 1.0
    if quad > 0.0 and lin + quad > 0.0:
        f = max(0.0, -lin / quad)
    for i in range(3):
        dv[i] = dvn[i] + f * dvt[i]
        dw[i] = dwn[i] + f * dwt[i]
    return k


def impulse_batch(v, w_world, q, active, vehicle, e: float = 0.8, mu: float = 0.1,
                  model: str = "simultaneous"):
    """Batched :func:`predict_impulse`: ``v, w_world (B, 3)``, ``q (B, 4)``, ``active (B, V)``.

    Returns ``dv (B, 3)`` and ``dw (B, 3)``, world frame.
    """
    if model not in IMPULSE_MODELS:
        raise ValueError(f"estimator.impulse_model: {model!r} is not one of {list(IMPULSE_MODELS)}")
    v = np.atleast_2d(np.asarray(v, dtype=float))
    B = v.shape[0]
    w_world = np.broadcast_to(np.asarray(w_world, dtype=float), (B, 3))
    q = np.broadcast_to(np.asarray(q, dtype=float), (B, 4))
    active = np.broadcast_to(np.asarray(active, dtype=bool), (B, vehicle.n_vertices))
    verts = np.ascontiguousarray(vehicle.vertices, dtype=float)
    dirs = np.ascontiguousarray(vehicle.vertex_normals, dtype=float)
    I_inv = np.linalg.inv(vehicle.inertia)
    dv = np.zeros((B, 3))
    dw = np.zeros((B, 3))
    R = np.empty((3, 3))
    for b in range(B):
        quat_to_rotmat(np.ascontiguousarray(q[b]), R)
        predict_impulse(np.ascontiguousarray(v[b]), np.ascontiguousarray(w_world[b]), R,
                        np.ascontiguousarray(active[b]), verts, dirs, vehicle.mass, I_inv,
                        float(e), float(mu), model == "simultaneous", dv[b], dw[b])
    return dv, dw
