"""The figures of Table 2 and Figure 7's campaign, per controller against impact speed:
success by both criteria (``table2.png``, ``fig7.png``), the outcome classes stacked
(``*_outcomes.png``), the velocity estimate after the impact (``*_estimate.png``); and the
sensitivity study's all-recovered speeds (``sensitivity.png``)."""

from __future__ import annotations

import itertools
from pathlib import Path

from ..experiments.table2 import controllers


def plot_success_rates(rows, path) -> None:
    """Rows of :func:`~tactile_recovery.experiments.table2.tabulate`: the paper's criterion
    (no ground contact) on the left, ours (hovering at the end) on the right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, key, title in ((axes[0], "success_rate", "no ground contact (paper)"),
                           (axes[1], "hover_rate", "hovering at the end (ours)")):
        for c in controllers(rows):
            rs = sorted((r for r in rows if r["controller"] == c), key=lambda r: r["speed"])
            ax.plot([r["speed"] for r in rs], [100 * r[key] for r in rs], "o-", label=c)
        ax.set_title(title)
        ax.set_ylim(-5, 105)
        ax.set_xlabel("collision speed [m/s]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("trials recovered [%]")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(Path(path), dpi=110)
    plt.close(fig)


#: One colour per outcome class: greens for airborne, reds for falls, greys for the rest.
OUTCOME_COLOURS = {"recovered": "#2ca02c", "unsettled": "#98df8a", "pinned": "#ff7f0e",
                   "fell_upright": "#f4a3a3", "slid_down": "#d62728", "flipped": "#7f0000",
                   "out_of_bounds": "#7f7f7f", "non_finite": "#000000"}


def plot_outcomes(rows, path) -> None:
    """What became of every trial: the outcome classes stacked per speed, one panel per
    controller (rows of :func:`~tactile_recovery.experiments.table2.tabulate`), with the
    paper's criterion (no ground contact) drawn over them as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from ..experiments.metrics import OUTCOME_LABELS, OUTCOMES

    ctrls = controllers(rows)
    fig, axes = plt.subplots(1, len(ctrls), figsize=(4.2 * len(ctrls) + 2.3, 3.8),
                             sharey=True, squeeze=False)
    seen = set()
    for ax, c in zip(axes[0], ctrls):
        rs = sorted((r for r in rows if r["controller"] == c), key=lambda r: r["speed"])
        x = [r["speed"] for r in rs]
        width = 0.8 * (min(b - a for a, b in itertools.pairwise(x)) if len(x) > 1 else 0.5)
        bottom = [0.0] * len(rs)
        for o in OUTCOMES:
            h = [100 * r[f"rate_{o}"] for r in rs]
            if not any(h):
                continue
            seen.add(o)
            ax.bar(x, h, width, bottom=bottom, color=OUTCOME_COLOURS[o])
            bottom = [b + v for b, v in zip(bottom, h)]
        ax.plot(x, [100 * r["success_rate"] for r in rs], "k.--", lw=1)
        ax.set_title(c)
        ax.set_ylim(0, 105)
        ax.set_xlabel("collision speed [m/s]")
    axes[0, 0].set_ylabel("trials [%]")
    handles = [Patch(color=OUTCOME_COLOURS[o], label=OUTCOME_LABELS[o]) for o in OUTCOMES
               if o in seen]
    handles.append(Line2D([], [], color="k", marker=".", ls="--", lw=1,
                          label="no ground contact\n(paper's criterion)"))
    fig.legend(handles=handles, loc="center right", fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0, 1 - 2.3 / fig.get_figwidth(), 1))
    fig.savefig(Path(path), dpi=110)
    plt.close(fig)


def plot_estimate_error(rows, path) -> None:
    """The estimate after the impact, per controller against the impact speed: the median
    velocity-estimate error 20 ms after it (left) and over the 100 ms after it (centre), and
    the median time until it stays within 0.5 m/s of the truth (right; drawn at the top when
    half or more never re-converged)."""
    import math

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..experiments.metrics import ESTIMATE_CONVERGED, ESTIMATE_ERROR_DELAY, ESTIMATE_ERROR_WINDOW

    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    finite = [r["median_estimate_converged_time"] for r in rows
              if math.isfinite(r["median_estimate_converged_time"])]
    top = 1000 * max(finite + [0.05]) * 1.25
    for c in controllers(rows):
        rs = sorted((r for r in rows if r["controller"] == c), key=lambda r: r["speed"])
        x = [r["speed"] for r in rs]
        (line,) = axes[0].plot(x, [r["median_velocity_error_after_impact"] for r in rs], "o-",
                               label=c)
        axes[1].plot(x, [r["median_velocity_error_window"] for r in rs], "o-",
                     color=line.get_color(), label=c)
        t = [r["median_estimate_converged_time"] for r in rs]
        axes[2].plot(x, [1000 * v if math.isfinite(v) else math.nan for v in t], "o-",
                     color=line.get_color(), label=c)
        never = [xi for xi, v in zip(x, t) if math.isinf(v)]
        if never:
            axes[2].plot(never, [top] * len(never), "^", color=line.get_color(), mfc="none")
    axes[0].set_ylabel("median |v_est - v| [m/s]")
    axes[0].set_title(f"{1000 * ESTIMATE_ERROR_DELAY:.0f} ms after the impact")
    axes[1].set_ylabel("median |v_est - v| [m/s]")
    axes[1].set_title(f"median over the {1000 * ESTIMATE_ERROR_WINDOW:.0f} ms after it")
    axes[2].set_ylabel(f"time until within {ESTIMATE_CONVERGED} m/s [ms]")
    axes[2].set_title("re-convergence (open triangles: never)")
    axes[2].set_ylim(0, top * 1.05)
    for ax in axes:
        ax.set_xlabel("collision speed [m/s]")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(Path(path), dpi=110)
    plt.close(fig)


def plot_sensitivity(summary: dict, path) -> None:
    """Each controller's all-recovered speed against each sweep's setting
    (:func:`~tactile_recovery.experiments.sensitivity.run_sensitivity`'s summary): the paper's
    criterion solid, ours (hovering clear) dashed, the paper's speeds as dotted lines, the
    setting Table 2 runs with marked. A speed of 0: not even 0.5 m/s recovered every trial."""
    import math

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..experiments.sensitivity import SWEEPS, TABLE2_SETTING

    sweeps = [(name, what) for name, _, _, what in SWEEPS if name in summary["sweeps"]]
    fig, axes = plt.subplots(1, len(sweeps), figsize=(4.6 * len(sweeps), 3.9), sharey=True,
                             squeeze=False)
    colours = {}
    for ax, (name, what) in zip(axes[0], sweeps):
        s = summary["sweeps"][name]
        values = s["values"]
        if name == "latency":
            x, label = [1000 * v for v in values], "motion-capture latency [ms]"
        elif name == "rate":
            x, label = list(values), "motion-capture rate [Hz]"
        elif name == "rejects":  # no limit drawn to the right of the largest
            n = [v for v in values if v > 0]
            never = 1.5 * max(n) if n else 1.0
            x = [v if v > 0 else never for v in values]
            label = "poses rejected in a row, at most"
            ax.set_xticks(sorted(set(x)))
            ax.set_xticklabels([f"{v:g}" if v != never else "no limit" for v in sorted(set(x))])
        else:  # gate: k sigma, off drawn to the right of the widest gate
            ks = [math.sqrt(v) for v in values if v > 0]
            off = 1.2 * max(ks) if ks else 1.0
            x = [math.sqrt(v) if v > 0 else off for v in values]
            label = "position gate k [sigma] (NIS <= k^2)"
            ax.set_xticks(sorted(set(x)))
            ax.set_xticklabels([f"{v:.3g}" if v != off else "off" for v in sorted(set(x))])
        order = sorted(range(len(x)), key=lambda i: x[i])
        for c, speeds in s["max_speed_all_recovered"].items():
            hov = s["max_speed_all_hovering"][c]
            ys = [speeds[i] or 0.0 for i in order]
            (line,) = ax.plot([x[i] for i in order], ys, "o-", color=colours.get(c), label=c)
            colours[c] = line.get_color()
            ax.plot([x[i] for i in order], [hov[i] or 0.0 for i in order], "s--", ms=3,
                    color=colours[c], alpha=0.6)
        for c, v in summary["paper"].items():
            if c in colours and c != "tactile":
                ax.axhline(v, color=colours[c], ls=":", lw=1)
        t2 = TABLE2_SETTING[name]
        if t2 in values:
            ax.axvline(x[values.index(t2)], color="0.6", lw=0.8)
        ax.set_xlabel(label)
        ax.set_title(what)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("all trials recovered up to [m/s]")
    axes[0, 0].set_ylim(-0.3, 8.5)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    from matplotlib.lines import Line2D

    handles += [Line2D([], [], color="k", ls="-"), Line2D([], [], color="k", ls="--"),
                Line2D([], [], color="k", ls=":"), Line2D([], [], color="0.6", lw=0.8)]
    labels += ["no ground contact (paper's criterion)", "hovering clear (ours)",
               "the paper's speed", "Table 2's setting"]
    axes[0, 0].legend(handles, labels, fontsize=7, loc="center left")
    fig.tight_layout()
    fig.savefig(Path(path), dpi=110)
    plt.close(fig)
