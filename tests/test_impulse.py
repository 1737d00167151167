"""The impulse model (Eqs. 2-5): restitution, energy, symmetry and sign."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from tactile_recovery import VehicleParams
from tactile_recovery.estimation import IMPULSE_MODELS, impulse_batch
from tactile_recovery.math3d import rotmat

VEH = VehicleParams()
DIRS = VEH.vertex_normals


def _kinetic(v, w_world, q):
    R = rotmat(q)
    Iw = R @ VEH.inertia @ R.T
    return 0.5 * VEH.mass * v @ v + 0.5 * w_world @ Iw @ w_world


def _quat(rot):
    x, y, z, w = rot.as_quat()
    return np.array([w, x, y, z])


@pytest.mark.parametrize("model", IMPULSE_MODELS)
@pytest.mark.parametrize("vertex", range(12))
def test_frictionless_single_vertex_leaves_minus_e_times_the_normal_velocity(model, vertex):
    rng = np.random.default_rng(vertex)
    q = _quat(Rotation.random(random_state=vertex))
    R = rotmat(q)
    n = -(R @ DIRS[vertex])  # the assumed obstacle normal
    r = R @ VEH.vertices[vertex]
    w = rng.normal(0, 2, 3)
    v = -3.0 * n + rng.normal(0, 0.5, 3)
    vi = v + np.cross(w, r)
    if vi @ n >= 0:
        v -= (vi @ n + 1.0) * n
        vi = v + np.cross(w, r)
    active = np.zeros(12, bool)
    active[vertex] = True
    dv, dw = impulse_batch(v, w, q, active, VEH, e=0.7, mu=0.0, model=model)
    vi_post = v + dv[0] + np.cross(w + dw[0], r)
    assert vi_post @ n == pytest.approx(-0.7 * (vi @ n), rel=1e-10)
    # without friction the impulse is along the normal only
    J = VEH.mass * dv[0]
    np.testing.assert_allclose(np.cross(J, n), 0.0, atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    e=st.floats(0.0, 1.0),
    mu=st.floats(0.0, 1.0),
    mask=st.integers(1, 2**12 - 1),
    model=st.sampled_from(IMPULSE_MODELS),
)
def test_kinetic_energy_never_increases(seed, e, mu, mask, model):
    rng = np.random.default_rng(seed)
    q = _quat(Rotation.random(random_state=seed % 2**32))
    v = rng.normal(0, 4, 3)
    w = rng.normal(0, 5, 3)
    active = np.array([(mask >> i) & 1 for i in range(12)], dtype=bool)
    dv, dw = impulse_batch(v, w, q, active, VEH, e=e, mu=mu, model=model)
    before = _kinetic(v, w, q)
    after = _kinetic(v + dv[0], w + dw[0], q)
    assert after <= before * (1 + 1e-9) + 1e-12


FACES = [(1, 3), (0, 2), (5, 7), (4, 6), (9, 11), (8, 10)]  # vertex pairs sharing a rod end


@pytest.mark.parametrize("model", IMPULSE_MODELS)
@pytest.mark.parametrize("pair", FACES)
def test_symmetric_two_vertex_impact_produces_no_rotation(model, pair):
    direction = DIRS[pair[0]]
    assert np.allclose(direction, DIRS[pair[1]])
    active = np.zeros(12, bool)
    active[list(pair)] = True
    dv, dw = impulse_batch(4.0 * direction, np.zeros(3), [1, 0, 0, 0], active, VEH, model=model)
    np.testing.assert_allclose(dw[0], 0.0, atol=1e-9)
    assert dv[0] @ direction < 0


def test_simultaneous_model_gives_the_exact_face_on_rebound_and_the_paper_half():
    active = np.zeros(12, bool)
    active[[1, 3]] = True
    dv_s, _ = impulse_batch([4.0, 0, 0], np.zeros(3), [1, 0, 0, 0], active, VEH, e=0.8)
    np.testing.assert_allclose(dv_s[0], [-7.2, 0, 0], atol=1e-9)  # v+ = -e v-
    dv_p, _ = impulse_batch([4.0, 0, 0], np.zeros(3), [1, 0, 0, 0], active, VEH, e=0.8,
                            model="paper")
    assert 0.45 < dv_p[0, 0] / -7.2 < 0.55  # Eq. 5's normalised sum: about half


@pytest.mark.parametrize("model", IMPULSE_MODELS)
@pytest.mark.parametrize("vertex", range(12))
def test_predicted_dv_pushes_back_for_every_vertex(model, vertex):
    """Flying into the contact at any vertex (any attitude), the jump points away from it."""
    q = _quat(Rotation.random(random_state=100 + vertex))
    n_c = rotmat(q) @ DIRS[vertex]  # toward the contact
    active = np.zeros(12, bool)
    active[vertex] = True
    dv, _ = impulse_batch(3.0 * n_c, np.zeros(3), q, active, VEH, model=model)
    assert dv[0] @ n_c < -0.5
    # a vertex moving away from its contact takes no impulse
    dv0, dw0 = impulse_batch(-3.0 * n_c, np.zeros(3), q, active, VEH, model=model)
    assert not dv0.any() and not dw0.any()


def test_unknown_model_is_rejected():
    with pytest.raises(ValueError, match="impulse_model"):
        impulse_batch([1.0, 0, 0], np.zeros(3), [1, 0, 0, 0], np.ones(12, bool), VEH, model="x")
