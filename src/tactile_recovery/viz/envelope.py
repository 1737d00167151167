"""The impact envelope's heat maps (``envelope.png``): per recovery controller (rows) and
obstacle (columns), the cell's speed x bank coloured by the share of the recoverable
impacts recovered, each cell annotated with its controller failures (C) and the impacts no
demonstration policy recovers (U); cells whose turn is too tight to fly (docs/envelope.md)
hatched."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..experiments.envelope import RECOVERIES


def plot_envelope(rows, path) -> None:
    """Rows of :func:`~tactile_recovery.experiments.envelope.tabulate`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = [r for r in RECOVERIES if any(x["recovery"] == r for x in rows)]
    obstacles = sorted({r["obstacle"] for r in rows}, key=lambda o: (o != "wall", o))
    speeds = sorted({r["speed"] for r in rows})
    banks = sorted({r["bank_deg"] for r in rows})
    fig, axes = plt.subplots(len(recs), len(obstacles), squeeze=False,
                             figsize=(3.3 * len(obstacles) + 1.4, 3.5 * len(recs)))
    cmap = plt.get_cmap("RdYlGn").with_extremes(bad="0.85")
    im = None
    for i, rec in enumerate(recs):
        for j, ob in enumerate(obstacles):
            ax = axes[i, j]
            grid = np.full((len(speeds), len(banks)), np.nan)
            for r in rows:
                if r["recovery"] != rec or r["obstacle"] != ob:
                    continue
                a, b = speeds.index(r["speed"]), banks.index(r["bank_deg"])
                if not r["flyable"]:
                    ax.add_patch(plt.Rectangle((b - 0.5, a - 0.5), 1, 1, fill=False, hatch="//",
                                               color="0.5", lw=0))
                    continue
                rate = r["recovered_of_recoverable"]
                grid[a, b] = np.nan if rate is None else 100 * rate
                ax.text(b, a, f"{'-' if rate is None else f'{100 * rate:.0f}'}\n"
                        f"C{r['controller_failures']} U{r['unrecoverable']}",
                        ha="center", va="center", fontsize=6.5)
            im = ax.imshow(np.ma.masked_invalid(grid), origin="lower", cmap=cmap, vmin=80,
                           vmax=100, aspect="auto")
            ax.set_xticks(range(len(banks)), [f"{b:g}" for b in banks])
            ax.set_yticks(range(len(speeds)), [f"{s:g}" for s in speeds])
            if i == len(recs) - 1:
                ax.set_xlabel("bank of the turn [deg]")
            if j == 0:
                ax.set_ylabel(f"{rec}\nspeed [m/s]")
            if i == 0:
                ax.set_title(ob)
    fig.colorbar(im, ax=axes, shrink=0.8, label="recovered of recoverable [%]")
    fig.savefig(Path(path), dpi=110)
    plt.close(fig)
