"""Figure-6-style plots: flight paths over the path and the obstacles, and the field."""

from __future__ import annotations

from pathlib import Path as FsPath

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _path_points(packed_path, n: int = 600) -> np.ndarray:
    from ..planning.paths import eval_many

    out = np.empty((n, 3, 3))
    eval_many(np.asarray(packed_path, dtype=float), np.linspace(0.0, 1.0, n), out)
    return out[:, 0]


def _obstacle_contours(ax, log, trial: int, z: float, extent, color="0.35") -> None:
    """Outline trial ``trial``'s obstacles where they cut the plane at height ``z``."""
    from ..world.sdf import query

    packed = log.packed_world()
    (x0, x1), (y0, y1) = extent
    xs, ys = np.linspace(x0, x1, 220), np.linspace(y0, y1, 220)
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)
    d, _, _ = query(packed, pts)
    d = d[trial] if d.shape[0] > 1 else d[0]
    if packed.ground_group >= 0:
        d[:, packed.ground_group] = np.inf
    if d.shape[1] == 0 or not np.isfinite(d).any():
        return
    D = d.min(axis=1).reshape(X.shape)
    ax.contourf(X, Y, D, levels=[-1e9, 0.0], colors=[color], alpha=0.8)


def _extent(points: np.ndarray, margin: float = 1.0):
    lo, hi = points.min(axis=0) - margin, points.max(axis=0) + margin
    return (lo[0], hi[0]), (lo[1], hi[1])


def _mark_triggers(ax, log, trial: int) -> None:
    """The truth's position at trial ``trial``'s reflex triggers and the back-off points p_rec."""
    n = min(int(log.n_reflex_events[trial]), log.reflex_events.shape[1])
    ev = log.reflex_events[trial, :n]
    ev = ev[np.isfinite(ev["t"])]
    if not len(ev):
        return
    rows = np.clip(np.searchsorted(log.time, ev["t"], side="right") - 1, 0, log.time.size - 1)
    p = log.position[rows, trial]
    ax.plot(p[:, 0], p[:, 1], "v", color="tab:purple", ms=7, label=f"reflex trigger ({len(ev)})")
    rec = ev["p_rec"]
    ax.plot(rec[:, 0], rec[:, 1], "o", mfc="none", color="tab:purple", ms=7, label="back-off point")


def plot_flights(log, out, title: str = "") -> None:
    """Every trial's flight over the path and the obstacles: top view and 3D."""
    plt = _plt()
    path_pts = _path_points(log.path[0])
    z = float(path_pts[:, 2].mean())
    fig = plt.figure(figsize=(13, 5.6))
    ax = fig.add_subplot(1, 2, 1)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    ext = _extent(path_pts)
    _obstacle_contours(ax, log, 0, z, ext)
    for b in range(log.n_trials):
        alive = log.time <= log.t_end[b]
        p = log.position[alive, b]
        ok = log.status[b] == 1
        color = "tab:blue" if ok else "tab:red"
        ax.plot(p[:, 0], p[:, 1], color=color, lw=0.6, alpha=0.35)
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=color, lw=0.5, alpha=0.3)
        k = int(log.n_known[b])
        if k:
            c = log.known_points[b, :k]
            ax.plot(c[:, 0], c[:, 1], "x", color="crimson", ms=3, alpha=0.6)
    ax.plot(path_pts[:, 0], path_pts[:, 1], "k--", lw=1.2, label="path")
    ax3.plot(path_pts[:, 0], path_pts[:, 1], path_pts[:, 2], "k--", lw=1.2)
    ax.plot([], [], color="tab:blue", label="flights (completed)")
    ax.plot([], [], color="tab:red", label="flights (ended early)")
    ax.plot([], [], "x", color="crimson", label="known contact points")
    ax.set_aspect("equal")
    ax.set_xlim(*ext[0])
    ax.set_ylim(*ext[1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{title}: top view (obstacles of trial 0 at z = {z:.1f} m)")
    ax.legend(loc="upper right", fontsize=7)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title(f"{title}: {log.n_trials} trials")
    fig.tight_layout()
    fig.savefig(FsPath(out), dpi=110)
    plt.close(fig)


def plot_field(log, out, params, trial: int = 0, title: str = "", n: int = 28, *,
               reference: bool = False, triggers: bool = False) -> None:
    """Quiver plot of the field (Eq. 15) at the path's height with trial ``trial``'s known
    contact points at the end of its flight.

    ``reference``: also draw the position reference the controller was given;
    ``triggers``: also mark where the reflexes were triggered (and their back-off points).
    """
    from ..planning.field import field

    plt = _plt()
    path_pts = _path_points(log.path[trial])
    z = float(path_pts[:, 2].mean())
    ext = _extent(path_pts)
    X, Y = np.meshgrid(np.linspace(*ext[0], n), np.linspace(*ext[1], n))
    pts = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)
    k = int(log.n_known[trial])
    known = log.known_points[trial, :k]
    g = field(log.path[trial], pts, known, params)
    fig, ax = plt.subplots(figsize=(7.5, 6))
    _obstacle_contours(ax, log, trial, z, ext)
    ax.quiver(pts[:, 0], pts[:, 1], g[:, 0], g[:, 1], np.hypot(g[:, 0], g[:, 1]), cmap="viridis",
              angles="xy", width=0.0025)
    ax.plot(path_pts[:, 0], path_pts[:, 1], "k--", lw=1.2, label="path")
    if k:
        ax.plot(known[:, 0], known[:, 1], "x", color="crimson", ms=7, mew=2,
                label=f"known contact points ({k})")
    alive = log.time <= log.t_end[trial]
    p = log.position[alive, trial]
    ax.plot(p[:, 0], p[:, 1], color="tab:orange", lw=0.8, label=f"trial {trial}")
    if reference:
        r = log.ref_position[alive, trial]
        ax.plot(r[:, 0], r[:, 1], ":", color="tab:green", lw=1.0, label="reference")
    if triggers:
        _mark_triggers(ax, log, trial)
    ax.set_aspect("equal")
    ax.set_xlim(*ext[0])
    ax.set_ylim(*ext[1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{title}: the field at z = {z:.1f} m (horizontal part)")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(FsPath(out), dpi=110)
    plt.close(fig)
