"""``tactile-recovery run`` on a path scenario scores it like Figure 6: summary.json gains a
``path`` key (rates, means, per-trial path metrics from ``metrics.path_records``); the
other keys stay as they were, and a non-path scenario has no ``path`` key."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tactile_recovery.cli import main
from tactile_recovery.experiments.metrics import json_safe, path_records
from tactile_recovery.experiments.scenario import load_scenario
from tactile_recovery.simulation import SimLog

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "scenarios"

#: A small lab ellipse blocked by a box on the path (fig8-prototype's geometry), one lap,
#: 10 s: a fraction of a second of wall time for two trials.
PATH_SCENARIO = """\
name = "tiny-path"
trials = 5
seed = 8
preset = "tactile"

[sim]
duration = 10.0
log_rate = 50
end_on_ground_contact = true

[initial]
position = [2.0, 0.0, 1.2]
attitude_rpy_deg = [0.0, 0.0, 90.0]
position_jitter = [0.25, 0.25, 0.25]

[reference]
type = "path"
laps = 1

[path]
type = "ellipse"
center = [0.0, 0.0, 1.2]
semi_axes = [2.0, 1.2]

[field]
speed = 1.5

[reflex]
after = "resume"

[[obstacles]]
type = "box"
center = [-2.0, 0.0, 1.2]
size = [0.6, 0.6, 0.6]
"""

#: The keys ``run`` wrote before the ``path`` key existed.
BASE_KEYS = {"scenario", "seed", "wall_s", "duration_s", "n_trials", "status_counts", "trials"}
RATES = {"success_rate": "success", "path_completed_rate": "path_completed",
         "recollision_free_rate": "recollision_free", "no_ground_contact_rate": "success_paper"}


def _strict(text: str):
    """Parse strict JSON: NaN or Infinity anywhere fails."""
    def bad(name):
        raise AssertionError(f"non-strict JSON constant {name}")
    return json.loads(text, parse_constant=bad)


@pytest.fixture(scope="module")
def path_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("path-run")
    scen = d / "tiny-path.toml"
    scen.write_text(PATH_SCENARIO)
    out = d / "out"
    rc = main(["run", str(scen), "--out", str(out), "--trials", "2"])
    assert rc == 0
    return scen, out, _strict((out / "summary.json").read_text())


def test_path_summary_has_typed_per_trial_records(path_run):
    _, _, summary = path_run
    assert set(summary) == BASE_KEYS | {"path"}
    assert summary["n_trials"] == 2 and len(summary["trials"]) == 2
    ps = summary["path"]
    assert ps["laps"] == 1
    trials = ps["trials"]
    assert [t["trial"] for t in trials] == [0, 1]
    for t in trials:
        for key in ("success", "success_paper", "path_completed", "recollision_free"):
            assert isinstance(t[key], bool), key
        for key in ("collisions", "collisions_known", "collisions_lap1"):
            assert isinstance(t[key], int) and not isinstance(t[key], bool), key
            assert t[key] >= 0
        assert t["collisions_known"] <= t["collisions"]
        assert t["collisions_lap1"] <= t["collisions"]
        assert t["recollision_free"] == (t["collisions_known"] == 0)
        assert t["success"] == (t["success_paper"] and t["path_completed"])
        # time to complete: a time within the run when the path was completed, else null
        if t["path_completed"]:
            assert isinstance(t["time_to_complete"], float)
            assert 0.0 < t["time_to_complete"] <= summary["duration_s"]
        else:
            assert t["time_to_complete"] is None
        assert isinstance(t["laps_flown"], float) and isinstance(t["max_deviation"], float)
        assert t["rms_deviation_after_last_collision"] is None or isinstance(
            t["rms_deviation_after_last_collision"], float)


def test_path_rates_are_the_means_of_the_trials(path_run):
    _, _, summary = path_run
    ps = summary["path"]
    trials = ps["trials"]
    for rate, key in RATES.items():
        assert isinstance(ps[rate], float) and 0.0 <= ps[rate] <= 1.0
        assert ps[rate] == pytest.approx(np.mean([t[key] for t in trials])), rate
    assert ps["mean_collisions"] == pytest.approx(np.mean([t["collisions"] for t in trials]))
    assert ps["mean_collisions_known"] == pytest.approx(
        np.mean([t["collisions_known"] for t in trials]))
    assert ps["mean_collisions_per_lap"] == pytest.approx(
        [np.mean([t["collisions_lap1"] for t in trials])])
    done = [t["time_to_complete"] for t in trials if t["time_to_complete"] is not None]
    if done:
        assert ps["mean_time_to_complete"] == pytest.approx(np.mean(done))
    else:
        assert ps["mean_time_to_complete"] is None  # NaN of no trial -> null


def test_path_records_are_those_of_the_saved_log(path_run):
    """The summary's records are metrics.path_records of the log run wrote, not a copy."""
    scen, out, summary = path_run
    sc = load_scenario(scen)
    recs = json_safe(path_records(SimLog.load(out / "log.npz"), sc))
    assert len(recs) == 2
    for t, r in zip(summary["path"]["trials"], recs):
        for key, value in t.items():
            if isinstance(value, float):
                assert math.isclose(value, r[key], rel_tol=1e-12), key
            else:
                assert value == r[key], key


def test_non_path_scenario_has_no_path_key(tmp_path):
    out = tmp_path / "hover"
    assert main(["run", str(SCEN / "hover.toml"), "--out", str(out), "--trials", "2"]) == 0
    summary = _strict((out / "summary.json").read_text())
    assert set(summary) == BASE_KEYS
    assert "path" not in summary
