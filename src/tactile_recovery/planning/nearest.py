"""The nearest point of a path (paper Eqs. 12-13), compiled; both field models use it.

* :func:`nearest_tau`: ``n`` uniform samples, the nearest by brute force, then ``i`` Newton
  steps of Eq. 13 (guards: docs/field.md, "Nearest point").
* :func:`nearest_tau_near`: the same within a window around a previous ``tau`` -- the
  nearest point *tracked* along the path, so a path that comes back near itself does not
  make it jump to the other branch; :func:`track_taus` along a trajectory.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .paths import path_eval, wrap_tau


@njit(cache=True, error_model="numpy", inline="always")
def _dist2(path, tau, x, h, d1, d2):
    path_eval(path, tau, h, d1, d2)
    return (h[0] - x[0]) ** 2 + (h[1] - x[1]) ** 2 + (h[2] - x[2]) ** 2


@njit(cache=True, error_model="numpy")
def _newton_tau(path, x, tau, best, step_max, n_newton, h, d1, d2):
    """``n_newton`` steps of Eq. 13 from ``tau`` (squared distance ``best``), each at most
    ``step_max``; ``h, d1, d2`` left at the returned tau."""
    for _ in range(n_newton):
        path_eval(path, tau, h, d1, d2)
        g = 0.0
        hh = 0.0
        curv = 0.0
        for i in range(3):
            r = h[i] - x[i]
            g += r * d1[i]
            hh += d1[i] * d1[i]
            curv += r * d2[i]
        den = hh + curv
        if den <= 1e-12 * (hh + 1e-300):
            den = hh  # not convex here: a Gauss-Newton step instead of Eq. 13's
        if den <= 0.0:
            break
        step = min(max(-g / den, -step_max), step_max)
        # a step that goes uphill is halved (at most 8 times) rather than taken
        improved = False
        for _ in range(9):
            new = wrap_tau(path, tau + step)
            e = _dist2(path, new, x, h, d1, d2)
            if e <= best:
                improved = True
                break
            step *= 0.5
        if not improved:
            break
        best = e
        tau = new
    path_eval(path, tau, h, d1, d2)
    return tau


@njit(cache=True, error_model="numpy")
def nearest_tau(path, x, n_samples, n_newton, h, d1, d2):
    """``tau_min`` of Eq. 12 for the point ``x``: brute force over ``n_samples`` then
    ``n_newton`` steps of Eq. 13 (``h, d1, d2`` are scratch 3-vectors, left at tau_min)."""
    closed = path[1] != 0.0
    span = n_samples if closed else n_samples - 1  # closed: tau = 1 is tau = 0
    best, best_tau = np.inf, 0.0
    for i in range(n_samples):
        tau = i / span
        e = _dist2(path, tau, x, h, d1, d2)
        if e < best:
            best, best_tau = e, tau
    # never leave the sample's neighbourhood
    return _newton_tau(path, x, best_tau, best, 1.0 / span, n_newton, h, d1, d2)


@njit(cache=True, error_model="numpy")
def nearest_tau_near(path, x, tau0, half, n_samples, n_newton, h, d1, d2):
    """The nearest point to ``x`` within ``half`` (in tau) of ``tau0``: the nearest point
    *tracked* along the path, so a path that comes back near itself (a crossing, a hairpin)
    does not make it jump to the other branch. Brute force over ``n_samples`` in the
    window, then Newton (within one sample spacing)."""
    spacing = 2.0 * half / (n_samples - 1)
    best, best_tau = np.inf, tau0
    for i in range(n_samples):
        tau = wrap_tau(path, tau0 - half + i * spacing)
        e = _dist2(path, tau, x, h, d1, d2)
        if e < best:
            best, best_tau = e, tau
    return _newton_tau(path, x, best_tau, best, spacing, n_newton, h, d1, d2)


@njit(cache=True, error_model="numpy")
def track_taus(path, points, half, n_samples, n_newton, taus, dists):
    """:func:`nearest_tau_near` along a trajectory ``points (N, 3)``: the first point's
    nearest point globally, each next one's within ``half`` of the previous."""
    h = np.empty(3)
    d1 = np.empty(3)
    d2 = np.empty(3)
    for n in range(points.shape[0]):
        if n == 0:
            taus[n] = nearest_tau(path, points[n], 4 * n_samples, n_newton, h, d1, d2)
        else:
            taus[n] = nearest_tau_near(path, points[n], taus[n - 1], half, n_samples,
                                       n_newton, h, d1, d2)
        dists[n] = np.sqrt((h[0] - points[n, 0]) ** 2 + (h[1] - points[n, 1]) ** 2
                           + (h[2] - points[n, 2]) ** 2)
