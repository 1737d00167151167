"""Closed-loop throughput of the batched simulator (physics, contact, controller).

Each trial flies level at 2-6 m/s into a wall 1 m above the ground (contact against the
wall and the ground plane, sensors, cascade controller on the true state -- and again on
the collision-aware filter's estimate) for 2 s of simulated time. One drone-step is one
2 ms control step with its 4 physics substeps. Prints a table and, last, one line of JSON:
{"drone_steps_per_s": {"1": ..., "100": ..., ...}, "drone_steps_per_s_filter": ..., ...}.

    python benchmarks/bench_sim.py [--repeat 3] [--duration 2.0]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from tactile_recovery import HalfSpace, SimOptions, VehicleParams, World, hover_state, simulate
from tactile_recovery.control.reflex import ReflexParams
from tactile_recovery.estimation.kf import EstimatorParams

BATCHES = (1, 100, 1000, 4800)


def make_batch(B: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    veh = VehicleParams()
    speed = rng.uniform(2.0, 6.0, B)
    x0 = np.array([hover_state(veh, [-1.0, y, 1.0], velocity=[s, 0, 0])
                   for s, y in zip(speed, rng.uniform(-0.5, 0.5, B))])
    ref = np.column_stack([x0[:, 0:3], x0[:, 3:6], np.zeros(B)])
    world = World([HalfSpace([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0])], ground=True)
    return veh, x0, ref, world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="best of N runs per batch size")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds per trial")
    args = ap.parse_args()
    opts = SimOptions(duration=args.duration, log_rate=50.0)
    t0 = time.perf_counter()
    veh, x0, ref, world = make_batch(1)
    simulate(x0, ref, veh, world, options=opts)  # compile (or load the cached kernel)
    warmup = time.perf_counter() - t0
    simulate(x0, ref, veh, world, options=opts, estimator=EstimatorParams())
    rates = {}
    rates_filter = {}
    rates_reflex = {}
    filter_ns = {}
    print("truth: the controller flies on the true state; filter: on the collision-aware")
    print("filter's estimate; +reflex: and the tactile reflex (the paper's method); tactile,")
    print("mocap and IMU simulated in all three")
    print(f"{'trials':>7} {'truth [steps/s]':>16} {'filter [steps/s]':>17} "
          f"{'+reflex [steps/s]':>18} {'filter ns/step':>15}")
    configs = (("truth", None, None), ("filter", EstimatorParams(), None),
               ("reflex", EstimatorParams(), ReflexParams(trigger="tactile")))
    for B in BATCHES:
        veh, x0, ref, world = make_batch(B)
        best = {}
        for name, est, reflex in configs:
            best[name] = np.inf
            for _ in range(args.repeat):
                t = time.perf_counter()
                simulate(x0, ref, veh, world, options=opts, estimator=est, reflex=reflex)
                best[name] = min(best[name], time.perf_counter() - t)
        steps = B * opts.n_steps
        rates[str(B)] = round(steps / best["truth"])
        rates_filter[str(B)] = round(steps / best["filter"])
        rates_reflex[str(B)] = round(steps / best["reflex"])
        # wall time per drone-step the filter adds, times the cores sharing the batch
        cores = min(os.cpu_count() or 1, B)
        filter_ns[str(B)] = round((best["filter"] - best["truth"]) / steps * 1e9 * cores)
        print(f"{B:>7} {rates[str(B)]:>16,} {rates_filter[str(B)]:>17,} "
              f"{rates_reflex[str(B)]:>18,} {filter_ns[str(B)]:>15,}")
    print(f"first call (compile or cache load): {warmup:.1f} s; "
          f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}")
    print(json.dumps({"drone_steps_per_s": rates, "drone_steps_per_s_filter": rates_filter,
                      "drone_steps_per_s_filter_reflex": rates_reflex,
                      "filter_core_ns_per_drone_step": filter_ns, "warmup_s": round(warmup, 2),
                      "substeps": opts.substeps, "dt": opts.dt}))


if __name__ == "__main__":
    main()
