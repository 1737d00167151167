"""Per-trial metrics of a :class:`~tactile_recovery.simulation.SimLog` (for summary.json)."""

from __future__ import annotations

import numpy as np

from ..math3d import rotmat, tilt_angle
from ..simulation.loop import STATUS_NAMES


def vertex_heights(log, vertices: np.ndarray) -> np.ndarray:
    """World z of every shell vertex, ``(T, B, V)``."""
    R = rotmat(log.quaternion)  # (T, B, 3, 3)
    return log.position[..., 2:3] + np.einsum("tbj,vj->tbv", R[..., 2, :], vertices)


def _first(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


#: "Hovering again" (our stricter success criterion): final speed and tilt below these.
HOVER_SPEED = 0.3
HOVER_TILT_DEG = 10.0
#: The velocity-estimate error is read this long after the first obstacle contact, s.
ESTIMATE_ERROR_DELAY = 0.020


def trial_summaries(log, vertices: np.ndarray) -> list[dict]:
    """One dict per trial: status, end time, first obstacle contact, impact speed, peak
    contact force, lowest centre and vertex height, peak tilt and speed, the two success
    criteria (the paper's: no ground contact; ours: hovering again at the end), the first
    reflex's recovery time and the velocity-estimate error 20 ms after the impact."""
    out = []
    dt_log = log.time[1] - log.time[0] if log.time.size > 1 else 0.0
    heights = vertex_heights(log, vertices)
    tilt = np.degrees(tilt_angle(log.quaternion))
    speed = np.linalg.norm(log.velocity, axis=-1)
    fmag = np.linalg.norm(log.contact_force, axis=-1)
    for b in range(log.n_trials):
        alive = log.time < log.t_end[b] - 1e-12
        alive[0] = True
        obstacle = (log.contact_flags[:, b] == 1).any(axis=1) & alive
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
            "peak_contact_force": float(fmag[alive, b].max()),
            "min_height": float(log.position[alive, b, 2].min()),
            "min_vertex_height": float(heights[alive, b].min()),
            "max_tilt_deg": float(tilt[alive, b].max()),
            "max_speed": float(speed[alive, b].max()),
            "final_position": log.final_state[b, 0:3].tolist(),
            "final_speed": float(np.linalg.norm(log.final_state[b, 3:6])),
            "final_tilt_deg": float(np.degrees(tilt_angle(log.final_state[b, 6:10]))),
        }
        # the paper's criterion: no vertex touched the ground (and the trial ran to its end)
        rec["success_paper"] = bool(rec["status"] == "completed"
                                    and not (log.contact_flags[alive, b] == 2).any())
        rec["success_hover"] = bool(rec["success_paper"] and rec["final_speed"] < HOVER_SPEED
                                    and rec["final_tilt_deg"] < HOVER_TILT_DEG)
        n_ev = int(log.n_reflex_events[b])
        ev = log.reflex_events[b, 0]
        rec["n_reflex"] = n_ev
        rec["recovery_time"] = float(ev[11] - ev[0]) if n_ev and np.isfinite(ev[11]) else None
        j = None if k is None or dt_log == 0 else k + int(round(ESTIMATE_ERROR_DELAY / dt_log))
        rec["velocity_error_after_impact"] = (
            float(np.linalg.norm(log.est_velocity[j, b] - log.velocity[j, b]))
            if j is not None and j < len(log.time) and alive[j] else None)
        out.append(rec)
    return out


def batch_summary(log, vertices: np.ndarray) -> dict:
    trials = trial_summaries(log, vertices)
    counts = {name: 0 for name in STATUS_NAMES[1:]}
    for t in trials:
        counts[t["status"]] = counts.get(t["status"], 0) + 1
    return {"n_trials": log.n_trials, "status_counts": counts, "trials": trials}


def campaign_records(log, scenario) -> list[dict]:
    """Flat per-trial records (scalars only) for a campaign's Parquet files.

    One dict per trial of ``log`` (run from ``scenario``); lists become counts or are
    dropped so every value is a bool, int, float or str.
    """
    out = []
    for rec in trial_summaries(log, scenario.vehicle.vertices):
        flat = {k: v for k, v in rec.items() if not isinstance(v, list)}
        flat["first_contact_vertices"] = ",".join(str(i) for i in rec["first_contact_vertices"])
        flat["final_x"], flat["final_y"], flat["final_z"] = rec["final_position"]
        flat["first_contact_time"] = (np.nan if rec["first_contact_time"] is None
                                      else rec["first_contact_time"])
        for key in ("impact_speed", "recovery_time", "velocity_error_after_impact"):
            flat[key] = np.nan if rec[key] is None else rec[key]
        out.append(flat)
    return out
