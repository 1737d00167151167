"""Figure 6 (and the prototype's Figure 8): path recovery Monte Carlo.

:func:`run_scenario` flies ``scenarios/fig6-ellipse.toml``, ``fig6-concave.toml`` or
``fig8-prototype.toml`` (``trials`` trials, default 100) and :func:`write_outputs` writes up
all of them. With the plots :func:`tactile_recovery.reproduce.reproduce_fig6` adds
(:mod:`~tactile_recovery.viz.paths`), the folder holds:

* ``trials.parquet`` -- one row per trial (column ``scenario``): success (no ground contact,
  the trial ran to its end and the path was completed), collisions in all, per lap and with
  obstacles the field already knew, time to complete, RMS path deviation after the last
  collision (:func:`~tactile_recovery.experiments.metrics.path_summaries`);
* ``<scenario>/log.npz`` -- every trial's log (``SimLog.load``);
* ``<scenario>_flights.png`` -- every flight over the path and the obstacles, top view and
  3D; ``<scenario>_field.png`` -- the field with trial 0's known points;
* ``fig6.md`` -- the figures per scenario beside the paper's outcome;
* ``summary.json`` -- ``{"scenarios": {name: {"success_rate": r, "recollision_free_rate": r,
  "trials": n, ...}}, "wall_s": s}``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from .bundled import scenario_path
from .metrics import json_safe, path_records
from .scenario import load_scenario

SCENARIOS = ("fig6-ellipse", "fig6-concave", "fig8-prototype")
PAPER = {
    "fig6-ellipse": "all 100 trials recover; later passes avoid the known obstacles",
    "fig6-concave": "all 100 trials recover; contacts collect until the vehicle escapes "
                    "over the trap and returns to the path",
    "fig8-prototype": "one flight: collides on the first pass, recovers, avoids the cube on "
                      "the next pass",
}


def _mean(values) -> float:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    return float(v.mean()) if v.size else math.nan


def _write_parquet(rows: list[dict], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = sorted({k for r in rows for k in r}, key=lambda k: (k != "scenario", k))
    table = pa.table({k: [r.get(k) for r in rows] for k in cols})
    tmp = path.with_suffix(".tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)


def run_scenario(name_or_path, out: Path, trials: int | None = None):
    """Fly one path scenario and save its log; returns (scenario, log, records, summary)."""
    p = scenario_path(name_or_path)
    sc = load_scenario(p)
    if sc.reference.get("type") != "path":
        from ..errors import ConfigError

        raise ConfigError(f"{p}: reference.type: reproduce fig6 needs a path scenario")
    n = trials or 100
    log = sc.run(n)
    recs = path_records(log, sc)
    for r in recs:
        r["scenario"] = sc.name
    (out / sc.name).mkdir(parents=True, exist_ok=True)
    log.save(out / sc.name / "log.npz")
    laps = int(sc.reference.get("laps", 1))
    summary = {
        "success_rate": float(np.mean([r["success"] for r in recs])),
        "recollision_free_rate": float(np.mean([r["recollision_free"] for r in recs])),
        "trials": n,
        "no_ground_contact_rate": float(np.mean([r["success_paper"] for r in recs])),
        "path_completed_rate": float(np.mean([r["path_completed"] for r in recs])),
        "mean_collisions": _mean([r["collisions"] for r in recs]),
        "mean_collisions_per_lap": [_mean([r[f"collisions_lap{i + 1}"] for r in recs])
                                    for i in range(laps)],
        "mean_collisions_known": _mean([r["collisions_known"] for r in recs]),
        "mean_time_to_complete": _mean([r["time_to_complete"] for r in recs]),
        "mean_rms_deviation_after_last_collision": _mean(
            [r["rms_deviation_after_last_collision"] for r in recs]),
        "laps": laps,
        "seed": sc.seed,
    }
    return sc, log, recs, summary


def write_outputs(rows: list[dict], per: dict, out: Path, t0: float) -> dict:
    """Write ``trials.parquet`` (``rows``: every scenario's records), ``fig6.md`` and
    ``summary.json`` (``per``: each scenario's summary) into ``out``, with the wall time
    since ``t0`` (``time.perf_counter()``); returns the summary."""
    _write_parquet(rows, out / "trials.parquet")
    wall = time.perf_counter() - t0
    summary = {"scenarios": per, "wall_s": round(wall, 2)}
    lines = ["# Figure 6 / Figure 8: path recovery", "",
             "| scenario | trials | success | no ground contact | path completed | "
             "recollision-free | collisions per lap | time to complete [s] | RMS deviation "
             "after last collision [m] | paper |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, s in per.items():
        lines.append(
            f"| {name} | {s['trials']} | {100 * s['success_rate']:.0f} % | "
            f"{100 * s['no_ground_contact_rate']:.0f} % | {100 * s['path_completed_rate']:.0f} % | "
            f"{100 * s['recollision_free_rate']:.0f} % | "
            + ", ".join(f"{c:.2f}" for c in s["mean_collisions_per_lap"])
            + f" | {s['mean_time_to_complete']:.1f} | "
            f"{s['mean_rms_deviation_after_last_collision']:.2f} | {PAPER.get(name, '')} |")
    lines += ["", "Success: no vertex touched the ground, the trial ran to its end and the path "
              "was completed (all laps of a closed path, the end of an open one). "
              "Recollision-free: no collision with an obstacle whose contact point the field "
              "already knew. Means over trials; time to complete over the trials that "
              "completed.", "", f"Wall time {wall:.1f} s."]
    (out / "fig6.md").write_text("\n".join(lines) + "\n")
    summary = json_safe(summary)  # NaN (no trial completed) -> null: strict JSON
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary
