"""Rigid-body dynamics and the integrator: free fall, hover, torque-free tumbling, convergence,
the substeps in one call."""

import numpy as np
import pytest

from tactile_recovery import HalfSpace, SimOptions, VehicleParams, World, hover_state, simulate
from tactile_recovery.contact.model import ContactParams
from tactile_recovery.math3d import quat_from_euler, rotmat
from tactile_recovery.vehicle.dynamics import VehicleArrays, heun_step, heun_steps, make_workspace
from tactile_recovery.world.obstacles import pack

VEH = VehicleParams()
FREE = World(ground=False)


def free_body(x0, duration, dt=0.002, substeps=4, vehicle=VEH):
    """The integrator itself: the substeps fixed (sim.adaptive_substeps would take one step
    of dt here, in free flight; tests/test_adaptive_substeps.py covers that)."""
    return simulate(np.atleast_2d(x0), np.zeros(7), vehicle, FREE,
                    options=SimOptions(duration=duration, dt=dt, substeps=substeps,
                                       adaptive_substeps=False),
                    actuated=False)


def test_free_fall_matches_the_analytic_solution():
    x0 = hover_state(VEH, [0.0, 1.0, 50.0], velocity=[1.0, -2.0, 3.0])
    log = free_body(x0, 2.0)
    t = log.time
    expected = np.array([0.0, 1.0, 50.0]) + np.outer(t, [1.0, -2.0, 3.0])
    expected[:, 2] -= 0.5 * 9.81 * t**2
    # Heun integrates a constant acceleration exactly: only round-off remains
    np.testing.assert_allclose(log.position[:, 0], expected, atol=1e-9)
    np.testing.assert_allclose(log.velocity[:, 0, 2], 3.0 - 9.81 * t, atol=1e-9)
    assert log.status_names == ["completed"]


def test_hover_equilibrium_holds():
    x0 = hover_state(VEH, [0.5, -0.5, 1.0], yaw=0.3)
    log = simulate(x0, [0.5, -0.5, 1.0, 0, 0, 0, 0.3], VEH, World(),
                   options=SimOptions(duration=3.0))
    drift = np.abs(log.position[:, 0] - [0.5, -0.5, 1.0]).max()
    assert drift < 1e-9
    assert np.abs(log.velocity).max() < 1e-9
    # each motor carries a quarter of the weight
    np.testing.assert_allclose(log.motor_thrust[-1, 0], VEH.mass * 9.81 / 4, rtol=1e-9)


def _energy_momentum(log, inertia):
    w = log.omega[:, 0]
    energy = 0.5 * np.einsum("ti,ij,tj->t", w, inertia, w)
    R = rotmat(log.quaternion[:, 0])
    L_world = np.einsum("tij,jk,tk->ti", R, inertia, w)
    return energy, L_world


@pytest.mark.parametrize("w0", [[8.0, 0.3, 0.2], [0.3, 0.2, 9.0], [3.0, -4.0, 5.0]])
def test_torque_free_tumbling_conserves_energy_and_angular_momentum(w0):
    x0 = hover_state(VEH, [0, 0, 100.0])
    x0[10:13] = w0
    log = free_body(x0, 2.0)
    energy, L = _energy_momentum(log, VEH.inertia)
    assert np.abs(energy / energy[0] - 1).max() < 1e-4
    assert np.abs(np.linalg.norm(L - L[0], axis=1)).max() / np.linalg.norm(L[0]) < 1e-4
    assert np.abs(np.linalg.norm(log.quaternion[:, 0], axis=1) - 1).max() < 1e-12


def test_halving_the_step_converges_at_second_order():
    """Tumbling about the unstable intermediate axis: the error falls ~4x per halving."""
    x0 = hover_state(VEH, [0, 0, 100.0])
    x0[10:13] = [0.2, 6.0, 0.3]

    def final(substeps):
        return free_body(x0, 1.0, substeps=substeps).final_state[0]

    ref = final(64)
    errors = [np.linalg.norm(final(s)[6:13] - ref[6:13]) for s in (1, 2, 4)]
    ratios = [errors[i] / errors[i + 1] for i in range(2)]
    assert all(3.0 < r < 5.5 for r in ratios), (errors, ratios)


def test_a_control_steps_substeps_in_one_call_are_the_single_steps():
    """heun_steps(n) -- the loop's one call per control step -- is n heun_step calls, bit for
    bit: the state, the accumulated contact force, per-vertex forces and flags, and the ground
    report, here for a tumbling shell pressed into a wall and onto the ground."""
    pw = pack(World([HalfSpace([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0])], ground=True))
    kinds, groups, prims = (a[0] for a in pw.broadcast(1))
    arr = VehicleArrays(VEH)
    scal, cp = arr.record(), ContactParams().record()
    V = arr.vertices.shape[0]
    rng = np.random.default_rng(3)
    grounded = pressed = 0
    for _ in range(40):
        x = hover_state(VEH, [rng.uniform(-0.2, -0.05), 0.0, rng.uniform(0.05, 0.3)],
                        velocity=rng.uniform(-4, 4, 3))
        x[6:10] = quat_from_euler(*rng.uniform(-np.pi, np.pi, 3))
        x[10:13] = rng.uniform(-30, 30, 3)
        f_cmd = rng.uniform(arr.thrust_min, arr.thrust_max)
        out = []
        for merged in (False, True):
            y, f, vf = x.copy(), np.zeros(3), np.zeros((V, 3))
            fl = np.zeros(V, dtype=np.int8)
            ws = make_workspace(V, kinds.shape[0], pw.n_groups)
            args = (f_cmd, scal, arr.inertia, arr.inertia_inv, arr.alloc, arr.vertices, kinds,
                    groups, prims, pw.n_groups, cp, pw.ground_group, ws, f, vf, fl)
            if merged:
                ground = heun_steps(y, 4, 0.0005, *args)
            else:
                ground = False
                for _ in range(4):
                    ground |= heun_step(y, 0.0005, *args)
            out.append((y, f, vf, fl, ground))
        (y0, f0, vf0, fl0, g0), (y1, f1, vf1, fl1, g1) = out
        assert np.array_equal(y0, y1) and np.array_equal(f0, f1) and np.array_equal(vf0, vf1)
        assert np.array_equal(fl0, fl1) and g0 == g1
        grounded += g1
        pressed += bool((fl1 == 1).any())
    assert 0 < grounded < 40 and pressed > 10  # the ground in some states; the wall in many
