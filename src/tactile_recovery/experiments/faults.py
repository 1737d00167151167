"""The fault campaigns: each fault alone at a few severities, beside the fault-free cell.

``campaigns/faults-wall.toml`` (Table 2's wall at 2, 4 and 6 m/s) and
``campaigns/faults-ellipse.toml`` (fig6-ellipse), the tactile preset, a grid column
``fault`` whose values are ``[faults]`` tables of one key each (``{}``: fault-free;
docs/faults.md). ``run_faults(out_dir, trials)`` runs them into ``out_dir/wall`` and
``out_dir/ellipse`` (ordinary campaign folders: resumable) and writes into ``out_dir``:

* ``faults.csv`` -- one row per (scenario, fault, severity): trials, success (the wall:
  recovered, hovering clear at the end; the ellipse: Figure 6's success), no ground
  contact, and how often the method reported what it did (stuck domes dropped, touches
  rejected) -- from the trials' ``n_...`` columns;
* ``faults.md`` -- success per fault and severity, one column per scenario, the fault-free
  row first;
* ``summary.json`` -- ``{"faults": {name: {severity: success_rate}}, "fault_free":
  {scenario: rate, "all": rate}, "by_scenario": {scenario: {name: {severity: rate}}},
  "trials": n, "seeds": {...}, "wall_s": s}``; ``faults[name][severity]`` is the mean over
  the scenarios (``"wall 2 m/s"``, ``"wall 4 m/s"``, ``"wall 6 m/s"``, ``"fig6-ellipse"``),
  a severity is the fault's value as JSON (``"1.0"``, ``"[0, 1]"``).

:func:`tactile_recovery.reproduce.reproduce_faults` adds ``faults.png``
(:func:`tactile_recovery.viz.faults.plot_faults`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from . import store
from .bundled import CAMPAIGN_DIR
from .campaign import Progress, execute, load_campaign
from .metrics import json_safe, require_current_columns

#: The campaigns: (folder, campaign file, the success column of its trials).
CAMPAIGNS = (("wall", CAMPAIGN_DIR / "faults-wall.toml", "success_hover"),
             ("ellipse", CAMPAIGN_DIR / "faults-ellipse.toml", "success"))
FAULT_FREE = "none"


#: Faults whose value is ``[time, size]``: their severity is the size (when they start is
#: each scenario's own choice, around its impacts).
TIMED = ("mocap_outage", "mocap_outlier")


def fault_label(value) -> tuple[str, str]:
    """``(name, severity)`` of a grid value (a ``[faults]`` table as JSON): its one key and
    that key's value as JSON -- for a timed fault (:data:`TIMED`) its size, for
    ``motor_scale`` the weakest motor's factor; ``("none", "")`` for the empty table."""
    table = json.loads(value) if isinstance(value, str) else value
    if not isinstance(table, dict) or len(table) > 1:
        raise ConfigError(f"fault: each value must be a [faults] table of one key, got "
                          f"{value!r}")
    if not table:
        return FAULT_FREE, ""
    (name, v), = table.items()
    if name in TIMED and isinstance(v, list) and len(v) == 2:
        v = v[1]
    elif name == "motor_scale" and isinstance(v, list) and v:  # a range by its low end
        v = min(v, key=lambda x: x[0] if isinstance(x, list) else x)
    return name, json.dumps(v)


def _scenario_label(folder: str, speed) -> str:
    return f"wall {float(speed):g} m/s" if folder == "wall" else "fig6-ellipse"


def tabulate(table, folder: str, success: str) -> list[dict]:
    """Rows per (scenario, fault, severity) of one campaign's trials."""
    cols = {n: table.column(n).to_pylist() for n in table.column_names}
    if "fault" not in cols:
        raise ConfigError(f"{folder}: the fault campaign needs a grid column 'fault'")
    speeds = cols.get("speed", [None] * table.num_rows)
    groups: dict = {}
    for i in range(table.num_rows):
        name, sev = fault_label(cols["fault"][i])
        groups.setdefault((_scenario_label(folder, speeds[i]), name, sev), []).append(i)
    rows = []
    for (scen, name, sev), idx in groups.items():  # in the campaign's order
        def mean(col, idx=idx):
            return float(np.mean([bool(cols[col][i]) for i in idx]))

        def count(col, idx=idx):
            return int(sum(int(cols[col][i] or 0) for i in idx)) if col in cols else 0

        rows.append({"scenario": scen, "fault": name, "severity": sev, "trials": len(idx),
                     "success_rate": mean(success), "no_ground_rate": mean("success_paper"),
                     "stuck_detected": count("n_stuck_detected"),
                     "touches_rejected": count("n_touch_rejected"),
                     "poses_rejected": count("n_pose_rejected")})
    return rows


def summarize(rows: list[dict], trials: int, wall_s: float, seeds: dict) -> dict:
    def order(s):  # the walls by speed, then the ellipse
        return (s.startswith("fig"), float(s.split()[1]) if s.startswith("wall ") else 0.0, s)

    scenarios = sorted({r["scenario"] for r in rows}, key=order)
    by: dict = {s: {} for s in scenarios}
    fault_free = {}
    for r in rows:
        if r["fault"] == FAULT_FREE:
            fault_free[r["scenario"]] = r["success_rate"]
        else:
            by[r["scenario"]].setdefault(r["fault"], {})[r["severity"]] = r["success_rate"]
    faults: dict = {}
    for s in scenarios:
        for name, per in by[s].items():
            for sev, rate in per.items():
                faults.setdefault(name, {}).setdefault(sev, []).append(rate)
    faults = {n: {sev: float(np.mean(v)) for sev, v in per.items()} for n, per in faults.items()}
    if fault_free:
        fault_free["all"] = float(np.mean([fault_free[s] for s in scenarios if s in fault_free]))
    return json_safe({"faults": faults, "fault_free": fault_free, "by_scenario": by,
                      "trials": trials, "seeds": seeds, "wall_s": round(wall_s, 2)})


def markdown(rows: list[dict], summary: dict) -> str:
    scenarios = [s for s in summary["by_scenario"]]
    by = {(r["scenario"], r["fault"], r["severity"]): r for r in rows}
    keys = [(FAULT_FREE, "")] + list(dict.fromkeys((r["fault"], r["severity"]) for r in rows
                                                   if r["fault"] != FAULT_FREE))
    lines = ["# Faults: success per fault and severity", "",
             f"{summary['trials']} trials per cell, the tactile preset with the method's "
             "defaults (docs/faults.md). Success: on the wall, recovered (hovering clear of "
             "it at the end); on fig6-ellipse, Figure 6's (two laps, no ground contact). "
             "Each cell: success / no ground contact. Severity: the fault's value; for "
             "mocap_outage its duration (s) and for mocap_outlier its offset (m), starting "
             "0.1 s into the wall trials (before the impact) and 5 s into the ellipse's; for "
             "motor_scale the weak motor's factor.", "",
             "| fault | severity | " + " | ".join(scenarios) + " |",
             "|---|---|" + "---|" * len(scenarios)]
    for name, sev in keys:
        cells = []
        for s in scenarios:
            r = by.get((s, name, sev))
            cells.append("" if r is None else
                         f"{100 * r['success_rate']:.0f} % / {100 * r['no_ground_rate']:.0f} %")
        lines.append(f"| {name} | {sev or '-'} | " + " | ".join(cells) + " |")
    lines += ["", f"Wall time {summary['wall_s']:.1f} s."]
    return "\n".join(lines) + "\n"


def run_faults(out_dir, trials: int | None = None, workers: int | None = None,
               progress: Progress | None = None) -> tuple[list[dict], dict]:
    """Run both fault campaigns into ``out_dir/wall`` and ``out_dir/ellipse``; write
    ``faults.csv``, ``faults.md`` and ``summary.json``; return ``(rows, summary)``."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    rows: list[dict] = []
    seeds, n = {}, None
    for folder, path, success in CAMPAIGNS:
        camp = load_campaign(path)
        r = execute(camp, out / folder, trials=trials, workers=workers, progress=progress)
        require_current_columns(r.table, out / folder)
        rows += tabulate(r.table, folder, success)
        seeds[folder] = camp.seed
        n = r.trials
    summary = summarize(rows, n, time.perf_counter() - t0, seeds)
    store.write_csv(out / "faults.csv", rows)  # every value is computed: no None
    (out / "faults.md").write_text(markdown(rows, summary), encoding="utf-8")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return rows, summary
