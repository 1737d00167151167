"""Single-run plots of a :class:`~tactile_recovery.simulation.SimLog` (PNG, headless).

:func:`plot_log` writes the state, command and contact plots (up to 20 trials overlaid), with
the contact events, the reflex triggers and the spans the reflex was active of one trial
marked; the estimate against the truth and the estimate's error with the filter's 2-sigma
band for that trial; and, for path scenarios, the top view with the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..experiments.metrics import alive_rows
from ..math3d import euler_from_quat

MAX_OVERLAY = 20
#: Styles of the phase marks (also the legend's entries).
CONTACT_STYLE = dict(color="tab:red", ls=":", lw=0.9, alpha=0.8)
TRIGGER_STYLE = dict(color="tab:purple", ls="-", lw=1.1, alpha=0.9)
END_STYLE = dict(color="black", ls="-.", lw=1.0, alpha=0.8)
SPAN_STYLE = dict(color="tab:purple", alpha=0.12, lw=0)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _row_dt(log) -> float:
    return float(log.time[1] - log.time[0]) if log.time.size > 1 else 1.0


# --- phases: contact events, reflex triggers, reflex-active spans ----------------------------


def active_spans(mask) -> list[tuple[int, int]]:
    """The runs of true rows of a boolean ``(T,)`` mask as half-open row ranges ``[k0, k1)``."""
    m = np.asarray(mask, dtype=bool).astype(np.int8)
    d = np.diff(np.concatenate([[0], m, [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def reflex_spans(log, b: int) -> list[tuple[float, float]]:
    """Time spans ``(start, end)`` in s while trial ``b``'s reflex was active.

    Row ``k`` covers ``[time[k], time[k] + dt)`` and ``reflex_active[k]`` is the reflex's state
    at its start: a run of active rows ``[k0, k1)`` is drawn from ``time[k0]`` to the start of
    the first inactive row (the end of the log or the trial's end, whichever comes first).
    Rows after the trial ended do not count.
    """
    mask = np.asarray(log.reflex_active[:, b], dtype=bool) & alive_rows(log, b)
    t_end = float(log.t_end[b])
    t_last = min(float(log.time[-1]) + _row_dt(log), t_end)
    # a run ends at the next row's start, or where the trial ended within its last row
    return [(float(log.time[k0]), min(float(log.time[k1]), t_end) if k1 < log.time.size
             else t_last) for k0, k1 in active_spans(mask)]


@dataclass
class Phases:
    """What is marked on a trial's time series."""

    trial: int
    contacts: np.ndarray  # times of rows with a contact event (rising tactile signal), s
    triggers: np.ndarray  # reflex trigger times, s (reflex_events["t"])
    spans: list = field(default_factory=list)  # reflex-active spans (reflex_spans)
    t_end: float | None = None  # when the trial ended early, else None
    status: str = ""


def trial_phases(log, b: int) -> Phases:
    """The contact events, reflex triggers, reflex-active spans and early end of trial ``b``."""
    alive = alive_rows(log, b)
    rows = np.flatnonzero((np.asarray(log.contact_events[:, b]) > 0) & alive)
    n = min(int(log.n_reflex_events[b]), log.reflex_events.shape[1])
    trig = np.asarray(log.reflex_events[b, :n]["t"], dtype=float)
    trig = trig[np.isfinite(trig)]
    status = log.status_names[b]
    duration = float(log.time[-1]) + _row_dt(log)
    early = float(log.t_end[b]) < duration - 1e-9 and status != "completed"
    return Phases(b, log.time[rows].astype(float), trig, reflex_spans(log, b),
                  float(log.t_end[b]) if early else None, status)


def _mark_phases(ax, ph: Phases) -> None:
    for t0, t1 in ph.spans:
        ax.axvspan(t0, t1, **SPAN_STYLE)
    for t in ph.contacts:
        ax.axvline(t, **CONTACT_STYLE)
    for t in ph.triggers:
        ax.axvline(t, **TRIGGER_STYLE)
    if ph.t_end is not None:
        ax.axvline(ph.t_end, **END_STYLE)


def _phase_handles(ph: Phases) -> list:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    h = []
    if len(ph.contacts):
        h.append(Line2D([], [], **CONTACT_STYLE, label=f"contact event ({len(ph.contacts)})"))
    if len(ph.triggers):
        h.append(Line2D([], [], **TRIGGER_STYLE, label=f"reflex trigger ({len(ph.triggers)})"))
    if ph.spans:
        h.append(Patch(**SPAN_STYLE, label="reflex active"))
    if ph.t_end is not None:
        h.append(Line2D([], [], **END_STYLE, label=f"ended: {ph.status}"))
    return h


def _legend(ax, ph: Phases, extra=()) -> None:
    handles = list(extra) + _phase_handles(ph)
    if handles:
        ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.8)


def _fig_legend(fig, ph: Phases, extra=()) -> None:
    """One legend below a grid of panels (a figure's tight_layout must leave it room)."""
    handles = list(extra) + _phase_handles(ph)
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)


# --- figures ---------------------------------------------------------------------------------


def _series_plot(plt, log, data, labels, unit, title, path, trials, commands=None, phases=None):
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(len(labels), 1, figsize=(8, 2.0 * len(labels) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    focus = phases.trial if phases is not None else None
    focus_color = "0.3"
    for b in trials:
        m = alive_rows(log, b)
        alpha = 1.0 if len(trials) == 1 or b == focus else max(0.25, 1.0 / len(trials) ** 0.5)
        lw, z = (1.6, 3) if b == focus and len(trials) > 1 else (1.2, 2)
        for i, ax in enumerate(axes):
            line, = ax.plot(log.time[m], data[m, b, i], lw=lw, alpha=alpha, zorder=z)
            if b == focus:
                focus_color = line.get_color()
            if commands is not None:
                ax.plot(log.time[m], commands[m, b, i], "--", lw=0.9, alpha=alpha,
                        color=line.get_color(), zorder=z)
    for ax, lab in zip(axes, labels):
        ax.set_ylabel(f"{lab} [{unit}]")
        ax.grid(alpha=0.3)
        if phases is not None:
            _mark_phases(ax, phases)
    axes[-1].set_xlabel("time [s]")
    suffix = "" if len(trials) == 1 else f" ({len(trials)} trials)"
    if phases is not None and (len(trials) > 1 or phases.trial != 0):
        suffix += f", phases of trial {phases.trial}"
    axes[0].set_title(title + suffix + ("  (dashed: command)" if commands is not None else ""))
    if phases is not None:
        extra = [Line2D([], [], color=focus_color, lw=1.6, label=f"trial {phases.trial}")] \
            if len(trials) > 1 and _phase_handles(phases) else []
        _legend(axes[0], phases, extra)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _contact_raster(plt, log, b, path, phases=None):
    flags = log.contact_flags[:, b, :].T  # (V, T)
    from matplotlib.colors import ListedColormap

    fig, ax = plt.subplots(figsize=(8, 3.2))
    cmap = ListedColormap(["white", "tab:red", "tab:brown"])
    dt = _row_dt(log)
    ax.imshow(flags, aspect="auto", interpolation="nearest", cmap=cmap, vmin=0, vmax=2,
              extent=(log.time[0], log.time[-1] + dt, flags.shape[0] - 0.5, -0.5))
    if phases is not None:
        _mark_phases(ax, phases)
        _legend(ax, phases)
    ax.set_yticks(range(flags.shape[0]))
    ax.set_ylabel("vertex")
    ax.set_xlabel("time [s]")
    ax.set_title(f"contact per vertex, trial {b} (red: obstacle, brown: ground)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _has_filter(log, b) -> bool:
    """False when the controller flew on the truth (the estimate is the state, no covariance)."""
    return bool(np.any(log.est_cov_diag[:, b] != 0)) or not (
        np.array_equal(log.est_position[:, b], log.position[:, b])
        and np.array_equal(log.est_quaternion[:, b], log.quaternion[:, b]))


def attitude_error(q_est, q_true) -> np.ndarray:
    """The filter's attitude error ``dtheta`` (``R = R_hat Exp(dtheta)``, body frame), rad.

    ``q_est``, ``q_true``: ``(..., 4)`` w-x-y-z quaternions; returns ``(..., 3)``.
    """
    a = np.asarray(q_est, dtype=float)
    c = np.asarray(q_true, dtype=float)
    aw, ax_, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(c, -1, 0)
    # q_err = conj(q_est) * q_true
    w = aw * bw + ax_ * bx + ay * by + az * bz
    x = aw * bx - ax_ * bw - ay * bz + az * by
    y = aw * by + ax_ * bz - ay * bw - az * bx
    z = aw * bz - ax_ * by + ay * bx - az * bw
    v = np.stack([x, y, z], axis=-1)
    s = np.where(w < 0, -1.0, 1.0)
    v = v * s[..., None]
    n = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(n, np.abs(w))
    scale = np.where(n > 1e-12, angle / np.maximum(n, 1e-300), 2.0)
    return v * scale[..., None]


def _estimate_rows(log, b, m):
    """(title, unit, labels, truth (T, 3), estimate (T, 3), error (T, 3), sigma (T, 3)) x 4."""
    P = log.est_cov_diag[m, b]
    sig = np.sqrt(np.clip(P, 0.0, None))
    deg = np.degrees
    att_t = deg(np.unwrap(euler_from_quat(log.quaternion[m, b]), axis=0))
    att_e = deg(np.unwrap(euler_from_quat(log.est_quaternion[m, b]), axis=0))
    dth = deg(attitude_error(log.est_quaternion[m, b], log.quaternion[m, b]))
    dth[np.abs(dth) < 1e-9] = 0.0  # rounding of equal quaternions (no filter)
    return [
        ("position", "m", ["x", "y", "z"], log.position[m, b], log.est_position[m, b],
         log.est_position[m, b] - log.position[m, b], sig[:, 0:3]),
        ("velocity", "m/s", ["vx", "vy", "vz"], log.velocity[m, b], log.est_velocity[m, b],
         log.est_velocity[m, b] - log.velocity[m, b], sig[:, 3:6]),
        ("attitude", "deg", ["roll", "pitch", "yaw"], att_t, att_e, -dth, deg(sig[:, 6:9])),
        ("body rates", "rad/s", ["p", "q", "r"], log.omega[m, b], log.est_omega[m, b],
         log.est_omega[m, b] - log.omega[m, b], sig[:, 9:12]),
    ]


def _estimate_plot(plt, log, b, path, phases):
    """The estimate (dashed) against the truth for trial ``b``: 4 quantities x 3 axes."""
    from matplotlib.lines import Line2D

    m = alive_rows(log, b)
    t = log.time[m]
    rows = _estimate_rows(log, b, m)
    fig, axes = plt.subplots(4, 3, figsize=(13, 9.5), sharex=True)
    colors = ["tab:blue", "tab:orange", "tab:green"]
    for r, (name, unit, labels, truth, est, _, _) in enumerate(rows):
        for i in range(3):
            ax = axes[r, i]
            ax.plot(t, truth[:, i], color=colors[i], lw=1.3)
            ax.plot(t, est[:, i], "--", color="black", lw=0.9, alpha=0.8)
            ax.set_ylabel(f"{labels[i]} [{unit}]")
            ax.grid(alpha=0.3)
            _mark_phases(ax, phases)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    note = "" if _has_filter(log, b) else " -- no filter: the estimate is the truth"
    fig.suptitle(f"estimate (dashed) against the truth (solid), trial {b}{note}; "
                 "attitude z-y-x Euler, unwrapped")
    _fig_legend(fig, phases, [Line2D([], [], color="0.4", lw=1.3, label="truth"),
                              Line2D([], [], color="black", ls="--", lw=0.9, label="estimate")])
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _estimate_error_plot(plt, log, b, path, phases):
    """The estimate's error (estimate - truth) with the filter's +-2 sigma band, trial ``b``."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    m = alive_rows(log, b)
    t = log.time[m]
    rows = _estimate_rows(log, b, m)
    fig, axes = plt.subplots(4, 3, figsize=(13, 9.5), sharex=True)
    labels_err = [None, None, ["Δθx", "Δθy", "Δθz"], None]
    for r, (name, unit, labels, _, _, err, sig) in enumerate(rows):
        labs = labels_err[r] or [f"Δ{lab}" for lab in labels]
        for i in range(3):
            ax = axes[r, i]
            ax.fill_between(t, -2 * sig[:, i], 2 * sig[:, i], color="tab:blue", alpha=0.2, lw=0)
            ax.plot(t, err[:, i], color="black", lw=0.9)
            ax.axhline(0.0, color="0.5", lw=0.6)
            # a jump's band can dwarf the error: scale to the error and the settled band
            lim = max(np.nanmax(np.abs(err[:, i])) if err.size else 0.0,
                      2 * np.nanpercentile(sig[:, i], 90) if sig.size else 0.0) * 1.15
            if np.isfinite(lim) and lim > 0:
                ax.set_ylim(-lim, lim)
            ax.set_ylabel(f"{labs[i]} [{unit}]")
            ax.grid(alpha=0.3)
            _mark_phases(ax, phases)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    note = "" if _has_filter(log, b) else " -- no filter: zero error"
    fig.suptitle(f"estimate - truth with the filter's ±2σ band, trial {b}{note}; attitude: "
                 "R_est = R_true Exp(Δθ), body frame")
    extra = [Line2D([], [], color="black", lw=0.9, label="error")]
    if _has_filter(log, b):
        extra.append(Patch(color="tab:blue", alpha=0.2, label="±2σ (filter)"))
    _fig_legend(fig, phases, extra)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def has_path(log) -> bool:
    """Whether the log's trials flew a path (a vector-field reference)."""
    return log.path.ndim == 2 and log.path.shape[1] > 0


def plot_log(log, out_dir, trial: int = 0, field_params=None, vehicle=None,
             controller=None) -> list[Path]:
    """Write the single-run plots to ``out_dir``; returns their paths, in this order:

    ``position``, ``velocity``, ``attitude``, ``body_rates``, ``motor_thrusts`` (up to 20
    trials overlaid, trial ``trial`` drawn on top), ``contacts`` (trial ``trial``'s contact
    raster), ``estimate`` (its estimate against the truth), ``estimate_error`` (the error with
    the filter's +-2 sigma band) and, for path scenarios only, ``path_field`` (the top view with
    the field, the flight, the reference and the known points; ``field_params`` the scenario's
    :class:`~tactile_recovery.planning.field.FieldParams`, default gains if None; ``vehicle``
    and ``controller`` size the clearance model's lengths, default the library's). Every time
    series marks trial ``trial``'s contact events, reflex triggers, reflex-active spans and an
    early end.
    """
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not 0 <= trial < log.n_trials:
        raise ValueError(f"trial {trial} is not a trial of the log (0..{log.n_trials - 1})")
    trials = list(range(min(log.n_trials, MAX_OVERLAY)))
    if trial not in trials:
        trials = [trial] + trials[:-1]
    ph = trial_phases(log, trial)
    att = np.degrees(euler_from_quat(log.quaternion))
    paths = [
        _series_plot(plt, log, log.position, ["x", "y", "z"], "m", "position",
                     out / "position.png", trials, phases=ph),
        _series_plot(plt, log, log.velocity, ["vx", "vy", "vz"], "m/s", "velocity",
                     out / "velocity.png", trials, phases=ph),
        _series_plot(plt, log, att, ["roll", "pitch", "yaw"], "deg", "attitude (z-y-x Euler)",
                     out / "attitude.png", trials, phases=ph),
        _series_plot(plt, log, log.omega, ["p", "q", "r"], "rad/s", "body rates",
                     out / "body_rates.png", trials, commands=log.rate_cmd, phases=ph),
        _series_plot(plt, log, log.motor_thrust, ["f1", "f2", "f3", "f4"], "N",
                     "motor thrusts", out / "motor_thrusts.png", trials, commands=log.motor_cmd,
                     phases=ph),
        _contact_raster(plt, log, trial, out / "contacts.png", phases=ph),
        _estimate_plot(plt, log, trial, out / "estimate.png", ph),
        _estimate_error_plot(plt, log, trial, out / "estimate_error.png", ph),
    ]
    if has_path(log):
        from ..planning.field import FieldParams
        from .paths import plot_field

        p = out / "path_field.png"
        plot_field(log, p, field_params if field_params is not None else FieldParams(), trial,
                   f"trial {trial} ({log.status_names[trial]})", reference=True, triggers=True,
                   vehicle=vehicle, controller=controller)
        paths.append(p)
    return paths
