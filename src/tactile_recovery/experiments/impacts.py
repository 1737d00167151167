"""Unactuated impact experiments: effective restitution and contact duration of the shell.

``measure_impacts`` flies the unactuated vehicle head-on into a wall (level, two front
vertices touching) or drops it flat onto the ground (two bottom vertices), batched over the
requested speeds, and reports for each speed the effective restitution ``e = -v_n+ / v_n-``
of the centre of mass along the surface normal and how long the contact lasted.
"""

from __future__ import annotations

import numpy as np

from ..contact.model import ContactParams
from ..simulation.simulator import SimOptions, hover_state, simulate
from ..vehicle.params import VehicleParams
from ..world.obstacles import HalfSpace, World


def measure_impacts(speeds, kind: str = "wall", contact: ContactParams | None = None,
                    vehicle: VehicleParams | None = None, dt: float = 0.002,
                    substeps: int = 4) -> dict:
    """Restitution and contact duration of unactuated impacts at each of ``speeds`` (m/s).

    ``kind="wall"``: level flight along +x into a wall (gravity on, the wall frictional);
    ``kind="drop"``: falling along -z onto the ground plane. The vehicle starts 5 mm from
    the surface. Returns arrays ``speed``, ``restitution`` (NaN where the contact had not
    ended in the window), ``duration`` (s, resolved to one physics substep) and the
    :class:`SimLog`.
    """
    vehicle = vehicle or VehicleParams()
    speeds = np.asarray(speeds, dtype=float)
    gap = 0.005
    if kind == "wall":
        reach = vehicle.vertices[:, 0].max()
        start = [-reach - gap, 0.0, 2.0]
        world = World([HalfSpace([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0])], ground=False)
        direction = np.array([1.0, 0.0, 0.0])
    elif kind == "drop":
        reach = -vehicle.vertices[:, 2].min()
        start = [0.0, 0.0, reach + gap]
        world = World(ground=True)
        direction = np.array([0.0, 0.0, -1.0])
    else:
        raise ValueError(f"kind: {kind!r} is not 'wall' or 'drop'")
    x0 = np.array([hover_state(vehicle, start, velocity=s * direction) for s in speeds])
    duration = 0.08 + 3 * gap / max(speeds.min(), 0.1)
    h = dt / substeps  # the physics step; log every one of them
    opts = SimOptions(duration=duration, dt=h, substeps=1, log_rate=1.0 / h,
                      end_on_ground_contact=False)
    log = simulate(x0, np.zeros(7), vehicle, world, contact=contact, options=opts,
                   actuated=False)
    touching = log.contact_flags.any(axis=2)  # (T, B)
    e = np.full(len(speeds), np.nan)
    for b in range(len(speeds)):
        rows = np.flatnonzero(touching[:, b])
        if rows.size and rows[-1] + 1 < len(log.time):
            # the velocity right after separation (gravity would bias a later reading)
            v_after = log.velocity[rows[-1] + 1, b] @ direction
            e[b] = -v_after / speeds[b]
    duration = touching.sum(axis=0) * h
    return {"speed": speeds, "restitution": e, "duration": duration, "log": log}
