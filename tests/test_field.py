"""Paths ``h(tau)`` and the vector field that leads a reference back to them (Eqs. 12-18).

Oracles are written here from the docstrings and the paper (section 4.2.2, "Proof of
Convergence"): finite differences for ``h'`` and ``h''``, a dense brute-force search for the
nearest point (Eq. 12), and the exact continuous-time rate of the distance to the path
without obstacles, ``d' = -v kp d / sqrt(kp^2 d^2 + kv^2 |h'|^2 / d^2)``.
"""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

from tactile_recovery import HalfSpace, SimOptions, VehicleParams, World, hover_state, simulate
from tactile_recovery.control.reflex import ReflexParams
from tactile_recovery.estimation.kf import EstimatorParams
from tactile_recovery.planning import (
    Ellipse,
    FieldParams as _FieldParams,
    FieldReference,
    Line,
    Lissajous,
    Polynomial,
    Spline,
    field as _field,
    nearest,
)


def FieldParams(**kw):
    """This file tests the printed field (Eqs. 12-18): ``field.model = "paper"``."""
    return _FieldParams(model="paper", **kw)


def field(path, points, known=None, params=None):
    return _field(path, points, known, params or FieldParams())


DT = 0.002  # the control step
FAST = settings(max_examples=25, deadline=None)

PATHS = {
    "line": Line((0.5, -1.0, 1.0), (3.5, 1.0, 2.0)),
    "ellipse": Ellipse(center=(1.0, -0.5, 1.2), semi_axes=(3.0, 1.2), yaw_deg=35.0),
    "spline_open": Spline(((0, 0, 1), (1.5, 1, 1.2), (3, 0.2, 1.8), (4, 1.5, 1), (5, 0, 1.4))),
    "spline_closed": Spline(((2, 0, 1), (0.5, 1.8, 1.4), (-2, 0.3, 1), (-1, -1.6, 0.6),
                             (1, -1.5, 1.2)), closed=True),
    "polynomial": Polynomial(((0, 0, 1), (2, -1, 0.5), (-1, 3, 0), (0.5, -1, -0.8))),  # cubic
    "lissajous": Lissajous(),  # whole frequencies: closed (a figure eight)
    "lissajous_open": Lissajous(frequency=(1.0, 1.25, 0.5)),
}
CLOSED = ["ellipse", "spline_closed", "lissajous"]
OPEN = ["line", "spline_open", "polynomial", "lissajous_open"]


def one(path, tau):
    """``(h, h', h'')`` at one ``tau``, each (3,)."""
    h, d1, d2 = path.evaluate(tau)
    return h[0], d1[0], d2[0]


def dense_samples(path, x, n=20001):
    """The path at ``n`` uniform taus (a closed one without tau = 1, which is tau = 0):
    ``(taus, h, h', squared distance to x)``."""
    taus = np.arange(n) / n if path.closed else np.linspace(0.0, 1.0, n)
    h, d1 = path.evaluate(taus)[:2]
    return taus, h, d1, ((h - x) ** 2).sum(axis=1)


def brute_nearest(path, x, n=20001, samples=None):
    """Eq. 12 by brute force: ``n`` samples (or ``samples``, :func:`dense_samples` of the
    same point), then a bounded scalar search around the three best local minima of the
    samples. Returns ``(tau, distance)``."""
    closed = path.closed
    taus, h, _, e = dense_samples(path, x, n) if samples is None else samples
    n = taus.size
    if closed:
        local = (e <= np.roll(e, 1)) & (e <= np.roll(e, -1))
    else:
        pad = np.concatenate([[np.inf], e, [np.inf]])
        local = (e <= pad[:-2]) & (e <= pad[2:])
    cand = np.flatnonzero(local)
    cand = cand[np.argsort(e[cand])[:3]]
    step = 1.0 / (n if closed else n - 1)
    best_e, best_tau = np.inf, 0.0
    for i in cand:
        lo, hi = taus[i] - step, taus[i] + step
        if not closed:
            lo, hi = max(lo, 0.0), min(hi, 1.0)
        r = minimize_scalar(lambda s: float(((one(path, s)[0] - x) ** 2).sum()), bounds=(lo, hi),
                            method="bounded", options={"xatol": 1e-13})
        for ee, tt in ((r.fun, r.x), (e[i], taus[i])):
            if ee < best_e:
                best_e, best_tau = ee, tt
    # Brent locates the minimum to ~sqrt(eps) only: polish with safeguarded Newton steps
    for _ in range(5):
        h, d1, d2 = one(path, best_tau)
        den = d1 @ d1 + (h - x) @ d2
        if den <= 0:
            break
        tt = best_tau - ((h - x) @ d1) / den
        tt = tt - math.floor(tt) if closed else min(max(tt, 0.0), 1.0)
        ee = float(((one(path, tt)[0] - x) ** 2).sum())
        if ee >= best_e:
            break
        best_e, best_tau = ee, tt
    return best_tau, math.sqrt(best_e)


def tau_gap(a, b):
    """``|a - b|`` modulo 1 (closed paths)."""
    g = abs(a - b) % 1.0
    return min(g, 1.0 - g)


def in_plane_normal(d1):
    """The horizontal unit normal to the right of the tangent (outward on a counter-clockwise
    horizontal loop)."""
    n = np.cross(d1, [0.0, 0.0, 1.0])
    return n / np.linalg.norm(n)


def fly(path, params, start, n_steps, known=()):
    """``p_des`` (n_steps + 1, 3) of a FieldReference started at rest at ``start``."""
    ref = FieldReference(path, params)
    ref.reset(start)
    for c in known:
        ref.add_contact(c)
    out = np.empty((n_steps + 1, 3))
    out[0] = start
    for k in range(n_steps):
        out[k + 1] = ref.step(DT)[0]
    return out


# ---------------------------------------------------------------------------------------------
# 1-2. paths: derivatives, shapes, wrapping and clamping


@pytest.mark.parametrize("name", list(PATHS))
def test_derivatives_match_central_finite_differences(name):
    path = PATHS[name]
    eps = 1e-5
    # a grid that avoids the spline knots (h''' jumps there: first-order differences)
    taus = (np.arange(400) + 0.3183) / 400
    if not path.closed:
        taus = 0.001 + 0.998 * taus  # off the clamped ends
    h, d1, d2 = path.evaluate(taus)
    hp, d1p, _ = path.evaluate(taus + eps)
    hm, d1m, _ = path.evaluate(taus - eps)
    scale1 = np.linalg.norm(d1, axis=1).max()
    scale2 = max(np.linalg.norm(d2, axis=1).max(), 1e-9 * scale1)  # the line has h'' = 0
    # central differences err by eps^2 |h'''| / 6 (measured below 3e-9 relative here)
    np.testing.assert_allclose((hp - hm) / (2 * eps), d1, rtol=0, atol=1e-7 * scale1)
    np.testing.assert_allclose((d1p - d1m) / (2 * eps), d2, rtol=0, atol=1e-7 * scale2)


def test_shapes_are_what_the_docstrings_say():
    rng = np.random.default_rng(0)
    taus = rng.uniform(0.0, 1.0, 50)
    # line: start + tau (end - start)
    line = Line((0.5, -1.0, 1.0), (3.5, 1.0, 2.0))
    np.testing.assert_allclose(line.evaluate(taus)[0],
                               np.array([0.5, -1.0, 1.0]) + taus[:, None] * [3.0, 2.0, 1.0], atol=1e-12)
    # polynomial: rows are the powers 0, 1, 2, 3
    c = np.array(PATHS["polynomial"].coefficients)
    want = sum(c[k] * taus[:, None] ** k for k in range(4))
    np.testing.assert_allclose(PATHS["polynomial"].evaluate(taus)[0], want, atol=1e-12)
    # ellipse: the a axis at yaw from x, starts at the a end, counter-clockwise
    ell = Ellipse(center=(1.0, -0.5, 1.2), semi_axes=(3.0, 1.2), yaw_deg=35.0)
    h, d1, _ = ell.evaluate(taus)
    yaw = math.radians(35.0)
    rel = h - [1.0, -0.5, 1.2]
    u = rel[:, 0] * math.cos(yaw) + rel[:, 1] * math.sin(yaw)
    w = -rel[:, 0] * math.sin(yaw) + rel[:, 1] * math.cos(yaw)
    np.testing.assert_allclose((u / 3.0) ** 2 + (w / 1.2) ** 2, 1.0, atol=1e-12)
    np.testing.assert_allclose(rel[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.arctan2(w / 1.2, u / 3.0) % (2 * np.pi), 2 * np.pi * taus, atol=1e-9)
    np.testing.assert_allclose(one(ell, 0.0)[0], [1 + 3 * math.cos(yaw), -0.5 + 3 * math.sin(yaw), 1.2],
                               atol=1e-12)
    assert (np.cross(rel, d1)[:, 2] > 0).all()  # counter-clockwise seen from above
    # lissajous: center + amplitude sin(2 pi f tau + phase)
    lis = Lissajous(center=(0.1, 0.2, 1.5), amplitude=(2.0, 1.0, 0.3), frequency=(1.0, 2.5, 3.0),
                    phase=(0.3, -1.0, 2.0))
    want = np.array([0.1, 0.2, 1.5]) + np.array([2.0, 1.0, 0.3]) * np.sin(
        2 * np.pi * np.array([1.0, 2.5, 3.0]) * taus[:, None] + np.array([0.3, -1.0, 2.0]))
    np.testing.assert_allclose(lis.evaluate(taus)[0], want, atol=1e-12)
    # spline: through its waypoints, tau proportional to the chord length
    for path in (PATHS["spline_open"], PATHS["spline_closed"]):
        wp = np.asarray(path.waypoints, dtype=float)
        loop = np.vstack([wp, wp[:1]]) if path.closed else wp
        chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(loop, axis=0), axis=1))])
        np.testing.assert_allclose(path.evaluate(chord / chord[-1])[0], loop, atol=1e-12)


def test_which_paths_are_closed():
    assert [PATHS[k].closed for k in CLOSED] == [True] * len(CLOSED)
    assert [PATHS[k].closed for k in OPEN] == [False] * len(OPEN)
    assert Spline(PATHS["spline_closed"].waypoints).closed is False
    assert PATHS["spline_closed"].pack()[1] == 1.0 and PATHS["spline_open"].pack()[1] == 0.0


@pytest.mark.parametrize("name", CLOSED)
def test_closed_paths_wrap_around(name):
    path = PATHS[name]
    taus = np.linspace(0.0, 1.0, 97)
    h, d1, d2 = path.evaluate(taus)
    scale = [np.abs(a).max() for a in (h, d1, d2)]
    for k in (1.0, -1.0, 3.0, -2.0):
        for got, want, s in zip(path.evaluate(taus + k), (h, d1, d2), scale):
            # tau + k - floor(tau + k) differs from tau by rounding only
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * s)
    # the seam itself: h, h' and h'' are continuous from both sides
    eps = 1e-9
    before = one(path, 1.0 - eps)
    after = one(path, eps)
    at0, at1 = one(path, 0.0), one(path, 1.0)
    for a, b, c, d, s in zip(before, after, at0, at1, scale):
        np.testing.assert_array_equal(c, d)  # h(0) == h(1) with equal derivatives
        np.testing.assert_allclose(a, c, rtol=0, atol=1e-6 * s)
        np.testing.assert_allclose(b, c, rtol=0, atol=1e-6 * s)


@pytest.mark.parametrize("name", OPEN)
def test_open_paths_clamp_at_their_ends(name):
    path = PATHS[name]
    for outside, end in ((1.3, 1.0), (7.0, 1.0), (-0.2, 0.0), (-3.0, 0.0)):
        for got, want in zip(one(path, outside), one(path, end)):
            np.testing.assert_array_equal(got, want)
    # and h(1) is not h(0): no wrap
    assert np.linalg.norm(one(path, 1.0)[0] - one(path, 0.0)[0]) > 0.1


# ---------------------------------------------------------------------------------------------
# 3. the nearest point (Eqs. 12-13)


@st.composite
def ellipses(draw, lo=1.0, hi=8.0):
    a, b = draw(st.floats(lo, hi)), draw(st.floats(lo, hi))
    center = draw(st.tuples(*[st.floats(-5.0, 5.0)] * 3))
    return Ellipse(center=center, semi_axes=(a, b), yaw_deg=draw(st.floats(-180.0, 180.0)))


def assert_same_distance(d, d_ref, x):
    """Measured with 100 samples and 3 Newton steps on ellipses up to 8:1: |d - d_ref| below
    2e-15 m once d > 1 mm, and d^2 right to ~1e-16 |x|^2 (its rounding: on the path d itself
    is only good to ~1e-8 m). Asserted with margins of ~1e6 and ~100. (With the default 10
    samples it can be off by metres: see the xfail at the end.)"""
    assert abs(d * d - d_ref * d_ref) <= 1e-14 * (1.0 + x @ x) + 2e-9 * d_ref


@FAST
@given(path=ellipses(), t0=st.floats(0.0, 1.0, exclude_max=True), r=st.floats(0.0, 0.3),
       phi=st.floats(-math.pi, math.pi))
def test_nearest_on_ellipses_matches_brute_force(path, t0, r, phi):
    """Points in a tube of 0.3 x the smallest radius of curvature, b^2 / a, around the path:
    the nearest point is unique there."""
    a, b = path.semi_axes
    rho = min(a, b) ** 2 / max(a, b)
    h, d1, _ = one(path, t0)
    x = h + r * rho * (math.cos(phi) * in_plane_normal(d1) + math.sin(phi) * np.array([0, 0, 1.0]))
    tau_ref, d_ref = brute_nearest(path, x)
    tau, d = nearest(path, x[None], samples=100, newton_steps=3)
    assert_same_distance(d[0], d_ref, x)
    assert abs(d[0] - r * rho) <= 1e-6 * (1 + r * rho)  # the offset was along the normal
    assert tau_gap(tau[0], tau_ref) < 1e-6 and tau_gap(tau[0], t0) < 1e-6
    assert np.linalg.norm(one(path, tau[0])[0] - x) == pytest.approx(d[0], abs=1e-12)


@FAST
@given(waypoints=st.lists(st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(0.5, 2.0)),
                          min_size=3, max_size=7),
       t0=st.floats(-0.1, 1.1), offset=st.tuples(*[st.floats(-0.3, 0.3)] * 3))
def test_nearest_on_open_splines_matches_brute_force(waypoints, t0, offset):
    """Where the samples can find it: the path elsewhere (outside the global nearest point's
    basin) stays farther from the point than the nearest point plus one sample spacing of
    arc. Then the best sample lies in that basin, and the Newton steps, which only go
    downhill, stay in it. (A random walk can bring the path back within a spacing of itself,
    a crossing, where a search of 100 samples and local steps can settle on the other
    branch: docs/field.md, "Nearest point".)"""
    w = np.cumsum(np.asarray(waypoints), axis=0)  # a random walk of waypoints
    w[:, 2] = np.asarray(waypoints)[:, 2]
    assume(np.linalg.norm(np.diff(w, axis=0), axis=1).min() > 0.1)
    path = Spline(w)
    x = one(path, t0)[0] + np.asarray(offset)  # also beyond the ends (clamped)
    samples = dense_samples(path, x)  # (brute_nearest's own)
    _, h, d1, _ = samples
    dist = np.linalg.norm(h - x, axis=1)
    lo = hi = int(np.argmin(dist))  # the global minimum's basin on the dense samples
    while lo > 0 and dist[lo - 1] >= dist[lo]:
        lo -= 1
    while hi < dist.size - 1 and dist[hi + 1] >= dist[hi]:
        hi += 1
    elsewhere = np.concatenate([dist[:lo], dist[hi + 1:]])
    spacing = np.linalg.norm(d1, axis=1).max() / 99  # arc between two of the 100 samples
    assume(elsewhere.size == 0 or elsewhere.min() > dist.min() + spacing)
    tau_ref, d_ref = brute_nearest(path, x, samples=samples)
    tau, d = nearest(path, x[None], samples=100, newton_steps=3)
    assert 0.0 <= tau[0] <= 1.0
    assert_same_distance(d[0], d_ref, x)
    assert np.linalg.norm(one(path, tau[0])[0] - x) == pytest.approx(d[0], abs=1e-12)


def test_nearest_beyond_the_end_of_an_open_path_is_the_end():
    line = PATHS["line"]
    h1, d1, _ = one(line, 1.0)
    u = d1 / np.linalg.norm(d1)
    x = h1 + 2.0 * u + np.array([0.0, 0.0, 0.5]) - 0.5 * u[2] * u
    tau, d = nearest(line, x[None])
    assert tau[0] == 1.0
    assert d[0] == pytest.approx(np.linalg.norm(x - h1), rel=1e-12)


@FAST
@given(name=st.sampled_from(list(PATHS)), x=st.tuples(*[st.floats(-60.0, 60.0)] * 3),
       n=st.integers(2, 40), steps=st.integers(0, 5))
def test_nearest_is_never_worse_than_the_best_sample(name, x, n, steps):
    path = PATHS[name]
    x = np.asarray(x)
    span = n if path.closed else n - 1
    samples = path.evaluate(np.arange(n) / span)[0]
    best = np.linalg.norm(samples - x, axis=1).min()
    tau, d = nearest(path, x[None], samples=n, newton_steps=steps)
    assert np.isfinite(tau[0]) and np.isfinite(d[0])
    assert d[0] <= best * (1 + 1e-12) + 1e-12
    # and the distance returned is the distance to h(tau)
    assert np.linalg.norm(one(path, tau[0])[0] - x) == pytest.approx(d[0], rel=1e-12, abs=1e-12)


# ---------------------------------------------------------------------------------------------
# 4. the field's singular cases (SPEC section 2), never NaN

# paths whose nearest point a fine sampling finds unambiguously for points on them (no
# self-crossing: the Lissajous here is a saddle-shaped loop)
SMOOTH = {
    "ellipse": PATHS["ellipse"],
    "spline_closed": PATHS["spline_closed"],
    "line": PATHS["line"],
    "spline_open": PATHS["spline_open"],
    "lissajous_loop": Lissajous(amplitude=(2.0, 1.5, 0.3), frequency=(1.0, 1.0, 2.0),
                                phase=(0.0, math.pi / 2, 0.0)),
}
FINE = dict(samples=200, newton_steps=4)


@pytest.mark.parametrize("name", list(SMOOTH))
def test_on_the_path_the_field_is_the_tangent_at_full_speed(name):
    path = SMOOTH[name]
    params = FieldParams(speed=2.5, **FINE)
    taus = np.linspace(0.0, 1.0, 61, endpoint=path.closed)
    h, d1, _ = path.evaluate(taus)
    g = field(path, h, params=params)
    assert np.isfinite(g).all()
    speed = np.linalg.norm(d1, axis=1)
    scale = np.full(len(taus), params.speed)
    if not path.closed:  # open: slowing down over the last stop_distance of remaining arc
        scale *= np.minimum(1.0, (1.0 - taus) * speed / params.stop_distance)
    np.testing.assert_allclose(g, scale[:, None] * d1 / speed[:, None], rtol=0, atol=1e-7)


def test_at_and_beyond_the_end_of_an_open_line_the_field_leads_back_to_it():
    line = Line((0.0, 0.0, 1.0), (3.0, 0.0, 1.0))
    params = FieldParams(speed=2.0, stop_distance=1.0)
    end = np.array([3.0, 0.0, 1.0])
    for direction in ([1, 0, 0], [1, 1, 0], [1, -0.3, 0.8], [0.2, 0, -1]):
        u = np.asarray(direction, float) / np.linalg.norm(direction)
        dists = np.array([3.0, 1.5, 1.0, 0.5, 0.1, 1e-3, 1e-9])
        x = end + dists[:, None] * u
        dists = np.linalg.norm(x - end, axis=1)  # as rounded
        g = field(line, x, params=params)
        assert np.isfinite(g).all()
        # straight back to h(1): the tangent term is dropped past the end
        np.testing.assert_allclose(g / np.linalg.norm(g, axis=1)[:, None], (end - x) / dists[:, None],
                                   atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(g, axis=1), 2.0 * np.minimum(1.0, dists), rtol=1e-9)
    # exactly at h(1): at rest, not NaN
    np.testing.assert_array_equal(field(line, end[None], params=params), 0.0)
    # along the path toward h(1): the speed falls to zero as the remaining arc does
    taus = np.array([0.3, 0.6, 0.7, 0.8, 0.9, 0.99, 0.999999, 1.0])
    g = field(line, line.evaluate(taus)[0], params=params)
    assert np.isfinite(g).all()
    norms = np.linalg.norm(g, axis=1)
    np.testing.assert_allclose(norms, 2.0 * np.minimum(1.0, (1.0 - taus) * 3.0), rtol=1e-9, atol=1e-12)
    assert (g[:-1, 0] > 0).all() and (np.diff(norms) <= 0).all()


def test_the_reference_stops_at_the_end_of_an_open_path_and_hovers():
    """No overshoot to the spurious equilibrium d* = sqrt(kv |h'| / kp) past the end."""
    line = Line((0.0, 0.0, 1.0), (3.0, 1.0, 1.5))
    end = np.array([3.0, 1.0, 1.5])
    length = np.linalg.norm(end - [0.0, 0.0, 1.0])
    u = (end - [0.0, 0.0, 1.0]) / length
    for start in ([0.0, 0.0, 1.0], [0.3, -0.4, 1.2], [-1.0, 0.5, 0.5]):
        P = fly(line, FieldParams(speed=2.0, stop_distance=1.0), start, 5000)
        assert np.isfinite(P).all()
        assert ((P - end) @ u).max() <= 1e-6  # never past h(1)
        assert np.linalg.norm(P[-1] - P[-2]) / DT < 1e-3  # hovering
        tau, d = nearest(line, P, **FINE)
        assert (1.0 - tau[-1]) * length < 1e-6  # at the end of the path
        # the slow-down slows the approach to the path too: the reference hovers as far
        # beside h(1) as it was from the path where the slow-down began, or nearer
        enter = np.argmax((1.0 - tau) * length < 1.0)
        assert d[-1] <= d[enter] + 1e-9
        if d[0] == 0.0:  # started on the path: arrives exactly
            assert np.linalg.norm(P[-1] - end) < 1e-6


def test_a_known_point_exactly_at_x_is_skipped():
    path = PATHS["ellipse"]
    params = FieldParams(speed=3.0, **FINE)
    h, d1, _ = one(path, 0.3)
    other = h + np.array([0.2, -0.3, 0.1])
    for x in (h, h + 0.05 * in_plane_normal(d1), h + np.array([0.3, 0.4, 0.5])):
        free = field(path, x[None], params=params)
        np.testing.assert_array_equal(field(path, x[None], known=[x], params=params), free)
        np.testing.assert_array_equal(field(path, x[None], known=[x, other], params=params),
                                      field(path, x[None], known=[other], params=params))
        assert np.isfinite(free).all()


@pytest.mark.parametrize("offset", [0.05, -0.05, 1e-3])
def test_a_known_point_straight_ahead_pushes_up(offset):
    """The projected repulsion vanishes: the push-up tie-break (the path is horizontal, so is
    the field without repulsion). Off the path: on it, the repulsion is weighted by d = 0."""
    path = PATHS["ellipse"]
    params = FieldParams(speed=3.0, **FINE)
    h, d1, _ = one(path, 0.7)
    x = h + offset * in_plane_normal(d1)
    free = field(path, x[None], params=params)[0]
    u = free / np.linalg.norm(free)
    assert abs(u[2]) < 1e-12
    for ahead in (0.05, 0.3, 1.0):
        g = field(path, x[None], known=[x + ahead * u], params=params)[0]
        assert np.isfinite(g).all()
        assert g[2] > 0.0
        assert np.linalg.norm(g) == pytest.approx(np.linalg.norm(free), rel=1e-12)
        # smoothly blended in: a known point a hair off the straight line changes little
        side = field(path, x[None], known=[x + ahead * u + 1e-9 * np.array([0, 0, 1.0])],
                     params=params)[0]
        np.testing.assert_allclose(side, g, atol=1e-5)


def test_a_known_point_straight_ahead_of_a_vertical_field_pushes_along_x():
    path = Line((0.0, 0.0, 1.0), (0.0, 0.0, 6.0))
    # 0.1 mm off the path: the field is vertical to within 1e-6 (the tie-break's threshold)
    x = np.array([0.0, 1e-4, 2.0])
    free = field(path, x[None])[0]
    u = free / np.linalg.norm(free)
    assert np.linalg.norm(u[:2]) < 1e-6
    g = field(path, x[None], known=[x + 0.4 * u])[0]
    assert np.isfinite(g).all()
    assert g[0] > 0.0 and g[2] > 0.0


def test_repulsions_that_cancel_leave_the_repulsion_free_field():
    """Two known points mirrored about x across the direction of travel: their projected
    repulsions cancel, the field is the one without them. (The sum with repulsion itself can
    not vanish: Eq. 14 projects every repulsion normal to the repulsion-free direction, so its
    component along that direction is the whole repulsion-free bracket; see the hypothesis
    test below.)"""
    path = PATHS["ellipse"]
    params = FieldParams(speed=3.0, **FINE)
    h, d1, _ = one(path, 0.45)
    x = h + 0.1 * in_plane_normal(d1)
    free = field(path, x[None], params=params)[0]
    u = free / np.linalg.norm(free)
    w = np.cross(u, [0.0, 0.0, 1.0])
    for side in (w, np.cross(u, w), w + np.cross(u, w)):
        g = field(path, x[None], known=[x + 0.2 * side, x - 0.2 * side], params=params)[0]
        assert np.isfinite(g).all()
        np.testing.assert_allclose(g, free, atol=1e-9)


@st.composite
def field_cases(draw):
    name = draw(st.sampled_from(list(PATHS)))
    path = PATHS[name]
    t = draw(st.floats(-0.05, 1.05))
    size = draw(st.sampled_from([0.0, 1e-12, 1e-6, 1e-3, 0.05, 0.3, 1.0, 3.0]))
    v = np.asarray(draw(st.tuples(*[st.floats(-1.0, 1.0)] * 3)))
    x = one(path, t)[0] + size * v
    known = []
    for _ in range(draw(st.integers(0, 10))):
        mode = draw(st.sampled_from(["near", "near", "at_x", "ahead"]))
        if mode == "at_x":
            known.append(x.copy())
        elif mode == "ahead":
            free = field(path, x[None])[0]
            n = np.linalg.norm(free)
            direction = free / n if n > 0 else np.array([1.0, 0.0, 0.0])
            known.append(x + draw(st.floats(0.01, 1.0)) * direction)
        else:
            tj = draw(st.floats(0.0, 1.0))
            known.append(one(path, tj)[0] + np.asarray(draw(st.tuples(*[st.floats(-0.3, 0.3)] * 3))))
    speed = draw(st.floats(0.5, 6.0))
    return path, x, np.array(known).reshape(-1, 3), speed


@settings(max_examples=60, deadline=None)
@given(case=field_cases())
def test_the_field_is_finite_and_never_faster_than_its_speed(case):
    path, x, known, speed = case
    params = FieldParams(speed=speed)
    g = field(path, x[None], known=known, params=params)[0]
    free = field(path, x[None], params=params)[0]
    assert np.isfinite(g).all()
    assert np.linalg.norm(g) <= speed + 1e-9
    # the repulsion only turns the field: same speed, never against the repulsion-free one
    assert np.linalg.norm(g) == pytest.approx(np.linalg.norm(free), rel=1e-9, abs=1e-12)
    if np.linalg.norm(free) > 1e-9:
        assert g @ free > 0.0


# ---------------------------------------------------------------------------------------------
# 5. convergence without obstacles (section 4.2.2, "Proof of Convergence")

# Eqs. 16-17 as printed: the speed at once (no ramp), v_des = g (no acceleration limit). The
# nearest-point search gets enough samples to be exact (see the xfail on the defaults below).
PAPER = dict(ramp_accel=1e6, max_accel=0.0, samples=50)


@st.composite
def loops(draw):
    """Random smooth closed paths: ellipses and closed splines through a perturbed circle."""
    if draw(st.booleans()):
        return draw(ellipses(1.0, 3.0))
    m = draw(st.integers(5, 8))
    radius = draw(st.floats(1.5, 3.0))
    wobble = draw(st.lists(st.tuples(st.floats(-0.2, 0.2), st.floats(-0.15, 0.15), st.floats(-0.3, 0.3)),
                           min_size=m, max_size=m))
    wp = []
    for k, (da, dr, dz) in enumerate(wobble):
        ang = 2 * math.pi * k / m + da
        wp.append((radius * (1 + dr) * math.cos(ang), radius * (1 + dr) * math.sin(ang), 1.5 + dz))
    return Spline(tuple(wp), closed=True)


def time_bound(d0, params, h_max, d_end=0.01):
    """T = int_{d_end}^{d0} (kp d + kv h'_max / d) / (v kp d) dd: since |d'| = v kp d /
    sqrt(kp^2 d^2 + kv^2 |h'|^2 / d^2) >= v kp d / (kp d + kv h'_max / d)."""
    kp, kv, v = params.kp, params.kv, params.speed
    return ((d0 - d_end) + kv * h_max / kp * (1.0 / d_end - 1.0 / d0)) / v


def distances(path, P):
    return nearest(path, P, samples=200, newton_steps=4)[1]


def check_convergence(path, params, start):
    h_max = path.max_speed()
    d0 = brute_nearest(path, start)[1]
    T = time_bound(d0, params, h_max)
    n_steps = int(T / DT) + 3  # + the first step, taken at rest (the ramp starts at 0)
    P = fly(path, params, start, n_steps)
    d = distances(path, P)
    assert abs(d[0] - d0) < 1e-6
    below = np.flatnonzero(d < 0.01)
    assert below.size, f"not within 1 cm after the bound T = {T:.2f} s (d = {d[-1]:.4f} m)"
    k = below[0]
    assert k * DT <= T + 2 * DT
    assert np.diff(d[: k + 1]).max() <= 1e-9  # monotonic on the way in
    return d, h_max


@settings(max_examples=20, deadline=None)
@given(path=loops(), speed=st.floats(1.0, 4.0), t0=st.floats(0.0, 1.0, exclude_max=True),
       d_start=st.floats(1.2, 2.0), dz=st.floats(-0.4, 0.4))
def test_reference_converges_within_the_bound_and_at_least_at_beta(path, speed, t0, d_start, dz):
    params = FieldParams(speed=speed, **PAPER)
    h, d1, _ = one(path, t0)
    start = h + d_start * in_plane_normal(d1) + [0.0, 0.0, dz]  # outside the loop
    d, h_max = check_convergence(path, params, start)
    # (b) where d lies in [0.6, 1.8] d*, V = d^2 / 2 decays at least at Eq. 26's rate beta
    # (in continuous time at >= 1.06 beta there; outside about [0.52, 1.93] d* it can be slower)
    d_star = math.sqrt(params.kv * h_max / params.kp)
    assume(d[0] > 1.8 * d_star)  # the stretch lies ahead (always so far: d* < 0.6 m here)
    idx = np.flatnonzero((d >= 0.6 * d_star) & (d <= 1.8 * d_star))
    assert idx.size > 20 and idx[-1] - idx[0] + 1 == idx.size
    rate = -np.polyfit(idx * DT, np.log(0.5 * d[idx] ** 2), 1)[0]
    assert rate >= params.beta(h_max)


@settings(max_examples=15, deadline=None)
@given(path=loops(), speed=st.floats(1.0, 4.0), t0=st.floats(0.0, 1.0, exclude_max=True),
       r=st.floats(0.05, 2.0), direction=st.tuples(*[st.floats(-1.0, 1.0)] * 3))
def test_reference_converges_from_any_start_near_the_path(path, speed, t0, r, direction):
    """Starts in any direction, also inside the loop, across its medial axis."""
    u = np.asarray(direction)
    assume(np.linalg.norm(u) > 0.1)
    start = one(path, t0)[0] + r * u / np.linalg.norm(u)
    assume(brute_nearest(path, start)[1] > 0.02)
    check_convergence(path, FieldParams(speed=speed, **PAPER), start)


# ---------------------------------------------------------------------------------------------
# 6. the reference in the simulator: independent of the batch

VEH = VehicleParams()


def test_path_following_is_bit_identical_alone_and_in_a_batch():
    path = Ellipse(center=(0.0, 0.0, 1.5), semi_axes=(2.0, 1.0))
    starts = [[1.6, -0.6, 1.4], [0.0, 1.3, 1.7], [-2.3, 0.2, 1.5]]
    x0 = np.array([hover_state(VEH, s) for s in starts])
    ref = np.zeros((3, 7))
    known = [np.zeros((0, 3)), np.array([[0.0, 1.0, 1.5]]),
             np.array([[-2.0, 0.1, 1.6], [-1.5, -0.7, 1.5]])]
    kw = dict(vehicle=VEH, world=World([HalfSpace([1.9, 0.0, 0.0], [-1.0, 0.0, 0.0])]),
              options=SimOptions(duration=1.0), estimator=EstimatorParams(), seed=11,
              reflex=ReflexParams(trigger="tactile", after="resume"), path=path,
              field_params=FieldParams(speed=2.0))
    batch = simulate(x0, ref, known_points=known, **kw)
    assert batch.n_reflex_events[0] >= 1  # trial 0 hits the wall: its reflex holds its reference
    assert np.linalg.norm(batch.ref_position[-1] - batch.ref_position[0], axis=1).min() > 0.5
    for k in range(3):
        alone = simulate(x0[k], ref[k], known_points=[known[k]], first_trial=k, **kw)
        for name in ("ref_position", "ref_velocity", "ref_yaw", "ref_tau", "position",
                     "est_position", "reflex_active"):
            np.testing.assert_array_equal(getattr(batch, name)[:, k], getattr(alone, name)[:, 0],
                                          err_msg=f"trial {k}: {name}")


# ---------------------------------------------------------------------------------------------
# 7. FieldReference


def test_add_contact_rejects_non_finite_locations():
    ref = FieldReference(Ellipse(), FieldParams())
    for bad in ([np.nan, 0.0, 1.0], [0.0, np.inf, 1.0], [0.0, 0.0, -np.inf]):
        with pytest.raises(ValueError):
            ref.add_contact(bad)
    assert ref.n_known == 0
    ref.add_contact([2.0, 0.0, 1.0])
    assert ref.n_known == 1
    full = FieldReference(Ellipse(), FieldParams(), max_known=2)
    full.add_contact([0.0, 0.0, 0.0])
    full.add_contact([1.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        full.add_contact([2.0, 0.0, 0.0])


def test_a_known_point_makes_the_reference_pass_it_farther_away():
    path = Ellipse()  # (2, 1) about (0, 0, 1)
    params = FieldParams(speed=2.0)
    c = one(path, 0.5)[0]  # on the path
    start = one(path, 0.25)[0]  # a quarter lap before it
    n = int((0.5 * path.length() / params.speed + 1.0) / DT)  # half a lap and the ramp
    free = fly(path, params, start, n)
    avoid = fly(path, params, start, n, known=[c])
    d_free = np.linalg.norm(free - c, axis=1).min()
    d_avoid = np.linalg.norm(avoid - c, axis=1).min()
    assert d_avoid > 2 * d_free + 0.01
    # and it got past it
    tau_end = nearest(path, avoid[-1:], **FINE)[0][0]
    assert tau_end > 0.55


def test_euler_settles_farther_from_a_curved_path_than_heun():
    """The documented reason Heun is the default: forward Euler (Eq. 16 as printed) drifts
    outward on curved paths."""
    circle = Ellipse(semi_axes=(2.0, 2.0))
    n = int(3 * circle.length() / 4.0 / DT)  # three laps at 4 m/s
    settled = {}
    for integrator in ("euler", "heun"):
        params = FieldParams(speed=4.0, integrator=integrator, max_accel=0.0)
        P = fly(circle, params, one(circle, 0.0)[0], n)[n // 3:]  # the last two laps
        radial = np.linalg.norm(P[:, :2], axis=1) - 2.0  # signed: > 0 outside
        settled[integrator] = radial
    assert settled["euler"].min() > 0.0  # outward
    assert np.abs(settled["euler"]).mean() > 3 * np.abs(settled["heun"]).mean()


def test_the_reference_ramps_up_limits_its_acceleration_and_faces_along_its_velocity():
    path = PATHS["ellipse"]
    start = one(path, 0.1)[0] + [0.3, 0.2, 0.1]
    params = FieldParams(speed=3.0, ramp_accel=4.0, max_accel=8.0, **FINE)
    ref = FieldReference(path, params)
    ref.reset(start, yaw=0.5)
    prev_v = np.zeros(3)
    for k in range(600):
        p, v, a, yaw = ref.step(DT)
        speed = np.linalg.norm(v)
        assert speed <= min(params.speed, params.ramp_accel * k * DT) + 1e-9
        assert np.linalg.norm(a) <= params.max_accel + 1e-9
        np.testing.assert_allclose(v, prev_v + DT * a, atol=1e-12)
        if k == 0:
            assert speed == 0.0 and yaw == 0.5  # at rest: the yaw given to reset
        elif v[0] ** 2 + v[1] ** 2 > 1e-6:
            assert yaw == pytest.approx(math.atan2(v[1], v[0]), abs=1e-12)
        prev_v = v
    assert np.linalg.norm(v) == pytest.approx(params.speed, rel=1e-6)  # up to speed by then


# ---------------------------------------------------------------------------------------------
# Regression: with the defaults (n = 10 samples, 3 Newton steps) an overshooting Newton step
# used to be rejected outright instead of halved, so the search stayed on the best sample, up
# to half a sample interval away, and the reference could stop at a fixed point.

ECCENTRIC = Ellipse(center=(0.0, 0.0, 1.0), semi_axes=(3.0, 1.0))


def test_default_nearest_finds_points_on_an_eccentric_ellipse():
    taus = np.linspace(0.0, 1.0, 400, endpoint=False)
    _, d = nearest(ECCENTRIC, ECCENTRIC.evaluate(taus)[0])  # the defaults: 10 samples, 3 steps
    assert d.max() < 0.01  # points on the path: their nearest point is themselves


def test_default_reference_keeps_moving_on_an_eccentric_ellipse():
    P = fly(ECCENTRIC, FieldParams(speed=2.0), one(ECCENTRIC, 0.05)[0], 2000)
    assert np.linalg.norm(P[-1] - P[-2]) / DT > 1.0


# ---------------------------------------------------------------------------------------------
# 7. options that differ from the print (docs/field.md, "Options"): tangent floor, repulsion
# offset, unit tangent

BIG = Ellipse(center=(0.0, 0.0, 1.5), semi_axes=(6.0, 4.0))  # fig6-ellipse's path, 31 m


def pass_distance(path, params, start, c, seconds):
    P = fly(path, params, start, int(seconds / DT), known=[c])
    return np.linalg.norm(P - c, axis=1).min()


def test_a_tangent_floor_lets_a_known_point_on_the_path_push_the_reference_off():
    """As printed, kv / d is infinite on the path, so a reference on it passes a known point
    on it at a few cm; with kv / max(d, d_min) the repulsion pushes it off."""
    c, start = one(BIG, 0.15)[0], one(BIG, 0.05)[0]
    printed = pass_distance(BIG, FieldParams(speed=4.0), start, c, 2.5)
    floored = pass_distance(BIG, FieldParams(speed=4.0, tangent_floor=0.123), start, c, 2.5)
    assert printed < 0.04
    assert floored > 0.08


def test_with_a_tangent_floor_the_field_is_still_the_tangent_on_the_path():
    params = FieldParams(speed=3.0, tangent_floor=0.2, **FINE)
    for tau in np.linspace(0.0, 1.0, 7, endpoint=False):
        h, d1, _ = one(BIG, tau)
        g = field(BIG, h, params=params)[0]
        np.testing.assert_allclose(g, 3.0 * d1 / np.linalg.norm(d1), atol=1e-9)


def test_with_a_tangent_floor_convergence_is_exponential_inside_it():
    """Inside d_min, d' = -v kp d / sqrt(kp^2 d^2 + kv^2 |h'|^2 / d_min^2): d decays at least
    at lambda = v kp / sqrt(kp^2 d_min^2 + kv^2 h'_max^2 / d_min^2) (as printed, like 1/t)."""
    floor = 0.3
    params = FieldParams(speed=2.0, tangent_floor=floor, **PAPER)
    h, d1, _ = one(BIG, 0.1)
    start = h + 1.0 * in_plane_normal(d1)
    d, h_max = check_convergence(BIG, params, start)  # the bound as printed still holds
    lam = params.speed * params.kp / math.hypot(params.kp * floor, params.kv * h_max / floor)
    idx = np.flatnonzero((d < 0.8 * floor) & (d > 1e-4))
    assert idx.size > 50
    rates = -np.diff(np.log(d[idx])) / DT
    assert rates.min() >= 0.95 * lam
    # as printed, d shrinks like 1/t there: much slower at the same distances
    d0, _ = check_convergence(BIG, FieldParams(speed=2.0, **PAPER), start)
    k0, k1 = np.flatnonzero(d0 < 0.8 * floor)[0], np.flatnonzero(d0 < 1e-2)[0]
    f0, f1 = np.flatnonzero(d < 0.8 * floor)[0], np.flatnonzero(d < 1e-2)[0]
    assert (f1 - f0) < 0.5 * (k1 - k0)


def test_a_repulsion_offset_inflates_a_known_point_by_it():
    """kc / (r - R)^2 along x - c: the as-printed field with kc scaled by r^2 / (r - R)^2."""
    R = 0.123
    x = one(BIG, 0.3)[0] + [0.1, -0.05, 0.02]
    c = x + [0.25, 0.3, 0.05]
    r = np.linalg.norm(x - c)
    g = field(BIG, x, [c], FieldParams(speed=4.0, repulsion_offset=R))
    g_ref = field(BIG, x, [c], FieldParams(speed=4.0, kc=2.5 * r**2 / (r - R) ** 2))
    np.testing.assert_allclose(g, g_ref, atol=1e-9)
    assert not np.allclose(g, field(BIG, x, [c], FieldParams(speed=4.0)), atol=1e-3)
    inside = field(BIG, x, [x + [0.05, 0.0, 0.0]], FieldParams(speed=4.0, repulsion_offset=R))
    assert np.isfinite(inside).all() and abs(np.linalg.norm(inside) - 4.0) < 1e-9


@pytest.mark.parametrize("path", [Line((0.0, 0.0, 1.0), (7.0, 2.0, 1.5)),
                                  Ellipse(semi_axes=(2.5, 2.5))])
def test_the_unit_tangent_is_the_tau_tangent_divided_by_its_length(path):
    """On paths of constant |h'| (a line, a circle), tangent = "unit" with kv is "tau" with
    kv / |h'|."""
    L = path.length()
    rng = np.random.default_rng(5)
    pts = one(path, 0.4)[0] + rng.uniform(-1.0, 1.0, (20, 3))
    known = [one(path, 0.6)[0] + [0.1, 0.2, 0.0]]
    g = field(path, pts, known, FieldParams(speed=2.0, tangent="unit", **FINE))
    g_ref = field(path, pts, known, FieldParams(speed=2.0, kv=0.1 / L, **FINE))
    np.testing.assert_allclose(g, g_ref, atol=1e-6)  # length() is numerical
    assert not np.allclose(g, field(path, pts, known, FieldParams(speed=2.0, **FINE)), atol=1e-3)


@pytest.mark.parametrize("kw", [dict(tangent_floor=-0.1), dict(repulsion_offset=-1.0),
                                dict(tangent_floor=math.nan), dict(tangent="arc")])
def test_field_options_are_validated(kw):
    with pytest.raises(ValueError):
        FieldParams(**kw)


def test_field_options_are_read_and_checked_from_a_scenario_field_table():
    import tomllib

    from tactile_recovery.experiments.bundled import SCENARIO_DIR
    from tactile_recovery.experiments.scenario import scenario_from_dict
    from tactile_recovery.errors import ConfigError

    d = tomllib.loads((SCENARIO_DIR / "fig6-ellipse.toml").read_text())
    assert scenario_from_dict(d).field_params.tangent_floor == 0.0  # as printed by default
    d["field"].update(tangent_floor=0.123, repulsion_offset=0.1, tangent="unit")
    fp = scenario_from_dict(d).field_params
    assert (fp.tangent_floor, fp.repulsion_offset, fp.tangent) == (0.123, 0.1, "unit")
    for key, bad in (("tangent_floor", -1.0), ("repulsion_offset", "x"), ("tangent", "arc")):
        with pytest.raises(ConfigError, match=key):
            scenario_from_dict({**d, "field": {**d["field"], key: bad}})
