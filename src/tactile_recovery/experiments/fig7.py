"""Figure 7, the prototype's recovery: ``campaigns/prototype-fig7.toml`` (two front sensors,
4 ms contact latency, 2.3-3.7 m/s), tabulated like Table 2
(:mod:`~tactile_recovery.experiments.table2`), and one example flight per speed
(:func:`fly_examples`), drawn like the paper's Figure 7 and the fastest animated.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .bundled import CAMPAIGN_DIR
from .campaign import load_campaign
from .metrics import campaign_records
from .scenario import scenario_from_dict

CAMPAIGN = CAMPAIGN_DIR / "prototype-fig7.toml"
TITLE = "Figure 7: the prototype's recovery (two front sensors, 4 ms latency)"
#: The paper's Figure 7: five flights at 2.3-3.7 m/s, all recovered.
PAPER = {"tactile": "3.7 m/s (five flights, 2.3-3.7 m/s, all recovered)"}
#: The animation: this long a window around the impact of the fastest example flight.
ANIMATION_WINDOW = (-0.4, 1.6)


@dataclass
class Example:
    """One example flight: its cell's impact ``speed``, its ``log`` (one trial), whether it
    ``recovered`` (the paper's criterion) and its first contact time (0 if none), s."""

    speed: float
    log: object  # SimLog
    recovered: bool
    first_contact: float

    def animation_window(self) -> tuple[float, float]:
        """:data:`ANIMATION_WINDOW` around the first contact, within the flight, s."""
        start = max(0.0, self.first_contact + ANIMATION_WINDOW[0])
        end = min(float(self.log.time[-1]), self.first_contact + ANIMATION_WINDOW[1])
        return start, end


def fly_examples(out: Path) -> list[Example]:
    """One flight per cell (speed) of :data:`CAMPAIGN`, saved as ``out/example-<speed>/log.npz``."""
    camp = load_campaign(CAMPAIGN)
    examples = []
    for cell in camp.cells:
        sc = scenario_from_dict(copy.deepcopy(cell.document), cell.where)
        log = sc.run(1)
        speed = float(cell.values["speed"])
        folder = out / f"example-{speed:.1f}"
        folder.mkdir(parents=True, exist_ok=True)
        log.save(folder / "log.npz")
        rec = campaign_records(log, sc)[0]
        t_hit = 0.0 if np.isnan(rec["first_contact_time"]) else rec["first_contact_time"]
        examples.append(Example(speed, log, bool(rec["success_paper"]), t_hit))
    return examples
