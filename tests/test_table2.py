"""A small Table 2: the outputs it promises, and tactile beating agnostic at 4 m/s."""

import json
from pathlib import Path

from tactile_recovery.cli import main
from tactile_recovery.reproduce import reproduce_table2

ROOT = Path(__file__).resolve().parents[1]


def test_small_table2_shows_tactile_beating_agnostic_at_4_ms(tmp_path):
    camp = tmp_path / "small.toml"
    camp.write_text(f'''
name = "small"
scenario = "{(ROOT / 'scenarios' / 'table2-wall.toml').as_posix()}"
seed = 3
trials = 6
chunk = 6
[grid]
preset = ["agnostic", "accelerometer", "tactile"]
speed = {{ paths = ["initial.speed", "reference.speed"], values = [1.0, 4.0] }}
''')
    out = tmp_path / "t2"
    summary = reproduce_table2(out, campaign=camp, workers=1)
    for name in ("trials.parquet", "table2.csv", "table2.md", "table2.png", "table2_outcomes.png",
                 "table2_estimate.png", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    assert json.loads((out / "summary.json").read_text()) == summary
    assert set(summary) >= {"success_rate", "hover_rate", "max_speed_all_recovered",
                            "trials_per_cell", "wall_s"}
    assert summary["trials_per_cell"] == 6
    assert set(summary["success_rate"]["tactile"]) == {"1.0", "4.0"}
    assert summary["hover_rate"]["tactile"]["4.0"] == 1.0
    assert summary["hover_rate"]["agnostic"]["4.0"] == 0.0
    assert summary["hover_rate"]["tactile"]["4.0"] > summary["hover_rate"]["agnostic"]["4.0"]
    md = (out / "table2.md").read_text()
    assert "| 4.0 |" in md and "paper" in md
    # the classes: every trial in one; a "success" by the paper's criterion that did not
    # hover clear is named for what it was
    rates = summary["outcome_rates"]
    for c in ("agnostic", "accelerometer", "tactile"):
        for speed in ("1.0", "4.0"):
            assert abs(sum(rates[c][speed].values()) - 1.0) < 1e-9
            assert rates[c][speed]["recovered"] == summary["hover_rate"][c][speed]
            # the paper's successes are the airborne classes, never a fall
            airborne = sum(rates[c][speed][k] for k in ("recovered", "unsettled", "pinned"))
            assert abs(airborne - summary["success_rate"][c][speed]) < 1e-9
    assert rates["agnostic"]["4.0"]["pinned"] > 0.5  # it flies on into the wall
    est = summary["estimate_error"]
    # the tactile estimate re-converged (a time), the accelerometer's later or not at all
    t_acc = est["accelerometer"]["4.0"]["median_converged_time"]
    assert est["tactile"]["4.0"]["converged_rate"] == 1.0
    assert t_acc is None or est["tactile"]["4.0"]["median_converged_time"] < t_acc
    assert est["tactile"]["4.0"]["median_velocity_error_after_20ms"] < \
        est["accelerometer"]["4.0"]["median_velocity_error_after_20ms"]
    assert "pinned" in md and "re-converge" in md


def test_reproduce_rejects_unknown_experiments(tmp_path, capsys):
    import pytest

    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "fig99", "--out", str(tmp_path)])
    assert exc.value.code == 2
