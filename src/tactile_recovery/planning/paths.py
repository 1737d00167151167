"""Paths ``h(tau)``, ``tau`` in [0, 1], with ``h'`` and ``h''`` (paper section 4.2.2).

Every path packs into one flat float array that the compiled kernels read
(:func:`path_eval`), so a batch can give each trial its own path. Two families cover the
shapes we ship:

* **piecewise polynomials** (kind 0): a line segment, a polynomial of any degree, a cubic
  spline through waypoints (scipy's ``CubicSpline``, open or periodic). Layout
  ``[0, closed, M, K, breaks (M + 1), coefficients (M, K + 1, 3)]``; on segment ``m``,
  ``h(tau) = sum_k c[m, k] s^k`` with ``s = tau - breaks[m]``.
* **trigonometric sums** (kind 1): an ellipse, a Lissajous curve. Layout
  ``[1, closed, M, 0, centre (3), terms (M, 4)]`` with terms ``(axis, amplitude,
  frequency, phase)``: ``h_axis(tau) += amplitude cos(2 pi frequency tau + phase)``.

Closed paths (``closed = 1``) wrap ``tau`` around (``h(0) = h(1)`` with matching
derivatives); open ones end at ``h(1)``. Derivatives are with respect to ``tau`` (so
``|h'|`` is the path's length for a uniformly parametrised path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

HEADER = 4
KIND_PPOLY, KIND_TRIG = 0, 1


@njit(cache=True, error_model="numpy", inline="always")
def wrap_tau(path, tau):
    """``tau`` wrapped into [0, 1) on a closed path, clamped to [0, 1] on an open one."""
    if path[1] != 0.0:
        return tau - np.floor(tau)
    return min(max(tau, 0.0), 1.0)


@njit(cache=True, error_model="numpy")
def path_eval(path, tau, h, d1, d2):
    """``h(tau)``, ``h'(tau)``, ``h''(tau)`` into ``h, d1, d2`` (3-vectors)."""
    tau = wrap_tau(path, tau)
    M = int(path[2])
    for i in range(3):
        h[i] = 0.0
        d1[i] = 0.0
        d2[i] = 0.0
    if path[0] == KIND_TRIG:
        for i in range(3):
            h[i] = path[HEADER + i]
        base = HEADER + 3
        for m in range(M):
            j = base + 4 * m
            ax = int(path[j])
            amp, w = path[j + 1], 2.0 * np.pi * path[j + 2]
            ang = w * tau + path[j + 3]
            c, s = np.cos(ang), np.sin(ang)
            h[ax] += amp * c
            d1[ax] -= amp * w * s
            d2[ax] -= amp * w * w * c
        return
    K = int(path[3])
    breaks = HEADER
    # the segment holding tau: the last break <= tau (binary search)
    lo, hi = 0, M - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if path[breaks + mid] <= tau:
            lo = mid
        else:
            hi = mid - 1
    s = tau - path[breaks + lo]
    c0 = HEADER + M + 1 + lo * (K + 1) * 3
    for k in range(K, -1, -1):  # Horner, with the first two derivatives
        for i in range(3):
            c = path[c0 + 3 * k + i]
            d2[i] = d2[i] * s + 2.0 * d1[i]
            d1[i] = d1[i] * s + h[i]
            h[i] = h[i] * s + c


@njit(cache=True, error_model="numpy")
def eval_many(path, taus, out):
    h = np.empty(3)
    d1 = np.empty(3)
    d2 = np.empty(3)
    for n in range(taus.shape[0]):
        path_eval(path, taus[n], h, d1, d2)
        out[n, 0] = h
        out[n, 1] = d1
        out[n, 2] = d2


def sample_points(packed, n: int) -> np.ndarray:
    """``n`` points ``h(tau)`` (n, 3) at ``tau`` evenly spaced over [0, 1] of a packed path."""
    out = np.empty((n, 3, 3))
    eval_many(np.ascontiguousarray(packed, dtype=float), np.linspace(0.0, 1.0, n), out)
    return out[:, 0]


def packed_length(packed, n: int = 2001) -> float:
    """A packed path's length: the polyline through ``n`` of its points."""
    pts = sample_points(packed, n)
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


class Path:
    """Base class: a packed array, open or closed, and vectorised evaluation."""

    closed: bool = False

    def pack(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def evaluate(self, tau) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, h', h'')`` at the given ``tau`` values, each ``(N, 3)``."""
        taus = np.atleast_1d(np.asarray(tau, dtype=float))
        out = np.empty((taus.shape[0], 3, 3))
        eval_many(self.pack(), taus, out)
        return out[:, 0], out[:, 1], out[:, 2]

    def points(self, n: int = 400) -> np.ndarray:
        """``n`` points along the path (for plots)."""
        return sample_points(self.pack(), n)

    def max_speed(self, n: int = 2001) -> float:
        """``h'_max``, the largest ``|h'(tau)|`` (Eq. 26), from a dense sampling."""
        return float(np.linalg.norm(self.evaluate(np.linspace(0.0, 1.0, n))[1], axis=1).max())

    def length(self, n: int = 2001) -> float:
        return packed_length(self.pack(), n)


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ValueError(f"{what}: expected a finite 3-vector, got {v!r}")
    return a


def _ppoly(breaks, coefs, closed: bool) -> np.ndarray:
    """Pack breaks (M + 1,) and coefficients (M, K + 1, 3), lowest power first."""
    M, K1, _ = coefs.shape
    return np.concatenate([[KIND_PPOLY, float(closed), M, K1 - 1], breaks, coefs.ravel()])


@dataclass
class Line(Path):
    """The segment from ``start`` to ``end`` (open)."""

    start: tuple = (0.0, 0.0, 1.0)
    end: tuple = (1.0, 0.0, 1.0)

    def pack(self) -> np.ndarray:
        a, b = _vec3(self.start, "path.start"), _vec3(self.end, "path.end")
        if np.linalg.norm(b - a) < 1e-9:
            raise ValueError("path.end: must differ from path.start")
        return _ppoly(np.array([0.0, 1.0]), np.stack([a, b - a])[None], False)


@dataclass
class Polynomial(Path):
    """``h(tau) = sum_k coefficients[k] tau^k`` (rows: powers 0, 1, 2, ...; open)."""

    coefficients: tuple = ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0))

    def pack(self) -> np.ndarray:
        c = np.asarray(self.coefficients, dtype=float)
        if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] < 2 or not np.isfinite(c).all():
            raise ValueError("path.coefficients: expected >= 2 finite rows [cx, cy, cz]")
        return _ppoly(np.array([0.0, 1.0]), c[None], False)


@dataclass
class Spline(Path):
    """A cubic spline through ``waypoints`` (N, 3), ``tau`` proportional to the chord length.

    Open: not-a-knot ends. ``closed=True``: periodic (the first waypoint is not repeated).
    """

    waypoints: tuple = ((0.0, 0.0, 1.0), (1.0, 1.0, 1.0), (2.0, 0.0, 1.0))
    closed: bool = False

    def pack(self) -> np.ndarray:
        from scipy.interpolate import CubicSpline

        w = np.asarray(self.waypoints, dtype=float)
        if w.ndim != 2 or w.shape[1] != 3 or not np.isfinite(w).all():
            raise ValueError("path.waypoints: expected rows of finite [x, y, z]")
        need = 3 if self.closed else 2
        if w.shape[0] < need:
            raise ValueError(f"path.waypoints: need at least {need} waypoints")
        if self.closed:
            w = np.vstack([w, w[:1]])
        seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
        if np.any(seg < 1e-9):
            raise ValueError("path.waypoints: consecutive waypoints must differ")
        tau = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
        if w.shape[0] == 2:
            return Line(w[0], w[1]).pack()
        cs = CubicSpline(tau, w, bc_type="periodic" if self.closed else "not-a-knot")
        coefs = np.ascontiguousarray(cs.c[::-1].transpose(1, 0, 2))  # (M, 4, 3), low first
        return _ppoly(cs.x, coefs, self.closed)


def _trig(center, terms, closed: bool) -> np.ndarray:
    t = np.asarray(terms, dtype=float).reshape(-1, 4)
    return np.concatenate([[KIND_TRIG, float(closed), t.shape[0], 0], center, t.ravel()])


@dataclass
class Ellipse(Path):
    """The ellipse about ``center`` with semi-axes ``(a, b)`` in a horizontal plane, its
    ``a`` axis at ``yaw_deg`` from x; traversed counter-clockwise from the ``a`` end (closed)."""

    center: tuple = (0.0, 0.0, 1.0)
    semi_axes: tuple = (2.0, 1.0)
    yaw_deg: float = 0.0
    closed: bool = True

    def pack(self) -> np.ndarray:
        c = _vec3(self.center, "path.center")
        a, b = (float(x) for x in self.semi_axes)
        if not (a > 0 and b > 0 and math.isfinite(a) and math.isfinite(b)):
            raise ValueError(f"path.semi_axes: must be two finite numbers > 0, got {self.semi_axes!r}")
        cy, sy = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        half = math.pi / 2
        # x = a cos(t) cos(yaw) - b sin(t) sin(yaw), y = a cos(t) sin(yaw) + b sin(t) cos(yaw)
        terms = [(0, a * cy, 1, 0.0), (0, b * sy, 1, half), (1, a * sy, 1, 0.0), (1, b * cy, 1, -half)]
        return _trig(c, terms, True)


@dataclass
class Lissajous(Path):
    """``h_i = center_i + amplitude_i sin(2 pi frequency_i tau + phase_i)``; closed when every
    frequency is a whole number."""

    center: tuple = (0.0, 0.0, 1.5)
    amplitude: tuple = (2.0, 1.0, 0.3)
    frequency: tuple = (1.0, 2.0, 1.0)
    phase: tuple = (0.0, 0.0, 0.0)

    @property
    def closed(self) -> bool:  # type: ignore[override]
        return all(float(f).is_integer() for f in self.frequency)

    def pack(self) -> np.ndarray:
        c = _vec3(self.center, "path.center")
        amp, fr, ph = (_vec3(v, f"path.{k}") for k, v in (("amplitude", self.amplitude),
                                                            ("frequency", self.frequency),
                                                            ("phase", self.phase)))
        if np.any(fr < 0):
            raise ValueError("path.frequency: must be >= 0")
        # sin(x) = cos(x - pi/2)
        terms = [(i, amp[i], fr[i], ph[i] - math.pi / 2) for i in range(3) if amp[i] != 0.0]
        if not terms:
            raise ValueError("path.amplitude: at least one must be non-zero")
        return _trig(c, terms, self.closed)


PATH_TYPES = {"line": Line, "polynomial": Polynomial, "spline": Spline, "ellipse": Ellipse,
              "lissajous": Lissajous}


def pack_paths(paths) -> np.ndarray:
    """One packed row per trial, padded to a common width: ``(B, L)``."""
    packed: dict = {}  # a path shared by many trials is packed once
    rows = [packed[id(p)] if id(p) in packed else packed.setdefault(
        id(p), p.pack() if isinstance(p, Path) else np.asarray(p, dtype=float)) for p in paths]
    width = max(r.shape[0] for r in rows)
    if len(packed) == 1:  # one path for every trial
        return np.repeat(rows[0][None, :], len(rows), axis=0)
    out = np.zeros((len(rows), width))
    for b, r in enumerate(rows):
        out[b, : r.shape[0]] = r
    return out
