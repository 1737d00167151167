"""The impact envelope: recovery from impacts out of a turn, against its physical limit.

``campaigns/impact-envelope.toml`` flies ``scenarios/impact-envelope.toml`` (a level
coordinated turn into a wall or a pole, docs/envelope.md) over impact speed x bank x
obstacle, with each recovery controller (``reflex.recovery``). Per trial,
:func:`envelope_records` measures the impact and what followed it, and classes it:

* ``recovered`` -- no vertex touched the ground in the recovery window;
* ``controller failure`` -- it touched the ground, but from the true state after the
  collision a demonstration policy with perfect knowledge of the state, flying among the
  trial's obstacles (:func:`~tactile_recovery.vehicle.limits.demonstrated_recovery`),
  keeps the shell off it:
  a controller could have recovered;
* ``physically unrecoverable`` -- it touched the ground and no demonstration policy avoids
  that; ``proved_unrecoverable`` marks those for which the physical-limit bound
  (:func:`~tactile_recovery.vehicle.limits.impact_limits`) proves that no controller with
  this vehicle's motors could (the rest lie between the bound and the policies found);
* ``no impact`` -- the trial never met the obstacle: no vertex and not the core
  (``vehicle.core_radius``) touched it (left out of every rate).

The obstacle contact read from the log is a vertex's flag or the core's touch
(:func:`~tactile_recovery.experiments.metrics.obstacle_contact_rows`): the core carries no
dome, so it is in no flag; its force is the contact force the vertices do not carry. A
thin pole that passes between the vertices meets the core, and that is an impact like any
other.

Every trial also carries the outcome class of every impact campaign (``outcome_class``:
recovered and hovering clear, unsettled, pinned, fell upright / slid down / flipped, ...;
:func:`~tactile_recovery.experiments.metrics.outcome_class`), counted per cell
(``n_<class>``) and as rates of the impacts per controller (``outcome_rates``).

:func:`run_envelope` runs the campaign and writes ``trials.parquet``, ``envelope.csv`` (one
row per cell), ``envelope.md`` and ``summary.json`` (:func:`summarize`).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..math3d import euler_from_quat, tilt_angle
from ..vehicle.dynamics import MOTORS, OMEGA, POS, QUAT, VEL
from ..vehicle.limits import demonstrated_recovery, impact_limits
from ..world.obstacles import PackedWorld
from ..world.sdf import KIND_NONE
from . import store
from .bundled import CAMPAIGN_DIR
from .campaign import Progress, execute, load_campaign
from .metrics import OUTCOMES as OUTCOME_CLASSES
from .metrics import (alive_rows, contact_row_masks, flat_record, require_current_columns,
                      trial_summaries)
from .scenario import scenario_from_dict, turn_rate

DEFAULT_CAMPAIGN = CAMPAIGN_DIR / "impact-envelope.toml"
OUTCOMES = ("recovered", "physically unrecoverable", "controller failure", "no impact")
#: A collision ends when the shell has been off the obstacle this long (its bounces within
#: it are one collision), s.
COLLISION_GAP = 0.02
#: Settled: speed and tilt below these for :data:`SETTLE_HOLD`.
SETTLE_SPEED, SETTLE_TILT_DEG, SETTLE_HOLD = 0.3, 10.0, 0.2
#: The recovery controllers, in the order the tables show them (``reflex.recovery``).
RECOVERIES = ("upright", "paper")
#: The grid columns an envelope campaign must have (its tables are keyed by them).
GRID_COLUMNS = ("recovery", "speed", "bank_deg", "obstacle")


#: The impact's columns and their value where there was no impact.
IMPACT_COLUMNS = {
    "bank_at_impact_deg": np.nan, "approach_yaw_deg": np.nan, "collision_time": np.nan,
    "vertices_touched": "", "n_vertices_touched": 0, "core_touched": False, "recontact": False,
    "altitude_lost": np.nan, "peak_tilt_after_deg": np.nan, "peak_rate": np.nan,
    "saturation_time": np.nan, "settle_time": np.nan, "post_height": np.nan,
    "post_tilt_deg": np.nan, "post_rate": np.nan, "post_vz": np.nan,
    "bound_altitude_loss": np.nan, "bound_min_height": np.nan, "bound_upright_time": np.nan,
    "proved_unrecoverable": False, "demonstrated_clearance": np.nan, "unrecoverable": False,
    "outcome": "no impact",
}


def _settle_index(ok: np.ndarray, start: int, hold: int) -> int | None:
    """The first row ``>= start`` from which ``ok`` holds for ``hold`` rows in a row."""
    run = 0
    for k in range(start, ok.shape[0]):
        run = run + 1 if ok[k] else 0
        if run >= hold:
            return k - hold + 1
    return None


def envelope_records(log, scenario) -> list[dict]:
    """Per trial of ``log`` (flown from ``scenario``): the Table 2 metrics
    (:func:`~tactile_recovery.experiments.metrics.trial_summaries`) and the impact's --
    bank, approach yaw and speed at the impact, altitude lost, peak tilt and body rate,
    motor saturation time, time to settle, vertices touched, the oracle's bound from the
    state after the collision and the outcome (:data:`OUTCOMES`)."""
    vehicle = scenario.vehicle
    log = log.until(float(log.t_end.max()))  # (the window's log is sized for the latest impact)
    base = trial_summaries(log, vehicle.vertices)
    dt = float(log.time[1] - log.time[0]) if log.time.size > 1 else 0.0
    tilt = np.degrees(tilt_angle(log.quaternion))
    speed = np.linalg.norm(log.velocity, axis=-1)
    rate = np.linalg.norm(log.omega, axis=-1)
    fmin, fmax = np.asarray(vehicle.thrust_min), np.asarray(vehicle.thrust_max)
    sat = ((np.abs(log.motor_cmd - fmin) < 1e-9) | (np.abs(log.motor_cmd - fmax) < 1e-9)).any(-1)
    gap = max(1, round(COLLISION_GAP / dt)) if dt else 1
    hold = max(1, round(SETTLE_HOLD / dt)) if dt else 1
    settled = (speed < SETTLE_SPEED) & (tilt < SETTLE_TILT_DEG)
    core, obstacle = contact_row_masks(log)
    post, rows = [], []
    for b, rec in enumerate(base):
        alive = alive_rows(log, b)
        n_alive = int(alive.sum())
        on = obstacle[:n_alive, b]  # a vertex's flag, or the core (no dome, so no flag)
        hits = np.flatnonzero(on)
        row = flat_record(rec)
        row.update(IMPACT_COLUMNS)
        rows.append(row)
        if hits.size == 0:
            post.append(None)
            continue
        k0 = int(hits[0])
        kb = k0  # row k0: the state at the start of the step the contact began in
        # the collision: contact rows with gaps shorter than COLLISION_GAP
        k1 = k0
        for k in hits[1:]:
            if k - k1 > gap:
                break
            k1 = int(k)
        k_post = min(k1 + 1, n_alive - 1)
        v_b = log.velocity[kb, b]
        yaw = float(euler_from_quat(log.quaternion[kb, b])[2])
        touched = np.flatnonzero((log.contact_flags[k0:k1 + 1, b] == 1).any(axis=0))
        after = slice(k0, n_alive)
        k_set = _settle_index(settled[:, b] & alive, k0, hold)
        row.update(
            bank_at_impact_deg=float(tilt[kb, b]),
            approach_yaw_deg=float(math.degrees((yaw - math.atan2(v_b[1], v_b[0]) + math.pi)
                                                % (2 * math.pi) - math.pi)),
            collision_time=float((k1 + 1 - k0) * dt),
            vertices_touched=",".join(map(str, touched.tolist())),
            n_vertices_touched=int(touched.size),
            core_touched=bool(core[k0:k1 + 1, b].any()),
            recontact=bool(on[k1 + gap + 1:].any()) if k1 + gap + 1 < n_alive else False,
            altitude_lost=float(log.position[kb, b, 2] - log.position[after, b, 2].min()),
            peak_tilt_after_deg=float(tilt[after, b].max()),
            peak_rate=float(rate[after, b].max()),
            saturation_time=float(sat[after, b].sum() * dt),
            settle_time=np.nan if k_set is None else float((k_set - k0) * dt),
            post_height=float(log.position[k_post, b, 2]),
            post_tilt_deg=float(tilt[k_post, b]),
            post_rate=float(rate[k_post, b]),
            post_vz=float(log.velocity[k_post, b, 2]),
        )
        x = np.empty(17)
        x[POS], x[VEL] = log.position[k_post, b], log.velocity[k_post, b]
        x[QUAT], x[OMEGA] = log.quaternion[k_post, b], log.omega[k_post, b]
        x[MOTORS] = log.motor_thrust[k_post, b]
        post.append(x)
    have = [b for b, x in enumerate(post) if x is not None]
    ground = scenario.ground_height if scenario.ground else -1e9
    if have:
        lim = impact_limits(np.array([post[b] for b in have]), vehicle, ground_height=ground)
    failed = [b for b in have if not rows[b]["success_paper"]]
    if failed:  # can a controller with perfect knowledge keep the shell off the ground?
        # the policies meet the obstacles again, as the trial did; the ground is where their
        # flights end (its primitives padding, never evaluated)
        world = log.packed_world()
        kinds, groups, prims = (a[failed] for a in world.broadcast(log.n_trials))
        if world.ground_group >= 0:
            kinds[groups == world.ground_group] = KIND_NONE
        world = PackedWorld(kinds, groups, prims, world.n_groups, -1)
        shown = demonstrated_recovery(np.array([post[b] for b in failed]), vehicle,
                                      ground_height=ground, world=world,
                                      contact=scenario.contact)
        for b, low in zip(failed, shown):
            rows[b]["demonstrated_clearance"] = float(low - ground)
    for j, b in enumerate(have):
        row = rows[b]
        row["bound_altitude_loss"] = float(lim.altitude_loss[j])
        row["bound_min_height"] = float(lim.min_height[j])
        row["bound_upright_time"] = float(lim.upright_time[j])
        row["proved_unrecoverable"] = bool(lim.unrecoverable[j])
        row["unrecoverable"] = (not row["success_paper"]
                                and not row["demonstrated_clearance"] > 0.0)
        row["outcome"] = ("recovered" if row["success_paper"] else
                          "physically unrecoverable" if row["unrecoverable"] else
                          "controller failure")
    return rows


# --- tabulating ---------------------------------------------------------------------------
def obstacle_label(obstacle) -> str:
    """A grid cell's obstacle (its JSON or table) as a short label: "wall", "pole r=0.05"."""
    ob = json.loads(obstacle) if isinstance(obstacle, str) else obstacle
    if ob.get("type") == "cylinder":
        return f"pole r={float(ob['radius']):g}"
    return str(ob.get("type", "?"))


def turn_radius(speed: float, bank_deg: float) -> float:
    """The radius of the level turn at ``speed`` and ``bank_deg`` (inf when level)."""
    w = abs(turn_rate(speed, math.radians(bank_deg)))
    return math.inf if w == 0 else speed / w


def _rate(num: int, den: int) -> float | None:
    return num / den if den else None


#: The per-cell target: at least this share of the recoverable impacts recovered.
TARGET = 0.995


def shortfall_p_value(failures: int, recoverable: int, target: float = TARGET) -> float | None:
    """The chance that a controller recovering exactly ``target`` of a cell's recoverable
    impacts fails at least ``failures`` of ``recoverable`` (a one-sided exact binomial test;
    None without recoverable impacts). Below 0.05 the count is evidence that the cell falls
    short of the target; above, it is not: of 90 recoverable impacts one failure has 0.36,
    two 0.075, three 0.011. (Nor can 100 trials show a cell reaches it: that takes 598
    recoverable impacts without a failure, ``log 0.05 / log 0.995``.)"""
    if recoverable <= 0:
        return None
    if failures <= 0:
        return 1.0
    from scipy.stats import binom  # (only here: scipy.stats is a slow import)

    return float(binom.sf(failures - 1, recoverable, 1.0 - target))


def failure_rate_upper(failures: int, recoverable: int, confidence: float = 0.95) -> float | None:
    """The one-sided Clopper-Pearson upper confidence bound on the controller-failure rate
    of the recoverable impacts (None without any)."""
    if recoverable <= 0:
        return None
    if failures >= recoverable:
        return 1.0
    from scipy.stats import beta

    return float(beta.ppf(confidence, failures + 1, recoverable - failures))


def tabulate(table, shell_radius: float) -> list[dict]:
    """One row per (recovery, obstacle, speed, bank) from the campaign's trials table:
    trials, impacts, the three outcomes, recovered of recoverable, medians of the impact
    records; ``flyable``: the turn's radius is at least two shell radii (a tighter turn
    sweeps the shell across what it meets before the impact the cell is about)."""
    cols = {n: table.column(n).to_pylist() for n in table.column_names}
    groups: dict = {}
    for i in range(table.num_rows):
        key = (cols["recovery"][i], obstacle_label(cols["obstacle"][i]), float(cols["speed"][i]),
               float(cols["bank_deg"][i]))
        groups.setdefault(key, []).append(i)
    order = {r: k for k, r in enumerate(RECOVERIES)}
    rows = []
    for (rec, ob, sp, bank), idx in sorted(groups.items(), key=lambda g: (
            order.get(g[0][0], 9), g[0][1], g[0][2], g[0][3])):
        out = [cols["outcome"][i] for i in idx]
        n = {o: out.count(o) for o in OUTCOMES}
        impacts = len(idx) - n["no impact"]
        recoverable = n["recovered"] + n["controller failure"]

        def med(name, idx=idx):
            v = np.array([cols[name][i] for i in idx if cols["outcome"][i] != "no impact"
                          and cols[name][i] is not None], dtype=float)
            v = v[np.isfinite(v)]
            return float(np.median(v)) if v.size else None

        rows.append({
            "recovery": rec, "obstacle": ob, "speed": sp, "bank_deg": bank,
            "flyable": turn_radius(sp, bank) >= 2 * shell_radius,
            "trials": len(idx), "impacts": impacts, "recovered": n["recovered"],
            "unrecoverable": n["physically unrecoverable"],
            "controller_failures": n["controller failure"],
            "recoverable_rate": _rate(recoverable, impacts),
            "recovered_of_recoverable": _rate(n["recovered"], recoverable),
            "shortfall_p": shortfall_p_value(n["controller failure"], recoverable),
            "proved_unrecoverable": sum(1 for i in idx if cols["proved_unrecoverable"][i]),
            "bound_violations": sum(1 for i in idx if cols["outcome"][i] == "recovered"
                                    and cols["proved_unrecoverable"][i]),
            "median_bank_at_impact_deg": med("bank_at_impact_deg"),
            "median_altitude_lost": med("altitude_lost"),
            "median_peak_tilt_deg": med("peak_tilt_after_deg"),
            "median_peak_rate": med("peak_rate"),
            "median_saturation_time": med("saturation_time"),
            "median_settle_time": med("settle_time"),
            **{f"n_{c}": sum(1 for i in idx if cols["outcome"][i] != "no impact"
                             and cols["outcome_class"][i] == c) for c in OUTCOME_CLASSES},
        })
    return rows


def summarize(rows: list[dict], n_trials: int, wall_s: float, seed: int) -> dict:
    """``summary.json``: the default recovery's totals over the flyable cells at the top,
    the printed reflex's beside them (``printed_reflex``), per-controller totals and the
    worst cell, and every cell."""
    def totals(rec):
        rs = [r for r in rows if r["recovery"] == rec and r["flyable"]]
        imp = sum(r["impacts"] for r in rs)
        ok = sum(r["recovered"] for r in rs)
        fail = sum(r["controller_failures"] for r in rs)
        worst = min((r for r in rs if r["recovered_of_recoverable"] is not None),
                    key=lambda r: r["recovered_of_recoverable"], default=None)
        return {
            "trials": sum(r["trials"] for r in rs), "impacts": imp,
            "outcome_rates": {c: _rate(sum(r[f"n_{c}"] for r in rs), imp)
                              for c in OUTCOME_CLASSES},
            "recovered_of_recoverable": _rate(ok, ok + fail),
            "recoverable_rate": _rate(ok + fail, imp),
            "recovered_rate": _rate(ok, imp),
            "controller_failures": fail,
            "unrecoverable": sum(r["unrecoverable"] for r in rs),
            "proved_unrecoverable": sum(r["proved_unrecoverable"] for r in rs),
            "bound_violations": sum(r["bound_violations"] for r in rs),
            "cells": len(rs),
            "cells_at_995": sum(1 for r in rs if (r["recovered_of_recoverable"] or 0) >= TARGET
                                or r["recovered_of_recoverable"] is None),
            # cells whose failures are evidence (5 %, one-sided) of falling short of TARGET
            "cells_short_at_95": sum(1 for r in rs if r.get("shortfall_p") is not None
                                     and r["shortfall_p"] < 0.05),
            "failure_rate_upper_95": failure_rate_upper(fail, ok + fail),
            "worst_cell": None if worst is None else {
                k: worst[k] for k in ("obstacle", "speed", "bank_deg",
                                      "recovered_of_recoverable", "controller_failures")},
        }

    main = totals(RECOVERIES[0])
    return {
        "recovered_of_recoverable": main["recovered_of_recoverable"],
        "recoverable_rate": main["recoverable_rate"],
        "trials": n_trials,
        "printed_reflex": totals("paper"),
        "recovery": {rec: totals(rec) for rec in RECOVERIES},
        "not_flyable_cells": sorted({(r["speed"], r["bank_deg"]) for r in rows
                                     if not r["flyable"]}),
        "seed": seed,
        "wall_s": round(wall_s, 2),
        "cells": rows,
    }


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def markdown(rows: list[dict], summary: dict) -> str:
    """``envelope.md``: the totals of each controller, then per obstacle a speed x bank
    table of recovered-of-recoverable (%) with the counts of controller failures (C) and
    physically unrecoverable impacts (U)."""
    lines = ["# The impact envelope", "",
             ("Impacts out of a level coordinated turn (docs/envelope.md). Recovered of "
              "recoverable: of the impacts recovered (no ground contact in 3 s) or that a "
              "demonstration policy with perfect knowledge of the state recovers from, the "
              "share recovered; C: controller failures, U: impacts no demonstration policy "
              "recovers (in brackets in the totals: those the lower bound proves "
              "unrecoverable); flyable cells only (turn radius >= 2 shell radii). Cells "
              "short at 95 %: cells whose controller failures are evidence, in a one-sided "
              "exact binomial test at 5 %, that fewer than 99.5 % of their recoverable "
              "impacts are recovered (with 100 trials a cell short by one failure is not); "
              "failure rate: the Clopper-Pearson 95 % upper bound on the controller "
              "failures' share of all the recoverable impacts."), "",
             ("| recovery | trials | recovered of recoverable | recoverable | recovered | "
              "controller failures | unrecoverable (proved) | cells >= 99.5 % | "
              "cells short at 95 % | failure rate (95 % upper) | bound violations |"),
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for rec, t in summary["recovery"].items():
        lines.append(f"| {rec} | {t['trials']} | {_pct(t['recovered_of_recoverable'])} % | "
                     f"{_pct(t['recoverable_rate'])} % | {_pct(t['recovered_rate'])} % | "
                     f"{t['controller_failures']} | {t['unrecoverable']} "
                     f"({t['proved_unrecoverable']}) | "
                     f"{t['cells_at_995']} / {t['cells']} | {t['cells_short_at_95']} | "
                     f"{_pct(t['failure_rate_upper_95'])} % | {t['bound_violations']} |")
    lines += ["", "What the impacts became at the end of the window (outcome classes, "
              "docs/metrics.md; flyable cells, % of impacts):", "",
              "| recovery | " + " | ".join(OUTCOME_CLASSES) + " |",
              "|---|" + "---|" * len(OUTCOME_CLASSES)]
    for rec, t in summary["recovery"].items():
        lines.append(f"| {rec} | " + " | ".join(f"{_pct(t['outcome_rates'][c])}"
                                                 for c in OUTCOME_CLASSES) + " |")
    banks = sorted({r["bank_deg"] for r in rows})
    for rec in RECOVERIES:
        for ob in sorted({r["obstacle"] for r in rows if r["recovery"] == rec}):
            lines += ["", f"## {rec}: {ob}", "",
                      "| speed (m/s) | " + " | ".join(f"bank {b:g} deg" for b in banks) + " |",
                      "|---|" + "---|" * len(banks)]
            for sp in sorted({r["speed"] for r in rows if r["recovery"] == rec}):
                cells = []
                for bank in banks:
                    r = next((r for r in rows if r["recovery"] == rec and r["obstacle"] == ob
                              and r["speed"] == sp and r["bank_deg"] == bank), None)
                    if r is None:
                        cells.append("")
                    elif not r["flyable"]:
                        cells.append("not flyable")
                    else:
                        cells.append(f"{_pct(r['recovered_of_recoverable'])} "
                                     f"(C {r['controller_failures']}, U {r['unrecoverable']})")
                lines.append(f"| {sp:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_envelope(out_dir, trials: int | None = None, workers: int | None = None,
                 campaign=None, progress: Progress | None = None) -> tuple[list[dict], dict]:
    """Run the envelope campaign (or ``campaign``) into ``out_dir``; write
    ``envelope.csv``, ``envelope.md`` and ``summary.json``; return ``(rows, summary)``."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    camp = load_campaign(campaign or DEFAULT_CAMPAIGN)
    missing = [c for c in GRID_COLUMNS if c not in {g.name for g in camp.grid}]
    if missing:
        raise ConfigError(f"{camp.path}: grid: the impact envelope needs the columns "
                          f"{list(GRID_COLUMNS)}; missing {missing}")
    result = execute(camp, out, trials=trials, workers=workers, progress=progress)
    require_current_columns(result.table, out)
    if "core_touched" not in result.table.column_names:  # parts from before the core counted
        raise ConfigError(f"{out}: its trials were written by an older version (no "
                          f"core_touched); run into a new folder")
    shell = scenario_from_dict(dict(camp.scenario_doc)).vehicle.shell_radius
    rows = tabulate(result.table, shell)
    n = trials if trials is not None else camp.trials
    summary = summarize(rows, n * len(camp.cells), time.perf_counter() - t0, camp.seed)
    store.write_csv(out / "envelope.csv", rows)
    (out / "envelope.md").write_text(markdown(rows, summary), encoding="utf-8")
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return rows, summary
