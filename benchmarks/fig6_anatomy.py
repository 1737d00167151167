"""Failure anatomy of the Figure 6 / 8 scenarios (issue 5 study).

    PYTHONPATH=src python benchmarks/fig6_anatomy.py fig6-ellipse [--trials 100]
        [--set field.KEY=VALUE ...] [--set sim.duration=64] [--json OUT.json]

Flies a path scenario (its own seed), then sorts every trial that did not succeed by its
first cause: ground contact (after a banked or a level obstacle impact, at a known or an
unknown obstacle, or with no impact in the 2 s before), out of bounds, or a timeout (ran to
the end without completing the path). Re-collisions with known points are counted across
all trials. Prints the rates and the table, with trial ids.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from tactile_recovery.experiments.metrics import (_obstacle_touched, collision_onsets,  # noqa: E402
                                                  path_records)
from tactile_recovery.experiments.scenario import load_scenario, scenario_from_dict  # noqa: E402
from tactile_recovery.math3d import tilt_angle  # noqa: E402

#: An impact within this long before the ground contact is its cause, s.
GROUND_WINDOW = 2.0
#: Tilt at the impact above which it counts as banked, deg.
BANKED_DEG = 15.0


def _set(d: dict, dotted: str, value: str) -> None:
    keys = dotted.split(".")
    for k in keys[:-1]:
        d = d.setdefault(k, {})
    d[keys[-1]] = tomllib.loads(f"v = {value}")["v"]


def load(name: str, sets: list[str]):
    p = Path(name)
    if not p.suffix:
        p = ROOT / "scenarios" / f"{name}.toml"
    if not sets:
        return load_scenario(p)
    d = tomllib.loads(p.read_text())
    for s in sets:
        k, v = s.split("=", 1)
        _set(d, k, v)
    return scenario_from_dict(d, str(p))


def anatomy(log, sc, recs):
    verts = sc.vehicle.vertices
    packed = log.packed_world()
    tilt = np.degrees(tilt_angle(log.quaternion))
    rows = []
    for b, r in enumerate(recs):
        onsets = collision_onsets(log, b)
        ev = log.reflex_events[b]
        n_ev = min(int(log.n_reflex_events[b]), ev.shape[0])
        learned = [(ev[e]["t_end"], _obstacle_touched_ev(packed, b, ev[e]["location"]))
                   for e in range(n_ev) if ev[e]["outcome"] == 1.0]
        info = {"trial": b, "status": r["status"], "success": r["success"],
                "collisions": r["collisions"], "known_hits": r["collisions_known"],
                "laps_flown": r["laps_flown"], "time_to_complete": r["time_to_complete"]}
        if r["success"]:
            info["cause"] = "success"
        elif r["status"] == "ground_contact":
            t_end = log.t_end[b]
            before = [k for k in onsets if t_end - GROUND_WINDOW <= log.time[k] <= t_end]
            if not before:
                info["cause"] = "ground, no impact in the 2 s before"
            else:
                k = before[-1]
                ob = _obstacle_touched(log, b, k, verts, packed)
                known = any(tl < log.time[k] and o == ob for tl, o in learned)
                bank = float(tilt[max(k - 1, 0), b])
                info.update(impact_tilt=bank, impact_known=known, impact_t=float(log.time[k]))
                kind = "banked" if bank > BANKED_DEG else "level"
                info["cause"] = f"ground after {kind} impact ({'known' if known else 'new'} obstacle)"
        elif r["status"] == "out_of_bounds":
            info["cause"] = "out of bounds"
        elif r["status"] == "non_finite":
            info["cause"] = "non-finite"
        elif not r["path_completed"]:
            info["cause"] = "timeout (path not completed)"
        else:
            info["cause"] = "other"
        rows.append(info)
    return rows


def _obstacle_touched_ev(packed, b, loc):
    from tactile_recovery.experiments.metrics import _nearest_obstacle

    return _nearest_obstacle(packed, b, loc)


def summarise(recs, laps):
    n = len(recs)
    out = {
        "success": sum(r["success"] for r in recs) / n,
        "no_ground": sum(r["success_paper"] for r in recs) / n,
        "path_completed": sum(r["path_completed"] for r in recs) / n,
        "recollision_free": sum(r["recollision_free"] for r in recs) / n,
        "collisions_per_lap": [float(np.mean([r[f"collisions_lap{i + 1}"] for r in recs]))
                               for i in range(laps)],
        "collisions": float(np.mean([r["collisions"] for r in recs])),
        "collisions_known": float(np.mean([r["collisions_known"] for r in recs])),
    }
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario")
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--json")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    sc = load(a.scenario, a.set)
    t0 = time.perf_counter()
    log = sc.run(a.trials)
    recs = path_records(log, sc)
    laps = int(sc.reference.get("laps", 1))
    summ = summarise(recs, laps)
    rows = anatomy(log, sc, recs)
    wall = time.perf_counter() - t0
    causes: dict = {}
    for r in rows:
        causes.setdefault(r["cause"], []).append(r["trial"])
    print(f"{sc.name} seed {sc.seed} trials {a.trials} sets {a.set} ({wall:.0f} s)")
    print("  success {success:.0%}  no-ground {no_ground:.0%}  path completed {path_completed:.0%}"
          "  recollision-free {recollision_free:.0%}  collisions {collisions:.2f}"
          " (known {collisions_known:.2f})  per lap ".format(**summ)
          + ", ".join(f"{c:.2f}" for c in summ["collisions_per_lap"]))
    for c, ids in sorted(causes.items(), key=lambda kv: -len(kv[1])):
        if c == "success":
            continue
        known = sum(1 for r in rows if r["cause"] == c and r["known_hits"] > 0)
        print(f"  {len(ids):3d}  {c}  [{known} with re-collisions]  ids "
              + " ".join(map(str, ids if not a.quiet else ids[:12])))
    if a.json:
        Path(a.json).write_text(json.dumps({"scenario": sc.name, "seed": sc.seed, "sets": a.set,
                                            "trials": a.trials, "summary": summ, "rows": rows},
                                           indent=1, default=float))
    return log, sc, recs, rows


if __name__ == "__main__":
    main()
