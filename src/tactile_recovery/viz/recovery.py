"""Recoveries drawn like the paper's Figure 7 (bottom): position and velocity along the
approach direction against time from the impact, truth and estimate, reflex shaded."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..experiments.metrics import alive_rows, obstacle_contact_rows
from .plots import reflex_spans


def _first_contact_row(log, b: int) -> int:
    """The first log row with an obstacle contact of trial ``b`` (0 if there is none)."""
    hit = np.flatnonzero(obstacle_contact_rows(log, b))
    return int(hit[0]) if hit.size else 0


def approach_axis(log, b: int = 0) -> np.ndarray:
    """The unit horizontal direction of flight before the first contact (else the x axis)."""
    v = log.velocity[:, b]
    k = max(_first_contact_row(log, b) - 1, 0)
    h = np.array([v[k, 0], v[k, 1], 0.0])
    n = np.linalg.norm(h)
    return h / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])


def plot_recoveries(logs, labels, path, b: int = 0) -> Path:
    """One line per log (trial ``b``): position and velocity along its approach axis,
    time zero at its first contact; estimate dashed, reflex span shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_p, ax_v) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t_last = 0.0
    for log, label in zip(logs, labels):
        axis = approach_axis(log, b)
        k0 = _first_contact_row(log, b)
        t = log.time - log.time[k0]
        t_last = max(t_last, float(t[-1]))
        alive = alive_rows(log, b)
        p = (log.position[:, b] - log.position[k0, b]) @ axis
        pe = (log.est_position[:, b] - log.position[k0, b]) @ axis
        v = log.velocity[:, b] @ axis
        ve = log.est_velocity[:, b] @ axis
        line, = ax_p.plot(t[alive], p[alive], lw=1.4, label=label)
        c = line.get_color()
        ax_p.plot(t[alive], pe[alive], "--", lw=1.0, color=c)
        ax_v.plot(t[alive], v[alive], lw=1.4, color=c)
        ax_v.plot(t[alive], ve[alive], "--", lw=1.0, color=c)
        for s, e in reflex_spans(log, b):
            s, e = s - log.time[k0], e - log.time[k0]
            for ax in (ax_p, ax_v):
                ax.axvspan(s, e, color=c, alpha=0.08, lw=0)
    ax_p.axhline(0, color="k", lw=0.6)
    ax_p.set_ylabel("position along approach [m]\n(0: at the impact)")
    ax_v.axhline(0, color="k", lw=0.6)
    ax_v.set_ylabel("velocity along approach [m/s]")
    ax_v.set_xlabel("time from the first contact [s]")
    ax_p.legend(title="impact speed", fontsize=8, ncol=2)
    ax_p.set_title("Recovery: truth (solid), estimate (dashed), reflex (shaded)")
    for ax in (ax_p, ax_v):
        ax.grid(alpha=0.3)
    ax_v.set_xlim(-0.5, max(2.0, min(3.0, t_last)))
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
