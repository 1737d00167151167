"""Contact-adaptive stepping (sim.adaptive_substeps): one Heun step of dt where the step's
broad phase (contact.model.contact_possible) rules a contact out and the body turns slowly,
the substeps elsewhere. The broad phase is conservative, and the flights match the
fixed-substep integrator's."""

import numpy as np
import pytest

from tactile_recovery import (Cylinder, HalfSpace, SimOptions, VehicleParams, World, hover_state,
                              simulate)
from tactile_recovery.contact.model import ContactParams, contact_possible
from tactile_recovery.math3d import quat_from_euler
from tactile_recovery.vehicle.dynamics import VehicleArrays, heun_step, make_workspace
from tactile_recovery.world.obstacles import pack

VEH = VehicleParams()


def test_the_broad_phase_never_rules_out_a_contact_that_happens():
    """Random states near a wall, a pole and the ground, the motors' command random in
    [min, max] thrust: whenever contact_possible says no, 16 fine Heun steps over dt touch
    nothing -- and when a vertex already penetrates it says yes."""
    rng = np.random.default_rng(7)
    world = World([HalfSpace([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]),
                   Cylinder([0.6, 0.8, 1.0], 0.1, 3.0)], ground=True)
    pw = pack(world)
    kinds, groups, prims = pw.broadcast(1)
    kinds, groups, prims = kinds[0], groups[0], prims[0]
    arr = VehicleArrays(VEH)
    scal = arr.record()
    cp = ContactParams().record()
    dt = 0.002
    ws = make_workspace(arr.vertices.shape[0], kinds.shape[0], pw.n_groups)
    ruled_out = touched_when_possible = 0
    for _ in range(3000):
        x = hover_state(VEH, [rng.uniform(-0.6, 0.0), rng.uniform(0.4, 1.2),
                              rng.uniform(0.05, 0.4)], velocity=rng.uniform(-12, 12, 3))
        x[6:10] = quat_from_euler(*rng.uniform(-np.pi, np.pi, 3))
        x[10:13] = rng.uniform(-60, 60, 3)
        x[13:17] = rng.uniform(arr.thrust_min, arr.thrust_max)
        f_cmd = rng.uniform(arr.thrust_min, arr.thrust_max)
        possible = contact_possible(x[0:3], x[3:6], dt, scal.max_accel, scal.shell_radius,
                                    kinds, prims)
        flags = np.zeros(arr.vertices.shape[0], dtype=np.int8)
        y = x.copy()
        for _ in range(16):
            heun_step(y, dt / 16, f_cmd, scal, arr.inertia, arr.inertia_inv, arr.alloc,
                      arr.vertices, kinds, groups, prims, pw.n_groups, cp, pw.ground_group, ws,
                      np.zeros(3), np.zeros((arr.vertices.shape[0], 3)), flags)
        if not possible:
            ruled_out += 1
            assert not flags.any(), (x, f_cmd)
        elif flags.any():
            touched_when_possible += 1
    assert ruled_out > 300 and touched_when_possible > 300  # both sides were exercised


def _recoveries(B=30, seed=1):
    """Aggressive free flights: random attitudes to 90 deg, rates to 20 rad/s, velocities
    to 5 m/s, the cascade bringing each back to hover 5 m above the ground."""
    rng = np.random.default_rng(seed)
    x0 = np.array([hover_state(VEH, [0, 0, 5.0]) for _ in range(B)])
    for b in range(B):
        x0[b, 6:10] = quat_from_euler(*rng.uniform(-np.pi / 2, np.pi / 2, 2),
                                      rng.uniform(-np.pi, np.pi))
        x0[b, 10:13] = rng.uniform(-20, 20, 3)
        x0[b, 3:6] = rng.uniform(-5, 5, 3)
    ref = np.column_stack([x0[:, 0:3], np.zeros((B, 3)), np.zeros(B)])
    return x0, ref


def test_free_flight_matches_the_fixed_substep_integrator():
    """Against 16 fixed substeps (the reference solution) the adaptive loop is as close as
    the 4 fixed substeps it replaces: within 10 % + 0.5 mm of their deviation over 3 s of
    aggressive recoveries (both about 5 mm), and within 1 mm of them; 1 fixed step of dt
    everywhere would be ~20x farther (the body-rate rule is what keeps it close)."""
    x0, ref = _recoveries()
    world = World([], ground=True)
    run = lambda **o: simulate(x0, ref, VEH, world, options=SimOptions(duration=3.0, **o))
    fine = run(substeps=16, adaptive_substeps=False)
    fixed = run(adaptive_substeps=False)
    adaptive = run()
    coarse = run(substeps=1, adaptive_substeps=False)
    dev = {k: np.linalg.norm(log.position - fine.position, axis=2).max()
           for k, log in (("fixed", fixed), ("adaptive", adaptive), ("coarse", coarse))}
    assert dev["adaptive"] <= 1.1 * dev["fixed"] + 5e-4
    assert np.linalg.norm(adaptive.position - fixed.position, axis=2).max() < 1e-3
    assert dev["coarse"] > 5 * dev["fixed"]  # the test can tell a coarse integrator apart


def test_impacts_are_integrated_with_the_substeps():
    """A 4 m/s wall impact, the controller on: the contact begins on the same control step
    and the rebound speed is the fixed integrator's within 0.5 %."""
    x0 = hover_state(VEH, [-1.0, 0.0, 1.0], velocity=[4.0, 0.0, 0.0])
    world = World([HalfSpace([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0])])

    def flight(adaptive):
        log = simulate(x0, [-1.0, 0, 1.0, 4.0, 0, 0, 0], VEH, world,
                       options=SimOptions(duration=0.4, adaptive_substeps=adaptive))
        touching = log.contact_flags[:, 0].any(axis=1)
        first, last = np.flatnonzero(touching)[[0, -1]]
        return first, -log.velocity[last + 1, 0, 0]

    (k_a, r_a), (k_f, r_f) = flight(True), flight(False)
    assert k_a == k_f
    assert r_f > 2.0 and r_a == pytest.approx(r_f, rel=5e-3)
