"""Table 2: run the campaign, tabulate success per speed and controller.

``run_table2(out_dir, trials)`` runs ``campaigns/table2.toml`` (or the campaign given)
through :mod:`~tactile_recovery.experiments.campaign` and writes next to its
``trials.parquet``:

* ``table2.csv`` -- one row per (controller, speed): trials, success rate by the paper's
  criterion (no vertex touched the ground during the recovery window), by ours (recovered:
  hovering again at the end, speed < 0.3 m/s and tilt < 10 deg, clear of the obstacle),
  median peak tilt, median lowest vertex, median recovery time, the velocity estimate after
  the impact (median error 20 ms after it and over the 100 ms after it, median time to
  re-converge, the share that did), and ``rate_<class>`` for every outcome class
  (:data:`~tactile_recovery.experiments.metrics.OUTCOMES`);
* ``table2.md`` -- per speed and controller both criteria and the other classes, the
  estimate's error and re-convergence, and the highest speeds beside the paper's outcome;
* ``summary.json`` -- ``{"success_rate": {controller: {speed: rate}}, "hover_rate": {...},
  "max_speed_all_recovered": {controller: speed}, "max_speed_all_hovering": {...},
  "outcome_rates": {controller: {speed: {class: rate}}}, "estimate_error": {controller:
  {speed: {"median_velocity_error_after_20ms": m/s, "median_velocity_error_window": m/s,
  "median_converged_time": s, "converged_rate": r}}}, "trials_per_cell": n, "seed": s0, "wall_s": s}`` (``seed``: the campaign seed;
  speeds as strings like "0.5"; ``max_speed_all_recovered`` is the highest speed up to
  which every cell recovered all its trials by the paper's criterion, ``null`` if none;
  ``median_converged_time`` is ``null`` when half the trials or more never re-converged --
  ``converged_rate`` then says how many did -- or when there was no impact, with
  ``converged_rate`` ``null`` too).

:func:`tactile_recovery.reproduce.reproduce_table2` adds ``table2.png``
(:mod:`~tactile_recovery.viz.success`).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from . import store
from .bundled import CAMPAIGN_DIR
from .campaign import Progress, execute, load_campaign
from .metrics import (
    ESTIMATE_CONVERGED,
    ESTIMATE_ERROR_WINDOW,
    OUTCOME_LABELS,
    OUTCOMES,
    json_safe,
    require_current_columns,
)

CONTROLLERS = ("agnostic", "accelerometer", "tactile")
#: The paper's Table 2: each controller recovered every trial up to this speed (m/s).
PAPER_MAX_SPEED = {"agnostic": 0.5, "accelerometer": 3.0, "tactile": 8.0}
DEFAULT_CAMPAIGN = CAMPAIGN_DIR / "table2.toml"


def _median(values, censored: bool = False) -> float:
    """Median of the finite values; with ``censored``, infinite ones (never happened) count
    too, so half of them or more make the median infinite."""
    keep = (lambda x: not math.isnan(x)) if censored else math.isfinite
    v = np.asarray([x for x in values if x is not None and keep(x)], dtype=float)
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
            "median_velocity_error_window": _median(pick("velocity_error_window")),
            "median_estimate_converged_time": _median(pick("estimate_converged_time"),
                                                      censored=True),
            "estimate_converged_rate": _converged_rate(pick("estimate_converged_time")),
            **{f"rate_{o}": float(np.mean([x == o for x in pick("outcome_class")]))
               for o in OUTCOMES},
        })
    return rows


def _converged_rate(times) -> float:
    """The share of the impacts (a time, not NaN) after which the estimate re-converged."""
    t = np.asarray([x for x in times if x is not None and not math.isnan(x)], dtype=float)
    return float(np.isfinite(t).mean()) if t.size else math.nan


def outcome_rates(row: dict) -> dict:
    """``{class: rate}`` of a :func:`tabulate` row, every class of :data:`OUTCOMES`."""
    return {o: row[f"rate_{o}"] for o in OUTCOMES}


def outcome_text(rates: dict | None) -> str:
    """The classes of ``rates`` (``{class: rate}``, :func:`outcome_rates`) besides
    "recovered", most frequent first (``"pinned 97 %, slid_down 3 %"``); empty when every
    trial recovered (or there are no rates)."""
    other = sorted(((r, o) for o, r in (rates or {}).items()
                    if o != "recovered" and r), reverse=True)
    return ", ".join(f"{o} {100 * r:.0f} %" for r, o in other)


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
    store.write_csv(out / f"{stem}.csv", rows)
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
        "outcome_rates": {c: {_speed_key(s): outcome_rates(by[c, s]) for s in speeds
                              if (c, s) in by} for c in ctrls},
        "estimate_error": {c: {_speed_key(s): {
            "median_velocity_error_after_20ms": by[c, s]["median_velocity_error_after_impact"],
            "median_velocity_error_window": by[c, s]["median_velocity_error_window"],
            "median_converged_time": by[c, s]["median_estimate_converged_time"],
            "converged_rate": by[c, s]["estimate_converged_rate"]}
            for s in speeds if (c, s) in by} for c in ctrls},
        "trials_per_cell": trials_per_cell,
        "seed": seed,
        "wall_s": round(wall_s, 2),
    }
    summary = json_safe(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    lines = [
        f"# {title}",
        "",
        f"{trials_per_cell} trials per cell. Success by the paper's criterion (no vertex "
        "touches the ground during the recovery window) / by ours (recovered: hovering again "
        "at the end, speed < 0.3 m/s and tilt < 10 deg, clear of the obstacle), then what "
        "became of the other trials (docs/metrics.md): "
        + "; ".join(f"{o} = {OUTCOME_LABELS[o]}" for o in OUTCOMES if o != "recovered") + ".",
        "",
    ]

    def speed_table(text):  # one row per speed, one column per controller
        rows = ["| speed [m/s] | " + " | ".join(ctrls) + " |", "|---|" + "---|" * len(ctrls)]
        for v in speeds:
            rows.append(f"| {v:.1f} | " + " | ".join(
                "" if (c, v) not in by else text(by[c, v]) for c in ctrls) + " |")
        return rows

    lines += speed_table(cell_text)
    lines += [
        "",
        "The velocity estimate after the impact: median error over the "
        f"{1000 * ESTIMATE_ERROR_WINDOW:.0f} ms after it / median time until it stays within "
        f"{ESTIMATE_CONVERGED} m/s of the truth (\"never\": half the trials or more had "
        "not re-converged when they ended).",
        "",
    ]
    lines += speed_table(estimate_text)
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


def cell_text(row: dict) -> str:
    """A Table 2 cell: both criteria, then the other classes (``"97 % / 0 % · pinned 97 %,
    slid_down 3 %"``)."""
    text = f"{100 * row['success_rate']:.0f} % / {100 * row['hover_rate']:.0f} %"
    other = outcome_text(outcome_rates(row))
    return f"{text} · {other}" if other else text


def estimate_text(row: dict) -> str:
    """A cell of the estimate table: ``"0.45 m/s / 60 ms"``."""
    err, t = row["median_velocity_error_window"], row["median_estimate_converged_time"]
    e = "n/a" if not math.isfinite(err) else f"{err:.2f} m/s"
    c = "n/a" if math.isnan(t) else "never" if math.isinf(t) else f"{1000 * t:.0f} ms"
    return f"{e} / {c}"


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
    require_current_columns(r.table, out_dir)
    rows = tabulate(r.table)
    return rows, write_outputs(rows, Path(out_dir), r.trials, time.perf_counter() - t0,
                               stem=stem, title=title, paper=paper, seed=camp.seed)
