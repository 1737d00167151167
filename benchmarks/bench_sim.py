"""Closed-loop throughput of the batched simulator (physics, contact, controller).

Also: the cost of one full control cycle of one drone (filter predict and motion-capture
update, the contact jump, the reflex trigger check, nearest point, field and reference
step, cascade), compiled, without the physics -- what an onboard computer would run.

Each trial flies level at 2-6 m/s into a wall 1 m above the ground (contact against the
wall and the ground plane, sensors, cascade controller on the true state -- and again on
the collision-aware filter's estimate) for 2 s of simulated time. One drone-step is one
2 ms control step with its 4 physics substeps. Prints a table and, last, one line of JSON:
{"drone_steps_per_s": {"1": ..., "100": ..., ...}, "drone_steps_per_s_filter": ..., ...,
"drone_steps_per_s_field": ... (filter + reflex + the path as a vector field),
"drone_steps_per_s_batch_step": ... (filter + reflex, the batch advanced one control step
per call: simulation.Batch), "control_cycle_us": ..., "setup_us_per_trial": ... (10,000
trials of the Table 2 wall set up, Scenario.batch), "refuse_ms": ...}.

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
from tactile_recovery.planning import FieldParams, Line

try:  # a batch stepped from Python (absent before the loop was split into stages)
    from tactile_recovery.simulation import Batch
except ImportError:  # pragma: no cover
    Batch = None
try:  # calls of fewer drone-steps run on the calling thread (a kernel of their own)
    from tactile_recovery.simulation.simulator import SERIAL_STEPS
except ImportError:  # pragma: no cover (older commits: one step kernel)
    SERIAL_STEPS = 1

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


def make_paths(x0):
    """A straight path through the wall for each trial (the reflex, then the field)."""
    return [Line(p, p + np.array([6.0, 0.0, 0.0])) for p in x0[:, 0:3]]


def control_cycle_us(model: str = "clearance", n_known: int = 32, n: int = 200_000) -> float:
    """Mean time of one compiled control cycle of one drone with ``n_known`` known points
    and the field ``model``, in microseconds."""
    from numba import njit

    from tactile_recovery.control.cascade import ControllerParams, cascade_control
    from tactile_recovery.estimation.impulse import predict_impulse
    from tactile_recovery.estimation.kf import EST_SIZE, N_ERR, kf_predict, kf_update_pose
    from tactile_recovery.math3d import quat_to_rotmat
    from tactile_recovery.planning.clearance import empty_meta
    from tactile_recovery.planning.field import learn_points, reference_step
    from tactile_recovery.sensing.sensors import SensorParams
    from tactile_recovery.vehicle.dynamics import VehicleArrays

    @njit(cache=False, error_model="numpy")
    def cycles(n, xe, P, ep, cpar, veh, path, known, meta, fp, dt, z):
        mass, inertia, inertia_inv, alloc_inv, fmin, fmax, vertices, rod_dirs = veh
        T12 = np.empty((N_ERR, N_ERR))
        S6 = np.empty((6, 6))
        K6 = np.empty((N_ERR, 6))
        dx = np.empty(N_ERR)
        R = np.empty((3, 3))
        acc = np.zeros(3)
        rate = np.zeros(3)
        fcmd = np.zeros(4)
        p_des = xe[0:3].copy()
        v_des = np.zeros(3)
        a_ff = np.zeros(3)
        yaw = np.zeros(2)
        g1, g2, gm = np.zeros(3), np.zeros(3), np.zeros(3)
        dv, dw = np.zeros(3), np.zeros(3)
        active = np.zeros(vertices.shape[0], dtype=np.bool_)
        cap = 0.0
        accel = np.array([0.0, 0.0, 9.81])
        fired = 0
        for k in range(n):
            contact = k % 500 == 0  # a contact event once a second
            active[1] = contact
            if contact:
                quat_to_rotmat(xe[6:10], R)
                predict_impulse(xe[3:6], xe[10:13], R, active, vertices, rod_dirs, mass,
                                inertia_inv, ep.restitution, ep.friction, ep.simultaneous, dv,
                                dw)
            kf_predict(xe, P, acc, rate, contact, dv, dw, ep, dt, T12)
            kf_update_pose(xe, P, z, ep, S6, K6, dx)
            e2 = accel[0] ** 2 + accel[1] ** 2 + (accel[2] - 9.81) ** 2  # trigger checks
            if contact or e2 > 225.0:
                fired += 1
            cap = reference_step(path, known, meta, known.shape[0], fp, dt, p_des, v_des, yaw,
                                 cap, a_ff, g1, g2, gm)
            quat_to_rotmat(xe[6:10], R)
            cascade_control(xe[0:3], xe[3:6], R, xe[10:13], p_des, v_des, a_ff, yaw[0], cpar,
                            mass, inertia, alloc_inv, fmin, fmax, acc, rate, fcmd)
        return fired

    veh = VehicleParams()
    va = VehicleArrays(veh)
    est = EstimatorParams()
    dt = 0.002
    xe = np.zeros(EST_SIZE)
    xe[0:3] = (0.0, 0.1, 1.0)
    xe[6] = 1.0
    P = est.initial_covariance()
    path = Line((0.0, 0.0, 1.0), (20.0, 0.0, 1.0)).pack()
    fp = FieldParams(model=model, speed=4.0).record()
    # known points along and beside the path, a few clusters
    rng = np.random.default_rng(0)
    known = np.column_stack([rng.uniform(2.0, 18.0, n_known), rng.uniform(-1.5, 1.5, n_known),
                             rng.uniform(0.8, 1.6, n_known)])
    meta = empty_meta(1, n_known)[0]
    learn_points(path, known, meta, n_known, fp)
    args = (xe, P, est.record(dt, SensorParams()),
            ControllerParams().record(veh.motor_time_constant + dt / 2),
            (va.mass, va.inertia, va.inertia_inv, va.alloc_inv, va.thrust_min, va.thrust_max,
             va.vertices, va.rod_dirs),
            path, known, meta, fp, dt,
            np.array([0.0, 0.1, 1.0, 1.0, 0.0, 0.0, 0.0]))
    cycles(10, *[a.copy() if isinstance(a, np.ndarray) else a for a in args])  # compile
    t = time.perf_counter()
    cycles(n, *args)
    return (time.perf_counter() - t) / n * 1e6


def setup_costs(repeat: int, n: int = 10_000) -> tuple[float, float]:
    """Best-of-``repeat`` setup time per trial of ``n`` Table 2 wall trials (everything
    before the first step: the scenario's per-trial arrays, the simulator's checks and
    kernel arrays, each trial's initial sensor reading), and the time to refuse a run whose
    log cannot fit, ms."""
    import tomllib
    from pathlib import Path

    from tactile_recovery.experiments.scenario import scenario_from_dict

    root = Path(__file__).resolve().parents[1] / "scenarios"
    doc = tomllib.loads((root / "table2-wall.toml").read_text())
    doc["trials"] = n
    sc = scenario_from_dict(doc)
    sc.batch(2)  # compile
    best = np.inf
    for _ in range(max(repeat, 3)):
        t = time.perf_counter()
        sc.batch(n)
        best = min(best, time.perf_counter() - t)
    t = time.perf_counter()
    try:
        sc.run(1_000_000)
    except ValueError:
        pass
    return best / n * 1e6, (time.perf_counter() - t) * 1e3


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
    rates_field = {}
    rates_field_paper = {}
    filter_ns = {}
    print("truth: the controller flies on the true state; filter: on the collision-aware")
    print("filter's estimate; +reflex: and the tactile reflex (the paper's method); tactile,")
    print("mocap and IMU simulated in all; +field: the same on a path flown as the vector")
    print("field (the reflex resumes it; each contact joins the field): the clearance model,")
    print("and the paper's (Eqs. 12-18)")
    print(f"{'trials':>7} {'truth [steps/s]':>16} {'filter [steps/s]':>17} "
          f"{'+reflex [steps/s]':>18} {'+field [steps/s]':>17} {'+paper field':>13} "
          f"{'filter ns/step':>15}")
    configs = (("truth", None, None), ("filter", EstimatorParams(), None),
               ("reflex", EstimatorParams(), ReflexParams(trigger="tactile")),
               ("field", EstimatorParams(), ReflexParams(trigger="tactile", after="resume")),
               ("field_paper", EstimatorParams(), ReflexParams(trigger="tactile",
                                                                after="resume")))
    for B in BATCHES:
        veh, x0, ref, world = make_batch(B)
        best = {}
        for name, est, reflex in configs:
            best[name] = np.inf
            kw = {}
            if name.startswith("field"):
                model = "paper" if name == "field_paper" else "clearance"
                kw = {"path": make_paths(x0), "field_params": FieldParams(model=model, speed=4.0)}
            for _ in range(args.repeat):
                t = time.perf_counter()
                simulate(x0, ref, veh, world, options=opts, estimator=est, reflex=reflex, **kw)
                best[name] = min(best[name], time.perf_counter() - t)
        steps = B * opts.n_steps
        rates[str(B)] = round(steps / best["truth"])
        rates_filter[str(B)] = round(steps / best["filter"])
        rates_reflex[str(B)] = round(steps / best["reflex"])
        rates_field[str(B)] = round(steps / best["field"])
        rates_field_paper[str(B)] = round(steps / best["field_paper"])
        # wall time per drone-step the filter adds, times the cores sharing the batch
        cores = min(os.cpu_count() or 1, B)
        filter_ns[str(B)] = round((best["filter"] - best["truth"]) / steps * 1e9 * cores)
        print(f"{B:>7} {rates[str(B)]:>16,} {rates_filter[str(B)]:>17,} "
              f"{rates_reflex[str(B)]:>18,} {rates_field[str(B)]:>17,} "
              f"{rates_field_paper[str(B)]:>13,} {filter_ns[str(B)]:>15,}")
    # the same flights (filter + reflex) advanced one control step at a time for the whole
    # batch (simulation.Batch: an environment's loop), against the whole-trial kernel above
    rates_step = {}
    if Batch is not None:
        for B in (100, 1000):
            veh, x0, ref, world = make_batch(B)
            kw = dict(options=opts, estimator=EstimatorParams(), reflex=ReflexParams(trigger="tactile"))
            # compile (or load) both step kernels: the calling thread's, for calls of fewer
            # than SERIAL_STEPS drone-steps, and the parallel one the timed calls take
            Batch(x0[:1], ref[:1], veh, world, **kw).step(2)
            Batch(x0[:SERIAL_STEPS], ref[:SERIAL_STEPS], veh, world, **kw).step(2)
            best = np.inf
            for _ in range(args.repeat):
                t = time.perf_counter()
                batch = Batch(x0, ref, veh, world, **kw)
                batch.step(opts.n_steps)
                best = min(best, time.perf_counter() - t)
            rates_step[str(B)] = round(B * opts.n_steps / best)
            print(f"{B:>7} trials stepped one control step at a time (Batch.step, filter + "
                  f"reflex): {rates_step[str(B)]:,} steps/s "
                  f"({rates_step[str(B)] / rates_reflex[str(B)]:.2f} x the whole-trial kernel)")
    setup_us, refuse_ms = setup_costs(args.repeat)
    print(f"setting up 10,000 trials of the Table 2 wall (Scenario.batch: jitter, initial "
          f"states, worlds, kernels' arrays): {setup_us:.2f} us per trial; a request whose "
          f"log cannot fit (1,000,000 trials) refused in {refuse_ms:.1f} ms")
    cycle = control_cycle_us("clearance")
    cycle_paper = control_cycle_us("paper")
    print(f"one control cycle of one drone with 32 known points (filter, jump, trigger, "
          f"nearest point, field, cascade; no physics): clearance {cycle:.2f} us, "
          f"paper {cycle_paper:.2f} us")
    print(f"first call (compile or cache load): {warmup:.1f} s; "
          f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}")
    print(json.dumps({"drone_steps_per_s": rates, "drone_steps_per_s_filter": rates_filter,
                      "drone_steps_per_s_filter_reflex": rates_reflex,
                      "drone_steps_per_s_field": rates_field,
                      "drone_steps_per_s_field_paper": rates_field_paper,
                      "drone_steps_per_s_batch_step": rates_step,
                      "control_cycle_us": round(cycle, 3),
                      "setup_us_per_trial": round(setup_us, 2), "refuse_ms": round(refuse_ms, 1),
                      "control_cycle_us_paper": round(cycle_paper, 3),
                      "filter_core_ns_per_drone_step": filter_ns, "warmup_s": round(warmup, 2),
                      "substeps": opts.substeps, "dt": opts.dt}))


if __name__ == "__main__":
    main()
