"""Signed distance, normals and closest points of every primitive against analytic cases."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tactile_recovery.world import (
    Box,
    Compound,
    Cylinder,
    HalfSpace,
    Sphere,
    World,
    pack,
    query,
    rotation_zyx,
)


def one(obstacle, point):
    """(d, n, closest) of one point to one obstacle."""
    d, n, c = query(pack(World([obstacle], ground=False)), np.asarray(point, float))
    return d[0, 0, 0], n[0, 0, 0], c[0, 0, 0]


def test_halfspace_any_orientation():
    normal = np.array([1.0, 2.0, -0.5])
    normal /= np.linalg.norm(normal)
    hs = HalfSpace([1.0, 0.0, 2.0], normal)
    p = np.array([1.0, 0.0, 2.0]) + 0.3 * normal + np.array([2.0, -1.0, 0.0]) - \
        np.dot([2.0, -1.0, 0.0], normal) * normal
    d, n, c = one(hs, p)
    assert d == pytest.approx(0.3)
    np.testing.assert_allclose(n, normal, atol=1e-12)
    np.testing.assert_allclose(c, p - 0.3 * normal, atol=1e-12)
    d_in, _, _ = one(hs, np.array([1.0, 0.0, 2.0]) - 0.2 * normal)
    assert d_in == pytest.approx(-0.2)


def test_ground_is_the_z0_plane():
    d, n, _ = query(pack(World()), np.array([0.3, -2.0, 0.7]))
    assert d[0, 0, 0] == pytest.approx(0.7)
    np.testing.assert_allclose(n[0, 0, 0], [0, 0, 1])


@pytest.mark.parametrize(
    "point, dist, normal",
    [
        ([2.0, 0.0, 0.0], 1.0, [1, 0, 0]),  # face
        ([0.0, -3.0, 0.0], 1.0, [0, -1, 0]),  # face (half extent 2 in y)
        ([2.0, 3.0, 0.0], math.sqrt(2), [1 / math.sqrt(2), 1 / math.sqrt(2), 0]),  # edge
        ([2.0, 3.0, 4.0], math.sqrt(3), [1 / math.sqrt(3)] * 3),  # corner
        ([0.5, 0.0, 0.0], -0.5, [1, 0, 0]),  # inside, nearest face +x
        ([0.0, 0.0, -2.9], -0.1, [0, 0, -1]),  # inside, nearest face -z
    ],
)
def test_box_axis_aligned(point, dist, normal):
    box = Box([0, 0, 0], [2.0, 4.0, 6.0])
    d, n, c = one(box, point)
    assert d == pytest.approx(dist)
    np.testing.assert_allclose(n, normal, atol=1e-12)
    np.testing.assert_allclose(c, np.asarray(point) - dist * np.asarray(normal), atol=1e-12)


def test_box_rotated_and_moved_equals_transformed_query():
    R = rotation_zyx(30, -20, 75)
    c0 = np.array([0.4, -1.0, 2.0])
    box = Box(c0, [0.6, 1.0, 0.4], R)
    ref = Box([0, 0, 0], [0.6, 1.0, 0.4])
    rng = np.random.default_rng(1)
    for local in rng.uniform(-1.5, 1.5, (50, 3)):
        d, n, _ = one(box, c0 + R @ local)
        d_ref, n_ref, _ = one(ref, local)
        assert d == pytest.approx(d_ref, abs=1e-12)
        np.testing.assert_allclose(n, R @ n_ref, atol=1e-12)


@pytest.mark.parametrize(
    "local, dist, normal",
    [
        ([0.8, 0.0, 0.0], 0.3, [1, 0, 0]),  # side
        ([0.0, 0.0, 1.5], 0.5, [0, 0, 1]),  # cap
        ([0.0, 0.0, -1.2], 0.2, [0, 0, -1]),  # other cap
        ([0.8, 0.0, 1.4], 0.5, [0.6, 0, 0.8]),  # rim: (0.3, 0.4) away
        ([0.0, 0.1, 0.0], -0.4, [0, 1, 0]),  # inside, nearest the side
        ([0.0, 0.0, 0.95], -0.05, [0, 0, 1]),  # inside, nearest a cap
    ],
)
def test_cylinder_any_axis(local, dist, normal):
    axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    cyl_ref = Cylinder([0, 0, 0], radius=0.5, length=2.0)
    d_ref, n_ref, _ = one(cyl_ref, local)
    assert d_ref == pytest.approx(dist)
    np.testing.assert_allclose(n_ref, normal, atol=1e-12)
    # the same cylinder along another axis, somewhere else
    cyl = Cylinder([1.0, 2.0, 3.0], radius=0.5, length=2.0, axis=axis)
    from tactile_recovery.world import frame_with_z

    R = frame_with_z(axis)
    d, n, c = one(cyl, np.array([1.0, 2.0, 3.0]) + R @ np.asarray(local))
    assert d == pytest.approx(dist)
    np.testing.assert_allclose(n, R @ np.asarray(normal), atol=1e-12)


def test_sphere():
    d, n, c = one(Sphere([1, 1, 1], 0.5), [1, 1, 3])
    assert d == pytest.approx(1.5)
    np.testing.assert_allclose(n, [0, 0, 1])
    np.testing.assert_allclose(c, [1, 1, 1.5])


def test_compound_l_corner_is_the_union():
    """An L-shaped corner: two boxes; the distance is the minimum, the normal the nearest part's."""
    a = Box([0.0, 0.0, 0.5], [2.0, 0.2, 1.0])  # along x
    b = Box([0.9, 1.0, 0.5], [0.2, 2.0, 1.0])  # along y
    L = Compound([a, b])
    for p in ([0.0, -0.5, 0.5], [1.5, 1.5, 0.5], [0.5, 0.5, 0.5], [0.0, 0.0, 0.5]):
        d, n, _ = one(L, p)
        da, na, _ = one(a, p)
        db, nb, _ = one(b, p)
        assert d == pytest.approx(min(da, db))
        np.testing.assert_allclose(n, na if da <= db else nb)
    # the concave inside corner is outside both parts
    assert one(L, [0.5, 0.5, 0.5])[0] > 0


def test_per_trial_placement_and_padding():
    worlds = [World([Sphere([x, 0, 1], 0.2)]) for x in (0.0, 1.0, 2.0)]
    worlds.append(World([]))  # a trial with fewer obstacles: padding never touches
    packed = pack(worlds)
    d, _, _ = query(packed, np.array([[[0.0, 0.0, 1.0]]] * 4))
    assert d.shape == (4, 1, 2)  # ground + one obstacle column
    np.testing.assert_allclose(d[:3, 0, 1], [-0.2, 0.8, 1.8])
    assert np.isinf(d[3, 0, 1])
    np.testing.assert_allclose(d[:, 0, 0], 1.0)  # the ground


PRIMS = [
    Box([0.1, -0.2, 0.3], [0.5, 0.8, 0.3], rotation_zyx(20, 35, -10)),
    Cylinder([0.0, 0.0, 0.0], 0.3, 0.9, axis=[0.2, -1.0, 0.5]),
    Sphere([0.2, 0.2, 0.2], 0.4),
    HalfSpace([0, 0, 0.1], [0.3, 0.1, 1.0]),
]


@settings(max_examples=200, deadline=None)
@given(
    k=st.integers(0, len(PRIMS) - 1),
    p=st.tuples(*[st.floats(-1.5, 1.5)] * 3),
)
def test_normal_is_the_gradient_and_closest_point_is_on_the_surface(k, p):
    ob = PRIMS[k]
    p = np.asarray(p)
    d, n, c = one(ob, p)
    assert np.isfinite(d) and np.isfinite(n).all()
    assert np.linalg.norm(n) == pytest.approx(1.0)
    assert abs(one(ob, c)[0]) < 1e-9  # the closest point lies on the surface
    # where the distance is smooth, its gradient is the normal (finite differences)
    h = 1e-6
    grad = np.array([(one(ob, p + h * e)[0] - one(ob, p - h * e)[0]) / (2 * h) for e in np.eye(3)])
    if abs(np.linalg.norm(grad) - 1.0) < 1e-3:  # away from the medial axis and edges
        np.testing.assert_allclose(grad, n, atol=1e-3)
