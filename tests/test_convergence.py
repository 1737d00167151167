"""The default step is enough: halving it barely moves the rebound of a 4 m/s impact."""

import numpy as np

from tactile_recovery import HalfSpace, SimOptions, VehicleParams, World, hover_state, simulate
from tactile_recovery.experiments.impacts import measure_impacts

VEH = VehicleParams()


def test_halving_the_physics_step_changes_the_unactuated_rebound_by_under_2_percent():
    e = {s: measure_impacts([4.0], "wall", substeps=s)["restitution"][0] for s in (4, 8, 16)}
    assert abs(e[8] / e[4] - 1) < 0.02
    assert abs(e[16] / e[8] - 1) < abs(e[8] / e[4] - 1) + 1e-3  # and it keeps converging


def test_halving_the_step_changes_the_closed_loop_rebound_by_under_2_percent():
    """The wall-4ms flight with the controller on: rebound speed right after the impact."""
    x0 = hover_state(VEH, [-1.0, 0.0, 1.0], velocity=[4.0, 0.0, 0.0])
    world = World([HalfSpace([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0])])

    def rebound(substeps):
        log = simulate(x0, [-1.0, 0, 1.0, 4.0, 0, 0, 0], VEH, world,
                       options=SimOptions(duration=0.4, substeps=substeps))
        touching = log.contact_flags[:, 0].any(axis=1)
        last = np.flatnonzero(touching)[-1]
        return -log.velocity[last + 1, 0, 0]

    r4, r8 = rebound(4), rebound(8)
    assert r4 > 2.0  # it did bounce
    assert abs(r8 / r4 - 1) < 0.02
