"""Contact physics: the force never pulls, friction only slows, restitution as documented."""

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tactile_recovery import (
    ContactParams,
    HalfSpace,
    SimOptions,
    VehicleParams,
    World,
    hover_state,
    simulate,
)
from tactile_recovery.contact import vertex_contact_force
from tactile_recovery.experiments.impacts import measure_impacts

VEH = VehicleParams()
CP = ContactParams()
DOC = Path(__file__).resolve().parents[1] / "docs" / "contact.md"

unit = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1)
vel = st.tuples(*[st.floats(-10, 10)] * 3)


@settings(max_examples=300, deadline=None)
@given(depth=st.floats(0, 0.05), n=unit, v=vel)
def test_kelvin_voigt_force_never_pulls_and_friction_opposes_slip(depth, n, v):
    n = np.asarray(n) / np.linalg.norm(n)
    v = np.asarray(v)
    f = np.array(vertex_contact_force(depth, *n, *v, CP.record()))
    fn = f @ n
    assert fn >= 0.0
    ft = f - fn * n
    vt = v - (v @ n) * n
    assert ft @ vt <= 1e-12  # friction never pushes along the slip
    assert np.linalg.norm(ft) <= CP.friction * fn + 1e-9  # inside the Coulomb cone


def test_printed_damping_can_pull_while_separating():
    """The paper's printed Eq. 29 subtracts |v.n| even when separating: it can pull."""
    printed = ContactParams(damping_model="printed").record()
    # shallow penetration, separating fast (v along +n)
    f = vertex_contact_force(0.001, 0.0, 0.0, 1.0, 0.0, 0.0, 3.0, printed)
    assert f[2] < 0
    f_kv = vertex_contact_force(0.001, 0.0, 0.0, 1.0, 0.0, 0.0, 3.0, CP.record())
    assert f_kv[2] == 0.0


def test_simulated_wall_impact_never_pulls_on_any_vertex():
    r = measure_impacts([1.0, 4.0, 8.0], "wall")
    fx = r["log"].vertex_force[..., 0]  # the wall's outward normal is -x
    assert fx.max() <= 0.0
    assert fx.min() < -10.0  # and it did push


def _documented():
    """The table of docs/contact.md: speed -> (wall e, wall ms, drop e, drop ms)."""
    rows = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|"
                     r"\s*([\d.]+)\s*\|", line)
        if m:
            rows[float(m.group(1))] = tuple(float(g) for g in m.groups()[1:])
    return rows


def test_restitution_is_in_0_1_and_matches_the_documented_figures():
    doc = _documented()
    assert set(doc) >= {1.0, 2.0, 4.0, 8.0}
    speeds = sorted(doc)
    wall = measure_impacts(speeds, "wall")
    drop = measure_impacts(speeds, "drop")
    for i, s in enumerate(speeds):
        e_wall, ms_wall, e_drop, ms_drop = doc[s]
        for e, e_doc in ((wall["restitution"][i], e_wall), (drop["restitution"][i], e_drop)):
            assert 0.0 < e < 1.0
            assert e == pytest.approx(e_doc, abs=0.01)
        assert wall["duration"][i] * 1e3 == pytest.approx(ms_wall, abs=0.6)
        assert drop["duration"][i] * 1e3 == pytest.approx(ms_drop, abs=0.6)
        if s >= 1.0:  # the design target for the defaults
            assert 0.75 <= wall["restitution"][i] <= 0.85
            assert 10.0 <= wall["duration"][i] * 1e3 <= 30.0


def resting_on_a_face(velocity):
    """A state resting on the ground on the hull face (0, 8, 10), sliding at ``velocity``."""
    from scipy.spatial.transform import Rotation

    v = VEH.vertices
    face = v[[0, 8, 10]]
    n = np.cross(face[1] - face[0], face[2] - face[0])
    n /= np.linalg.norm(n)
    if n @ face[0] < 0:
        n = -n  # outward
    others = np.delete(v, [0, 8, 10], axis=0)
    assert np.all((others - face[0]) @ n < 0)  # a face of the convex hull
    rot, _ = Rotation.align_vectors([[0.0, 0.0, -1.0]], [n])
    q = rot.as_quat()  # x, y, z, w
    x0 = hover_state(VEH, [0.0, 0.0, 0.0], velocity=velocity)
    x0[6:10] = [q[3], q[0], q[1], q[2]]
    x0[2] = -(rot.apply(v)[:, 2]).min()
    return x0


def test_friction_slows_a_sliding_contact_and_never_accelerates_it():
    """Resting on a face, unactuated, sliding at 1 m/s: Coulomb deceleration ~ mu g."""
    x0 = resting_on_a_face([1.0, 0.0, 0.0])
    opts = SimOptions(duration=1.3, end_on_ground_contact=False)
    log = simulate(x0, np.zeros(7), VEH, World(), options=opts, actuated=False)
    assert (log.contact_flags[-1, 0] == 2).sum() == 3  # still on its face
    speed = np.linalg.norm(log.velocity[:, 0, :2], axis=1)
    settled = log.time > 0.05
    sliding = settled & (speed > 0.01)
    assert np.all(np.diff(speed[sliding]) <= 0.0)  # friction only slows
    # once stopped, the compliant contacts rock the body back by well under 1 mm/s
    assert np.all(log.velocity[:, 0, 0] >= -1e-3)
    sliding &= speed > 0.2
    slope = np.polyfit(log.time[sliding], speed[sliding], 1)[0]
    assert slope == pytest.approx(-CP.friction * 9.81, rel=0.1)
    assert speed[-1] < 0.02  # mu g = 0.98 m/s^2 stops 1 m/s in about 1 s


def test_without_friction_a_slide_keeps_its_speed():
    x0 = resting_on_a_face([1.0, 0.0, 0.0])
    opts = SimOptions(duration=0.5, end_on_ground_contact=False)
    log = simulate(x0, np.zeros(7), VEH, World(), contact=ContactParams(friction=0.0),
                   options=opts, actuated=False)
    np.testing.assert_allclose(log.velocity[:, 0, 0], 1.0, atol=1e-9)


def test_wall_contact_flags_mark_the_touching_vertices():
    r = measure_impacts([4.0], "wall")
    touched = np.flatnonzero(r["log"].contact_flags[:, 0].any(axis=0))
    assert touched.tolist() == [1, 3]  # the two front vertices (+x)
    # and a wall at an angle: a single front vertex first
    x0 = hover_state(VEH, [-0.3, 0.0, 2.0], velocity=[4.0, 0.0, 0.0], yaw=0.0)
    normal = np.array([-1.0, 0.0, -0.4])
    log = simulate(x0, np.zeros(7), VEH, World([HalfSpace([0, 0, 2.0], normal)], ground=False),
                   options=SimOptions(duration=0.1), actuated=False)
    first = np.argmax(log.contact_flags[:, 0].any(axis=1))
    assert np.flatnonzero(log.contact_flags[first, 0]).tolist() == [3]  # the upper front one


def _through_a_thin_pole(core_radius):
    """Level and unactuated at 3 m/s along +x at a vertical pole of 2 cm radius, 2.75 cm
    beside the centre: between the vertex columns at y = 0 and y = 0.055 m, so no vertex
    meets it."""
    from tactile_recovery import Cylinder

    veh = VehicleParams(core_radius=core_radius)
    x0 = hover_state(veh, [-0.3, -0.0275, 2.0], velocity=[3.0, 0.0, 0.0], yaw=0.0)
    world = World([Cylinder([0.0, 0.0, 2.0], 0.02, 2.0)], ground=False)
    return veh, simulate(x0, np.zeros(7), veh, world, options=SimOptions(duration=0.25),
                         actuated=False)


def test_a_pole_thinner_than_a_face_meets_the_core_instead_of_passing_through_the_vehicle():
    veh, log = _through_a_thin_pole(0.0)  # the paper's model: contact at the vertices only
    assert not log.contact_flags.any() and not np.abs(log.contact_force).any()
    assert log.velocity[-1, 0, 0] == pytest.approx(3.0, abs=1e-9)  # it flew through
    veh, log = _through_a_thin_pole(None)  # the default: the rods' cage, 0.25 rod lengths
    assert veh.core_radius == pytest.approx(0.25 * veh.rod_length, abs=1e-12)
    assert not log.contact_flags.any()  # no dome there
    assert log.contact_force[..., 0].min() < -5.0 and log.contact_force[..., 0].max() <= 0.0
    assert log.velocity[-1, 0, 0] < 0.0  # it bounced back off the pole
    p = log.position[:, 0]
    gap = np.hypot(p[:, 0], p[:, 1]) - 0.02 - veh.core_radius  # the core's clearance
    assert gap.min() > -0.02  # the penalty's few centimetres, never the centre
    # a wall reaches the vertices, never the core: Table 2's impact the same force for force
    r0 = measure_impacts([8.0], "wall", vehicle=VehicleParams(core_radius=0.0))
    r1 = measure_impacts([8.0], "wall")
    np.testing.assert_array_equal(r0["log"].contact_force, r1["log"].contact_force)


def test_the_core_must_sit_inside_the_shell():
    from tactile_recovery.errors import ConfigError

    with pytest.raises(ConfigError, match="core_radius"):
        VehicleParams(core_radius=0.2)


def test_the_shell_and_core_left_to_their_defaults_follow_a_changed_shell(tmp_path):
    """vertices and core_radius left to None are derived from the shell's other fields; a
    copy with another shell (dataclasses.replace, a scenario's [vehicle] table over the
    preset) derives them again instead of keeping the old shell's (it kept them: a rod length
    of 0.4 m flew the 0.22 m shell's core)."""
    import dataclasses

    from tactile_recovery.experiments.scenario import load_scenario
    from tactile_recovery.vehicle.params import rod_cage_radius, tensegrity_vertices

    base = VehicleParams()
    big = dataclasses.replace(base, rod_length=0.4)
    np.testing.assert_array_equal(big.vertices, tensegrity_vertices(0.4))
    assert big.core_radius == pytest.approx(0.1, abs=1e-12)  # a quarter of the rod length
    assert base.core_radius == pytest.approx(0.055, abs=1e-12)  # the original is untouched
    other = dataclasses.replace(base, mass=0.4)  # the shell's inputs unchanged: the same values
    np.testing.assert_array_equal(other.vertices, base.vertices)
    assert other.core_radius == base.core_radius
    # values given are kept
    assert dataclasses.replace(VehicleParams(core_radius=0.03), rod_length=0.4).core_radius == 0.03
    octa = np.array([[0.2, 0, 0], [-0.2, 0, 0], [0, 0.2, 0], [0, -0.2, 0], [0, 0, 0.2],
                     [0, 0, -0.2]])
    rods = ((0, 1), (2, 3), (4, 5))
    assert dataclasses.replace(base, vertices=octa, rods=rods).core_radius == rod_cage_radius(
        octa, rods) == 0.0  # rods through the centre enclose nothing
    # the same from a scenario's [vehicle] table
    (tmp_path / "a.toml").write_text('name = "a"\n[vehicle]\nrod_length = 0.4\n')
    veh = load_scenario(tmp_path / "a.toml").vehicle
    assert veh.shell_radius == pytest.approx(big.shell_radius)
    assert veh.core_radius == pytest.approx(0.1, abs=1e-12)
    (tmp_path / "b.toml").write_text(
        'name = "b"\n[vehicle]\nvertices = ' + str(octa.tolist()) + '\nrods = '
        + str([list(r) for r in rods]) + '\n')
    sc = load_scenario(tmp_path / "b.toml")
    assert sc.vehicle.core_radius == 0.0
    # the domes' default (every vertex) follows the shell too: its 6 here, its 20 below (a
    # fixed list of the first 12 had refused the one and left 8 of the other without a dome)
    assert sc.sensors.instrumented(sc.vehicle.n_vertices).tolist() == [True] * 6
    d = np.random.default_rng(0).normal(size=(10, 3))
    d *= 0.15 / np.linalg.norm(d, axis=1, keepdims=True)
    ten = VehicleParams(vertices=np.repeat(d, 2, axis=0) * np.tile([[1.0], [-1.0]], (10, 1)),
                        rods=tuple((2 * i, 2 * i + 1) for i in range(10)))
    assert sc.sensors.instrumented(ten.n_vertices).sum() == 20
    # and validate() after a change derives them again too
    veh = VehicleParams()
    veh.rod_length = 0.3
    veh.validate()
    assert veh.core_radius == pytest.approx(0.075, abs=1e-12)


def _shell_contact_oracle(p, R, v, w, verts, kinds, groups, prims, n_groups, shell_radius,
                          core_radius, cp, ground_group):
    """shell_contact without its per-point bound, in Python: every point against every
    primitive within the shell radius of the centre, the same expressions in the same order
    (the slow reference twin). Also counts the points the bound would have skipped."""
    from tactile_recovery.contact.model import CLEAR_MARGIN
    from tactile_recovery.world.sdf import KIND_NONE, primitive_sdf

    V = verts.shape[0]
    force, torque = np.zeros(3), np.zeros(3)
    vforce, flags = np.zeros((V, 3)), np.zeros(V, dtype=np.int8)
    near, ground, skippable = [], False, 0
    for j in range(kinds.shape[0]):
        if kinds[j] != KIND_NONE:
            dc, n0, n1, n2 = primitive_sdf(kinds[j], prims, j, p[0], p[1], p[2])
            if dc < shell_radius:
                near.append((j, dc, R.T @ np.array([n0, n1, n2])))
    if not near:
        return force, torque, vforce, flags, ground, skippable
    for i in range(V + 1 if core_radius > 0 else V):
        rad = 0.0 if i < V else core_radius
        body = verts[i] if i < V else np.zeros(3)
        if all(dc - rad + m @ body > CLEAR_MARGIN for _, dc, m in near):
            skippable += 1
        r0, r1, r2 = (R[0, 0] * body[0] + R[0, 1] * body[1] + R[0, 2] * body[2],
                      R[1, 0] * body[0] + R[1, 1] * body[1] + R[1, 2] * body[2],
                      R[2, 0] * body[0] + R[2, 1] * body[1] + R[2, 2] * body[2]) if i < V else (
            0.0, 0.0, 0.0)
        x0, x1, x2 = p[0] + r0, p[1] + r1, p[2] + r2
        best_d, best_n = np.zeros(n_groups), np.zeros((n_groups, 3))
        for j, _, _ in near:
            d, n0, n1, n2 = primitive_sdf(kinds[j], prims, j, x0, x1, x2)
            d -= rad
            g = groups[j]
            if d < best_d[g]:
                best_d[g], best_n[g] = d, (n0, n1, n2)
        f_point = np.zeros(3)
        for g in np.flatnonzero(best_d < 0.0):
            c = np.array([r0, r1, r2]) - rad * best_n[g]  # the touching point
            vc = [v[0] + w[1] * c[2] - w[2] * c[1], v[1] + w[2] * c[0] - w[0] * c[2],
                  v[2] + w[0] * c[1] - w[1] * c[0]]  # v + w x c, Eq. 2 (its order of sums)
            f = np.array(vertex_contact_force(-best_d[g], *best_n[g], *vc, cp))
            f_point += f
            torque += np.array([c[1] * f[2] - c[2] * f[1], c[2] * f[0] - c[0] * f[2],
                                c[0] * f[1] - c[1] * f[0]])
            ground = ground or g == ground_group
            if i < V:
                flags[i] = 2 if g == ground_group else max(flags[i], 1)
        if i < V:
            vforce[i] = f_point
        force += f_point
    return force, torque, vforce, flags, ground, skippable


def test_the_per_point_bound_skips_only_points_that_touch_nothing():
    """shell_contact skips a point when a convex bound clears it of every near primitive;
    against the same contact without the bound (a reference twin in Python) the forces,
    torques, per-vertex forces, flags and the ground report are equal bit for bit, for random
    poses against each kind of primitive (a wall, the ground, a box, a pole thin enough for
    the core, a sphere, a compound), the centre inside some of them too."""
    from tactile_recovery import Box, Compound, Cylinder, Sphere
    from tactile_recovery.contact import shell_contact
    from tactile_recovery.math3d import quat_from_euler, quat_to_rotmat
    from tactile_recovery.vehicle.dynamics import VehicleArrays, make_workspace
    from tactile_recovery.world.obstacles import pack

    world = World([HalfSpace([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]),
                   Box([0.6, 1.0, 0.5], [0.4, 0.3, 0.6], rotation=np.eye(3)[[1, 2, 0]]),
                   Cylinder([-0.3, 1.6, 0.5], 0.04, 2.0),
                   Sphere([-0.4, 0.3, 0.6], 0.15),
                   Compound([Box([0.0, 2.4, 0.4], [0.3, 0.3, 0.3]),
                             Sphere([0.2, 2.4, 0.4], 0.2)])], ground=True)
    pw = pack(world)
    kinds, groups, prims = (a[0] for a in pw.broadcast(1))
    arr = VehicleArrays(VEH)
    cp = CP.record()
    V = arr.vertices.shape[0]
    ws = make_workspace(V, kinds.shape[0], pw.n_groups)
    near, best_d, best_n = ws[9], ws[10], ws[11]
    rng = np.random.default_rng(11)
    touching = skipped = 0
    for _ in range(1500):
        p = rng.uniform([-0.6, -0.1, 0.02], [0.8, 2.8, 0.9])
        R = np.empty((3, 3))
        quat_to_rotmat(quat_from_euler(*rng.uniform(-np.pi, np.pi, 3)), R)
        v, w = rng.uniform(-6, 6, 3), rng.uniform(-40, 40, 3)
        out = (np.zeros(3), np.zeros(3), np.zeros((V, 3)), np.zeros(V, dtype=np.int8))
        ground = shell_contact(p, R, v, w, arr.vertices, kinds, groups, prims, pw.n_groups,
                               arr.shell_radius, arr.core_radius, cp, pw.ground_group, *out,
                               near, best_d, best_n)
        *ref, ground_ref, skippable = _shell_contact_oracle(
            p, R, v, w, arr.vertices, kinds, groups, prims, pw.n_groups, arr.shell_radius,
            arr.core_radius, cp, pw.ground_group)
        for a, b in zip(out, ref):
            assert a.tobytes() == b.tobytes(), (p, a, b)
        assert ground == ground_ref
        touching += bool(np.any(ref[0]))
        skipped += skippable
    assert touching > 300 and skipped > 1000  # both contacts and skips were exercised
