"""Outcome classes of impact trials and the estimate's recovery after the impact: the rules on
small fabricated logs, each class on real trials, and the sensitivity study's bookkeeping."""

import math
from pathlib import Path

import numpy as np
import pytest
import tomllib

from tactile_recovery.errors import ConfigError
from tactile_recovery.experiments import sensitivity
from tactile_recovery.experiments.metrics import (
    ESTIMATE_CONVERGED,
    OUTCOMES,
    estimate_recovery,
    outcome_class,
    trial_summaries,
)
from tactile_recovery.experiments.scenario import scenario_from_dict
from tactile_recovery.math3d import rotmat, tilt_angle

ROOT = Path(__file__).resolve().parents[1]
DT = 0.01
T = np.arange(0.0, 3.5 + 1e-9, DT)


def _log(obstacle=(), ground_at=None, tilt=None, t_end=3.5, status="completed"):
    """Fabricated rows: obstacle contact in the spans ``obstacle`` [(t0, t1)], ground contact
    from ``ground_at``, the tilt ``tilt(t)`` (default level)."""
    ob = np.zeros(T.size, bool)
    for t0, t1 in obstacle:
        ob |= (T >= t0 - 1e-9) & (T <= t1 + 1e-9)
    gr = np.zeros(T.size, bool) if ground_at is None else T >= ground_at - 1e-9
    if ground_at is not None:
        t_end, status = ground_at, "ground_contact"
    tl = np.zeros(T.size) if tilt is None else np.array([tilt(t) for t in T])
    return dict(time=T, t_end=t_end, status=status, obstacle=ob, ground=gr, tilt_deg=tl)


def test_each_class_on_fabricated_logs():
    # hovering clear after a bounce off the wall
    assert outcome_class(**_log([(0.5, 0.52)]), final_speed=0.05,
                         final_tilt_deg=2.0) == "recovered"
    # the same, but still drifting at the end
    assert outcome_class(**_log([(0.5, 0.52)]), final_speed=0.8,
                         final_tilt_deg=2.0) == "unsettled"
    # pressed against the wall to the end (at rest: it is not hovering clear of it)
    assert outcome_class(**_log([(0.5, 3.49)]), final_speed=0.0,
                         final_tilt_deg=3.0) == "pinned"
    # chattering against the wall: touches within the last PINNED_WINDOW count
    assert outcome_class(**_log([(0.5, 0.6), (3.2, 3.21)]), final_speed=0.1,
                         final_tilt_deg=3.0) == "pinned"
    # tumbled past 90 deg and hit the ground
    assert outcome_class(**_log([(0.5, 0.55)], ground_at=1.2,
                                tilt=lambda t: min(170.0, 300 * max(0.0, t - 0.5))),
                         final_speed=4.0, final_tilt_deg=170.0) == "flipped"
    # slid down the wall: in contact until just before the ground, never tipped over
    assert outcome_class(**_log([(0.5, 1.15)], ground_at=1.2, tilt=lambda t: 30.0),
                         final_speed=1.0, final_tilt_deg=30.0) == "slid_down"
    # lost the height upright, clear of the wall
    assert outcome_class(**_log([(0.5, 0.55)], ground_at=1.6, tilt=lambda t: 20.0),
                         final_speed=2.0, final_tilt_deg=20.0) == "fell_upright"
    assert outcome_class(**_log([(0.5, 0.55)], status="out_of_bounds", t_end=2.0),
                         final_speed=9.0, final_tilt_deg=5.0) == "out_of_bounds"
    assert outcome_class(**_log(status="non_finite", t_end=0.3), final_speed=math.nan,
                         final_tilt_deg=math.nan) == "non_finite"


def test_ground_contact_counts_even_when_the_trial_ran_on():
    # end_on_ground_contact = false: the status says completed, the rows say it touched
    log = _log([(0.5, 0.55)])
    log["ground"] = (T > 1.0) & (T < 1.1)
    assert outcome_class(**log, final_speed=0.0, final_tilt_deg=1.0) == "fell_upright"
    # a tilt beyond 90 deg after the ground contact does not make it a flip
    log["tilt_deg"] = np.where(T > 2.0, 120.0, 10.0)
    assert outcome_class(**log, final_speed=0.0, final_tilt_deg=120.0) == "fell_upright"


def test_estimate_recovery_on_fabricated_errors():
    t = np.arange(0, 1.0, 0.004)
    alive = np.ones(t.size, bool)
    err = np.where(t < 0.2, 0.05, 0.05 + 6.0 * np.exp(-(t - 0.2) / 0.01))
    err[t < 0.2] = 0.05
    median, conv = estimate_recovery(t, err, 0.2, alive)
    # the error falls below 0.5 m/s when 6 exp(-s/0.01) < 0.45: s = 0.01 ln(6/0.45)
    expect = 0.01 * math.log(6.0 / (ESTIMATE_CONVERGED - 0.05))
    assert abs(conv - expect) <= 0.004 + 1e-9
    window = (t >= 0.2) & (t <= 0.3 + 1e-12)
    assert median == pytest.approx(float(np.median(err[window])))
    # never above the threshold: converged at once; still above at the end: never
    assert estimate_recovery(t, np.full(t.size, 0.1), 0.2, alive)[1] == 0.0
    assert math.isinf(estimate_recovery(t, np.where(t > 0.5, 2.0, 0.1), 0.2, alive)[1])
    # a second excursion counts: converged only after the last one
    err2 = err.copy()
    err2[(t > 0.6) & (t < 0.64)] = 1.0
    assert estimate_recovery(t, err2, 0.2, alive)[1] == pytest.approx(0.64 - 0.2, abs=0.0041)
    # no rows after the impact: undefined
    assert math.isnan(estimate_recovery(t, err, 2.0, alive)[0])


def _wall(preset="tactile", speed=4.0, trials=6, seed=3, position_jitter=None, **sim):
    """Table 2's wall scenario at ``speed`` (``position_jitter``, ``sim`` keys overridden)."""
    doc = tomllib.loads((ROOT / "scenarios" / "table2-wall.toml").read_text())
    doc.update(preset=preset, trials=trials, seed=seed)
    doc["initial"]["speed"] = doc["reference"]["speed"] = speed
    if position_jitter is not None:
        doc["initial"]["position_jitter"] = position_jitter
    doc.setdefault("sim", {}).update(sim)
    return scenario_from_dict(doc)


def _run(preset: str, speed: float, trials: int = 6, seed: int = 3):
    sc = _wall(preset, speed, trials, seed)
    log = sc.run()
    return sc, log, trial_summaries(log, sc.vehicle.vertices)


def test_real_trials_hovering_and_pinned():
    sc, log, recs = _run("tactile", 4.0)
    r_shell = sc.vehicle.shell_radius
    for b, r in enumerate(recs):
        assert r["outcome_class"] == "recovered"
        # independent of the rule: at rest and farther from the wall (x = 0) than the shell
        assert r["final_speed"] < 0.3 and -r["final_position"][0] > r_shell
        assert r["success_hover"]
    sc, log, recs = _run("agnostic", 5.0)
    for b, r in enumerate(recs):
        assert r["outcome_class"] == "pinned"
        assert r["success_paper"] and not r["success_hover"]  # the paper's criterion: success
        # the centre is nearer the wall than the shell reaches and the wall pushes back
        assert -r["final_position"][0] < r_shell
        assert log.contact_force[-1, b, 0] < -1.0


def test_real_trials_flipped_and_slid_down():
    _, log, recs = _run("agnostic", 3.0)
    R = rotmat(log.quaternion)
    for b, r in enumerate(recs):
        assert r["outcome_class"] == "flipped"
        # before the ground contact its thrust axis pointed down and it fell thrust-less:
        # the world-z component of the rotor thrust was negative in some row
        k = int(np.flatnonzero((log.contact_flags[:, b] == 2).any(axis=1))[0])
        lift = R[:k, b, 2, 2] * log.motor_thrust[:k, b].sum(axis=1)
        assert (lift < 0).any()
    _, log, recs = _run("agnostic", 1.0, trials=10)
    slid = [b for b, r in enumerate(recs) if r["outcome_class"] == "slid_down"]
    assert slid
    tilt = np.degrees(tilt_angle(log.quaternion))
    for b in slid:
        k = int(np.flatnonzero((log.contact_flags[:, b] == 2).any(axis=1))[0])
        before = slice(max(0, k - 20), k)
        # pressed on the wall while coming down, upright, until the ground
        assert (log.contact_flags[before, b] == 1).any()
        assert (tilt[: k + 1, b] < 90).all()
        assert log.velocity[k - 1, b, 2] < 0
    assert {r["outcome_class"] for r in recs} <= set(OUTCOMES)


def test_estimate_after_the_impact_tactile_against_agnostic():
    _, _, tac = _run("tactile", 6.0)
    _, _, acc = _run("accelerometer", 6.0)
    t = [r["estimate_converged_time"] for r in tac]
    a = [r["estimate_converged_time"] for r in acc]
    # the collision jump: the tactile estimate is back within 0.5 m/s sooner in every trial
    assert max(t) < min(a)
    assert np.median([r["velocity_error_window"] for r in tac]) < \
        np.median([r["velocity_error_window"] for r in acc])


def test_sensitivity_value_text_and_bad_sweeps(tmp_path):
    assert sensitivity.value_text("latency", 0.02) == "20 ms"
    assert sensitivity.value_text("rate", 50.0) == "50 Hz"
    assert sensitivity.value_text("gate", 25.0) == "5 sigma"
    assert sensitivity.value_text("gate", 0.0) == "off"
    assert sensitivity.value_text("rejects", 2) == "2"
    assert sensitivity.value_text("rejects", 0) == "no limit"
    with pytest.raises(ConfigError, match="not among"):
        sensitivity.run_sensitivity(tmp_path, trials=1, sweeps=["nope"])


def test_sensitivity_one_small_sweep(tmp_path):
    _, summary = sensitivity.run_sensitivity(tmp_path, trials=1, workers=1, sweeps=["rate"])
    s = summary["sweeps"]["rate"]
    assert s["path"] == "sensors.mocap_rate" and s["values"] == [50.0, 100.0, 150.0, 200.0]
    assert set(s["max_speed_all_recovered"]) == {"agnostic", "accelerometer", "tactile"}
    for c, speeds in s["max_speed_all_recovered"].items():
        hover = s["max_speed_all_hovering"][c]
        for v, h in zip(speeds, hover):  # hovering clear is the stricter criterion
            assert (h or 0.0) <= (v or 0.0)
    # the speed reported is the campaign's own: recomputed from its trials
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "rate" / "trials.parquet")
    cols = {n: table.column(n).to_pylist() for n in ("preset", "speed", "rate", "success_paper")}
    for i, value in enumerate(s["values"]):
        fails = sorted(sp for p, sp, r, ok in zip(*cols.values())
                       if p == "tactile" and r == value and not ok)
        first_fail = fails[0] if fails else math.inf
        speeds = sorted({sp for sp in cols["speed"] if sp < first_fail})
        expect = speeds[-1] if speeds else None
        assert s["max_speed_all_recovered"]["tactile"][i] == expect
    md = (tmp_path / "sensitivity.md").read_text()
    assert "200 Hz (Table 2's setting)" in md
    assert (tmp_path / "sensitivity.csv").read_text().count("\n") == 1 + 4 * 3


def test_estimate_medians_count_never_and_report_readings_survive_partial_summaries():
    from tactile_recovery.experiments.report import _estimate_reading, _outcome_reading, _sensitivity_reading
    from tactile_recovery.experiments.table2 import _median

    # half the trials never re-converged: the cell's median is "never"
    assert math.isinf(_median([0.03, math.inf], censored=True))
    assert _median([0.03, 0.05, math.inf], censored=True) == 0.05
    assert _median([0.03, math.inf, None, math.nan]) == 0.03  # uncensored: finite only
    # a summary with one controller and one speed, the estimate never back, no pinned trial
    s = {"success_rate": {"accelerometer": {"8.0": 0.0}},
         "outcome_rates": {"accelerometer": {"8.0": {c: (1.0 if c == "flipped" else 0.0)
                                                     for c in OUTCOMES}}},
         "estimate_error": {"accelerometer": {"8.0": {
             "median_velocity_error_after_20ms": 11.0, "median_velocity_error_window": 0.6,
             "median_converged_time": None, "converged_rate": 0.25}}}}
    assert "none of the accelerometer controller's trials stayed off the ground" in \
        _outcome_reading(s)
    text = _estimate_reading(s)
    assert "only 25 %" in text and "pinned" not in text
    # a sweep where even 0.5 m/s failed somewhere: "none", never a match with 0.5 m/s
    sens = {"paper": {"agnostic": 0.5, "accelerometer": 3.0},
            "sweeps": {"gate": {"values": [0.0, 25.0],
                                "max_speed_all_recovered": {"agnostic": [None, None],
                                                            "accelerometer": [8.0, 2.5]}}}}
    text = _sensitivity_reading(sens)
    assert "agnostic (paper 0.5 m/s): gate none m/s; within 0.5 m/s of the paper's with no " \
           "setting" in text
    assert "accelerometer (paper 3.0 m/s): gate 2.5-8.0 m/s; within 0.5 m/s of the paper's " \
           "with gate 5 sigma" in text


def test_a_folder_written_without_the_classes_is_refused(tmp_path):
    import pyarrow as pa

    from tactile_recovery.experiments.metrics import require_current_columns

    old = pa.table({"preset": ["tactile"], "speed": [1.0], "success_paper": [True]})
    with pytest.raises(ConfigError, match="older version.*outcome_class.*new folder"):
        require_current_columns(old, tmp_path)
    mixed = pa.table({"outcome_class": ["recovered", None], "velocity_error_window": [0.1, 0.2],
                      "estimate_converged_time": [0.0, 0.1]})
    with pytest.raises(ConfigError, match="outcome_class"):
        require_current_columns(mixed, tmp_path)
    require_current_columns(mixed.slice(0, 1), tmp_path)  # current: no error


JITTER = [0.3, 0.3, 0.3]


def test_the_window_after_contact_ends_each_trial_the_same_time_after_its_impact():
    """``sim.window_after_contact``: every trial completes that long after its own first
    obstacle contact -- the impact the metrics find in its log, at the control rate and at
    a coarser log -- and flies the same trajectory as without the window until then; a
    trial that touches nothing ends that long before its duration."""
    for rate in (500.0, 250.0):
        # the wall met at different times: the start jittered along the approach too
        base = _wall(position_jitter=JITTER, duration=3.5, log_rate=rate).run()
        win = _wall(position_jitter=JITTER, duration=3.5, log_rate=rate,
                    window_after_contact=1.252)
        log = win.run()
        recs = trial_summaries(log, win.vehicle.vertices)
        firsts = set()
        for b, r in enumerate(recs):
            t0 = r["first_contact_time"]
            assert t0 is not None and r["status"] == "completed"
            firsts.add(round(t0, 6))
            assert log.t_end[b] == pytest.approx(t0 + 1.252, abs=1e-9), (rate, b)
            k = int(np.flatnonzero(np.isclose(base.time, log.t_end[b]))[0])
            np.testing.assert_array_equal(log.position[:k + 1, b], base.position[:k + 1, b])
            # its final state is the state the unwindowed trial had then
            np.testing.assert_array_equal(log.final_state[b, 0:3], base.position[k, b])
        assert len(firsts) > 1  # the impacts came at different times, and so did the ends
    # stepped one control step at a time: the same ends and final states
    batch = win.batch()
    while batch.running.any():
        batch.step()
    np.testing.assert_array_equal(batch.state, log.final_state)
    # the rows after every trial's end dropped (the log is sized for the duration): the same
    # records
    cut = log.until(float(log.t_end.max()))
    assert cut.time.size < log.time.size and cut.time[-1] <= log.t_end.max() + 1e-12
    assert trial_summaries(cut, win.vehicle.vertices) == recs
    # nothing to touch: hovering, it ends window_after_contact before its duration
    doc = tomllib.loads((ROOT / "scenarios" / "hover.toml").read_text())
    doc.update(trials=2)
    doc.setdefault("sim", {}).update(duration=2.0, window_after_contact=0.5)
    log = scenario_from_dict(doc).run()
    assert np.allclose(log.t_end, 1.5) and set(log.status_names) == {"completed"}


def test_the_window_after_contact_is_checked():
    # table2-wall logs at 250 Hz: the window a whole number of 4 ms rows, within the duration
    for bad in (3.5, 3.4999, 0.002, 0.006, -1.0, float("nan")):
        with pytest.raises(ConfigError, match=r"sim\.window_after_contact"):
            _wall(position_jitter=JITTER, duration=3.5, window_after_contact=bad)
    _wall(position_jitter=JITTER, duration=3.5, window_after_contact=0.004)  # one row
