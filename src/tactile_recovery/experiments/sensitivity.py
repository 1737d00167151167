"""Where the paper's Table 2 numbers sit: each controller's all-recovered speed against the
motion-capture latency, its rate, the position innovation gate and the gate's limit on
rejections (docs/estimator.md, "Sensitivity").

Four campaigns, each Table 2's (every controller, 0.5-8 m/s) with one setting varied and
30 trials per cell: ``campaigns/table2-latency.toml`` (``sensors.mocap_latency`` 0-30 ms),
``table2-rate.toml`` (``sensors.mocap_rate`` 50-200 Hz), ``table2-gate.toml``
(``estimator.mocap_gate`` off and the k-sigma gates ``NIS <= k^2``, k = 3-25, without a limit
on rejections) and ``table2-rejects.toml`` (a 5-sigma gate rejecting at most 1-20 poses in
a row, or any number), both with the gate applied during reflexes too
(``mocap_gate_in_reflex``: a gated filter that knows no reflex, as the paper's baseline's).
Each setting's other values are Table 2's. ``run_sensitivity(out_dir, trials)`` runs them into
``out_dir/<sweep>/`` (each an ordinary campaign folder: resumable, the same trials on any
machine) and writes into ``out_dir``:

* ``sensitivity.csv`` -- one row per (sweep, value, controller): the highest speed up to
  which every trial recovered by the paper's criterion (no ground contact) and by ours
  (recovered: hovering clear of the wall), NaN where even 0.5 m/s failed;
* ``sensitivity.md`` -- the same as tables, the paper's speeds beside them;
* ``summary.json`` -- ``{"sweeps": {sweep: {"path": p, "unit": u, "values": [...],
  "max_speed_all_recovered": {controller: [speed or null per value]},
  "max_speed_all_hovering": {...}, "seed": the campaign seed}}, "paper": {controller:
  speed}, "trials_per_cell": n, "wall_s": s}``. The row at Table 2's own setting is
  Table 2's experiment with other trials (30 per cell, the sweep's seed), so it may differ
  from Table 2's table by a trial's chance.

:func:`tactile_recovery.reproduce.reproduce_sensitivity` adds ``sensitivity.png``
(:func:`tactile_recovery.viz.success.plot_sensitivity`).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pyarrow as pa

from ..errors import ConfigError
from . import store
from .bundled import CAMPAIGN_DIR
from .campaign import Progress, execute, load_campaign
from .metrics import json_safe, require_current_columns
from .table2 import PAPER_MAX_SPEED, controllers, max_speed_all_recovered, tabulate

#: The sweeps: (name -- also the grid column it varies --, campaign file, unit of its
#: values, how a reader names it).
SWEEPS = (
    ("latency", CAMPAIGN_DIR / "table2-latency.toml", "s", "motion-capture latency"),
    ("rate", CAMPAIGN_DIR / "table2-rate.toml", "Hz", "motion-capture rate"),
    ("gate", CAMPAIGN_DIR / "table2-gate.toml", "NIS",
     "position gate applied everywhere, no limit on rejections"),
    ("rejects", CAMPAIGN_DIR / "table2-rejects.toml", "poses",
     "poses the 5-sigma gate applied everywhere may reject in a row"),
)
#: What Table 2 itself runs with, per sweep (README, docs/estimator.md); None: no value of
#: the sweep is (Table 2's gate is open during reflexes; these two sweeps apply it
#: everywhere, as a filter that knows no reflex would).
TABLE2_SETTING = {"latency": 0.0, "rate": 200.0, "gate": None, "rejects": None}


def _speed(v) -> str:
    return "none" if v is None else f"{v:.1f}"


def value_text(sweep: str, value: float) -> str:
    """A sweep's value as a reader reads it: ``"10 ms"``, ``"100 Hz"``, ``"5 sigma"``."""
    if sweep == "latency":
        return f"{1000 * value:.0f} ms"
    if sweep == "rate":
        return f"{value:.0f} Hz"
    if sweep == "rejects":
        return "no limit" if value == 0 else f"{value:g}"
    return "off" if value == 0 else f"{math.sqrt(value):.3g} sigma"


def sweep_rows(table, sweep: str) -> list[dict]:
    """Rows per (value, controller) of one sweep's trials table."""
    values = sorted({float(v) for v in table.column(sweep).to_pylist()})
    rows = []
    for value in values:
        sub = table.filter(pa.array([float(v) == value for v in table.column(sweep).to_pylist()]))
        cells = tabulate(sub)
        for c in controllers(cells):
            rows.append({"sweep": sweep, "value": value, "controller": c,
                         "max_speed_all_recovered": max_speed_all_recovered(cells, c),
                         "max_speed_all_hovering": max_speed_all_recovered(cells, c,
                                                                           "hover_rate")})
    return rows


def summarize(rows: list[dict], trials: int, wall_s: float, campaigns: dict) -> dict:
    """``summary.json`` of the sweeps (``campaigns``: each sweep's loaded campaign, for its
    seed and the path its column varies)."""
    sweeps: dict = {}
    for name, _, unit, _ in SWEEPS:
        mine = [r for r in rows if r["sweep"] == name]
        if not mine:
            continue
        values = sorted({r["value"] for r in mine})
        by = {(r["controller"], r["value"]): r for r in mine}
        ctrls = controllers(mine)
        camp = campaigns[name]
        sweeps[name] = {
            "path": next(",".join(g.paths) for g in camp.grid if g.name == name), "unit": unit,
            "values": values, "seed": camp.seed,
            **{key: {c: [by[c, v][key] if (c, v) in by else None for v in values]
                     for c in ctrls}
               for key in ("max_speed_all_recovered", "max_speed_all_hovering")},
        }
    return json_safe({"sweeps": sweeps, "paper": dict(PAPER_MAX_SPEED),
                      "trials_per_cell": trials, "wall_s": round(wall_s, 2)})


def markdown(summary: dict) -> str:
    lines = ["# Where Table 2's numbers sit: all-recovered speed against the motion capture",
             "",
             f"{summary['trials_per_cell']} trials per cell, speeds 0.5-8 m/s. Each cell: the "
             "highest speed up to which every trial recovered by the paper's criterion (no "
             "ground contact) / by ours (hovering clear of the wall), in m/s. The paper: "
             + ", ".join(f"{c} {v:.1f} m/s" for c, v in summary["paper"].items()) + ".", ""]
    for name, _, _, what in SWEEPS:
        s = summary["sweeps"].get(name)
        if not s:
            continue
        ctrls = list(s["max_speed_all_recovered"])
        lines += [f"## {what} (`{s['path']}`)", "",
                  f"| {what} | " + " | ".join(ctrls) + " |", "|---|" + "---|" * len(ctrls)]
        for i, v in enumerate(s["values"]):
            mark = " (Table 2's setting)" if v == TABLE2_SETTING[name] else ""
            lines.append(f"| {value_text(name, v)}{mark} | " + " | ".join(
                f"{_speed(s['max_speed_all_recovered'][c][i])} / "
                f"{_speed(s['max_speed_all_hovering'][c][i])}" for c in ctrls) + " |")
        lines.append("")
    lines.append(f"Wall time {summary['wall_s']:.1f} s.")
    return "\n".join(lines) + "\n"


def run_sensitivity(out_dir, trials: int | None = None, workers: int | None = None,
                    progress: Progress | None = None, sweeps=None) -> tuple[list[dict], dict]:
    """Run the sweeps (``sweeps``: names of :data:`SWEEPS`, default all) into
    ``out_dir/<sweep>``; write ``sensitivity.csv``, ``sensitivity.md`` and ``summary.json``
    into ``out_dir``; return ``(rows, summary)``."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    known = [s[0] for s in SWEEPS]
    chosen = known if sweeps is None else list(sweeps)
    bad = [s for s in chosen if s not in known]
    if bad or not chosen:
        raise ConfigError(f"sweeps: {bad or chosen} not among {known}")
    rows: list[dict] = []
    n = None
    campaigns: dict = {}
    for name, path, _, _ in SWEEPS:
        if name not in chosen:
            continue
        camp = load_campaign(path)
        if name not in {g.name for g in camp.grid}:
            raise ConfigError(f"{path}: grid: the {name} sweep needs a column {name!r}")
        r = execute(camp, out / name, trials=trials, workers=workers, progress=progress)
        require_current_columns(r.table, out / name)
        n = r.trials
        campaigns[name] = camp
        rows += sweep_rows(r.table, name)
    summary = summarize(rows, n, time.perf_counter() - t0, campaigns)
    out.mkdir(parents=True, exist_ok=True)
    store.write_csv(out / "sensitivity.csv", rows, missing=math.nan)
    (out / "sensitivity.md").write_text(markdown(summary), encoding="utf-8")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return rows, summary
