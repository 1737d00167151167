"""Per-trial metrics of a :class:`~tactile_recovery.simulation.SimLog` (for summary.json)."""

from __future__ import annotations

import math

import numpy as np

from ..contact.model import contact_rows
from ..math3d import rotmat, tilt_angle
from ..simulation.faults import FAULT_KINDS
from ..simulation.loop import STATUS_NAMES
from ..vehicle.dynamics import POS, QUAT, VEL


def vertex_heights(log, vertices: np.ndarray) -> np.ndarray:
    """World z of every shell vertex, ``(T, B, V)``."""
    R = rotmat(log.quaternion)  # (T, B, 3, 3)
    return log.position[..., 2:3] + np.einsum("tbj,vj->tbv", R[..., 2, :], vertices)


def alive_mask(time, t_end) -> np.ndarray:
    """``(T,)`` mask of the log rows at ``time`` before a trial's end ``t_end`` (row 0
    always); ``time (T, 1)`` and ``t_end (B,)`` give every trial's, ``(T, B)``."""
    m = np.asarray(time, dtype=float) < t_end - 1e-12
    m[0] = True
    return m


def alive_rows(log, b: int) -> np.ndarray:
    """``(T,)`` mask of the log rows before trial ``b`` ended (row 0 always)."""
    return alive_mask(log.time, log.t_end[b])


def contact_row_masks(log, b: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(core, obstacle)``: :func:`core_contact_rows` and :func:`obstacle_contact_rows` of
    ``log`` (``(T, B)``, or ``(T,)`` for trial ``b``) in one pass over its rows."""
    force, vforce, flags = log.contact_force, log.vertex_force, log.contact_flags
    if b is not None:
        force, vforce, flags = force[:, b:b + 1], vforce[:, b:b + 1], flags[:, b:b + 1]
    core = np.empty(force.shape[:2], dtype=bool)
    obstacle = np.empty(force.shape[:2], dtype=bool)
    contact_rows(np.ascontiguousarray(force, dtype=float),
                 np.ascontiguousarray(vforce, dtype=float), np.ascontiguousarray(flags),
                 core, obstacle)
    return (core, obstacle) if b is None else (core[:, 0], obstacle[:, 0])


def core_contact_rows(log, b: int | None = None) -> np.ndarray:
    """(T, B) bool (``(T,)`` for trial ``b`` alone): log rows in which the vehicle's core
    (``vehicle.core_radius``) touched something (:func:`~..contact.model.core_touched`: the
    row's contact force less the sum of its vertices' forces; the core has no dome, so it is
    in no contact flag)."""
    return contact_row_masks(log, b)[0]


def obstacle_contact_rows(log, b: int | None = None) -> np.ndarray:
    """(T, B) bool (``(T,)`` for trial ``b``): log rows of obstacle contact -- a vertex's
    flag 1, or the core's touch (:func:`~..contact.model.obstacle_touched`, the rule the
    simulator's ``sim.window_after_contact`` reads too). Every metric of obstacle contact
    reads this."""
    return contact_row_masks(log, b)[1]


def _first(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


#: "Hovering again" (our stricter success criterion): final speed and tilt below these.
HOVER_SPEED = 0.3
HOVER_TILT_DEG = 10.0
#: The velocity-estimate error is read this long after the first obstacle contact, s.
ESTIMATE_ERROR_DELAY = 0.020
#: The window after the impact over which the median velocity-estimate error is taken, s.
ESTIMATE_ERROR_WINDOW = 0.100
#: The estimate has re-converged once its velocity error stays below this, m/s.
ESTIMATE_CONVERGED = 0.5

# --- outcome classes ----------------------------------------------------------------------
#: What became of an impact trial, in the order the rules are tried (docs/metrics.md):
#:
#: * ``non_finite`` -- the state left the floats (a simulator failure, never expected);
#: * ``flipped``, ``slid_down``, ``fell_upright`` -- a vertex touched the ground: tilted past
#:   :data:`FLIP_TILT_DEG` at any time before it did (the thrust no longer held it up); else still
#:   touching the obstacle within :data:`SLIDE_WINDOW` of the ground contact (it came down
#:   along the obstacle); else it lost the height upright (too little thrust or too late);
#: * ``out_of_bounds`` -- it left the scenario's bounds;
#: * ``pinned`` -- airborne at the end but touching the obstacle within the last
#:   :data:`PINNED_WINDOW` of the window: pressed against it, not recovered from it;
#: * ``recovered`` -- clear of the obstacle and hovering (speed < :data:`HOVER_SPEED`, tilt
#:   < :data:`HOVER_TILT_DEG`) at the end;
#: * ``unsettled`` -- clear and airborne, but still moving or tilted at the end.
OUTCOMES = ("recovered", "unsettled", "pinned", "fell_upright", "slid_down", "flipped",
            "out_of_bounds", "non_finite")
#: The classes as a reader reads them (plots, tables).
OUTCOME_LABELS = {"recovered": "recovered (hovering clear)", "unsettled": "airborne, not settled",
                  "pinned": "pinned to the obstacle", "fell_upright": "fell upright",
                  "slid_down": "fell: slid down the obstacle", "flipped": "fell: flipped",
                  "out_of_bounds": "out of bounds", "non_finite": "non-finite state"}
#: An obstacle contact this close to the end of the window classes an airborne trial pinned, s.
PINNED_WINDOW = 0.5
#: A fall with the tilt beyond this before the ground contact is a flip, deg.
FLIP_TILT_DEG = 90.0
#: A fall still touching the obstacle this close before the ground contact slid down it, s.
SLIDE_WINDOW = 0.2


def outcome_class(time, t_end: float, status: str, obstacle, ground, tilt_deg,
                  final_speed: float, final_tilt_deg: float) -> str:
    """The :data:`OUTCOMES` class of one trial from its log rows: ``time (T,)``, the trial's
    end time and final status (:data:`~tactile_recovery.simulation.STATUS_NAMES`),
    ``obstacle (T,)`` and ``ground (T,)`` (some vertex touching an obstacle / the ground in
    the row), ``tilt_deg (T,)``, and the final speed and tilt."""
    time = np.asarray(time, dtype=float)
    obstacle, ground = np.asarray(obstacle, dtype=bool), np.asarray(ground, dtype=bool)
    tilt_deg = np.asarray(tilt_deg, dtype=float)
    if status == "non_finite":
        return "non_finite"
    alive = alive_mask(time, t_end)
    # the rows the trial lived, and a row starting exactly at its end (the final state)
    reached = alive | (time <= t_end + 1e-12)
    touched = ground & reached
    if status == "ground_contact" or touched.any():
        k = int(np.flatnonzero(touched)[0]) if touched.any() else int(np.flatnonzero(reached)[-1])
        t_ground = time[k]
        before = reached & (time <= t_ground + 1e-12)
        if np.nanmax(tilt_deg[before]) > FLIP_TILT_DEG:
            return "flipped"
        if (obstacle & before & (time >= t_ground - SLIDE_WINDOW - 1e-12)).any():
            return "slid_down"
        return "fell_upright"
    if status == "out_of_bounds":
        return "out_of_bounds"
    if (obstacle & alive & (time >= t_end - PINNED_WINDOW - 1e-12)).any():
        return "pinned"
    if final_speed < HOVER_SPEED and final_tilt_deg < HOVER_TILT_DEG:
        return "recovered"
    return "unsettled"


def estimate_recovery(time, error, t_impact: float, alive) -> tuple[float, float]:
    """After an impact at ``t_impact``: the median velocity-estimate error ``error (T,)``
    over the :data:`ESTIMATE_ERROR_WINDOW` that follows (rows of ``alive``), and the time
    from the impact until it stays below :data:`ESTIMATE_CONVERGED` for the rest of the
    trial (0 if it never exceeded it; infinite if it still did in the trial's last row: not
    re-converged while the trial lasted; a NaN error counts as not converged)."""
    time, error = np.asarray(time, dtype=float), np.asarray(error, dtype=float)
    after = np.asarray(alive, dtype=bool) & (time >= t_impact - 1e-12)
    if not after.any():
        return math.nan, math.nan
    window = after & (time <= t_impact + ESTIMATE_ERROR_WINDOW + 1e-12)
    median = float(np.median(error[window]))
    rows = np.flatnonzero(after)
    over = rows[~(error[rows] <= ESTIMATE_CONVERGED)]  # a NaN error is not converged
    if not over.size:
        return median, 0.0
    if over[-1] == rows[-1]:
        return median, math.inf
    nxt = rows[np.searchsorted(rows, over[-1]) + 1]
    return median, float(time[nxt] - t_impact)


def trial_summaries(log, vertices: np.ndarray) -> list[dict]:
    """One dict per trial: status, end time, first obstacle contact, impact speed, peak
    contact force, lowest centre and vertex height, peak tilt and speed, the two success
    criteria (the paper's: no ground contact; ours: hovering again at the end), the first
    reflex's recovery time, the velocity-estimate error 20 ms after the impact, its median
    over the 100 ms after it and the time it took to re-converge (:func:`estimate_recovery`),
    and the trial's outcome class (:func:`outcome_class`)."""
    out = []
    dt_log = log.time[1] - log.time[0] if log.time.size > 1 else 0.0
    # the batch's (T, B) columns and each trial's extremes over its rows, once for the batch
    # (taken trial by trial they cost about as much again as the rest of this function)
    alive_all = alive_mask(np.asarray(log.time, dtype=float)[:, None], log.t_end)
    tilt = np.degrees(tilt_angle(log.quaternion))
    speed = np.linalg.norm(log.velocity, axis=-1)
    on_obstacle = obstacle_contact_rows(log)
    on_ground = (log.contact_flags == 2).any(axis=2)
    v_error = np.linalg.norm(log.est_velocity - log.velocity, axis=-1)

    def peak(x, sign=1.0):  # the largest (sign -1: the smallest) of each trial's rows
        return sign * np.where(alive_all, sign * x, -np.inf).max(axis=0)

    peak_force = peak(np.linalg.norm(log.contact_force, axis=-1))
    min_height = peak(log.position[..., 2], -1.0)
    min_vertex = peak(vertex_heights(log, vertices).min(axis=2), -1.0)
    max_tilt, max_speed = peak(tilt), peak(speed)
    grounded = (on_ground & alive_all).any(axis=0)
    for b in range(log.n_trials):
        alive = alive_all[:, b]
        obstacle = on_obstacle[:, b] & alive
        k = _first(obstacle)
        rec = {
            "trial": b,
            "status": STATUS_NAMES[int(log.status[b])],
            "t_end": float(log.t_end[b]),
            "first_contact_time": None if k is None else float(log.time[k]),
            "first_contact_vertices": [] if k is None else
            np.flatnonzero(log.contact_flags[k, b] == 1).tolist(),
            "impact_speed": None if k is None else float(speed[max(k - 1, 0), b]),
            "contact_steps": int(obstacle.sum()),
            "peak_contact_force": float(peak_force[b]),
            "min_height": float(min_height[b]),
            "min_vertex_height": float(min_vertex[b]),
            "max_tilt_deg": float(max_tilt[b]),
            "max_speed": float(max_speed[b]),
            "final_position": log.final_state[b, POS].tolist(),
            "final_speed": float(np.linalg.norm(log.final_state[b, VEL])),
            "final_tilt_deg": float(np.degrees(tilt_angle(log.final_state[b, QUAT]))),
        }
        # the paper's criterion: no vertex touched the ground (and the trial ran to its end)
        rec["success_paper"] = bool(rec["status"] == "completed"
                                    and not grounded[b])
        rec["outcome_class"] = outcome_class(log.time, rec["t_end"], rec["status"],
                                             on_obstacle[:, b], on_ground[:, b], tilt[:, b],
                                             rec["final_speed"], rec["final_tilt_deg"])
        # ours: recovered -- hovering again at the end, clear of the obstacle
        rec["success_hover"] = bool(rec["success_paper"] and rec["outcome_class"] == "recovered")
        n_ev = int(log.n_reflex_events[b])
        ev = log.reflex_events[b, 0]
        rec["n_reflex"] = n_ev
        rec["recovery_time"] = (float(ev["t_end"] - ev["t"]) if n_ev and np.isfinite(ev["t_end"])
                                else None)
        j = None if k is None or dt_log == 0 else k + int(round(ESTIMATE_ERROR_DELAY / dt_log))
        rec["velocity_error_after_impact"] = (
            float(np.linalg.norm(log.est_velocity[j, b] - log.velocity[j, b]))
            if j is not None and j < len(log.time) and alive[j] else None)
        med, settle = ((math.nan, math.nan) if k is None else estimate_recovery(
            log.time, v_error[:, b], log.time[k], alive))
        # the faults injected and what the method did about them (simulation.faults)
        counts = log.fault_counts[b]  # per kind, none dropped (the event list keeps 64)
        rec["n_faults_injected"] = int(counts[:FAULT_KINDS.index("stuck_detected")].sum())
        for name in ("stuck_detected", "touch_rejected", "pose_rejected", "pose_reset"):
            rec[f"n_{name}"] = int(counts[FAULT_KINDS.index(name)])
        if log.fault_draws is not None:  # the severity each trial drew from a range
            for name in log.fault_draws.dtype.names:
                rec[f"fault.{name}"] = float(log.fault_draws[name][b])
        rec["velocity_error_window"] = None if not np.isfinite(med) else med
        rec["estimate_converged_time"] = None if np.isnan(settle) else settle
        out.append(rec)
    return out


def batch_summary(log, vertices: np.ndarray) -> dict:
    trials = trial_summaries(log, vertices)
    counts = {name: 0 for name in STATUS_NAMES[1:]}
    for t in trials:
        counts[t["status"]] = counts.get(t["status"], 0) + 1
    return {"n_trials": log.n_trials, "status_counts": counts, "trials": trials}


#: Columns of a campaign's trials that older versions did not write.
NEWER_COLUMNS = ("outcome_class", "velocity_error_window", "estimate_converged_time")


def require_current_columns(table, folder) -> None:
    """Refuse a trials table (of the campaign folder ``folder``) whose parts were written by
    a version without :data:`NEWER_COLUMNS` (a resumed folder mixes them): one
    :class:`~tactile_recovery.errors.ConfigError` naming the folder."""
    from ..errors import ConfigError

    old = [c for c in NEWER_COLUMNS if c not in table.column_names
           or (c == "outcome_class" and table.column(c).null_count)]
    if old:
        raise ConfigError(f"{folder}: its trials were written by an older version (no "
                          f"{', '.join(old)}); run into a new folder")


def campaign_records(log, scenario) -> list[dict]:
    """Flat per-trial records (scalars only) for a campaign's Parquet files.

    One dict per trial of ``log`` (run from ``scenario``); lists become counts or are
    dropped so every value is a bool, int, float or str.
    """
    if scenario.reference.get("type") == "path":
        return path_records(log, scenario)
    if scenario.reference.get("type") == "turn":  # the impact envelope's trials
        from .envelope import envelope_records

        return envelope_records(log, scenario)
    return [flat_record(rec) for rec in trial_summaries(log, scenario.vehicle.vertices)]


def flat_record(rec: dict) -> dict:
    """A :func:`trial_summaries` record with scalars only (a campaign's Parquet row): the
    touched vertices as "i,j", the final position as final_x/y/z, None as NaN."""
    flat = {k: v for k, v in rec.items() if not isinstance(v, list)}
    flat["first_contact_vertices"] = ",".join(str(i) for i in rec["first_contact_vertices"])
    flat["final_x"], flat["final_y"], flat["final_z"] = rec["final_position"]
    flat["first_contact_time"] = (np.nan if rec["first_contact_time"] is None
                                  else rec["first_contact_time"])
    for key in ("impact_speed", "recovery_time", "velocity_error_after_impact",
                "velocity_error_window", "estimate_converged_time"):
        flat[key] = np.nan if rec[key] is None else rec[key]
    return flat


# --- path-recovery trials (paper section 6.1.2, Figure 6) --------------------------------
#: Obstacle contacts closer together than this are one collision (bounces of one impact), s.
COLLISION_MERGE = 0.3
#: An open path is completed when the vehicle comes this close to its end, m.
ARRIVE_RADIUS = 0.25
#: Without any collision, the path deviation is measured after this settling time, s.
SETTLE_TIME = 3.0


def collision_onsets(log, b: int) -> np.ndarray:
    """Rows where trial ``b``'s collisions begin: runs of obstacle contact (any vertex, or
    the core: :func:`obstacle_contact_rows`), runs less than :data:`COLLISION_MERGE` apart
    merged into one."""
    alive = log.time < log.t_end[b] - 1e-12
    on = obstacle_contact_rows(log, b) & alive
    starts = np.flatnonzero(on & ~np.concatenate([[False], on[:-1]]))
    ends = np.flatnonzero(on & ~np.concatenate([on[1:], [False]]))
    dt = log.time[1] - log.time[0] if log.time.size > 1 else 1.0
    keep = []
    last_end = -np.inf
    for s, e in zip(starts, ends):
        if (s - last_end) * dt >= COLLISION_MERGE:
            keep.append(s)
        last_end = e
    return np.asarray(keep, dtype=int)


def _nearest_obstacle(packed, b: int, points: np.ndarray) -> int:
    """Index of trial ``b``'s obstacle (group) nearest to any of ``points (N, 3)``, ground
    excluded."""
    from ..world.sdf import query

    d, _, _ = query(packed, np.atleast_2d(points))
    d = d[b] if d.shape[0] > 1 else d[0]
    if packed.ground_group >= 0:
        d[:, packed.ground_group] = np.inf
    return int(np.argmin(d.min(axis=0)))


def _obstacle_touched(log, b: int, row: int, vertices: np.ndarray, packed) -> int:
    """The obstacle trial ``b``'s touching vertices (all if none) are nearest at ``row``."""
    R = rotmat(log.quaternion[row, b])
    pts = log.position[row, b] + vertices @ R.T
    touching = log.contact_flags[row, b] == 1
    return _nearest_obstacle(packed, b, pts[touching] if touching.any() else pts)


def path_progress(log, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row of trial ``b``: its true position's progress along the path -- laps
    (closed, unwrapped, counted from the start) or tau (open) -- and distance to the path."""
    from ..planning.field import TRACK_WINDOW, track_taus
    from ..planning.paths import packed_length

    # the nearest point tracked from row to row, so a path that crosses itself does not
    # count a jump to the other branch as progress: within TRACK_WINDOW of tau, or three
    # times the farthest the vehicle moved in one row (a low log rate), in tau
    path = np.ascontiguousarray(log.path[b])
    pts = np.ascontiguousarray(log.position[:, b])
    length = packed_length(path, 256)
    row_step = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).max()) if len(pts) > 1 else 0.0
    half = min(0.5, max(TRACK_WINDOW, 3.0 * row_step / max(length, 1e-9)))
    taus, dist = np.empty(len(pts)), np.empty(len(pts))
    track_taus(path, pts, half, max(16, int(np.ceil(320 * half))), 4, taus, dist)
    if log.path[b][1] != 0.0:  # closed: unwrap
        step = np.diff(taus)
        step -= np.round(step)
        return np.concatenate([[0.0], np.cumsum(step)]), dist
    return taus, dist


def path_summaries(log, vertices: np.ndarray, laps: int = 1) -> list[dict]:
    """One dict per trial of a path scenario: success (no ground contact, the trial ran to
    its end, the path completed: ``laps`` laps of a closed path, the end of an open one),
    collisions (in all, per lap, and with obstacles already known to the field at the
    time), time to complete, RMS deviation from the path after the last collision."""

    packed = log.packed_world()
    base = trial_summaries(log, vertices)
    out = []
    for b in range(log.n_trials):
        rec = base[b]
        alive = alive_rows(log, b)
        prog, dist = path_progress(log, b)
        closed = log.path[b][1] != 0.0
        if closed:
            done = np.flatnonzero((prog >= laps) & alive)
        else:
            end = log.path[b]
            from ..planning.paths import eval_many

            hh = np.empty((1, 3, 3))
            eval_many(end, np.array([1.0]), hh)
            done = np.flatnonzero((np.linalg.norm(log.position[:, b] - hh[0, 0], axis=1)
                                   < ARRIVE_RADIUS) & alive)
        rec["path_completed"] = bool(done.size)
        rec["time_to_complete"] = float(log.time[done[0]]) if done.size else None
        rec["laps_flown"] = float(prog[alive].max())
        rec["success"] = bool(rec["success_paper"] and rec["path_completed"])
        # collisions, which obstacle, and whether the field knew it already
        onsets = collision_onsets(log, b)
        ev = log.reflex_events[b]
        n_ev = min(int(log.n_reflex_events[b]), ev.shape[0])
        learned = []  # (time the point joined the field, obstacle)
        for e in range(n_ev):
            if ev[e]["outcome"] == 1.0:
                learned.append((ev[e]["t_end"], _nearest_obstacle(packed, b, ev[e]["location"])))
        per_lap = [0] * laps
        known_hits = 0
        for row in onsets:
            t = log.time[row]
            ob = _obstacle_touched(log, b, row, vertices, packed)
            if any(tl < t and o == ob for tl, o in learned):
                known_hits += 1
            lap = int(np.floor(prog[row])) if closed else 0
            if 0 <= lap < laps:
                per_lap[lap] += 1
        rec["collisions"] = int(onsets.size)
        rec["collisions_per_lap"] = per_lap
        rec["collisions_known"] = known_hits
        rec["recollision_free"] = known_hits == 0
        # RMS deviation after the last collision (its reflex's end), or after settling
        if onsets.size:
            t0 = log.time[onsets[-1]]
            ends = [ev[e]["t_end"] for e in range(n_ev)
                    if np.isfinite(ev[e]["t_end"]) and ev[e]["t"] >= t0 - 0.5]
            t0 = max(ends) if ends else t0
        else:
            t0 = SETTLE_TIME
        sel = alive & (log.time >= t0)
        rec["rms_deviation_after_last_collision"] = (
            float(np.sqrt(np.mean(dist[sel] ** 2))) if sel.any() else None)
        rec["max_deviation"] = float(dist[alive].max())
        out.append(rec)
    return out


def path_records(log, scenario) -> list[dict]:
    """Flat records of :func:`path_summaries` for a campaign's Parquet files."""
    laps = int(scenario.reference.get("laps", 1))
    out = []
    for rec in path_summaries(log, scenario.vehicle.vertices, laps):
        flat = flat_record(rec)
        for i, n in enumerate(rec["collisions_per_lap"]):
            flat[f"collisions_lap{i + 1}"] = n
        for key in ("time_to_complete", "rms_deviation_after_last_collision"):
            flat[key] = np.nan if rec[key] is None else rec[key]
        out.append(flat)
    return out


#: The per-trial keys of :func:`path_batch_summary` (besides ``collisions_lap1..laps``).
PATH_TRIAL_KEYS = ("trial", "success", "success_paper", "path_completed", "laps_flown",
                   "time_to_complete", "collisions", "collisions_known", "recollision_free",
                   "rms_deviation_after_last_collision", "max_deviation")


def finite_mean(values) -> float:
    """Mean of the finite values (``None`` and NaN left out); NaN if there are none."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    return float(v.mean()) if v.size else math.nan


def path_batch_summary(log, scenario, records: list[dict] | None = None,
                       per_trial: bool = True) -> dict:
    """A path scenario's batch scored like Figure 6 (``run``'s summary.json and each of
    ``reproduce fig6``'s scenarios): the rates and means over trials and, with
    ``per_trial``, under ``"trials"`` the path metrics of :func:`path_records` per trial
    (``records``, if already computed). Non-finite values are ``None`` (strict JSON)."""
    laps = int(scenario.reference.get("laps", 1))
    recs = path_records(log, scenario) if records is None else records
    lap_keys = [f"collisions_lap{i + 1}" for i in range(laps)]
    summary = {
        "laps": laps,
        "success_rate": finite_mean([r["success"] for r in recs]),
        "no_ground_contact_rate": finite_mean([r["success_paper"] for r in recs]),
        "path_completed_rate": finite_mean([r["path_completed"] for r in recs]),
        "recollision_free_rate": finite_mean([r["recollision_free"] for r in recs]),
        "mean_collisions": finite_mean([r["collisions"] for r in recs]),
        "mean_collisions_per_lap": [finite_mean([r[k] for r in recs]) for k in lap_keys],
        "mean_collisions_known": finite_mean([r["collisions_known"] for r in recs]),
        "mean_time_to_complete": finite_mean([r["time_to_complete"] for r in recs]),
        "mean_rms_deviation_after_last_collision": finite_mean(
            [r["rms_deviation_after_last_collision"] for r in recs]),
    }
    if per_trial:
        summary["trials"] = [{k: r[k] for k in (*PATH_TRIAL_KEYS, *lap_keys)} for r in recs]
    return json_safe(summary)


def json_safe(x):
    """``x`` with every non-finite float in its dicts and lists replaced by ``None``: strict
    JSON (a NaN mean of no trials becomes ``null``)."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list):
        return [json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
