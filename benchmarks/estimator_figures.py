"""Figures of the impulse model and the collision-aware filter (issue 3).

1. Impulse-model prediction error against the compliant simulator for unactuated head-on
   wall impacts at 1-8 m/s: relative error of |dv| (median over speeds), both models.
2. Velocity-estimate error 20 ms after a 4 m/s wall impact, collision-inclusive against the
   agnostic filter, over N randomised closed-loop trials (approach height, lateral offset,
   yaw within +-10 deg, noise seeds).

    python benchmarks/estimator_figures.py [--trials 50]
Prints a table and a last line of JSON.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from tactile_recovery import HalfSpace, SimOptions, VehicleParams, World, hover_state, simulate
from tactile_recovery.estimation import impulse_batch
from tactile_recovery.estimation.kf import EstimatorParams
from tactile_recovery.experiments.impacts import measure_impacts
from tactile_recovery.math3d import quat_from_euler

SPEEDS = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]


def impulse_errors(veh: VehicleParams) -> dict:
    r = measure_impacts(SPEEDS, "wall", vehicle=veh)
    log = r["log"]
    touched = log.contact_flags.any(axis=0) > 0  # (B, V)
    v_pre = np.array([[s, 0.0, 0.0] for s in SPEEDS])
    dv_true = []
    for b in range(len(SPEEDS)):
        rows = np.flatnonzero(log.contact_flags[:, b].any(axis=1))
        dv_true.append(log.velocity[rows[-1] + 1, b] - v_pre[b])
    dv_true = np.array(dv_true)
    out = {}
    for model in ("simultaneous", "paper"):
        dv, _ = impulse_batch(v_pre, np.zeros(3), [1.0, 0, 0, 0], touched, veh, model=model)
        rel = np.linalg.norm(dv - dv_true, axis=1) / np.linalg.norm(dv_true, axis=1)
        out[model] = rel
    return out


def velocity_error_after_impact(n: int, speed: float = 4.0, after: float = 0.020) -> dict:
    veh = VehicleParams()
    rng = np.random.default_rng(2026)
    x0 = []
    for _ in range(n):
        x = hover_state(veh, [-0.6, rng.uniform(-0.3, 0.3), rng.uniform(0.8, 1.5)],
                        velocity=[speed, 0, 0])
        x[6:10] = quat_from_euler(0, 0, np.radians(rng.uniform(-10, 10)))
        x0.append(x)
    x0 = np.array(x0)
    ref = np.column_stack([x0[:, 0:3], x0[:, 3:6], np.zeros(n)])
    world = World([HalfSpace([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0])])
    out = {}
    for name, est in (("inclusive", EstimatorParams()),
                      ("inclusive_instant", EstimatorParams(jump_duration=0.0)),
                      ("inclusive_paper_eq5", EstimatorParams(impulse_model="paper")),
                      ("agnostic", EstimatorParams(collision_jump=False))):
        log = simulate(x0, ref, veh, world, options=SimOptions(duration=0.5), estimator=est,
                       seed=11)
        errs = []
        for b in range(n):
            k = int(np.argmax((log.contact_flags[:, b] == 1).any(axis=1)))
            j = k + int(round(after / (log.time[1] - log.time[0])))
            errs.append(np.linalg.norm(log.est_velocity[j, b] - log.velocity[j, b]))
        out[name] = np.array(errs)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    args = ap.parse_args()
    veh = VehicleParams()
    imp = impulse_errors(veh)
    print("impulse model, relative error of dv vs the compliant simulator (head-on wall)")
    print("speed [m/s] " + " ".join(f"{s:>6.1f}" for s in SPEEDS))
    for model, rel in imp.items():
        print(f"{model:>12} " + " ".join(f"{100 * e:>5.1f}%" for e in rel))
    vel = velocity_error_after_impact(args.trials)
    print(f"\nvelocity-estimate error 20 ms after a 4 m/s wall impact, {args.trials} trials [m/s]")
    for name, e in vel.items():
        print(f"{name:>20}: median {np.median(e):.3f}  mean {e.mean():.3f}  max {e.max():.3f}")
    ratio = float(np.median(vel["inclusive"]) / np.median(vel["agnostic"]))
    print(f"inclusive / agnostic (medians): {ratio:.3f}")
    print(json.dumps({
        "impulse_median_rel_error": {m: float(np.median(r)) for m, r in imp.items()},
        "velocity_error_20ms_median": {k: float(np.median(v)) for k, v in vel.items()},
        "inclusive_over_agnostic": ratio,
        "trials": args.trials,
    }))


if __name__ == "__main__":
    main()
