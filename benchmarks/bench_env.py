"""Throughput and fidelity of the Gymnasium environments (tactile_recovery.envs).

1. Env-steps per second of ``RecoveryVectorEnv`` on the Table 2 wall at 4 m/s (tactile
   preset: the filter, the domes, the reflex's reference), acceleration mode, for several
   ``num_envs``; one env-step is one 2 ms control step of one drone with its physics
   substeps, sensors and filter. Only ``env.step`` is timed (the policy -- the simulator's
   own position loop, ``ReflexPolicy`` -- is not). Episodes end and autoreset as they do.
2. The same scenario run by ``Scenario.run`` (``simulate``): drone-steps per second at 1,024
   trials, and the overhead ratio of the environment to it.
3. The reflex as a policy: Table 2's success rate at 4 m/s through the environment
   (``ReflexPolicy``, 100 trials) beside the simulator's on the same trials -- with the
   printed recovery (``reflex.recovery = "paper"``: what the policy flies) and with the
   default recovery controller.
4. A random policy, 1,024 envs x 1,000 steps: episodes, no non-finite observation.

Prints a table and, last, one line of JSON: ``{"env_steps_per_s": {"1": n, "64": n,
"1024": n}, "simulate_drone_steps_per_s": {"1024": n}, "overhead": r, "table2_4ms":
{...}, "random_policy": {...}}``.

    python benchmarks/bench_env.py [--steps 1500] [--trials 100]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time

import numpy as np

import tactile_recovery.envs  # noqa: F401
from tactile_recovery.envs import RecoveryVectorEnv, ReflexPolicy
from tactile_recovery.experiments.scenario import load_scenario

SCENARIO = "table2-wall"
SPEED = {"initial.speed": 4.0, "reference.speed": 4.0}


def env_rate(n: int, steps: int) -> float:
    env = RecoveryVectorEnv(n, SCENARIO, action_mode="acceleration", overrides=SPEED)
    policy = ReflexPolicy(env)
    obs, _ = env.reset(seed=0)
    for _ in range(20):  # warm-up (compiled already: this is the first resets' Python)
        obs, *_ = env.step(policy(obs))
    spent = 0.0
    for _ in range(steps):
        a = policy(obs)
        t0 = time.perf_counter()
        obs, *_ = env.step(a)
        spent += time.perf_counter() - t0
    return n * steps / spent


def simulate_rate(n: int) -> float:
    sc = load_scenario(SCENARIO, SPEED)
    sc.run(8)  # compiled
    t0 = time.perf_counter()
    log = sc.run(n)
    wall = time.perf_counter() - t0
    return float(np.sum(np.round(log.t_end / sc.sim.dt))) / wall


def env_success(trials: int, overrides: dict) -> float:
    env = RecoveryVectorEnv(trials, SCENARIO, action_mode="acceleration", overrides=overrides,
                            autoreset=False)
    policy = ReflexPolicy(env)
    obs, _ = env.reset(seed=0)
    ended = np.zeros(trials, dtype=bool)
    success = np.zeros(trials, dtype=bool)
    while not ended.all():
        obs, _, term, trunc, info = env.step(policy(obs))
        if "_is_success" in info:
            m = info["_is_success"]
            success[m] = info["is_success"][m]
        ended |= term | trunc
    return float(success.mean())


def simulate_success(trials: int, overrides: dict) -> float:
    sc = dataclasses.replace(load_scenario(SCENARIO, overrides), seed=0)
    log = sc.run(trials)
    return float(np.mean(log.status == 1))  # completed: no ground contact (Table 2's)


def random_policy(n: int, steps: int) -> dict:
    env = RecoveryVectorEnv(n, SCENARIO, action_mode="rates", overrides=SPEED)
    obs, _ = env.reset(seed=1)
    env.action_space.seed(1)
    episodes, finite = 0, True
    for _ in range(steps):
        obs, rew, term, trunc, _ = env.step(env.action_space.sample())
        episodes += int(np.sum(term | trunc))
        finite = finite and bool(np.isfinite(obs).all() and np.isfinite(rew).all())
    return {"envs": n, "steps": steps, "episodes_ended": episodes, "all_finite": finite}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1500, help="timed steps per env count")
    ap.add_argument("--trials", type=int, default=100, help="trials of the success check")
    args = ap.parse_args()
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cpus")
    rates = {}
    for n in (1, 64, 1024):
        rates[str(n)] = env_rate(n, args.steps if n > 1 else max(args.steps, 3000))
        print(f"env          {n:5d} envs  {rates[str(n)]:12,.0f} env-steps/s")
    sim = simulate_rate(1024)
    print(f"simulate      1024 trials {sim:12,.0f} drone-steps/s")
    overhead = sim / rates["1024"]
    print(f"overhead (simulate / env at 1024): {overhead:.2f}")
    paper = {**SPEED, "reflex.recovery": "paper"}
    t2 = {"trials": args.trials,
          "env_reflex_policy": env_success(args.trials, paper),
          "simulate_paper_recovery": simulate_success(args.trials, paper),
          "simulate_default": simulate_success(args.trials, SPEED)}
    for k, v in t2.items():
        print(f"table2 4 m/s  {k:26s} {v}")
    rnd = random_policy(1024, 1000)
    print(f"random policy {rnd}")
    print(json.dumps({"env_steps_per_s": rates, "simulate_drone_steps_per_s": {"1024": sim},
                      "overhead": overhead, "table2_4ms": t2, "random_policy": rnd}))


if __name__ == "__main__":
    main()
