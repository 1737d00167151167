"""Injected faults (simulation.faults): each happens when and as configured, is logged, and
bad [faults] input is one clear error naming the key."""

import math
from pathlib import Path

import numpy as np
import pytest
import tomllib

from tactile_recovery.errors import ConfigError
from tactile_recovery.experiments.scenario import scenario_from_dict
from tactile_recovery.simulation.faults import FAULT_KINDS, FaultParams

ROOT = Path(__file__).resolve().parents[1]
KIND = {k: i for i, k in enumerate(FAULT_KINDS)}


def _scenario(name="table2-wall", trials=4, seed=5, faults=None, **sections):
    doc = tomllib.loads((ROOT / "scenarios" / f"{name}.toml").read_text())
    doc.update(trials=trials, seed=seed)
    for key, table in sections.items():
        if isinstance(table, dict):
            doc.setdefault(key, {}).update(table)
        else:
            doc[key] = table
    if faults is not None:
        doc["faults"] = faults
    return scenario_from_dict(doc)


def _events(log, b, kind):
    ev = log.fault_events[b, : min(int(log.n_fault_events[b]), log.fault_events.shape[1])]
    return ev[ev["kind"] == KIND[kind]]


def _hover(faults, duration=2.0, trials=3, **sections):
    return _scenario("hover", trials=trials, faults=faults,
                     sim={"duration": duration, "log_rate": 500}, **sections)


def test_no_faults_no_events_and_the_same_flight():
    sc = _scenario()
    log = sc.run()
    assert not log.n_fault_events.any() and not log.fault_counts.any()
    # a [faults] table that switches the fault path on but injects nothing (a stuck time
    # without stuck domes): the same flight, number for number -- no random draw, no change
    log2 = _scenario(faults={"tactile_stuck_from": 0.5}).run()
    assert FaultParams(tactile_stuck_from=0.5).any
    np.testing.assert_array_equal(log.position, log2.position)
    np.testing.assert_array_equal(log.est_velocity, log2.est_velocity)


def test_stuck_dome_reads_touch_from_its_time_on():
    log = _hover({"tactile_stuck_on": [3], "tactile_stuck_from": 0.5}).run()
    t = log.time
    assert not log.tactile[t < 0.49, :, 3].any()
    assert log.tactile[t > 0.51, :, 3].all()
    for b in range(log.n_trials):
        ev = _events(log, b, "tactile_stuck_on")
        assert len(ev) == 1 and ev[0]["index"] == 3 and abs(ev[0]["t"] - 0.5) <= 0.002 + 1e-12


def test_dead_domes_stay_silent_through_an_impact():
    sc = _scenario(preset="agnostic", faults={"tactile_dead": [1, 3]})
    log = sc.run()
    touched = (log.contact_flags == 1)
    assert touched[..., [1, 3]].any()  # the front vertices did hit the wall
    assert not log.tactile[..., [1, 3]].any()
    ok = _scenario(preset="agnostic").run()
    assert ok.tactile[..., [1, 3]].any()  # without the fault they fire
    assert {int(e["index"]) for e in _events(log, 0, "tactile_dead")} == {1, 3}


def test_false_touches_are_poisson_on_instrumented_domes_with_their_durations():
    rate, lo, hi = 4.0, 0.004, 0.02
    sc = _hover({"false_touch_rate": rate, "false_touch_duration": [lo, hi]}, duration=5.0,
                trials=8, sensors={"tactile_vertices": [0, 2, 5]})
    log = sc.run()
    n = sum(len(_events(log, b, "false_touch")) for b in range(log.n_trials))
    # 8 trials x 5 s x 4/s = 160 expected; Poisson: within 4 sigma
    assert abs(n - 160) < 4 * math.sqrt(160)
    for b in range(log.n_trials):
        ev = _events(log, b, "false_touch")
        assert set(ev["index"].tolist()) <= {0, 2, 5}
        assert np.all((ev["value"] >= lo - 1e-12) & (ev["value"] <= hi + 1e-12))
        assert np.all(np.diff(ev["t"]) > 0)
        for e in ev:  # the dome reads touch for the touch's duration (2 ms log rows)
            rows = (log.time >= e["t"] + 1e-9) & (log.time < e["t"] + e["value"] - 0.002)
            assert log.tactile[rows, b, e["index"]].all()
    # no false touch without a contact force in the rows between them: the sensors are ideal
    assert not log.tactile[..., [1, 3, 4]].any()


def test_chatter_flickers_a_real_contact():
    # pinned against the wall (agnostic): a long contact; at 50 Hz its signal is off half
    # the time, on the 10 ms half-periods of the square wave
    sc = _scenario(preset="agnostic", faults={"chatter_rate": 50.0},
                   initial={"speed": 5.0}, reference={"speed": 5.0}, sim={"log_rate": 500})
    log = sc.run()
    on = (log.contact_flags == 1).any(axis=2)
    sig = log.tactile.any(axis=2)
    # the signal of row k is what the domes read at the end of its step, t_k + dt
    shape = sig.shape
    odd = np.broadcast_to((np.floor(2 * 50.0 * (log.time + 0.002)) % 2 == 1)[:, None], shape)
    late = np.broadcast_to((log.time > 2.0)[:, None], shape)
    assert on[late].mean() > 0.5  # mostly pressed against the wall by then
    assert not sig[late & odd].any()
    assert sig[late & ~odd & on].mean() > 0.9


def test_mocap_outage_grows_the_covariance_and_an_ungated_outlier_moves_the_estimate():
    sc = _hover({"mocap_outage": [0.5, 0.3]}, duration=1.2)
    log = sc.run()
    var = log.est_cov_diag[:, :, 0]  # position x variance
    t = log.time
    during = (t > 0.52) & (t < 0.79)
    assert np.all(np.diff(var[during], axis=0) > 0)  # no pose: it only grows
    assert var[(t > 0.9)].max() < 0.1 * var[during].max()  # back after the outage
    ev = _events(log, 0, "mocap_outage")
    assert len(ev) == 1 and abs(ev[0]["value"] - 0.3) < 1e-12
    # a 1 m outlier with the gate off (the paper's filter): accepted, the estimate jumps
    log = _hover({"mocap_outlier": [0.5, 1.0]}, duration=1.0,
                 estimator={"mocap_gate": 0.0}).run()
    ev = _events(log, 0, "mocap_outlier")
    assert len(ev) == 1 and ev[0]["t"] >= 0.5 and ev[0]["value"] == 1.0
    k = np.searchsorted(log.time, ev[0]["t"]) + 1
    jump = np.linalg.norm(log.est_position[k] - log.position[k], axis=1)
    before = np.linalg.norm(log.est_position[k - 3] - log.position[k - 3], axis=1)
    assert np.all(jump > 10 * before)


def test_gyro_bias_and_accelerometer_saturation():
    bias = [0.02, -0.01, 0.005]
    log = _hover({"gyro_bias": bias}, duration=1.0, estimator={"enabled": False}).run()
    err = log.gyro - log.omega
    np.testing.assert_allclose(err.mean(axis=(0, 1)), bias, atol=2e-3)
    sat = 30.0
    log = _scenario(preset="tactile", faults={"accel_saturation": sat}).run()
    assert np.abs(log.accel).max() <= sat + 1e-12
    assert (np.abs(log.accel) == sat).any()  # the impact saturates it
    assert len(_events(log, 0, "accel_saturation")) == 1


def test_weak_motor_and_battery_sag_limit_the_thrust():
    from tactile_recovery.vehicle.params import VehicleParams

    top = np.asarray(VehicleParams().thrust_max)
    log = _hover({"motor_scale": [0.7, 1.0, 1.0, 1.0]}, duration=2.0).run()
    assert log.motor_thrust[..., 0].max() <= 0.7 * top[0] + 1e-9
    assert {int(e["index"]) for e in _events(log, 0, "motor_scale")} == {0}
    sag = 0.3
    # (8 m/s: the recovery asks for the top of the range; at 6 m/s it stays under the sag)
    sc = _scenario(preset="tactile", faults={"battery_sag": sag}, initial={"speed": 8.0},
                   reference={"speed": 8.0})
    log = sc.run()
    limit = top[None, None, :] * (1 - sag * log.time[:, None, None] / sc.sim.duration)
    # the motors lag their command: they never exceed the limit of a moment earlier
    lagged = top[None, None, :] * (1 - sag * np.maximum(log.time - 0.02, 0)[:, None, None]
                                   / sc.sim.duration)
    assert np.all(log.motor_thrust <= lagged + 1e-9)
    assert (log.motor_cmd > limit + 1e-6).any()  # the controller asked for more than it got


@pytest.mark.parametrize("table, match", [
    ({"tactile_stuck_on": [99]}, r"faults.tactile_stuck_on: \[99\] carry no tactile sensor"),
    ({"tactile_dead": [2]}, r"faults.tactile_dead: \[2\] carry no tactile sensor"),
    ({"false_touch_rate": -1}, r"faults.false_touch_rate"),
    ({"false_touch_duration": [0.02, 0.01]}, r"faults.false_touch_duration: \[shortest"),
    ({"motor_scale": [0.0, 1, 1, 1]}, r"faults.motor_scale"),
    ({"motor_scale": [1, 1, 1]}, r"faults.motor_scale"),
    ({"battery_sag": 1.0}, r"faults.battery_sag"),
    ({"mocap_outage": "soon"}, r"faults.mocap_outage"),
    ({"gyro_bias": [math.nan, 0, 0]}, r"faults.gyro_bias"),
    ({"stuck": [1]}, r"faults.*stuck"),
    ({"tactile_stuck_on": [1], "tactile_dead": [1]}, r"both"),
    ({"false_touch_rate": [2.0, 1.0]}, r"faults.false_touch_rate: a range \[lo, hi\] needs lo <= hi"),
    ({"motor_scale": [[0.0, 1.0], 1, 1, 1]}, r"faults.motor_scale\[0\]\[0\]: 0.0 is out of range"),
    ({"mocap_outage": [[0.1, 0.2, 0.3], 0.5]}, r"faults.mocap_outage\[0\]: expected a list of 2"),
    ({"mocap_jitter": -0.01}, r"faults.mocap_jitter"),
    ({"false_touch_duration": [[0.001, 0.002], 0.01]}, r"faults.false_touch_duration\[0\]"),
])
def test_bad_faults_are_one_clear_error(table, match):
    with pytest.raises(ConfigError, match=match):
        _scenario(faults=table, sensors={"tactile_vertices": [0, 1, 3]})


def test_faults_from_python_and_their_record():
    f = FaultParams(false_touch_rate=1.0)
    assert f.any and not FaultParams().any
    with pytest.raises(ConfigError, match="faults.battery_sag"):
        FaultParams(battery_sag=2.0)
    rec = FaultParams(mocap_outage=(1.0, 0.5)).record(0.002, 3.0)
    assert rec.outage_start == 1.0 and rec.outage_end == 1.5
    assert FaultParams().record(0.002, 3.0).outage_end < 0  # no outage


# --- what the method does about them (sensing.touch, the gate's timeout) -----------------
def test_drop_stuck_rule():
    from tactile_recovery.sensing.touch import drop_stuck

    active = np.array([True, True, False])
    on, dropped = np.zeros(3, dtype=np.int64), np.zeros(3, dtype=np.bool_)
    for step in range(5):
        a = active.copy()
        first = drop_stuck(a, on, dropped, 3)
        # on for more than 3 steps: dropped from the signal on the 4th
        assert first == (0 if step == 3 else -1)
        assert a[0] == a[1] == (step < 3)
    a = np.array([False, True, False])  # dome 0 reads off: it is back
    drop_stuck(a, on, dropped, 3)
    assert not dropped[0] and dropped[1] and not a[1]


def test_touch_confirmed_rule():
    from tactile_recovery.sensing.touch import specific_force_excess, touch_confirmed

    g = 9.81
    assert specific_force_excess(np.array([0.0, 0.0, g]), g) == 0.0
    assert not touch_confirmed(np.array([3.0, 0.0, g + 2.0]), g, 15.0)  # a manoeuvre
    assert touch_confirmed(np.array([-40.0, 0.0, g]), g, 15.0)  # a wall's push


def test_a_stuck_dome_is_detected_dropped_and_the_others_still_work():
    # dome 0 stuck from the start, then a 4 m/s wall impact: the stuck dome is reported and
    # the impact is still felt by the front domes -- the reflex fires and the trial recovers
    sc = _scenario(preset="tactile", faults={"tactile_stuck_on": [0]}, trials=6)
    log = sc.run()
    for b in range(log.n_trials):
        det = _events(log, b, "stuck_detected")
        assert len(det) == 1 and det[0]["index"] == 0
        assert abs(det[0]["t"] - sc.estimator.stuck_time) < 0.01
        assert log.n_reflex_events[b] >= 1
        ev = log.reflex_events[b, 0]
        assert int(ev["vertices"]) & 1 == 0  # the stuck dome is not among the touched
        assert ev["t"] > sc.estimator.stuck_time
    plain = _scenario(preset="tactile", faults={"tactile_stuck_on": [0]}, trials=6,
                      estimator={"stuck_time": 0.0, "touch_confirm": 0.0}).run()
    # as printed, the stuck dome holds the signal on: the impact is never an event
    assert not (plain.contact_events[plain.time > 0.1] > 0).any()


def test_false_touches_in_free_flight_do_not_move_the_estimate():
    sc = _scenario("hover", trials=6, faults={"false_touch_rate": 5.0},
                   sim={"duration": 3.0, "log_rate": 500}, preset="tactile")
    log = sc.run()
    assert sum(len(_events(log, b, "false_touch")) for b in range(log.n_trials)) > 30
    assert _events(log, 0, "touch_rejected")["t"].size > 0
    assert log.n_reflex_events.sum() == 0  # no reflex in free air
    err = np.linalg.norm(log.est_velocity - log.velocity, axis=2)
    assert err[log.time > 0.5].max() < 0.5
    plain = _scenario("hover", trials=6, faults={"false_touch_rate": 5.0},
                      sim={"duration": 3.0, "log_rate": 500}, preset="tactile",
                      estimator={"touch_confirm": 0.0}).run()
    assert plain.n_reflex_events.sum() > 0  # as printed: every false touch is an impact


def test_an_outlier_pose_is_rejected_and_the_gate_lets_a_real_change_back():
    est = {"enabled": True, "mocap_gate": 25.0}  # 5 sigma; at most 1 pose rejected in a row
    log = _hover({"mocap_outlier": [0.5, 1.0]}, duration=1.0, estimator=est).run()
    for b in range(log.n_trials):
        assert len(_events(log, b, "pose_rejected")) >= 1
    err = np.linalg.norm(log.est_position - log.position, axis=2)
    assert err[(log.time > 0.5) & (log.time < 0.6)].max() < 0.01  # moved less than 1 cm
    # after an outage the estimate has drifted: the gate may reject a couple of poses, then
    # takes the motion capture back
    log = _hover({"mocap_outage": [0.3, 0.4]}, duration=1.0, estimator=est).run()
    err = np.linalg.norm(log.est_position - log.position, axis=2)
    assert err[log.time > 0.8].max() < 0.01


def test_fault_campaign_labels_and_tables():
    import pyarrow as pa

    from tactile_recovery.experiments import faults as F

    assert F.fault_label("{}") == ("none", "")
    assert F.fault_label('{"mocap_outage": [0.1, 0.5]}') == ("mocap_outage", "0.5")
    assert F.fault_label({"motor_scale": [1.0, 0.4, 1.0, 1.0]}) == ("motor_scale", "0.4")
    assert F.fault_label({"tactile_stuck_on": [0, 1]}) == ("tactile_stuck_on", "[0, 1]")
    # a drawn severity is labelled by its range
    assert F.fault_label({"motor_scale": [[0.3, 1.0], 1, 1, 1]}) == ("motor_scale", "[0.3, 1.0]")
    assert F.fault_label({"mocap_outage": [0.1, [0.2, 0.5]]}) == ("mocap_outage", "[0.2, 0.5]")
    with pytest.raises(ConfigError, match="one key"):
        F.fault_label({"false_touch_rate": 1.0, "chatter_rate": 5.0})
    # two cells of the wall at 4 m/s: fault-free (both recover) and stuck (one of two)
    t = pa.table({"fault": ["{}", "{}", '{"tactile_stuck_on": [0]}', '{"tactile_stuck_on": [0]}'],
                  "speed": [4.0] * 4, "success_hover": [True, True, True, False],
                  "success_paper": [True] * 4, "n_stuck_detected": [0, 0, 1, 1],
                  "n_touch_rejected": [0, 0, 2, 0], "n_pose_rejected": [0] * 4})
    rows = F.tabulate(t, "wall", "success_hover")
    by = {(r["fault"], r["severity"]): r for r in rows}
    assert by["none", ""]["success_rate"] == 1.0
    assert by["tactile_stuck_on", "[0]"]["success_rate"] == 0.5
    assert by["tactile_stuck_on", "[0]"]["stuck_detected"] == 2
    s = F.summarize(rows, 2, 1.0, {"wall": 1})
    assert s["fault_free"] == {"wall 4 m/s": 1.0, "all": 1.0}
    assert s["faults"] == {"tactile_stuck_on": {"[0]": 0.5}}
    assert "| tactile_stuck_on | [0] | 50 % / 100 % |" in F.markdown(rows, s)


def test_fault_counts_keep_every_event_beyond_the_kept_list():
    log = _hover({"false_touch_rate": 40.0}, duration=3.0, trials=2).run()
    touches = log.fault_counts[:, KIND["false_touch"]]
    assert (touches > log.fault_events.shape[1]).all()  # more than the 64 kept
    assert (log.n_fault_events == log.fault_counts.sum(axis=1)).all()
    # every one rejected: no reflex in free air, each rejection counted
    assert (log.fault_counts[:, KIND["touch_rejected"]] > 0.8 * touches).all()
    assert log.n_reflex_events.sum() == 0


def test_dead_domes_stay_dead_under_false_touches():
    log = _hover({"tactile_dead": [0, 1, 2, 3, 4, 5], "false_touch_rate": 20.0}, duration=2.0,
                 sensors={"tactile_vertices": [0, 1, 2, 3, 4, 5, 6]}).run()
    assert not log.tactile[..., :6].any()
    assert log.tactile[..., 6].any()


# --- severities drawn per trial, and motion-capture latency jitter -----------------------
def test_ranges_are_drawn_per_trial_from_the_trials_own_stream():
    faults = {"mocap_outage": [[0.2, 0.6], 0.2], "motor_scale": [[0.6, 0.9], 1, 1, 1],
              "false_touch_rate": [0.0, 3.0]}
    sc = _hover(faults, duration=1.0, trials=6)
    log = sc.run()
    d = log.fault_draws
    assert d.dtype.names == ("false_touch_rate", "mocap_outage[0]", "motor_scale[0]")
    assert np.all((d["mocap_outage[0]"] >= 0.2) & (d["mocap_outage[0]"] <= 0.6))
    assert len(set(d["motor_scale[0]"])) == 6  # each trial its own
    top = sc.vehicle.thrust_max[0]
    for b in range(6):
        # each trial's outage starts at its own draw (at the first pose it misses) ...
        ev = _events(log, b, "mocap_outage")
        assert len(ev) == 1 and d["mocap_outage[0]"][b] <= ev[0]["t"] < d["mocap_outage[0]"][b] + 0.01
        # ... its weak motor is the one it drew, logged with that factor and held to it
        ev = _events(log, b, "motor_scale")
        assert ev[0]["value"] == d["motor_scale[0]"][b]
        assert log.motor_thrust[:, b, 0].max() <= d["motor_scale[0]"][b] * top + 1e-9
    # a trial draws the same wherever it is flown: trials 3-5 alone
    part = sc.run(trials=3, first=3)
    np.testing.assert_array_equal(part.fault_draws, d[3:])
    np.testing.assert_array_equal(part.position, log.position[:, 3:])
    # the draws reach the trial table, and survive a save and a load
    from tactile_recovery.experiments.metrics import trial_summaries

    rec = trial_summaries(log, sc.vehicle.vertices)[2]
    assert rec["fault.motor_scale[0]"] == d["motor_scale[0]"][2]


def test_ranged_faults_round_trip_through_a_saved_log(tmp_path):
    from tactile_recovery.simulation.simulator import SimLog

    log = _hover({"gyro_bias": [[-0.1, 0.1], 0, 0]}, duration=0.2, trials=3).run()
    log.save(tmp_path / "log.npz")
    back = SimLog.load(tmp_path / "log.npz")
    np.testing.assert_array_equal(back.fault_draws, log.fault_draws)
    assert back.trial(1).fault_draws.shape == (1,)
    plain = _hover(None, duration=0.2, trials=2).run()
    plain.save(tmp_path / "plain.npz")
    assert SimLog.load(tmp_path / "plain.npz").fault_draws is None


def test_a_python_range_needs_the_draws():
    f = FaultParams(false_touch_rate=(0.5, 2.0))
    assert f.ranges() == [("false_touch_rate", 0.5, 2.0)]
    with pytest.raises(ValueError, match="draws"):
        f.record(0.002, 1.0)
    recs = f.records(0.002, 1.0, f.draws(seed=1, first=0, n=4))
    assert recs.shape == (4,) and np.all((recs["false_rate"] >= 0.5) & (recs["false_rate"] <= 2.0))


def test_mocap_jitter_delays_each_pose_within_its_bound_and_in_order():
    """A 1 m outlier, ungated, shows the step its pose arrives on: the estimate leaps then.
    With a latency of L steps and a jitter of J steps the leap comes L .. L + J steps after
    the pose was sampled, over the trials every delay in between."""
    dt, latency, jitter = 0.002, 0.004, 0.01
    L, J = round(latency / dt), round(jitter / dt)
    sc = _hover({"mocap_outlier": [0.5, 1.0], "mocap_jitter": jitter}, duration=0.6, trials=40,
                sensors={"mocap_latency": latency}, estimator={"mocap_gate": 0.0})
    log = sc.run()
    delays = []
    for b in range(log.n_trials):
        t0 = _events(log, b, "mocap_outlier")[0]["t"]
        err = np.linalg.norm(log.est_position[:, b] - log.position[:, b], axis=1)
        k = int(np.flatnonzero(err > 0.3)[0])  # a row holds the estimate after its update
        delays.append(round((log.time[k] - t0) / dt))
    assert min(delays) >= L and max(delays) <= L + J
    assert len(set(delays)) >= J  # spread over the bound, not stuck at one delay
    # without jitter every pose comes exactly L steps late
    sc0 = _hover({"mocap_outlier": [0.5, 1.0]}, duration=0.6, trials=3,
                 sensors={"mocap_latency": latency}, estimator={"mocap_gate": 0.0})
    log0 = sc0.run()
    for b in range(3):
        t0 = _events(log0, b, "mocap_outlier")[0]["t"]
        err = np.linalg.norm(log0.est_position[:, b] - log0.position[:, b], axis=1)
        assert round((log0.time[np.flatnonzero(err > 0.3)[0]] - t0) / dt) == L
