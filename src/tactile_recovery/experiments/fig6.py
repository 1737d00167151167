"""Figure 6 (and the prototype's Figure 8): path recovery Monte Carlo, with both field models.

:func:`run_scenario` flies ``scenarios/fig6-ellipse.toml``, ``fig6-concave.toml`` or
``fig8-prototype.toml`` (``trials`` trials, default 100) with the scenario's own field model
(``field.model``, the clearance field by default) or, with ``model="paper"``, the same
scenario, seed and trials with the paper's field (Eqs. 12-18 as printed,
:func:`model_variant`). :func:`write_outputs` writes up all of them. With the plots
:func:`tactile_recovery.reproduce.reproduce_fig6` adds (:mod:`~tactile_recovery.viz.paths`),
the folder holds:

* ``trials.parquet`` -- one row per trial and model (columns ``scenario``, ``model``):
  success (no ground contact, the trial ran to its end and the path was completed),
  collisions in all, per lap and with obstacles the field already knew, time to complete,
  RMS path deviation after the last collision
  (:func:`~tactile_recovery.experiments.metrics.path_summaries`);
* ``<scenario>/log.npz`` -- every trial's log with the scenario's own model,
  ``<scenario>/paper/log.npz`` with the paper's (``SimLog.load``);
* ``<scenario>_flights.png`` -- every flight over the path and the obstacles, top view (and
  for an open path a side view, which shows a trap escaped over), one panel per model; ``<scenario>_field.png`` -- the field (streamlines and arrows) with the
  known points of the trial that learnt most, the clearance model's barrier and pass
  distance drawn around them, one panel per model; ``<scenario>_clearance.png`` -- the
  closest approach of the vehicle's centre to each known point after it became known
  (:func:`closest_approaches`), both models; ``fig8-prototype_passes.png`` -- the passes at
  the cube, coloured by lap (:func:`pass_pattern`);
* ``fig6.md`` -- the figures per scenario and model beside the paper's outcome, the
  clearance kept and, for an ellipse blocked by one obstacle, the side of each pass;
* ``summary.json`` -- ``{"scenarios": {name: {"success_rate": r, "recollision_free_rate": r,
  "trials": n, "model": m, ..., "clearance_kept": {...}, "pass_pattern": [...]}},
  "paper_model": {"scenarios": {name: {...the same keys...}}}, "wall_s": s}``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from .bundled import scenario_path
from .metrics import alive_rows, finite_mean, json_safe, path_batch_summary, path_records
from .scenario import load_scenario

SCENARIOS = ("fig6-ellipse", "fig6-concave", "fig8-prototype")
#: The field model every scenario is flown with besides its own.
PAPER_MODEL = "paper"
PAPER = {
    "fig6-ellipse": "all 100 trials recover; later passes avoid the known obstacles",
    "fig6-concave": "all 100 trials recover; contacts collect until the vehicle escapes "
                    "over the trap and returns to the path",
    "fig8-prototype": "one flight: collides on the first pass, recovers, avoids the cube on "
                      "the next pass",
}
#: The paper's Figure 8: after the hit the prototype goes round the cube on the inside of
#: the ellipse, on the next pass it keeps outside.
PAPER_PATTERN = "inside of the ellipse after the hit, outside on the next pass"


def _write_parquet(rows: list[dict], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    first = ("scenario", "model")
    cols = sorted({k for r in rows for k in r},
                  key=lambda k: (first.index(k) if k in first else len(first), k))
    table = pa.table({k: [r.get(k) for r in rows] for k in cols})
    tmp = path.with_suffix(".tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)


# --- the scenarios and their paper-model variants -----------------------------------------
def load_path_scenario(name_or_path):
    """A bundled scenario's name or a file -> its :class:`Scenario`; a path scenario only."""
    p = scenario_path(name_or_path)
    sc = load_scenario(p)
    if sc.reference.get("type") != "path":
        from ..errors import ConfigError

        raise ConfigError(f"{p}: reference.type: reproduce fig6 needs a path scenario")
    return sc


def model_variant(sc, model: str):
    """``sc`` with ``field.model = model`` (everything else, the seed included, the same)."""
    if sc.field_params.model == model:
        return sc
    return dataclasses.replace(sc, field_params=dataclasses.replace(sc.field_params,
                                                                    model=model))


def log_path(out: Path, name: str, own: bool = True, model: str = PAPER_MODEL) -> Path:
    """Where a scenario's log goes: ``<name>/log.npz`` with its own model, else
    ``<name>/<model>/log.npz``."""
    return Path(out) / name / "log.npz" if own else Path(out) / name / model / "log.npz"


def run_scenario(name_or_path, out: Path, trials: int | None = None, model: str | None = None):
    """Fly one path scenario (with field model ``model``; ``None``: the scenario's own) and
    save its log (:func:`log_path`); returns (scenario, log, records, summary).

    The records and the summary name the model (``"model"``)."""
    sc0 = load_path_scenario(name_or_path)
    sc = sc0 if model is None else model_variant(sc0, model)
    own = sc.field_params.model == sc0.field_params.model
    n = trials or 100
    log = sc.run(n)
    recs = path_records(log, sc)
    for r in recs:
        r["scenario"] = sc.name
        r["model"] = sc.field_params.model
    dest = log_path(out, sc.name, own, sc.field_params.model)
    dest.parent.mkdir(parents=True, exist_ok=True)
    log.save(dest)
    laps = int(sc.reference.get("laps", 1))
    summary = {
        "model": sc.field_params.model,
        "trials": n,
        **path_batch_summary(log, sc, recs, per_trial=False),  # the rates, as run's
        "seed": sc.seed,
        "clearance_kept": clearance_summary(closest_approaches(log), sc),
        "pass_pattern": (pattern_table(pass_pattern(log, sc.path), laps)
                         if blocked_ellipse(sc) else None),
    }
    return sc, log, recs, summary


# --- the clearance kept ----------------------------------------------------------------------
def learnt_times(log, b: int) -> np.ndarray:
    """``(n_known[b],)`` when each known point of trial ``b`` joined the field: the end
    (``t_end``) of the settled reflex whose contact location it is. The simulator learns
    the location of every settled reflex in order, so known point ``i`` is the ``i``-th
    settled reflex's; each point is matched by its location (a point no settled reflex
    located was given before the flight: 0)."""
    k = int(log.n_known[b])
    ev = log.reflex_events[b]
    n_ev = min(int(log.n_reflex_events[b]), ev.shape[0])
    settled = [e for e in range(n_ev) if ev[e]["outcome"] == 1.0]
    out = np.zeros(k)
    j = 0  # the next settled reflex
    for i in range(k):
        c = log.known_points[b, i]
        for e in range(j, len(settled)):
            if np.allclose(ev[settled[e]]["location"], c, rtol=0.0, atol=1e-9):
                out[i] = ev[settled[e]]["t_end"]
                j = e + 1
                break
    return out


def closest_approaches(log) -> list[dict]:
    """Per known point of every trial: ``{"trial", "point", "t_learnt", "distance"}``, the
    smallest distance of the vehicle's centre (``log.position``) to the point over the log
    rows from the moment it became known (:func:`learnt_times`) to the trial's end
    (``distance`` NaN when the trial ended before a row)."""
    out = []
    for b in range(log.n_trials):
        alive = alive_rows(log, b)
        t_learnt = learnt_times(log, b)
        for i, t in enumerate(t_learnt):
            rows = alive & (log.time >= t)
            c = log.known_points[b, i]
            d = (float(np.linalg.norm(log.position[rows, b] - c, axis=1).min())
                 if rows.any() else math.nan)
            out.append({"trial": b, "point": i, "t_learnt": float(t), "distance": d})
    return out


def clearance_summary(approaches: list[dict], sc) -> dict:
    """The closest approaches (:func:`closest_approaches`) against the shell radius and the
    clearance model's lengths (``FieldParams.lengths``)."""
    ln = sc.field_params.lengths(sc.vehicle, sc.controller)
    d = np.array([a["distance"] for a in approaches], dtype=float)
    d = d[np.isfinite(d)]
    shell = float(sc.vehicle.shell_radius)

    def share(mask):
        return float(np.mean(mask)) if d.size else math.nan

    return {"points": int(d.size), "shell_radius": shell, "clearance": ln["clearance"],
            "pass_distance": ln["pass_distance"],
            "min_distance": float(d.min()) if d.size else math.nan,
            "median_distance": float(np.median(d)) if d.size else math.nan,
            "below_shell_rate": share(d < shell), "below_clearance_rate": share(d < ln["clearance"])}


# --- Figure 8: the side of each pass at the obstacle ------------------------------------------
def blocked_ellipse(sc) -> bool:
    """An elliptical path with exactly one obstacle (Figure 8's cube)."""
    from ..planning.paths import Ellipse

    return isinstance(sc.path, Ellipse) and len(sc.obstacles) == 1


def _ellipse_frame(xy: np.ndarray, center, yaw_deg: float) -> np.ndarray:
    cy, sy = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    d = np.atleast_2d(np.asarray(xy, dtype=float))[:, :2] - np.asarray(center, dtype=float)[:2]
    return np.stack([cy * d[:, 0] + sy * d[:, 1], -sy * d[:, 0] + cy * d[:, 1]], axis=1)


def ellipse_radius(angle, semi_axes) -> np.ndarray:
    """The ellipse's distance from its centre at polar ``angle`` (its own frame)."""
    a, b = (float(x) for x in semi_axes)
    return a * b / np.hypot(b * np.cos(angle), a * np.sin(angle))


def pass_phase(position, target, center, semi_axes, yaw_deg: float = 0.0) -> np.ndarray:
    """Per row of ``position (T, 3)``: how many times round the ellipse (``center``,
    ``semi_axes``, ``yaw_deg``; flown counter-clockwise) from the start the trajectory's
    unwrapped polar angle is, counted so that ``k`` is the ``k``-th time it reaches the
    polar angle of ``target`` (so the rows of lap ``k`` at the target are those with the
    phase in ``[k - 0.5, k + 0.5)``)."""
    p = np.asarray(position, dtype=float).reshape(-1, 3)
    if not len(p):
        return np.zeros(0)
    q = _ellipse_frame(p, center, yaw_deg)
    phi = np.unwrap(np.arctan2(q[:, 1], q[:, 0]))
    qt = _ellipse_frame(np.asarray(target, dtype=float)[:2], center, yaw_deg)[0]
    first = phi[0] + np.mod(math.atan2(qt[1], qt[0]) - phi[0], 2 * math.pi)
    return (phi - first) / (2 * math.pi) + 1.0


def passes(position, target, center, semi_axes, yaw_deg: float = 0.0, time=None) -> list[dict]:
    """The passes of a trajectory ``position (T, 3)`` at the polar angle of ``target`` about
    an ellipse (``center``, ``semi_axes``, ``yaw_deg``: the path, flown counter-clockwise).

    Pass ``k`` (``lap = k``, from 1) is the first moment the trajectory's unwrapped polar
    angle reaches the target's angle for the ``k``-th time counting from the start
    (:func:`pass_phase` reaches ``k``; a reflex's back-off, which turns the angle back, is no
    new pass). Per pass: ``lap``, ``time`` (with ``time``; else the fractional row),
    ``position`` (interpolated), ``offset`` -- the centre's distance from the ellipse's
    centre minus the ellipse's at that angle (< 0 inside, > 0 outside) -- and ``side``
    ("inside" / "outside")."""
    p = np.asarray(position, dtype=float).reshape(-1, 3)
    phase = pass_phase(p, target, center, semi_axes, yaw_deg)
    if not len(p):
        return []
    q = _ellipse_frame(p, center, yaw_deg)
    qt = _ellipse_frame(np.asarray(target, dtype=float)[:2], center, yaw_deg)[0]
    angle = math.atan2(qt[1], qt[0])
    t = np.arange(len(p), dtype=float) if time is None else np.asarray(time, dtype=float)
    out = []
    for k in range(1, int(np.floor(phase.max())) + 1):
        i = int(np.flatnonzero(phase >= k)[0])
        f = 0.0 if i == 0 else (k - phase[i - 1]) / (phase[i] - phase[i - 1])
        j = max(i - 1, 0)
        pos = p[j] + f * (p[i] - p[j])
        qq = q[j] + f * (q[i] - q[j])
        offset = float(np.hypot(qq[0], qq[1]) - ellipse_radius(angle, semi_axes))
        out.append({"lap": k, "time": float(t[j] + f * (t[i] - t[j])),
                    "position": pos.tolist(), "offset": offset,
                    "side": "outside" if offset > 0 else "inside"})
    return out


def _prim_top(kind: int, centre, R, dims) -> float:
    """The highest point of one packed primitive."""
    from ..world.sdf import KIND_BOX, KIND_CYLINDER, KIND_SPHERE

    if kind == KIND_BOX:
        return float(centre[2] + np.abs(R[2]) @ dims)
    if kind == KIND_CYLINDER:
        az = abs(float(R[2, 2]))
        return float(centre[2] + az * dims[1] + dims[0] * math.sqrt(max(0.0, 1.0 - az * az)))
    if kind == KIND_SPHERE:
        return float(centre[2] + dims[0])
    return math.inf  # a half-space


def obstacle_box(log, b: int, obstacle: int = 0):
    """``(centre, top)`` of obstacle ``obstacle`` (not counting the ground) of trial ``b``:
    the mean of its primitives' centres and the height of its highest point."""
    from ..world.sdf import KIND_NONE

    pk = log.packed_world()
    kinds, groups, prims = (a[b] if a.shape[0] > 1 else a[0]
                            for a in (pk.kinds, pk.groups, pk.prims))
    group = obstacle + (1 if pk.ground_group >= 0 else 0)
    sel = np.flatnonzero((groups == group) & (kinds != KIND_NONE))
    if not sel.size:
        raise ValueError(f"trial {b} has no obstacle {obstacle}")
    centre = prims[sel, 0:3].mean(axis=0)
    top = max(_prim_top(int(kinds[j]), prims[j, 0:3], prims[j, 3:12].reshape(3, 3),
                        prims[j, 12:15]) for j in sel)
    return centre, top


def pass_pattern(log, path, obstacle: int = 0) -> list[dict]:
    """Every trial's passes (:func:`passes`) at obstacle ``obstacle`` about the ellipse
    ``path`` (a :class:`~tactile_recovery.planning.paths.Ellipse`), over the rows before the
    trial ended; each pass also has ``trial`` and ``above`` (the centre higher than the
    obstacle's top)."""
    out = []
    for b in range(log.n_trials):
        alive = alive_rows(log, b)
        centre, top = obstacle_box(log, b, obstacle)
        for ps in passes(log.position[alive, b], centre, path.center, path.semi_axes,
                         path.yaw_deg, log.time[alive]):
            ps["trial"] = b
            ps["above"] = bool(ps["position"][2] > top)
            out.append(ps)
    return out


def pattern_table(pattern: list[dict], laps: int) -> list[dict]:
    """Per lap ``1 .. laps`` (and any further pass): the trials passing the obstacle, the
    share inside and outside, the mean offset and the share above the obstacle."""
    rows = []
    last = max([laps] + [p["lap"] for p in pattern])
    for lap in range(1, last + 1):
        ps = [p for p in pattern if p["lap"] == lap]
        n = len(ps)
        rows.append({"lap": lap, "passes": n,
                     "inside_rate": float(np.mean([p["side"] == "inside" for p in ps]))
                     if n else math.nan,
                     "outside_rate": float(np.mean([p["side"] == "outside" for p in ps]))
                     if n else math.nan,
                     "mean_offset": finite_mean([p["offset"] for p in ps]),
                     "above_rate": float(np.mean([p["above"] for p in ps])) if n else math.nan})
    return rows


# --- write-up --------------------------------------------------------------------------------
def _pct(x) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.0f} %"


def _num(x, fmt: str = ".2f") -> str:
    return "n/a" if x is None or not np.isfinite(x) else format(x, fmt)


def _variants(name: str, per: dict, paper: dict | None) -> list[tuple[str, dict]]:
    """``(model, summary)`` of scenario ``name``: its own model's, then the paper's."""
    out = [(per[name].get("model", "own"), per[name])]
    if paper and name in paper and paper[name] is not per[name]:
        out.append((paper[name].get("model", PAPER_MODEL), paper[name]))
    return out


def _model_rows(name: str, models: list[tuple[str, dict]]) -> list[str]:
    out = []
    for k, (label, s) in enumerate(models):
        c = s.get("clearance_kept") or {}
        out.append(
            f"| {name} | {label} | {s['trials']} | {_pct(s['success_rate'])} | "
            f"{_pct(s['no_ground_contact_rate'])} | {_pct(s['path_completed_rate'])} | "
            f"{_pct(s['recollision_free_rate'])} | "
            + ", ".join(_num(x) for x in s["mean_collisions_per_lap"])
            + f" | {_num(s['mean_time_to_complete'], '.1f')} | "
            f"{_num(s['mean_rms_deviation_after_last_collision'])} | "
            f"{_num(c.get('min_distance', math.nan))} / "
            f"{_num(c.get('median_distance', math.nan))} | "
            f"{PAPER.get(name, '') if k == 0 else '(as above)'} |")
    return out


def write_outputs(rows: list[dict], per: dict, out: Path, t0: float,
                  paper: dict | None = None) -> dict:
    """Write ``trials.parquet`` (``rows``: every scenario's records, both models), ``fig6.md``
    and ``summary.json`` (``per``: each scenario's summary with its own model, ``paper``:
    with the paper's model) into ``out``, with the wall time since ``t0``
    (``time.perf_counter()``); returns the summary."""
    _write_parquet(rows, out / "trials.parquet")
    wall = time.perf_counter() - t0
    summary = {"scenarios": per}
    if paper is not None:
        summary["paper_model"] = {"scenarios": paper}
    summary["wall_s"] = round(wall, 2)
    lines = ["# Figure 6 / Figure 8: path recovery", "",
             "Each scenario flown twice, same seed and trials: with its own field model "
             "(`field.model`; the default `clearance`, docs/field.md) and with the paper's "
             "(`paper`, Eqs. 12-18 as printed).", "",
             "| scenario | field model | trials | success | no ground contact | path completed | "
             "recollision-free | collisions per lap | time to complete [s] | RMS deviation "
             "after last collision [m] | closest approach to a known point, min / median [m] "
             "| paper |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in per:
        lines += _model_rows(name, _variants(name, per, paper))
    lines += ["", "Success: no vertex touched the ground, the trial ran to its end and the path "
              "was completed (all laps of a closed path, the end of an open one). "
              "Recollision-free: no collision with an obstacle whose contact point the field "
              "already knew. Means over trials; time to complete over the trials that "
              "completed. Closest approach: of the vehicle's centre to each known point, "
              "after the point became known (the end of the reflex that located it); "
              "`<scenario>_clearance.png` has their histograms."]
    # the clearance kept
    lines += ["", "## Clearance kept", "",
              "| scenario | field model | known points | below shell radius | below clearance "
              "| shell radius / clearance / pass distance [m] |", "|---|---|---|---|---|---|"]
    for name in per:
        for label, m in _variants(name, per, paper):
            c = m.get("clearance_kept")
            if not c:
                continue
            lines.append(f"| {name} | {label} | {c['points']} | {_pct(c['below_shell_rate'])} | "
                         f"{_pct(c['below_clearance_rate'])} | {c['shell_radius']:.2f} / "
                         f"{c['clearance']:.2f} / {c['pass_distance']:.2f} |")
    lines += ["", "Below shell radius: the centre came closer to the known point than the "
              "shell's radius, so the shell touched it again. The clearance and pass distance "
              "are the clearance model's (`FieldParams.lengths`); the paper's field has no "
              "such lengths and is measured against the same ones."]
    # the side of each pass (Figure 8)
    for name, s in per.items():
        if not s.get("pass_pattern"):
            continue
        lines += ["", f"## {name}: the side of each pass at the obstacle", "",
                  f"Paper: {PAPER_PATTERN}. Side: the sign of the vehicle centre's radial "
                  "offset from the ellipse where it passes the obstacle's polar angle about "
                  "the ellipse's centre (lap k: the k-th time it gets there); above: the "
                  "centre higher than the obstacle's top.", "",
                  "| field model | lap | trials passing | inside | outside | mean radial offset "
                  "[m] | above the obstacle |", "|---|---|---|---|---|---|---|"]
        for label, m in _variants(name, per, paper):
            for r in m.get("pass_pattern") or []:
                lines.append(f"| {label} | {r['lap']} | {r['passes']} of {m['trials']} | "
                             f"{_pct(r['inside_rate'])} | {_pct(r['outside_rate'])} | "
                             f"{_num(r['mean_offset'])} | {_pct(r['above_rate'])} |")
    lines += ["", f"Wall time {wall:.1f} s."]
    (out / "fig6.md").write_text("\n".join(lines) + "\n")
    summary = json_safe(summary)  # NaN (no trial completed) -> null: strict JSON
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary
