"""Table 2: run the campaign, tabulate success per speed and controller.

``run_table2(out_dir, trials)`` runs ``campaigns/table2.toml`` (or the campaign given)
through :mod:`~tactile_recovery.experiments.campaign` and writes next to its
``trials.parquet``:

* ``table2.csv`` -- one row per (controller, speed): trials, success rate by the paper's
  criterion (no vertex touched the ground during the recovery window), by ours (hovering
  again at the end: speed < 0.3 m/s and tilt < 10 deg), median peak tilt, median lowest
  vertex, median recovery time, median velocity-estimate error 20 ms after the impact;
* ``table2.md`` -- success rates per speed and controller beside the paper's outcome;
* ``summary.json`` -- ``{"success_rate": {controller: {speed: rate}}, "hover_rate": {...},
  "max_speed_all_recovered": {controller: speed}, "trials_per_cell": n, "seed": s0,
  "wall_s": s}`` (``seed``: the campaign seed).
  (speeds as strings like "0.5"; ``max_speed_all_recovered`` is the highest speed up to
  which every cell recovered all its trials by the paper's criterion, ``null`` if none).

:func:`tactile_recovery.reproduce.reproduce_table2` adds ``table2.png``
(:mod:`~tactile_recovery.viz.success`).
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from .bundled import CAMPAIGN_DIR
from .campaign import Progress, execute, load_campaign

CONTROLLERS = ("agnostic", "accelerometer", "tactile")
#: The paper's Table 2: each controller recovered every trial up to this speed (m/s).
PAPER_MAX_SPEED = {"agnostic": 0.5, "accelerometer": 3.0, "tactile": 8.0}
DEFAULT_CAMPAIGN = CAMPAIGN_DIR / "table2.toml"


def _median(values) -> float:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    return float(np.median(v)) if v.size else math.nan


def tabulate(table) -> list[dict]:
    """Rows per (controller, speed) from a campaign's trials table (pyarrow)."""
    cols = {name: table.column(name).to_pylist() for name in table.column_names}
    groups: dict = {}
    for i, (ctrl, speed) in enumerate(zip(cols["preset"], cols["speed"])):
        groups.setdefault((ctrl, float(speed)), []).append(i)
    order = {c: k for k, c in enumerate(CONTROLLERS)}
    rows = []
    for (ctrl, speed), idx in sorted(groups.items(), key=lambda g: (order.get(g[0][0], 9),
                                                                    g[0][1])):
        def pick(name):
            return [cols[name][i] for i in idx]  # noqa: B023

        rows.append({
            "controller": ctrl,
            "speed": speed,
            "trials": len(idx),
            "success_rate": float(np.mean(pick("success_paper"))),
            "hover_rate": float(np.mean(pick("success_hover"))),
            "median_peak_tilt_deg": _median(pick("max_tilt_deg")),
            "median_min_vertex_height": _median(pick("min_vertex_height")),
            "median_recovery_time": _median(pick("recovery_time")),
            "median_velocity_error_after_impact": _median(pick("velocity_error_after_impact")),
        })
    return rows


def controllers(rows) -> list[str]:
    """The controllers of ``rows``, in Table 2's order."""
    return [c for c in CONTROLLERS if any(r["controller"] == c for r in rows)]


def max_speed_all_recovered(rows, controller: str, key: str = "success_rate"):
    best = None
    for r in sorted((r for r in rows if r["controller"] == controller), key=lambda r: r["speed"]):
        if r[key] < 1.0:
            break
        best = r["speed"]
    return best


def _speed_key(s: float) -> str:
    return f"{s:.1f}"


TITLE = "Table 2: collision recovery success per speed and controller"


def write_outputs(rows, out: Path, trials_per_cell: int, wall_s: float, stem: str = "table2",
                  title: str = TITLE, paper: dict | None = None, seed: int | None = None) -> dict:
    """Write ``<stem>.csv``, ``<stem>.md`` and ``summary.json`` into ``out``.

    ``paper`` maps a controller to the paper's outcome (a speed in m/s, or a text)."""
    paper = PAPER_MAX_SPEED if paper is None else paper
    out.mkdir(parents=True, exist_ok=True)
    with open(out / f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    ctrls = controllers(rows)
    speeds = sorted({r["speed"] for r in rows})
    by = {(r["controller"], r["speed"]): r for r in rows}
    summary = {
        "success_rate": {c: {_speed_key(s): by[c, s]["success_rate"] for s in speeds
                             if (c, s) in by} for c in ctrls},
        "hover_rate": {c: {_speed_key(s): by[c, s]["hover_rate"] for s in speeds
                           if (c, s) in by} for c in ctrls},
        "max_speed_all_recovered": {c: max_speed_all_recovered(rows, c) for c in ctrls},
        "max_speed_all_hovering": {c: max_speed_all_recovered(rows, c, "hover_rate")
                                   for c in ctrls},
        "trials_per_cell": trials_per_cell,
        "seed": seed,
        "wall_s": round(wall_s, 2),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = [
        f"# {title}",
        "",
        f"{trials_per_cell} trials per cell. Success by the paper's criterion (no vertex "
        "touches the ground during the recovery window) / by ours (hovering again at the "
        "end: speed < 0.3 m/s, tilt < 10 deg).",
        "",
        "| speed [m/s] | " + " | ".join(ctrls) + " |",
        "|---|" + "---|" * len(ctrls),
    ]
    for s in speeds:
        cells = []
        for c in ctrls:
            r = by.get((c, s))
            cells.append("" if r is None else
                         f"{100 * r['success_rate']:.0f} % / {100 * r['hover_rate']:.0f} %")
        lines.append(f"| {s:.1f} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "| controller | all trials recovered up to (ours, paper's criterion) | hovering "
        "(ours) | paper |",
        "|---|---|---|---|",
    ]
    for c in ctrls:
        m = summary["max_speed_all_recovered"][c]
        h = summary["max_speed_all_hovering"][c]
        lines.append(f"| {c} | {'none' if m is None else f'{m:.1f} m/s'} | "
                     f"{'none' if h is None else f'{h:.1f} m/s'} | {_paper_text(paper.get(c))} |")
    lines += ["", f"Wall time {wall_s:.1f} s."]
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    return summary


def _paper_text(v) -> str:
    if v is None:
        return "not reported"
    return f"{v:.1f} m/s" if isinstance(v, (int, float)) else str(v)


def run_table2(out_dir, trials: int | None = None, workers: int | None = None, campaign=None,
               progress: Progress | None = None, stem: str = "table2", title: str = TITLE,
               paper: dict | None = None) -> tuple[list[dict], dict]:
    """Run Table 2's campaign (or ``campaign``) into ``out_dir`` and write its tables and
    summary (``summary["seed"]``: the campaign's seed); ``progress`` is told of every
    finished chunk. Returns the rows of :func:`tabulate` and the summary."""
    t0 = time.perf_counter()
    camp = load_campaign(campaign or DEFAULT_CAMPAIGN)
    r = execute(camp, out_dir, trials=trials, workers=workers, progress=progress)
    rows = tabulate(r.table)
    return rows, write_outputs(rows, Path(out_dir), r.trials, time.perf_counter() - t0,
                               stem=stem, title=title, paper=paper, seed=camp.seed)
