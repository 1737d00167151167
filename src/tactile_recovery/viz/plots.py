"""Single-run plots of a :class:`~tactile_recovery.simulation.SimLog` (PNG, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..math3d import euler_from_quat

MAX_OVERLAY = 20


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _alive(log, b):
    m = log.time < log.t_end[b] - 1e-12
    m[0] = True
    return m


def _series_plot(plt, log, data, labels, unit, title, path, trials, commands=None):
    fig, axes = plt.subplots(len(labels), 1, figsize=(8, 2.0 * len(labels) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    for b in trials:
        m = _alive(log, b)
        alpha = 1.0 if len(trials) == 1 else max(0.25, 1.0 / len(trials) ** 0.5)
        for i, ax in enumerate(axes):
            line, = ax.plot(log.time[m], data[m, b, i], lw=1.2, alpha=alpha)
            if commands is not None:
                ax.plot(log.time[m], commands[m, b, i], "--", lw=0.9, alpha=alpha,
                        color=line.get_color())
    for ax, lab in zip(axes, labels):
        ax.set_ylabel(f"{lab} [{unit}]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    suffix = "" if len(trials) == 1 else f" ({len(trials)} trials)"
    axes[0].set_title(title + suffix + ("  (dashed: command)" if commands is not None else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _contact_raster(plt, log, b, path):
    flags = log.contact_flags[:, b, :].T  # (V, T)
    from matplotlib.colors import ListedColormap

    fig, ax = plt.subplots(figsize=(8, 3.2))
    cmap = ListedColormap(["white", "tab:red", "tab:brown"])
    dt = log.time[1] - log.time[0] if log.time.size > 1 else 1.0
    ax.imshow(flags, aspect="auto", interpolation="nearest", cmap=cmap, vmin=0, vmax=2,
              extent=(log.time[0], log.time[-1] + dt, flags.shape[0] - 0.5, -0.5))
    ax.set_yticks(range(flags.shape[0]))
    ax.set_ylabel("vertex")
    ax.set_xlabel("time [s]")
    ax.set_title(f"contact per vertex, trial {b} (red: obstacle, brown: ground)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_log(log, out_dir, trial: int = 0) -> list[Path]:
    """Write position, velocity, attitude, body-rate, motor and contact-raster PNGs.

    Up to 20 trials are overlaid; the contact raster shows trial ``trial``. Returns paths.
    """
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    trials = list(range(min(log.n_trials, MAX_OVERLAY)))
    if trial not in trials:
        trials = [trial] + trials[:-1]
    att = np.degrees(euler_from_quat(log.quaternion))
    paths = [
        _series_plot(plt, log, log.position, ["x", "y", "z"], "m", "position",
                     out / "position.png", trials),
        _series_plot(plt, log, log.velocity, ["vx", "vy", "vz"], "m/s", "velocity",
                     out / "velocity.png", trials),
        _series_plot(plt, log, att, ["roll", "pitch", "yaw"], "deg", "attitude (z-y-x Euler)",
                     out / "attitude.png", trials),
        _series_plot(plt, log, log.omega, ["p", "q", "r"], "rad/s", "body rates",
                     out / "body_rates.png", trials, commands=log.rate_cmd),
        _series_plot(plt, log, log.motor_thrust, ["f1", "f2", "f3", "f4"], "N",
                     "motor thrusts", out / "motor_thrusts.png", trials, commands=log.motor_cmd),
        _contact_raster(plt, log, trial, out / "contacts.png"),
    ]
    return paths
