"""Signed distance, outward normal and closest point of the obstacle primitives.

One implementation of each primitive's distance function, compiled with numba; the
simulator's contact kernel and the vectorised :func:`query` both call
:func:`primitive_sdf`. All distances are exact Euclidean signed distances (negative
inside), so they are 1-Lipschitz: the contact kernel uses that for an exact broad phase.
The closest surface point of ``x`` is ``x - d * n``.

Packed layout (what :mod:`tactile_recovery.world.obstacles` produces): per trial and
primitive, ``kind`` (int), ``group`` (int, the obstacle the primitive belongs to; compound
obstacles are unions of the primitives of one group) and 15 floats
``[cx, cy, cz, R00, R01, ..., R22, a, b, c]`` -- the primitive's centre, the rotation of its
local frame into the world, and its dimensions:

========== ===== ==========================================================
kind       value dimensions (a, b, c) and frame
========== ===== ==========================================================
none       0     inactive padding (distance +inf)
half-space 1     unused; the outward normal is the local z axis ``R[:, 2]``
box        2     half extents along the local axes
cylinder   3     radius, half length; the axis is the local z axis
sphere     4     radius
========== ===== ==========================================================

Every kind is convex, so its signed distance is a convex function of the point, and
:func:`primitive_sdf` returns it with its gradient (a subgradient where it has none: on a
sphere's centre, a cylinder's axis, inside a box): the contact's per-vertex bound
(``contact.model.shell_contact``) relies on both. A new kind must keep them or be excluded
there.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

KIND_NONE = 0
KIND_HALFSPACE = 1
KIND_BOX = 2
KIND_CYLINDER = 3
KIND_SPHERE = 4
PRIM_WIDTH = 15


@njit(cache=True, error_model="numpy", inline="always")
def _to_local(prm, j, x0, x1, x2):
    # local = R^T (x - c)
    d0, d1, d2 = x0 - prm[j, 0], x1 - prm[j, 1], x2 - prm[j, 2]
    l0 = prm[j, 3] * d0 + prm[j, 6] * d1 + prm[j, 9] * d2
    l1 = prm[j, 4] * d0 + prm[j, 7] * d1 + prm[j, 10] * d2
    l2 = prm[j, 5] * d0 + prm[j, 8] * d1 + prm[j, 11] * d2
    return l0, l1, l2


@njit(cache=True, error_model="numpy", inline="always")
def _to_world_dir(prm, j, n0, n1, n2):
    # world = R n
    return (
        prm[j, 3] * n0 + prm[j, 4] * n1 + prm[j, 5] * n2,
        prm[j, 6] * n0 + prm[j, 7] * n1 + prm[j, 8] * n2,
        prm[j, 9] * n0 + prm[j, 10] * n1 + prm[j, 11] * n2,
    )


@njit(cache=True, error_model="numpy", inline="always")
def _box_local(l0, l1, l2, h0, h1, h2):
    q0, q1, q2 = abs(l0) - h0, abs(l1) - h1, abs(l2) - h2
    s0 = 1.0 if l0 >= 0 else -1.0
    s1 = 1.0 if l1 >= 0 else -1.0
    s2 = 1.0 if l2 >= 0 else -1.0
    if q0 > 0.0 or q1 > 0.0 or q2 > 0.0:
        o0, o1, o2 = max(q0, 0.0), max(q1, 0.0), max(q2, 0.0)
        d = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
        return d, s0 * o0 / d, s1 * o1 / d, s2 * o2 / d
    # inside: the nearest face
    if q0 >= q1 and q0 >= q2:
        return q0, s0, 0.0, 0.0
    if q1 >= q2:
        return q1, 0.0, s1, 0.0
    return q2, 0.0, 0.0, s2


@njit(cache=True, error_model="numpy", inline="always")
def _cylinder_local(l0, l1, l2, radius, half_length):
    rho = math.sqrt(l0 * l0 + l1 * l1)
    if rho > 1e-12:
        u0, u1 = l0 / rho, l1 / rho
    else:  # on the axis: any radial direction is nearest; take local x
        u0, u1 = 1.0, 0.0
    sz = 1.0 if l2 >= 0 else -1.0
    qr = rho - radius
    qz = abs(l2) - half_length
    if qr > 0.0 and qz > 0.0:  # beyond the rim
        d = math.sqrt(qr * qr + qz * qz)
        return d, qr / d * u0, qr / d * u1, qz / d * sz
    if qr >= qz:  # nearest to (or outside) the side
        return qr, u0, u1, 0.0
    return qz, 0.0, 0.0, sz  # nearest to (or outside) a cap


@njit(cache=True, error_model="numpy", inline="always")
def primitive_sdf(kind, prm, j, x0, x1, x2):
    """Signed distance and outward unit normal ``(d, n0, n1, n2)`` of ``x`` to primitive ``prm[j]``.

    ``prm`` is a ``(P, 15)`` packed array (indexed, not sliced: slicing costs a reference
    count per call in the hot loop).
    """
    if kind == KIND_HALFSPACE:
        n0, n1, n2 = prm[j, 5], prm[j, 8], prm[j, 11]
        d = (x0 - prm[j, 0]) * n0 + (x1 - prm[j, 1]) * n1 + (x2 - prm[j, 2]) * n2
        return d, n0, n1, n2
    if kind == KIND_SPHERE:
        d0, d1, d2 = x0 - prm[j, 0], x1 - prm[j, 1], x2 - prm[j, 2]
        r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if r < 1e-12:
            return -prm[j, 12], 0.0, 0.0, 1.0
        return r - prm[j, 12], d0 / r, d1 / r, d2 / r
    if kind == KIND_BOX:
        l0, l1, l2 = _to_local(prm, j, x0, x1, x2)
        d, m0, m1, m2 = _box_local(l0, l1, l2, prm[j, 12], prm[j, 13], prm[j, 14])
        n0, n1, n2 = _to_world_dir(prm, j, m0, m1, m2)
        return d, n0, n1, n2
    if kind == KIND_CYLINDER:
        l0, l1, l2 = _to_local(prm, j, x0, x1, x2)
        d, m0, m1, m2 = _cylinder_local(l0, l1, l2, prm[j, 12], prm[j, 13])
        n0, n1, n2 = _to_world_dir(prm, j, m0, m1, m2)
        return d, n0, n1, n2
    return np.inf, 0.0, 0.0, 1.0


@njit(cache=True, error_model="numpy", inline="always")
def _query_kernel(kinds, groups, prims, n_groups, points, d_out, n_out):
    B, V = points.shape[0], points.shape[1]
    P = kinds.shape[1]
    for b in range(B):
        for v in range(V):
            for g in range(n_groups):
                d_out[b, v, g] = np.inf
                n_out[b, v, g, 0] = 0.0
                n_out[b, v, g, 1] = 0.0
                n_out[b, v, g, 2] = 1.0
            x0, x1, x2 = points[b, v, 0], points[b, v, 1], points[b, v, 2]
            for j in range(P):
                k = kinds[b, j]
                if k == KIND_NONE:
                    continue
                g = groups[b, j]
                d, n0, n1, n2 = primitive_sdf(k, prims[b], j, x0, x1, x2)
                if d < d_out[b, v, g]:  # union of a group's primitives: the minimum
                    d_out[b, v, g] = d
                    n_out[b, v, g, 0] = n0
                    n_out[b, v, g, 1] = n1
                    n_out[b, v, g, 2] = n2


def query(packed, points):
    """Signed distance, outward normal and closest point of ``points`` to every obstacle.

    ``packed`` is a :class:`~tactile_recovery.world.obstacles.PackedWorld`; ``points`` has
    shape ``(B, V, 3)`` (trials x query points, e.g. the 12 shell vertices), ``(V, 3)`` or
    ``(3,)``, broadcast against the world's trials. Returns ``(d, n, closest)`` of shapes
    ``(B, V, G)``, ``(B, V, G, 3)`` and ``(B, V, G, 3)`` with one column per obstacle ``G``
    (a compound obstacle is one column: the union of its parts). A trial with fewer
    obstacles than the widest has padding columns: ``d = inf``, ``closest = nan``.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim == 1:
        pts = pts[None, None, :]
    elif pts.ndim == 2:
        pts = pts[None, :, :]
    if pts.shape[-1] != 3 or pts.ndim != 3:
        raise ValueError(f"points must have shape (B, V, 3), (V, 3) or (3,), got {pts.shape}")
    B = max(pts.shape[0], packed.n_trials)
    pts = np.ascontiguousarray(np.broadcast_to(pts, (B,) + pts.shape[1:]))
    kinds, groups, prims = packed.broadcast(B)
    d = np.empty((B, pts.shape[1], packed.n_groups))
    n = np.empty(d.shape + (3,))
    _query_kernel(kinds, groups, prims, packed.n_groups, pts, d, n)
    with np.errstate(invalid="ignore"):  # padding columns: d = inf, closest = nan
        closest = pts[:, :, None, :] - d[..., None] * n
    return d, n, closest
