"""The fault campaigns' figure (``faults.png``): success against severity, one panel per
fault, one line per scenario, each scenario's fault-free success dashed."""

from __future__ import annotations

import math
from pathlib import Path


def plot_faults(summary: dict, path) -> None:
    """``summary``: :func:`~tactile_recovery.experiments.faults.run_faults`'s."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted(summary["faults"])
    cols = 4
    rows = max(1, math.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.9 * rows), sharey=True,
                             squeeze=False)
    colours = {}
    for ax, name in zip(axes.flat, names):
        sevs = list(summary["faults"][name])
        for scen, per in summary["by_scenario"].items():
            rates = per.get(name, {})
            y = [100 * rates[s] if rates.get(s) is not None else math.nan for s in sevs]
            (line,) = ax.plot(range(len(sevs)), y, "o-", color=colours.get(scen), label=scen)
            colours[scen] = line.get_color()
            free = summary["fault_free"].get(scen)
            if free is not None:
                ax.axhline(100 * free, color=colours[scen], ls="--", lw=0.8)
        ax.set_xticks(range(len(sevs)))
        ax.set_xticklabels(sevs, fontsize=7, rotation=20)
        ax.set_title(name, fontsize=9)
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(names):]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_ylabel("success [%]")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower right", fontsize=8, frameon=False,
               title="dashed: fault-free", title_fontsize=8)
    fig.tight_layout()
    fig.savefig(Path(path), dpi=100)
    plt.close(fig)
