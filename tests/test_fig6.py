"""reproduce fig6 with a handful of trials: every promised file, and metrics that agree
with the log they come from."""

import json

import numpy as np
import pyarrow.parquet as pq

from tactile_recovery.reproduce import reproduce_fig6
from tactile_recovery.simulation.simulator import SimLog


def test_reproduce_fig6_writes_every_promised_file(tmp_path):
    summary = reproduce_fig6(tmp_path, trials=2, scenarios=("fig8-prototype",))
    for name in ("trials.parquet", "fig6.md", "summary.json", "fig8-prototype_flights.png",
                 "fig8-prototype_field.png", "fig8-prototype/log.npz"):
        assert (tmp_path / name).is_file(), name
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s == summary and set(s) == {"scenarios", "wall_s"}
    cell = s["scenarios"]["fig8-prototype"]
    assert cell["trials"] == 2 and 0.0 <= cell["success_rate"] <= 1.0
    assert 0.0 <= cell["recollision_free_rate"] <= 1.0
    rows = pq.read_table(tmp_path / "trials.parquet").to_pylist()
    assert len(rows) == 2 and {r["scenario"] for r in rows} == {"fig8-prototype"}
    log = SimLog.load(tmp_path / "fig8-prototype" / "log.npz")
    for b, r in enumerate(rows):
        # a success needs the path completed and no ground contact; collisions per lap
        # never exceed the collisions in all; known points came from succeeded reflexes
        assert r["success"] == (r["success_paper"] and r["path_completed"])
        assert sum(r[f"collisions_lap{i}"] for i in (1, 2, 3)) <= r["collisions"]
        assert r["collisions_known"] <= r["collisions"]
        ok = np.sum(log.reflex_events[b]["outcome"] == 1.0)
        assert log.n_known[b] == ok
