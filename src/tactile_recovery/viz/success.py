"""Success rate against impact speed per controller, by both criteria: the figure of Table 2
(``table2.png``) and of Figure 7's campaign (``fig7.png``)."""

from __future__ import annotations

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
