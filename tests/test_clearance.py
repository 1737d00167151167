"""The clearance field (``field.model = "clearance"``, the default; planning/clearance.py).

Oracles are written here from the module's docstrings, not from its code:

* the barrier's invariant: with ``n_j . v >= -gamma b_j`` (``b_j = |p - c_j| - radius``),
  the Euler step ``p += dt v`` gives ``|p' - c_j| >= n_j . (p' - c_j) = |p - c_j| + dt n_j .
  v``, so ``b_j' >= (1 - gamma dt) b_j`` (>= 0 once ``gamma dt <= 1``), and inside a ball
  the distance grows by at least ``dt gamma |b_j|`` per step;
* convergence without obstacles: the guiding field ``t + r_perp / L`` at speed ``v`` moves
  the distance to the path at ``d' = -v d / sqrt(L^2 + d^2)`` (only the component along the
  offset changes ``d``), whose travel time from ``d0`` to ``d1`` is integrated in closed form;
* the committed side rule, measured on flown references;
* the tracking margin against a brute-force time-domain simulation of the loop it describes.
"""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tactile_recovery import HalfSpace, SimOptions, VehicleParams, World, hover_state, simulate
from tactile_recovery.control.reflex import ReflexParams
from tactile_recovery.errors import ConfigError
from tactile_recovery.estimation.kf import EstimatorParams
from tactile_recovery.experiments.scenario import scenario_from_dict
from tactile_recovery.planning import (
    Ellipse,
    FieldParams,
    FieldReference,
    Line,
    Lissajous,
    Spline,
    nearest,
)
from tactile_recovery.planning.clearance import barrier_filter, tracking_margin

DT = 0.002  # the control step
FAST = settings(max_examples=25, deadline=None)
FINE = dict(samples=100, newton_steps=4)  # the nearest point for measuring, not for flying


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def at(path, tau):
    """``(h, h')`` at one ``tau``, each (3,)."""
    h, d1, _ = path.evaluate(tau)
    return h[0], d1[0]


class Flight:
    """A :class:`FieldReference` flown from rest at ``start``; its outputs logged per step."""

    def __init__(self, path, params, start, known=()):
        self.ref = FieldReference(path, params)
        self.ref.reset(start)
        for c in known:
            self.ref.add_contact(c)
        self.P = [np.asarray(start, dtype=float).copy()]
        self.V, self.A, self.Y = [], [], []

    def step(self):
        p, v, a, yaw = self.ref.step(DT)
        self.P.append(p)
        self.V.append(v)
        self.A.append(a)
        self.Y.append(yaw)
        return p

    def run(self, n):
        for _ in range(n):
            self.step()
        return np.array(self.P)


def fly(path, params, start, n, known=()):
    """``p_des`` (n + 1, 3) of a reference started at rest at ``start``."""
    return Flight(path, params, start, known).run(n)


# ---------------------------------------------------------------------------------------------
# random paths


@st.composite
def ellipses(draw):
    a, b = draw(st.floats(0.5, 8.0)), draw(st.floats(0.5, 8.0))
    center = (draw(st.floats(-5, 5)), draw(st.floats(-5, 5)), draw(st.floats(0.5, 3.0)))
    return Ellipse(center=center, semi_axes=(a, b), yaw_deg=draw(st.floats(-180, 180)))


@st.composite
def lines(draw):
    start = np.array([draw(st.floats(-5, 5)), draw(st.floats(-5, 5)), draw(st.floats(0.5, 3.0))])
    direction = np.array([draw(st.floats(-1, 1)) for _ in range(3)])
    assume(np.linalg.norm(direction) > 0.1)
    end = start + draw(st.floats(2.0, 40.0)) * unit(direction)
    return Line(tuple(start), tuple(end))


@st.composite
def splines(draw):
    closed = draw(st.booleans())
    steps = draw(st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-0.5, 0.5)),
                          min_size=3, max_size=7))
    w = np.cumsum(np.asarray(steps), axis=0) + [0.0, 0.0, 1.5]  # a random walk
    loop = np.vstack([w, w[:1]]) if closed else w
    assume(np.linalg.norm(np.diff(loop, axis=0), axis=1).min() > 0.3)
    return Spline(tuple(map(tuple, w)), closed=closed)


@st.composite
def lissajous(draw):
    amp = (draw(st.floats(0.5, 4.0)), draw(st.floats(0.5, 4.0)), draw(st.floats(0.0, 1.0)))
    freq = st.one_of(st.integers(1, 3).map(float), st.floats(0.3, 3.0))
    return Lissajous(center=(draw(st.floats(-3, 3)), draw(st.floats(-3, 3)), draw(st.floats(1, 3))),
                     amplitude=amp, frequency=(draw(freq), draw(freq), draw(freq)),
                     phase=tuple(draw(st.floats(-math.pi, math.pi)) for _ in range(3)))


any_path = st.one_of(ellipses(), lines(), splines(), lissajous())
speeds = st.floats(1.0, 6.0)
offsets = st.tuples(*[st.floats(-1.0, 1.0)] * 3).map(np.array)


# ---------------------------------------------------------------------------------------------
# 1. the barrier keeps the reference out of every clearance ball, along any path


@st.composite
def known_points(draw):
    """1-32 point specs ``(tau, kind, offset, scale)``: kind "on" the path, "near" it (up to
    1.5 m off per axis), or (mid-flight only) "ahead" of the reference, just outside its ball."""
    n = draw(st.integers(1, 32))
    return [(draw(st.floats(0.0, 1.0)), draw(st.sampled_from(["on", "near", "ahead"])),
             np.asarray(draw(offsets)), draw(st.floats(0.0, 1.5))) for _ in range(n)]


@FAST
@given(path=any_path, speed=speeds, specs=known_points(), t0=st.floats(0.0, 1.0),
       start_offset=offsets, start_scale=st.floats(0.0, 2.0), split=st.floats(0.0, 1.0),
       when=st.lists(st.integers(1, 1499), min_size=32, max_size=32))
def test_the_reference_never_enters_a_clearance_ball(path, speed, specs, t0, start_offset,
                                                     start_scale, split, when):
    params = FieldParams(speed=speed)
    clearance = params.lengths()["clearance"]
    n_steps = 1500  # 3 s
    start = at(path, t0)[0] + start_scale * start_offset
    points = []  # (kind, the point on or near the path; "ahead" before the flight: near)
    for tau, kind, off, scale in specs:
        c = at(path, tau)[0]
        points.append((kind, c if kind == "on" else c + scale * off))
    n_pre = int(split * len(points))
    pre = [c for _, c in points[:n_pre]]
    # starts outside every clearance ball: points that would contain the start are dropped
    pre = [c for c in pre if np.linalg.norm(start - c) > clearance + 1e-6]
    mid = sorted(zip(when[: len(points) - n_pre], points[n_pre:], specs[n_pre:]),
                 key=lambda x: x[0])
    flight = Flight(path, params, start, pre)
    added = [(0, c) for c in pre]  # (the step from which the point is known, the point)
    k_mid = 0
    for k in range(n_steps):
        while k_mid < len(mid) and mid[k_mid][0] == k:
            _, (kind, c), (_, _, off, scale) = mid[k_mid]
            k_mid += 1
            p = flight.ref.p_des
            if kind == "ahead":  # just outside the ball, in the way of the reference
                v = flight.ref.v_des
                if np.linalg.norm(v) < 1e-6:
                    continue
                c = p + (clearance + 0.01 + scale * 0.5) * unit(v) + 0.1 * scale * off
            if np.linalg.norm(p - c) <= clearance + 1e-6:
                continue  # a point whose ball holds the reference: test 2's case
            flight.ref.add_contact(c)
            added.append((k + 1, c))
        flight.step()
    assume(added)  # (every point's ball held the reference when it was to be added)
    P = np.array(flight.P)
    for arr in (P, flight.V, flight.A, flight.Y):
        assert np.isfinite(np.asarray(arr)).all()
    for k0, c in added:
        dist = np.linalg.norm(P[k0:] - c, axis=1)
        assert dist.min() >= clearance - 1e-9, (
            f"entered the ball of {c} by {clearance - dist.min():.3g} m at step "
            f"{k0 + int(dist.argmin())}")


# ---------------------------------------------------------------------------------------------
# 2. started inside a clearance ball, the reference leaves it at the rate gamma


@pytest.mark.parametrize("speed", [1.0, 2.5, 6.0])
@pytest.mark.parametrize("depth", [0.05, 0.5, 0.95])  # how far into the ball, share of its radius
@pytest.mark.parametrize("where", ["behind", "ahead", "beside", "above"])  # the start
def test_started_inside_a_ball_the_reference_leaves_it_at_rate_gamma(speed, depth, where):
    path = Ellipse(center=(0.0, 0.0, 1.5), semi_axes=(6.0, 4.0))
    params = FieldParams(speed=speed)
    ln = params.lengths()
    clearance, gamma = ln["clearance"], ln["gamma"]
    assert gamma * DT <= 1.0
    c, d1 = at(path, 0.3)  # a point on the path
    t = unit(d1)
    u = {"behind": -t, "ahead": t, "beside": unit(np.cross([0.0, 0.0, 1.0], t)),
         "above": np.array([0.0, 0.0, 1.0])}[where]  # from the point to the start
    start = c + (1.0 - depth) * clearance * u
    n = int(4.0 / gamma / DT) + 1  # 4 time constants
    P = fly(path, params, start, n, known=[c])
    assert np.isfinite(P).all()
    dist = np.linalg.norm(P - c, axis=1)
    b = dist - clearance
    inside = np.flatnonzero(b[:-1] < 0.0)
    assert inside.size and inside[0] == 0
    # every step inside: the distance grows by at least dt gamma |b| (the Euler step of
    # n . v >= gamma |b|), so |b| shrinks at least geometrically at (1 - gamma dt)
    growth = dist[inside + 1] - dist[inside]
    assert (growth >= DT * gamma * (-b[inside]) * (1 - 1e-9) - 1e-12).all()
    k = np.arange(len(b))
    assert (b >= b[0] * (1.0 - gamma * DT) ** k - 1e-12).all()
    # after 4 time constants it is out to within e^-4 of the depth, and once out stays out
    assert b[-1] >= b[0] * math.exp(-4.0)
    out = np.flatnonzero(b >= 0.0)
    if out.size:
        assert b[out[0]:].min() >= -1e-9


# ---------------------------------------------------------------------------------------------
# 3. barrier_filter alone


@st.composite
def barrier_cases(draw):
    radius = draw(st.floats(0.05, 1.0))
    gamma = draw(st.floats(0.1, 20.0))
    dt = draw(st.floats(0.01, 1.0)) / gamma  # gamma dt <= 1
    p = np.array([draw(st.floats(-5.0, 5.0)) for _ in range(3)])
    n = draw(st.integers(1, 12))
    known = np.empty((n, 3))
    for j in range(n):
        u = np.array([draw(st.floats(-1.0, 1.0)) for _ in range(3)])
        assume(np.linalg.norm(u) > 0.05)
        gap = draw(st.one_of(st.just(0.0), st.floats(0.0, 0.05), st.floats(0.0, 3.0)))
        known[j] = p + (radius + gap) * unit(u)
    v = np.array([draw(st.floats(-10.0, 10.0)) for _ in range(3)])
    return p, v, known, radius, gamma, dt


def b_of(p, known, radius):
    return np.linalg.norm(p - known, axis=1) - radius


@settings(max_examples=200, deadline=None)
@given(case=barrier_cases())
def test_barrier_filter_keeps_every_ball_out_of_the_next_step(case):
    p, v0, known, radius, gamma, dt = case
    b = b_of(p, known, radius)
    assume((b >= 0.0).all())  # (rounding of p + (radius + gap) u may make a gap of 0 < 0)
    n = (p - known) / np.linalg.norm(p - known, axis=1)[:, None]
    violated = n @ v0 < -gamma * b
    v = v0.copy()
    changed = barrier_filter(p, v, np.ascontiguousarray(known), len(known), radius, gamma)
    assert np.isfinite(v).all()
    assert changed == pytest.approx(np.linalg.norm(v - v0), abs=1e-12)
    if not violated.any():
        np.testing.assert_array_equal(v, v0)  # nothing to do: untouched
        assert changed == 0.0
        return
    scale = 1e-12 * (1.0 + np.abs(v0).max())
    # the half-spaces n_j . v >= -gamma b_j ...
    assert (n @ v >= -gamma * b - scale).all()
    # ... hence b_j >= (1 - gamma dt) b_j after the Euler step (>= 0)
    b_next = b_of(p + dt * v, known, radius)
    assert (b_next >= (1.0 - gamma * dt) * b - 1e-12 * (1.0 + dt * np.abs(v0).max())).all()
    # projections on half-spaces that hold 0 and a scaling by <= 1: never faster
    assert np.linalg.norm(v) <= np.linalg.norm(v0) * (1 + 1e-12)
    if len(known) == 1 and b[0] > 1e-9:  # one half-space: the Euclidean projection onto it
        # (b = 0: the test below)
        want = v0 + (-gamma * b[0] - n[0] @ v0) * n[0]
        np.testing.assert_allclose(v, want, rtol=0, atol=1e-9 * (1 + np.abs(v0).max()))


def test_on_the_surface_of_a_ball_the_filter_projects_rather_than_stops():
    p = np.zeros(3)
    c = np.array([[0.3354102, 0.0, 0.1677051]])
    radius = float(np.linalg.norm(c[0]))  # p on the ball's surface: b = 0 exactly
    assert np.linalg.norm(p - c[0]) - radius == 0.0
    v = np.array([1.0, 0.0, 2.0])  # into the ball (n . v < 0): the tangential part remains
    n = unit(p - c[0])
    want = v - (n @ v) * n  # (-0.6, 0, 1.2)
    barrier_filter(p, v, c, 1, radius, 1.0)
    np.testing.assert_allclose(v, want, atol=1e-9)


def test_barrier_filter_with_no_points_is_a_no_op():
    v = np.array([1.0, -2.0, 3.0])
    assert barrier_filter(np.zeros(3), v, np.zeros((1, 3)), 0, 0.5, 4.0) == 0.0
    np.testing.assert_array_equal(v, [1.0, -2.0, 3.0])


# ---------------------------------------------------------------------------------------------
# 4. convergence with nothing blocking


def field_travel_time(d0, d1, L, v):
    """``int_{d1}^{d0} sqrt(L^2 + d^2) / (v d) dd``: the time ``d' = -v d / sqrt(L^2 +
    d^2)`` takes from ``d0`` to ``d1`` (about ``(d0 - d1) / v`` far away, rate ``v / L``
    near the path)."""

    def F(d):
        s = math.hypot(L, d)
        return s + L * math.log(d / (L + s))

    return (F(d0) - F(d1)) / v


def convergence_bound(d0, params, d1=0.05):
    """The field's travel time plus the reference's delays: the speed ramp reaches ``v``
    after ``v / ramp_accel`` (a lag of half that at most; we allow all of it), and the turn
    limit: the field's streamlines turn at most ``0.385 v^2 / L = 0.385 max_accel``
    (``dtheta/ds = -sin(theta) cos(theta)^2 / L`` near a straight path), the paths below at
    most ``max_accel / 2``, so the limit binds only while ``v_des`` builds up: we allow
    ``v / max_accel``. Measured: the reference takes 25-93 % of this bound (the most at
    1 m/s from 3 m away, where the travel time is nearly all of it)."""
    L = params.lengths()["capture_distance"]
    v = params.speed
    return field_travel_time(d0, d1, L, v) + v / params.ramp_accel + v / params.max_accel


@st.composite
def followable_ellipses(draw, speed):
    """Ellipses whose tightest turn (radius ``b^2 / a``) needs at most half the turn limit."""
    rho = max(2.0 * speed ** 2 / FieldParams().max_accel, 1.5)
    a = draw(st.floats(1.0, 1.6)) * rho
    b = draw(st.floats(math.sqrt(rho * a), a))
    center = (draw(st.floats(-5, 5)), draw(st.floats(-5, 5)), draw(st.floats(0.5, 3.0)))
    return Ellipse(center=center, semi_axes=(a, b), yaw_deg=draw(st.floats(-180, 180)))


@FAST
@given(data=st.data(), speed=speeds, kind=st.sampled_from(["ellipse", "line"]),
       t0=st.floats(0.0, 1.0), direction=offsets, r=st.floats(0.1, 3.0))
def test_without_points_the_reference_converges_within_the_bound_and_stays(data, speed, kind,
                                                                           t0, direction, r):
    params = FieldParams(speed=speed)
    if kind == "ellipse":
        path = data.draw(followable_ellipses(speed))
        lap = path.length() / speed
    else:
        s = np.array([data.draw(st.floats(-5, 5)) for _ in range(3)])
        e = np.array([data.draw(st.floats(-1, 1)) for _ in range(3)])
        assume(np.linalg.norm(e) > 0.1)
        path = Line(tuple(s), tuple(s + 100.0 * unit(e)))  # long: its end stays far ahead
        t0 *= 0.05
        lap = 20.0 / speed  # 20 m of it
    h, d1 = at(path, t0)
    u = np.asarray(direction)
    if kind == "line":  # beside the line, not beyond its start
        u = u - (u @ unit(d1)) * unit(d1)
    assume(np.linalg.norm(u) > 0.1)
    start = h + r * unit(u)
    d0 = nearest(path, start, **FINE)[1][0]
    assume(d0 > 0.1)
    T = convergence_bound(d0, params)
    n = int((T + lap) / DT) + 2
    P = fly(path, params, start, n)
    d = nearest(path, P, **FINE)[1]
    below = np.flatnonzero(d < 0.05)
    assert below.size and below[0] * DT <= T, (
        f"not within 5 cm after the bound T = {T:.2f} s (d = {d[int(T / DT)]:.3f} m)")
    k = below[0]
    assert np.diff(d[: k + 1]).max() <= 1e-6  # straight in, no overshoot on the way
    assert d[k:k + int(lap / DT)].max() < 0.05  # and it stays: no limit cycle for a lap


# ---------------------------------------------------------------------------------------------
# 5. the committed way past

STRAIGHT = Line((0.0, 0.0, 1.5), (24.0, 7.0, 1.5))  # horizontal, heading ~16 deg
T_HAT = unit(np.subtract(STRAIGHT.end, STRAIGHT.start))
LEFT = np.cross([0.0, 0.0, 1.0], T_HAT)  # left of the direction of travel


def offsets_at(P, c):
    """The reference's lateral (along LEFT) and vertical offsets from the straight path
    where it passes the arc position of ``c``."""
    s = (P - STRAIGHT.start) @ T_HAT
    sc = (c - np.asarray(STRAIGHT.start)) @ T_HAT
    k = np.flatnonzero(s >= sc)[0]
    w = (sc - s[k - 1]) / (s[k] - s[k - 1])
    p = (1 - w) * P[k - 1] + w * P[k]
    rel = p - np.asarray(STRAIGHT.start)
    return rel @ LEFT, rel[2]


def fly_straight(known, speed=2.0):
    params = FieldParams(speed=speed)
    n = int((12.0 / speed + 2.0) / DT)  # past arc 12 m (the points sit at 10 m)
    return fly(STRAIGHT, params, STRAIGHT.start, n, known), params.lengths()


@pytest.mark.parametrize("speed", [1.0, 2.0, 4.0])
@pytest.mark.parametrize("side", [+1.0, -1.0, 0.0])
def test_a_new_point_is_passed_level_on_the_side_away_from_it(side, speed):
    """Left of the path (5 cm) -> passed on the right; right -> left; on a straight path:
    the left."""
    c = np.asarray(STRAIGHT.start) + 10.0 * T_HAT + side * 0.05 * LEFT
    P, ln = fly_straight([c], speed)
    lateral, vertical = offsets_at(P, c)
    want = -side if side else 1.0
    assert np.sign(lateral) == want
    assert abs(lateral) >= ln["clearance"]
    assert abs(lateral - (c - STRAIGHT.start) @ LEFT) >= ln["clearance"]  # (from the point)
    assert abs(vertical) < 1e-6  # level
    assert np.linalg.norm(P - c, axis=1).min() >= ln["clearance"] - 1e-9


def test_a_point_on_a_curved_path_is_passed_on_the_outside_of_the_curve():
    path = Ellipse(center=(0.0, 0.0, 1.5), semi_axes=(6.0, 4.0))
    params = FieldParams(speed=3.0)
    ln = params.lengths()
    for tau in (0.1, 0.35, 0.6, 0.85):
        c = at(path, tau)[0]
        start = at(path, tau - 0.2)[0]
        P = fly(path, params, start, int((0.25 * path.length() / 3.0 + 1.0) / DT), [c])
        taus = nearest(path, P, **FINE)[0]
        k = np.flatnonzero(np.abs(((taus - tau) + 0.5) % 1.0 - 0.5) < 0.002)
        assert k.size
        # outside: farther from the centre (in the ellipse's own metric) than the path
        q = P[k] - [0.0, 0.0, 1.5]
        assert ((q[:, 0] / 6.0) ** 2 + (q[:, 1] / 4.0) ** 2 > 1.0).all()
        assert np.abs(q[:, 2]).max() < 1e-6  # level
        assert np.linalg.norm(P[k] - c, axis=1).min() >= ln["clearance"]


@pytest.mark.parametrize("second", ["before", "in flight"])
def test_a_cluster_touched_again_is_passed_over(second):
    """A second point within two pass distances of the first: one cluster, passed over
    (learnt before the flight, or in flight with the reference 5 m short of it)."""
    params = FieldParams(speed=2.0)
    ln = params.lengths()
    c1 = np.asarray(STRAIGHT.start) + 10.0 * T_HAT + 0.05 * LEFT
    c2 = c1 + 0.3 * T_HAT - 0.15 * LEFT + [0.0, 0.0, 0.05]
    assert np.linalg.norm(c2 - c1) < 2 * ln["pass_distance"]
    if second == "before":
        P, _ = fly_straight([c1, c2])
    else:
        flight = Flight(STRAIGHT, params, STRAIGHT.start, [c1])
        while (flight.ref.p_des - STRAIGHT.start) @ T_HAT < 5.0:
            flight.step()
        flight.ref.add_contact(c2)
        P = flight.run(int(5.0 / DT))
    for c in (c1, c2):
        lateral, vertical = offsets_at(P, c)
        assert vertical + STRAIGHT.start[2] > max(c1[2], c2[2]) + ln["clearance"]
        assert abs(lateral) < 1e-3  # over, not beside
    assert min(np.linalg.norm(P - c, axis=1).min() for c in (c1, c2)) >= ln["clearance"] - 1e-9
    # two points farther apart are two clusters, each passed beside (away from its offset)
    c3 = c1 + 2.2 * ln["pass_distance"] * T_HAT - 0.1 * LEFT
    P, _ = fly_straight([c1, c3])
    for c, want in ((c1, -1.0), (c3, +1.0)):
        lateral, vertical = offsets_at(P, c)
        assert np.sign(lateral) == want and abs(vertical) < 1e-6


@pytest.mark.parametrize("speed", [2.0, 4.0])
@pytest.mark.parametrize("tau_c, off", [(0.15, 0.0), (0.55, 0.0), (0.3, 0.2), (0.8, -0.3)])
def test_the_pass_is_the_same_on_every_lap(speed, tau_c, off):
    path = Ellipse(center=(0.0, 0.0, 1.5), semi_axes=(6.0, 4.0))
    params = FieldParams(speed=speed)
    h, d1 = at(path, tau_c)
    c = h + off * unit(np.cross(d1, [0.0, 0.0, 1.0]))  # off > 0: outside
    start = at(path, tau_c + 0.5)[0]  # half a lap before it
    n = int((3.3 * path.length() / speed + 1.0) / DT)
    P = fly(path, params, start, n, [c])
    turns = np.unwrap(2 * np.pi * nearest(path, P, **FINE)[0]) / (2 * np.pi)
    turns -= turns[0]  # laps flown; the point at 0.5, 1.5, 2.5
    dist = np.linalg.norm(P - c, axis=1)
    closest = []
    for lap in (0, 1, 2):  # windows of one lap centred on the point
        w = (turns >= lap) & (turns < lap + 1.0)
        assert w.any() and turns.max() > lap + 1.0  # (the lap was flown whole)
        closest.append(dist[w].min())
    assert min(closest) >= params.lengths()["clearance"]
    assert abs(closest[2] - closest[1]) < 1e-3
    # and on the committed side each time: away from the point's offset, on the path outside
    out = unit(np.cross(d1, [0.0, 0.0, 1.0]))
    for lap in (0, 1, 2):
        k = np.argmin(np.abs(turns - (lap + 0.5)))  # where the reference passes the point
        assert np.sign((P[k] - h) @ out) == (-np.sign(off) if off else 1.0)
        assert abs(P[k, 2] - h[2]) < 1e-6  # level


# ---------------------------------------------------------------------------------------------
# 6. batch independence in the simulator, clearance model (the default)

VEH = VehicleParams()


def test_path_following_with_known_points_is_identical_alone_and_in_a_batch():
    paths = [Ellipse(center=(0.0, 0.0, 1.5), semi_axes=(2.0, 1.0)),
             Line((1.0, 0.5, 1.4), (-6.0, 2.0, 1.6)),
             Spline(((-1.0, -1.0, 1.5), (0.0, 0.5, 1.8), (1.0, -0.5, 1.4), (0.5, -2.0, 1.5)))]
    starts = [[1.6, -0.6, 1.4], [1.0, 0.7, 1.5], [-1.2, -0.8, 1.5]]
    known = [np.array([[1.5, 0.66, 1.5]]),
             np.array([[-2.0, 1.2, 1.5], [-2.3, 1.0, 1.5]]),  # one cluster: over
             np.array([[0.0, 0.55, 1.8], [1.0, -0.45, 1.4], [0.6, -1.6, 1.5]])]
    x0 = np.array([hover_state(VEH, s) for s in starts])
    ref = np.zeros((3, 7))
    kw = dict(vehicle=VEH, world=World([HalfSpace([1.9, 0.0, 0.0], [-1.0, 0.0, 0.0])]),
              options=SimOptions(duration=3.5), estimator=EstimatorParams(), seed=5,
              reflex=ReflexParams(trigger="tactile", after="resume"), path=paths,
              field_params=FieldParams(speed=2.0))
    assert kw["field_params"].model == "clearance"
    batch = simulate(x0, ref, known_points=known, **kw)
    # trial 0 hits the wall: its reflex adds a point, learnt in flight
    assert batch.n_reflex_events[0] >= 1 and batch.n_known[0] > 1
    for k in range(3):
        alone = simulate(x0[k], ref[k], known_points=[known[k]], first_trial=k,
                         **{**kw, "path": paths[k]})
        for name in ("ref_position", "ref_velocity", "ref_tau", "position"):
            np.testing.assert_array_equal(getattr(batch, name)[:, k], getattr(alone, name)[:, 0],
                                          err_msg=f"trial {k}: {name}")
        np.testing.assert_array_equal(batch.known_points[k], alone.known_points[0])


# ---------------------------------------------------------------------------------------------
# 7. the tracking margin against a brute-force simulation of its loop


def loop_error_amplitude(speed, a, wn, zeta, lag):
    """The steady-state error of a position PD loop (``wn``, ``zeta``) with the reference's
    acceleration fed forward, the achieved acceleration a first-order lag ``lag`` of the
    commanded one, following a circle of radius ``v^2 / a`` at ``w = a / v``: RK4 in time
    from the circle's start at rest acceleration, run until the transient is gone.

    State ``[p, v, acc, r, r']`` (each horizontal, 2): ``p' = v``, ``v' = acc``, ``acc' =
    (cmd - acc) / lag`` with ``cmd = r'' + 2 zeta wn (r' - v) + wn^2 (r - p)``, and the
    circle ``r'' = -w^2 r``. The system is linear, so one RK4 step is one matrix."""
    R, w = speed ** 2 / a, a / speed
    I2, Z2 = np.eye(2), np.zeros((2, 2))
    cmd_p, cmd_v = -wn ** 2 * I2, -2 * zeta * wn * I2  # cmd's terms in p, v, r, r'
    cmd_r, cmd_rd = (wn ** 2 - w ** 2) * I2, 2 * zeta * wn * I2
    M = np.block([
        [Z2, I2, Z2, Z2, Z2],
        [Z2, Z2, I2, Z2, Z2],
        [cmd_p / lag, cmd_v / lag, -I2 / lag, cmd_r / lag, cmd_rd / lag],
        [Z2, Z2, Z2, Z2, I2],
        [Z2, Z2, Z2, -w ** 2 * I2, Z2],
    ])
    h = min(1e-3, 0.01 / w, lag / 20.0)
    hM = h * M
    I = np.eye(10)
    step = I + hM @ (I + hM / 2 @ (I + hM / 3 @ (I + hM / 4)))  # Taylor to h^4: RK4
    x = np.array([R, 0.0, 0.0, R * w, 0.0, 0.0, R, 0.0, 0.0, R * w])  # p = r, v = r', acc = 0
    n_settle = int(25.0 / (zeta * wn) / h)  # the 2nd-order poles decay at ~zeta wn
    n_period = int(2 * math.pi / w / h) + 1
    amps = np.empty(2 * n_period)
    for k in range(n_settle + 2 * n_period):
        x = step @ x
        if k >= n_settle:
            amps[k - n_settle] = math.hypot(x[6] - x[0], x[7] - x[1])
    one, two = amps[:n_period].max(), amps[n_period:].max()
    assert abs(one - two) <= 1e-4 * two  # settled
    return two


@pytest.mark.parametrize("speed, a, wn, zeta, lag", [
    (1.0, 8.0, 2.0, 0.7, 0.10),  # the library's controller (lag = attitude_tau + motor)
    (4.0, 8.0, 2.0, 0.7, 0.10),
    (6.0, 8.0, 2.0, 0.7, 0.10),
    (3.0, 4.0, 3.0, 1.0, 0.05),
    (2.0, 12.0, 1.5, 0.5, 0.15),
    (5.0, 6.0, 4.0, 0.8, 0.03),
])
def test_tracking_margin_is_the_steady_state_error_of_its_loop(speed, a, wn, zeta, lag):
    want = loop_error_amplitude(speed, a, wn, zeta, lag)
    assert want > 1e-3
    assert tracking_margin(speed, a, wn, zeta, lag) == pytest.approx(want, rel=0.02)


def test_the_default_margin_is_the_library_controllers_tracking_error():
    from tactile_recovery.control.cascade import ControllerParams

    ctl = ControllerParams()
    lag = ctl.attitude_tau + VEH.motor_time_constant
    for speed in (2.0, 5.0):
        ln = FieldParams(speed=speed).lengths()
        want = loop_error_amplitude(speed, 8.0, ctl.position_wn, ctl.position_zeta, lag)
        assert ln["margin"] == pytest.approx(want, rel=0.02)
        assert ln["clearance"] == pytest.approx(VEH.shell_radius + ln["margin"], rel=1e-12)
    assert tracking_margin(2.0, 0.0, 2.0, 0.7, 0.1) == 0.0  # no turn: no error


# ---------------------------------------------------------------------------------------------
# 8. bad input


def test_an_unknown_model_names_the_key_and_the_choices():
    with pytest.raises(ConfigError) as exc:
        FieldParams(model="nope")
    msg = str(exc.value)
    assert "field.model" in msg and "clearance" in msg and "paper" in msg


@pytest.mark.parametrize("kw, key", [
    (dict(model="clearance", max_accel=0.0), "field.max_accel"),
    (dict(margin=-1), "field.margin"),
    (dict(capture_distance=0), "field.capture_distance"),
    (dict(extent=float("nan")), "field.extent"),
])
def test_bad_clearance_lengths_name_their_key(kw, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        FieldParams(**kw)


def test_the_printed_model_may_turn_at_once():
    assert FieldParams(model="paper", max_accel=0.0).max_accel == 0.0


def _path_scenario(field_table):
    return {"name": "t", "reference": {"type": "path", "laps": 1},
            "path": {"type": "ellipse", "center": [0.0, 0.0, 1.5], "semi_axes": [3.0, 2.0]},
            "field": field_table}


def test_a_scenario_reads_and_checks_the_field_model():
    assert scenario_from_dict(_path_scenario({})).field_params.model == "clearance"
    assert scenario_from_dict(_path_scenario({"model": "paper"})).field_params.model == "paper"
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(_path_scenario({"model": "nope"}))
    msg = str(exc.value)
    assert "field.model" in msg and "clearance" in msg and "paper" in msg
    with pytest.raises(ConfigError, match=r"field\.max_accel"):
        scenario_from_dict(_path_scenario({"max_accel": 0.0}))
    with pytest.raises(ConfigError, match=r"field\.margin"):
        scenario_from_dict(_path_scenario({"margin": -0.5}))


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_opposite_ways_past_that_follow_closely_are_both_kept(speed):
    """Two points on opposite sides of a line, their plateaus a little more than one ramp
    apart along it (the shift swings from one side to the other within the full turn
    limit): each point is passed at the pass distance, not merely at the clearance."""
    params = FieldParams(speed=speed)
    lengths = params.lengths()
    pas = lengths["pass_distance"]
    ramp = math.pi * speed * math.sqrt(pas / params.max_accel)  # the half-limit ramp
    line = Line((0.0, 0.0, 1.0), (80.0, 0.0, 1.0))
    c1 = np.array([20.0, 0.05, 1.0])  # just left: passed on the right
    c2 = c1 + np.array([2.0 * pas + 1.5 * ramp, -0.10, 0.0])  # just right: passed left
    ref = FieldReference(line, params)
    ref.reset((0.0, 0.0, 1.0))
    ref.add_contact(c1)
    ref.add_contact(c2)
    closest = [np.inf, np.inf]
    side = [0.0, 0.0]
    for _ in range(int((c2[0] + 10.0) / speed / DT)):
        p, *_ = ref.step(DT)
        for i, c in enumerate((c1, c2)):
            d = float(np.linalg.norm(p - c))
            if d < closest[i]:
                closest[i], side[i] = d, p[1] - c[1]
    assert side[0] < 0.0 < side[1]  # right of the first, left of the second
    # the reference lags its bypass a little where it turns hardest (within 5 %)
    assert min(closest) >= 0.95 * pas, (closest, pas)


@pytest.mark.parametrize("tau_per_row", [0.01, 0.06, 0.1, 0.15])
def test_path_progress_tracks_the_vehicle_at_any_log_rate(tau_per_row):
    """The path metrics track the nearest point from row to row; a low log rate (the
    vehicle far along between rows) must not lose it: two laps 0.3 m outside an ellipse
    count as two laps."""
    from types import SimpleNamespace

    from tactile_recovery.experiments.metrics import path_progress

    ellipse = Ellipse(center=(0.0, 0.0, 1.5), semi_axes=(6.0, 4.0))
    taus = np.arange(0.0, 2.0 + 1e-9, tau_per_row) % 1.0
    hh = np.array([[6.3 * math.cos(2 * math.pi * t), 4.3 * math.sin(2 * math.pi * t), 1.5]
                   for t in taus])
    log = SimpleNamespace(path=ellipse.pack()[None], position=hh[:, None, :])
    laps, dist = path_progress(log, 0)
    assert laps[-1] == pytest.approx(np.round(2.0 / tau_per_row) * tau_per_row, abs=0.02)
    assert dist.max() < 0.31


def test_min_height_zero_is_eq_11_as_printed_and_positive_floors_the_point():
    from tactile_recovery.control.reflex import recovery_point

    for lowest, want in ((-np.inf, 0.3 - 1.0), (0.5, 0.3)):
        p_rec = np.zeros(3)
        # straight up from 0.3 m at 1 m/s: Eq. 11 puts p_rec 1 m lower, 0.7 m underground
        assert recovery_point(np.array([0.0, 0.0, 0.3]), 1.0, np.array([0.0, 0.0, 1.0]),
                              1.0, False, lowest, p_rec)
        assert p_rec[2] == pytest.approx(want)
    # reflex.min_height = 0 is Eq. 11 as printed (the printed reflex)
    from tactile_recovery.control.reflex import Reflex, ReflexParams

    veh = VehicleParams()
    up = int(np.argmax(veh.vertex_normals[:, 2]))  # the top vertex: its rod points up
    touched = np.zeros(veh.n_vertices, dtype=bool)
    touched[up] = True
    r = Reflex(ReflexParams(trigger="tactile", recovery="paper", min_height=0.0), veh)
    assert r.trigger_tactile([0.0, 0.0, 0.3], 1.0, [1.0, 0.0, 0.0, 0.0], touched)
    assert r.p_rec[2] == pytest.approx(0.3 - 1.0)
    p_rec = np.zeros(3)  # above the floor: untouched
    recovery_point(np.array([0.0, 0.0, 2.0]), 1.0, np.array([0.0, 0.0, 1.0]), 1.0, False,
                   0.5, p_rec)
    assert p_rec[2] == pytest.approx(1.0)
