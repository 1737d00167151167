"""Figure-6-style plots: flight paths over the path and the obstacles, and the field.

One trial's or one batch's: :func:`plot_flights`, :func:`plot_field`. Both field models
side by side (``reproduce fig6``): :func:`plot_flights_models` (every flight, top view),
:func:`plot_field_models` (streamlines and arrows, the known points inflated by the
clearance model's barrier and pass distance), :func:`plot_clearance` (histograms of the
closest approach to each known point after it became known) and :func:`plot_passes` (the
passes at the obstacle of an ellipse blocked by one, coloured by lap).
"""

from __future__ import annotations

from pathlib import Path as FsPath

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _path_points(packed_path, n: int = 600) -> np.ndarray:
    from ..planning.paths import sample_points

    return sample_points(packed_path, n)


def _trial_world(packed, trial: int):
    """Trial ``trial``'s obstacles alone (a one-trial ``PackedWorld``): querying every trial
    at every grid point would hold ``B x N x G`` distances, normals and closest points."""
    from ..world.obstacles import PackedWorld

    b = trial if packed.n_trials > 1 else 0
    return PackedWorld(packed.kinds[b:b + 1], packed.groups[b:b + 1], packed.prims[b:b + 1],
                       packed.n_groups, packed.ground_group)


def _inside(packed, trial: int, X, Y, z) -> np.ndarray | None:
    """``X.shape`` bool: inside one of trial ``trial``'s obstacles (not the ground) at the
    points ``(X, Y, z)`` (``z`` a number or an array like ``X``), or None without obstacles."""
    from ..world.sdf import query

    pts = np.stack([X.ravel(), Y.ravel(), np.broadcast_to(z, X.shape).ravel()], axis=1)
    d, _, _ = query(_trial_world(packed, trial), pts)
    d = d[0]
    if packed.ground_group >= 0:
        d[:, packed.ground_group] = np.inf
    if d.shape[1] == 0 or not np.isfinite(d).any():
        return None
    return (d.min(axis=1) <= 0.0).reshape(X.shape)


def _obstacle_contours(ax, log, trial: int, z: float, extent, color="0.35") -> None:
    """Outline trial ``trial``'s obstacles where they cut the plane at height ``z``."""
    (x0, x1), (y0, y1) = extent
    X, Y = np.meshgrid(np.linspace(x0, x1, 300), np.linspace(y0, y1, 300))
    inside = _inside(log.packed_world(), trial, X, Y, z)
    if inside is not None and inside.any():
        ax.contourf(X, Y, inside.astype(float), levels=[0.5, 1.5], colors=[color], alpha=0.8)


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
               reference: bool = False, triggers: bool = False, vehicle=None,
               controller=None) -> None:
    """Quiver plot of the field at the path's height with trial ``trial``'s known contact
    points at the end of its flight (the clearance model's lengths from ``vehicle`` and
    ``controller``, default the library's).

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
    g = field(log.path[trial], pts, known, params, vehicle, controller)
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


# --- both field models side by side (reproduce fig6) ---------------------------------------
#: Colours of the field models' flights and histograms.
MODEL_COLORS = {"clearance": "tab:blue", "paper": "tab:orange"}
BARRIER_COLOR = "crimson"
#: The laps of :func:`plot_passes` (no red: the known points are).
LAP_COLORS = ["tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink",
              "tab:olive", "tab:cyan", "0.4"]


def _union_inside(packed, points) -> tuple[np.ndarray, np.ndarray] | None:
    """``(any trial's, trial 0's)`` obstacle masks at ``points = (X, Y, Z)`` grids."""
    X, Y, Z = points
    union = np.zeros(X.shape, dtype=bool)
    first = None
    for b in range(packed.n_trials):
        inside = _inside(packed, b, X, Y, Z)
        if inside is None:
            return None
        union |= inside
        first = inside if first is None else first
    return union, first


def _fill_masks(ax, U, V, masks) -> None:
    if masks is None:
        return
    union, first = masks
    if union.any():
        ax.contourf(U, V, union.astype(float), levels=[0.5, 1.5], colors=["0.78"])
    if first.any():
        ax.contourf(U, V, first.astype(float), levels=[0.5, 1.5], colors=["0.35"])


def _all_obstacles(ax, log, z: float, extent) -> None:
    """Every trial's obstacles cut at height ``z`` (light: they are jittered per trial),
    trial 0's dark."""
    (x0, x1), (y0, y1) = extent
    X, Y = np.meshgrid(np.linspace(x0, x1, 300), np.linspace(y0, y1, 300))
    _fill_masks(ax, X, Y, _union_inside(log.packed_world(), (X, Y, np.full(X.shape, z))))


def _line_frame(packed_path):
    """An open path's start and unit horizontal direction start -> end (its side view's
    axis), or None for a closed path or a vertical one."""
    if packed_path[1] != 0.0:
        return None
    from ..planning.paths import eval_many

    h = np.empty((2, 3, 3))
    eval_many(np.asarray(packed_path, dtype=float), np.array([0.0, 1.0]), h)
    a, b = h[0, 0], h[1, 0]
    u = np.array([b[0] - a[0], b[1] - a[1], 0.0])
    n = np.linalg.norm(u)
    return None if n < 1e-9 else (a, u / n)


def _flight_extent(path_pts: np.ndarray, logs, margin: float = 1.0, reach: float = 3.0,
                   min_height_ratio: float = 0.3):
    """The path's extent (plus ``margin``), widened to hold 99.5 % of every flight's rows but
    never more than ``reach`` beyond that, and at least ``min_height_ratio`` as tall as
    it is wide (and as wide as tall)."""
    lo, hi = path_pts[:, :2].min(axis=0), path_pts[:, :2].max(axis=0)
    rows = [lg.position[lg.time <= lg.t_end[b], b, :2] for lg in logs for b in range(lg.n_trials)]
    if rows:
        p = np.concatenate(rows)
        plo, phi = np.percentile(p, 0.25, axis=0), np.percentile(p, 99.75, axis=0)
    else:
        plo, phi = lo, hi
    lo2 = np.maximum(np.minimum(lo - margin, plo - 0.3), lo - margin - reach)
    hi2 = np.minimum(np.maximum(hi + margin, phi + 0.3), hi + margin + reach)
    size = hi2 - lo2
    for i, j in ((1, 0), (0, 1)):
        need = min_height_ratio * size[j] - size[i]
        if need > 0:
            lo2[i] -= need / 2
            hi2[i] += need / 2
    return (lo2[0], hi2[0]), (lo2[1], hi2[1])


def _aspect(ext) -> float:
    return (ext[0][1] - ext[0][0]) / (ext[1][1] - ext[1][0])


def _top_view(ax, ext, title: str) -> None:
    ax.set_aspect("equal")
    ax.set_xlim(*ext[0])
    ax.set_ylim(*ext[1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=10)


def _savefig(fig, out) -> None:
    """Save a figure of constrained layout: drawn once first, so the layout has seen the
    equal-aspect panels at their final size (on a single pass it leaves titles
    overlapping)."""
    fig.canvas.draw()
    fig.savefig(FsPath(out), dpi=110)


def _legend_below(fig, handles, ncol: int = 4) -> None:
    """One legend for the figure, below its panels (the figure's layout is constrained)."""
    fig.legend(handles=handles, loc="outside lower center", ncol=ncol, fontsize=8,
               frameon=False)


def plot_flights_models(panels, out, title: str = "") -> None:
    """Every trial's flight, top view, one panel per field model: ``panels`` is a list of
    ``(label, log, note)`` (``note``: appended to the panel's title, e.g. the success rate).
    Obstacles: every trial's (light grey: their placement is jittered), trial 0's (dark).
    An open path adds a side view (height along the path's start -> end direction, the
    obstacles cut in the vertical plane through the path): it shows a trap escaped over."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    plt = _plt()
    log0 = panels[0][1]
    path_pts = _path_points(log0.path[0])
    z = float(path_pts[:, 2].mean())
    ext = _flight_extent(path_pts, [lg for _, lg, _ in panels])
    w = _aspect(ext)
    line = _line_frame(log0.path[0])
    n = len(panels)
    width = min(18.0, 1.2 + 4.6 * w * n) if w <= 2 else 16.0
    panel_w = (width - 0.8) / n
    heights = [panel_w / w + 0.6]
    if line is not None:
        a, u = line
        s_all = np.concatenate([(lg.position[lg.time <= lg.t_end[b], b] - a) @ u
                                for _, lg, _ in panels for b in range(lg.n_trials)])
        s_ext = (min(float(np.percentile(s_all, 0.25)), 0.0) - 0.5,
                 max(float(np.percentile(s_all, 99.75)), float((path_pts[-1] - a) @ u)) + 0.5)
        z_hi = max(float(np.percentile(np.concatenate(
            [lg.position[lg.time <= lg.t_end[b], b, 2] for _, lg, _ in panels
             for b in range(lg.n_trials)]), 99.9)) + 0.4, z + 1.5)
        z_ext = (0.0, z_hi)
        heights.append(panel_w * (z_ext[1] - z_ext[0]) / (s_ext[1] - s_ext[0]) + 0.6)
    height = sum(heights) + 1.3
    fig, axes = plt.subplots(len(heights), n, figsize=(width, height), squeeze=False,
                             gridspec_kw={"height_ratios": heights}, layout="constrained")
    for col, (label, log, note) in enumerate(panels):
        ax = axes[0, col]
        _all_obstacles(ax, log, z, ext)
        color = MODEL_COLORS.get(label, "tab:blue")
        for b in range(log.n_trials):
            alive = log.time <= log.t_end[b]
            p = log.position[alive, b]
            ok = log.status[b] == 1
            ax.plot(p[:, 0], p[:, 1], color=color if ok else "tab:red", lw=0.6,
                    alpha=0.35 if ok else 0.7)
            k = int(log.n_known[b])
            if k:
                c = log.known_points[b, :k]
                ax.plot(c[:, 0], c[:, 1], "x", color="k", ms=3.5, mew=0.8, alpha=0.7)
        ax.plot(path_pts[:, 0], path_pts[:, 1], "k--", lw=1.1)
        _top_view(ax, ext, f"field model '{label}': {log.n_trials} trials" +
                  (f", {note}" if note else "") + ", top view")
        if line is not None:
            ax = axes[1, col]
            S, Zg = np.meshgrid(np.linspace(*s_ext, 400), np.linspace(*z_ext, 160))
            P = a[:, None, None] + u[:, None, None] * S
            _fill_masks(ax, S, Zg, _union_inside(log.packed_world(), (P[0], P[1], Zg)))
            for b in range(log.n_trials):
                alive = log.time <= log.t_end[b]
                p = log.position[alive, b]
                ok = log.status[b] == 1
                ax.plot((p - a) @ u, p[:, 2], color=color if ok else "tab:red", lw=0.6,
                        alpha=0.35 if ok else 0.7)
            ax.plot((path_pts - a) @ u, path_pts[:, 2], "k--", lw=1.1)
            ax.set_aspect("equal")
            ax.set_xlim(*s_ext)
            ax.set_ylim(*z_ext)
            ax.set_xlabel("along the path, from its start [m]")
            ax.set_ylabel("z [m]")
            ax.set_title(f"field model '{label}': side view (obstacles cut through the path)",
                         fontsize=10)
    handles = [Line2D([], [], color="k", ls="--", label="path"),
               *[Line2D([], [], color=MODEL_COLORS.get(lab, "tab:blue"),
                        label=f"flights, '{lab}' (ran to the end)") for lab, _, _ in panels],
               Line2D([], [], color="tab:red", label="flights that ended early"),
               Line2D([], [], ls="", marker="x", color="k", label="known contact points"),
               Patch(color="0.35", label="obstacles of trial 0"),
               Patch(color="0.78", label="obstacles of the other trials (jittered)")]
    fig.suptitle(f"{title}: every flight (obstacles cut at z = {z:.1f} m)")
    _legend_below(fig, handles, ncol=4)
    _savefig(fig, out)
    plt.close(fig)


def most_known_trial(log) -> int:
    """The trial that learnt most contact points (the first of a tie; 0 if none did)."""
    return int(np.argmax(log.n_known)) if log.n_trials else 0


def plot_field_models(panels, out, lengths: dict, title: str = "", vehicle=None,
                      controller=None, n_stream: int = 120, n_arrows: int = 22) -> None:
    """The field at the path's height, one panel per field model: streamlines
    (``matplotlib.streamplot``) and unit arrows of its horizontal part, with the known
    contact points of one trial. ``panels``: ``(label, log, params, trial)``. Around each
    known point the clearance model's barrier (filled, radius ``lengths["clearance"]``) and
    pass distance (dashed, ``lengths["pass_distance"]``); on a panel of another model the
    barrier is only outlined (for scale: that model does not keep it). Panels side by side,
    or stacked for a wide extent (a line)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch

    from ..planning.field import field

    plt = _plt()
    path_pts = _path_points(panels[0][1].path[panels[0][3]])
    z = float(path_pts[:, 2].mean())
    ext = _flight_extent(path_pts, [], reach=0.0)
    known_all = [lg.known_points[t, :int(lg.n_known[t]), :2] for _, lg, _, t in panels]
    pad = lengths["pass_distance"] + 0.3
    if any(len(k) for k in known_all):
        kk = np.concatenate([k for k in known_all if len(k)])
        ext = ((min(ext[0][0], kk[:, 0].min() - pad), max(ext[0][1], kk[:, 0].max() + pad)),
               (min(ext[1][0], kk[:, 1].min() - pad), max(ext[1][1], kk[:, 1].max() + pad)))
    w = _aspect(ext)
    n = len(panels)
    stacked = w > 2.0
    if stacked:
        width = 14.0
        height = n * ((width - 0.8) / w + 0.7) + 1.4
        fig, axes = plt.subplots(n, 1, figsize=(width, height), squeeze=False,
                                 layout="constrained")
        axes = axes[:, 0]
    else:
        width = min(18.0, 1.2 + 4.6 * w * n)
        height = (width - 0.8) / n / w + 2.1
        fig, axes = plt.subplots(1, n, figsize=(width, height), squeeze=False,
                                 layout="constrained")
        axes = axes[0]
    ny = max(20, int(round(n_stream / w)))
    xs, ys = np.linspace(*ext[0], n_stream), np.linspace(*ext[1], ny)
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)
    clear, shell_pass = lengths["clearance"], lengths["pass_distance"]
    for ax, (label, log, params, trial) in zip(axes, panels):
        k = int(log.n_known[trial])
        known = log.known_points[trial, :k]
        g = field(log.path[trial], pts, known, params, vehicle, controller)
        U, V = g[:, 0].reshape(X.shape), g[:, 1].reshape(X.shape)
        _obstacle_contours(ax, log, trial, z, ext)
        ax.streamplot(xs, ys, U, V, density=1.6, color="tab:blue", linewidth=0.7,
                      arrowsize=0.8, zorder=2)
        step = max(1, n_stream // n_arrows)
        sl = (slice(step // 2, None, step), slice(step // 2, None, step))
        sp = np.hypot(U[sl], V[sl])
        sp[sp == 0] = 1.0
        ax.quiver(X[sl], Y[sl], U[sl] / sp, V[sl] / sp, color="0.3", angles="xy",
                  scale=1.0 / (0.5 * (xs[1] - xs[0]) * step), scale_units="xy", width=0.0018,
                  alpha=0.8, zorder=3)
        own = params.model == "clearance"
        for c in known:
            if own:
                ax.add_patch(Circle(c[:2], clear, color=BARRIER_COLOR, alpha=0.28, lw=0,
                                    zorder=4))
                ax.add_patch(Circle(c[:2], shell_pass, fill=False, ec=BARRIER_COLOR, ls="--",
                                    lw=1.0, zorder=4))
            else:
                ax.add_patch(Circle(c[:2], clear, fill=False, ec=BARRIER_COLOR, ls=":", lw=1.0,
                                    zorder=4))
        if k:
            ax.plot(known[:, 0], known[:, 1], "x", color=BARRIER_COLOR, ms=7, mew=2, zorder=5)
        alive = log.time <= log.t_end[trial]
        p = log.position[alive, trial]
        ax.plot(p[:, 0], p[:, 1], color="tab:orange", lw=1.0, zorder=5)
        ax.plot(path_pts[:, 0], path_pts[:, 1], "k--", lw=1.2, zorder=5)
        _top_view(ax, ext, f"field model '{label}' with the known points of trial {trial} "
                           f"({k}, the most of any trial)")
    handles = [Line2D([], [], color="k", ls="--", label="path"),
               Line2D([], [], color="tab:blue", lw=0.8, label="streamlines of the field"),
               Line2D([], [], ls="", marker=r"$\rightarrow$", color="0.3", ms=9,
                      label="the field's direction"),
               Line2D([], [], color="tab:orange", label="that trial's flight"),
               Line2D([], [], ls="", marker="x", color=BARRIER_COLOR, mew=2,
                      label="known contact points"),
               Patch(color=BARRIER_COLOR, alpha=0.28,
                     label=f"barrier: clearance {clear:.2f} m (clearance model)"),
               Line2D([], [], color=BARRIER_COLOR, ls="--",
                      label=f"pass distance {shell_pass:.2f} m (clearance model)"),
               Line2D([], [], color=BARRIER_COLOR, ls=":",
                      label="clearance radius for scale (the paper's field keeps none)"),
               Patch(color="0.35", label="obstacles of that trial")]
    fig.suptitle(f"{title}: the field's horizontal part at z = {z:.1f} m")
    _legend_below(fig, handles, ncol=3)
    _savefig(fig, out)
    plt.close(fig)


def plot_clearance(series, out, shell_radius: float, clearance: float, pass_distance: float,
                   title: str = "") -> None:
    """Histograms of the closest approach of the vehicle's centre to each known point after
    it became known, one per field model: ``series`` is ``(label, distances)``; the shell
    radius, the clearance and the pass distance as vertical lines."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.5, 4.8))
    finite = [np.asarray(d, dtype=float)[np.isfinite(d)] for _, d in series]
    top = max([pass_distance * 1.6] + [float(np.percentile(d, 99)) * 1.05 for d in finite
                                        if d.size])
    bins = np.linspace(0.0, top, 41)
    for (label, _), d in zip(series, finite):
        color = MODEL_COLORS.get(label, None)
        if d.size:
            below = np.mean(d < clearance)
            ax.hist(np.clip(d, 0, top), bins=bins, histtype="stepfilled", alpha=0.25,
                    color=color)
            ax.hist(np.clip(d, 0, top), bins=bins, histtype="step", lw=1.6, color=color,
                    label=f"field model '{label}': {d.size} known points, "
                          f"{100 * below:.0f} % closer than the clearance")
        else:
            ax.plot([], [], color=color, label=f"field model '{label}': no known points")
    ax.axvline(shell_radius, color="k", lw=1.5, label=f"shell radius {shell_radius:.2f} m "
               "(closer: touching it again)")
    ax.axvline(clearance, color=BARRIER_COLOR, lw=1.5, label=f"clearance {clearance:.2f} m")
    ax.axvline(pass_distance, color=BARRIER_COLOR, lw=1.5, ls="--",
               label=f"pass distance {pass_distance:.2f} m")
    ax.set_xlim(0, top)
    ax.set_xlabel("closest approach of the vehicle's centre to a known point, after it "
                  "became known [m] (farther ones in the last bin)")
    ax.set_ylabel("known points")
    ax.set_title(f"{title}: the clearance kept", fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    _savefig(fig, out)
    plt.close(fig)


def plot_passes(panels, out, path, title: str = "", trials: int = 4, window: float = 1.4) -> None:
    """The passes at the obstacle of an ellipse blocked by one (Figure 8), top view zoomed on
    it, one panel per field model: ``panels`` is ``(label, log)``. The first ``trials``
    trials that learnt a contact point (else the first trials), each row coloured by the lap
    it belongs to at the obstacle (:func:`~tactile_recovery.experiments.fig6.pass_phase`),
    each pass marked (o: outside the ellipse, v: inside)."""
    from matplotlib.lines import Line2D

    from ..experiments.fig6 import obstacle_box, pass_phase, passes
    from ..experiments.metrics import alive_rows

    plt = _plt()
    path_pts = _path_points(panels[0][1].path[0])
    z = float(path_pts[:, 2].mean())
    centre0, _ = obstacle_box(panels[0][1], 0)
    ext = ((centre0[0] - window, centre0[0] + window), (centre0[1] - window, centre0[1] + window))
    laps = 1
    for _, log in panels:
        for b in range(log.n_trials):
            c, _ = obstacle_box(log, b)
            ph = pass_phase(log.position[alive_rows(log, b), b], c, path.center, path.semi_axes,
                            path.yaw_deg)
            laps = max(laps, int(np.floor(ph.max() + 0.5)) if ph.size else 1)
    colors = LAP_COLORS * (laps // len(LAP_COLORS) + 1)

    def cmap(k):
        return colors[k]
    fig, axes = plt.subplots(1, len(panels), figsize=(5.6 * len(panels) + 0.8, 6.4),
                             squeeze=False, layout="constrained")
    axes = axes[0]
    for ax, (label, log) in zip(axes, panels):
        _all_obstacles(ax, log, z, ext)
        hit = [b for b in range(log.n_trials) if log.n_known[b] > 0]
        chosen = (hit + [b for b in range(log.n_trials) if b not in hit])[:trials]
        for b in chosen:
            alive = alive_rows(log, b)
            p = log.position[alive, b]
            c, _ = obstacle_box(log, b)
            ph = pass_phase(p, c, path.center, path.semi_axes, path.yaw_deg)
            lap = np.floor(ph + 0.5).astype(int)
            for k in np.unique(lap):
                if k < 1:
                    continue
                m = lap == k
                # the segment runs on to the next row so the colours join up
                idx = np.flatnonzero(m)
                idx = np.append(idx, min(idx[-1] + 1, len(p) - 1))
                ax.plot(p[idx, 0], p[idx, 1], color=cmap(k - 1), lw=1.0, alpha=0.85)
            for ps in passes(p, c, path.center, path.semi_axes, path.yaw_deg):
                ax.plot(*ps["position"][:2], "o" if ps["side"] == "outside" else "v",
                        color=cmap(ps["lap"] - 1), mec="k", mew=0.6, ms=6, zorder=5)
            k = int(log.n_known[b])
            if k:
                ax.plot(log.known_points[b, :k, 0], log.known_points[b, :k, 1], "x",
                        color="crimson", ms=6, mew=1.5, zorder=6)
        ax.plot(path_pts[:, 0], path_pts[:, 1], "k--", lw=1.1)
        _top_view(ax, ext, f"field model '{label}': trials {', '.join(map(str, chosen))}")
    handles = ([Line2D([], [], color=cmap(k), label=f"lap {k + 1}") for k in range(laps)]
               + [Line2D([], [], color="k", ls="--", label="path"),
                  Line2D([], [], ls="", marker="v", color="w", mec="k",
                         label="pass inside the ellipse"),
                  Line2D([], [], ls="", marker="o", color="w", mec="k",
                         label="pass outside the ellipse"),
                  Line2D([], [], ls="", marker="x", color="crimson", label="known contact point")])
    fig.suptitle(f"{title}: the passes at the obstacle, coloured by lap")
    ncol = min(len(handles), 5)
    _legend_below(fig, handles, ncol=ncol)
    _savefig(fig, out)
    plt.close(fig)
