"""reproduce fig6 with a handful of trials: every promised file for both field models, metrics
that agree with the logs they come from, and the pass-side and clearance functions on
trajectories whose answers are known."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pyarrow.parquet as pq
import pytest

from tactile_recovery.control.reflex import empty_events
from tactile_recovery.experiments.fig6 import (closest_approaches, ellipse_radius, learnt_times,
                                               passes, pattern_table)
from tactile_recovery.experiments.report import build_report, render_markdown
from tactile_recovery.reproduce import reproduce_fig6
from tactile_recovery.simulation.simulator import SimLog

NAME = "fig8-prototype"


@pytest.fixture(scope="module")
def fig6_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("fig6run")
    summary = reproduce_fig6(root / "fig6", trials=2, scenarios=(NAME,))
    return root, summary


def test_reproduce_fig6_writes_every_promised_file(fig6_run):
    root, summary = fig6_run
    out = root / "fig6"
    for name in ("trials.parquet", "fig6.md", "summary.json", f"{NAME}_flights.png",
                 f"{NAME}_field.png", f"{NAME}_clearance.png", f"{NAME}_passes.png",
                 f"{NAME}/log.npz", f"{NAME}/paper/log.npz"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    s = json.loads((out / "summary.json").read_text())
    assert s == summary and set(s) == {"scenarios", "paper_model", "wall_s"}
    own, paper = s["scenarios"][NAME], s["paper_model"]["scenarios"][NAME]
    assert set(own) == set(paper) and set(own) >= {"success_rate", "recollision_free_rate",
                                                    "trials", "mean_collisions_per_lap", "seed"}
    assert own["model"] == "clearance" and paper["model"] == "paper"
    for cell in (own, paper):
        assert cell["trials"] == 2 and 0.0 <= cell["success_rate"] <= 1.0
        assert 0.0 <= cell["recollision_free_rate"] <= 1.0
        assert cell["seed"] == own["seed"]
        assert [r["lap"] for r in cell["pass_pattern"]][:3] == [1, 2, 3]
    md = (out / "fig6.md").read_text()
    assert f"| {NAME} | clearance | 2 |" in md and f"| {NAME} | paper | 2 |" in md


def test_trials_parquet_holds_both_models_and_agrees_with_their_logs(fig6_run):
    root, _ = fig6_run
    out = root / "fig6"
    rows = pq.read_table(out / "trials.parquet").to_pylist()
    assert len(rows) == 4 and {r["scenario"] for r in rows} == {NAME}
    assert sorted(r["model"] for r in rows) == ["clearance", "clearance", "paper", "paper"]
    for model, path in (("clearance", out / NAME / "log.npz"),
                        ("paper", out / NAME / "paper" / "log.npz")):
        log = SimLog.load(path)
        mine = [r for r in rows if r["model"] == model]
        assert [r["trial"] for r in mine] == [0, 1]
        for b, r in enumerate(mine):
            # a success needs the path completed and no ground contact; collisions per lap
            # never exceed the collisions in all; known points came from settled reflexes
            assert r["success"] == (r["success_paper"] and r["path_completed"])
            assert sum(r[f"collisions_lap{i}"] for i in (1, 2, 3)) <= r["collisions"]
            assert r["collisions_known"] <= r["collisions"]
            assert log.n_known[b] == np.sum(log.reflex_events[b]["outcome"] == 1.0)
            # every known point matched a settled reflex, learnt at its end
            ev = log.reflex_events[b]
            ends = ev["t_end"][ev["outcome"] == 1.0]
            np.testing.assert_array_equal(learnt_times(log, b), ends[:log.n_known[b]])


def test_the_report_shows_both_models_and_still_reads_old_folders(fig6_run):
    root, summary = fig6_run
    meta = {"package": "tactile-recovery", "version": "x", "git_commit": None, "command": None,
            "trials": 2, "seeds": {"a": 1}, "started": "s", "finished": "f",
            "wall_s": {"total": 1.0}, "machine": {"platform": "p", "cpus": 2, "memory_gib": 1,
                                                  "python": "3", "numpy": "n", "scipy": "s",
                                                  "numba": "b"}}
    md = render_markdown(build_report({"fig6": summary}, meta, root))
    assert f"| {NAME} | clearance | 2 |" in md and f"| {NAME} | paper | 2 |" in md
    assert f"fig6/{NAME}_clearance.png" in md and "| field model | lap |" in md
    old = {"scenarios": {NAME: {k: v for k, v in summary["scenarios"][NAME].items()
                                if k not in ("model", "clearance_kept", "pass_pattern")}}}
    md = render_markdown(build_report({"fig6": old}, meta, root / "nowhere"))
    assert f"| {NAME} | 2 |" in md and "field model" not in md


def _rotate(xy, yaw_deg):
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return np.stack([c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]], axis=1)


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0])
def test_passes_read_the_side_of_each_pass_from_the_radial_offset(yaw_deg):
    center, axes = np.array([0.5, -1.0, 1.2]), (2.0, 1.2)
    # polar angle about the centre: round from 0 to pi (lap 1), a back-off to pi - 0.4
    # and on again (no new pass), round to 3 pi (lap 2), then to 5 pi (lap 3)
    theta = np.concatenate([np.linspace(0.0, math.pi + 0.2, 400),
                            np.linspace(math.pi + 0.2, math.pi - 0.4, 50),
                            np.linspace(math.pi - 0.4, 5 * math.pi + 0.5, 1500)])
    # inside by 0.8 of the ellipse's radius on lap 1, outside by 1.2 on lap 2, inside on lap 3
    scale = np.where(theta < 2 * math.pi, 0.8, np.where(theta < 4 * math.pi, 1.2, 0.9))
    r = scale * ellipse_radius(theta, axes)
    xy = _rotate(np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1), yaw_deg)
    pos = np.column_stack([xy + center[:2], np.full(len(theta), 1.2)])
    cube = np.append(_rotate(np.array([[-2.0, 0.0]]), yaw_deg)[0] + center[:2], 1.2)
    time = np.arange(len(theta)) * 0.02
    ps = passes(pos, cube, center, axes, yaw_deg, time)
    assert [p["lap"] for p in ps] == [1, 2, 3]
    assert [p["side"] for p in ps] == ["inside", "outside", "inside"]
    np.testing.assert_allclose([p["offset"] for p in ps], [-0.4, 0.4, -0.2], atol=2e-3)
    # the first pass is the first arrival at pi, before the back-off
    assert ps[0]["time"] < time[400]
    table = pattern_table([dict(p, trial=0, above=False) for p in ps], laps=4)
    assert [(r["lap"], r["passes"], r["inside_rate"]) for r in table[:3]] == \
        [(1, 1, 1.0), (2, 1, 0.0), (3, 1, 1.0)]
    assert table[3]["passes"] == 0 and math.isnan(table[3]["inside_rate"])


def test_closest_approach_to_each_known_point_counts_only_after_it_was_learnt():
    # one trial flying along x at 1 m/s, ending at t = 8 s; a second with no known points
    time = np.arange(11, dtype=float)
    position = np.zeros((11, 2, 3))
    position[:, 0, 0] = time
    events = empty_events(2)
    ev = events[0]
    for e, (t, loc, t_end, outcome) in enumerate([(3.0, (3.0, 1.0, 0.0), 4.0, 1.0),
                                                  (4.5, (100.0, 0.0, 0.0), 5.0, 2.0),
                                                  (5.5, (2.0, 0.5, 0.0), 6.0, 1.0)]):
        ev[e]["t"], ev[e]["location"], ev[e]["t_end"], ev[e]["outcome"] = t, loc, t_end, outcome
    known = np.zeros((2, 4, 3))
    # a point given before the flight, then the two settled reflexes' locations
    known[0, :3] = [(0.0, 2.0, 0.0), (3.0, 1.0, 0.0), (2.0, 0.5, 0.0)]
    log = SimpleNamespace(time=time, position=position, t_end=np.array([8.0, 10.0]),
                          reflex_events=events, n_reflex_events=np.array([3, 0]),
                          known_points=known, n_known=np.array([3, 0]), n_trials=2)
    np.testing.assert_array_equal(learnt_times(log, 0), [0.0, 4.0, 6.0])
    got = closest_approaches(log)
    assert [(a["trial"], a["point"], a["t_learnt"]) for a in got] == \
        [(0, 0, 0.0), (0, 1, 4.0), (0, 2, 6.0)]
    # (0, 2): at x = 0; (3, 1): from x = 4 on, not 1 m at x = 3 before it was known;
    # (2, 0.5): from x = 6 on, the trial's rows up to t < 8
    np.testing.assert_allclose([a["distance"] for a in got],
                               [2.0, math.sqrt(2.0), math.hypot(4.0, 0.5)])
