"""The recovery reflex (Eq. 11): triggers, back-off point, settling, presets."""

import tomllib
from pathlib import Path

import numpy as np
import pytest

from tactile_recovery.control.reflex import PRESETS, ReflexParams
from tactile_recovery.experiments.scenario import ConfigError, scenario_from_dict

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "table2-wall.toml"


def wall_run(preset, speed=3.0, trials=4, **reflex):
    d = tomllib.loads(SCENARIO.read_text())
    d.update(preset=preset, trials=trials)
    d["initial"]["speed"] = speed
    d["reference"]["speed"] = speed
    d["reflex"].update(reflex)
    d["sim"]["log_rate"] = 500  # every control step: the trigger's row is exact
    sc = scenario_from_dict(d)
    return sc, sc.run()


def test_tactile_reflex_backs_off_by_sqrt_speed_from_the_touch_and_settles():
    sc, log = wall_run("tactile", speed=3.0)
    assert (log.n_reflex_events >= 1).all()
    for b in range(log.n_trials):
        ev = log.reflex_events[b, 0]
        t_trig, n_c, p_rec, loc, bits, t_done, outcome = (
            ev["t"], ev["n_c"], ev["p_rec"], ev["location"], int(ev["vertices"]), ev["t_end"],
            ev["outcome"])
        k_contact = int(np.argmax((log.contact_flags[:, b] == 1).any(axis=1)))
        # triggered within a few ms of the first touch, by the front vertices
        assert 0 <= t_trig - log.time[k_contact] <= 0.01
        assert bits & (1 << 1) or bits & (1 << 3)
        assert n_c[0] > 0.9  # toward the wall (+x)
        # Eq. 11: p_rec = p - sqrt(|v|) n_c; p the estimate at the trigger, |v| the speed
        # estimate of the step before (the collision speed)
        k = int(np.argmin(np.abs(log.time - t_trig)))
        p, v = log.est_position[k, b], log.est_velocity[k - 1, b]
        np.testing.assert_allclose(p_rec, p - np.sqrt(np.linalg.norm(v)) * n_c, atol=1e-9)
        assert np.linalg.norm(v) == pytest.approx(3.0, abs=0.2)
        assert 0.1 < np.linalg.norm(loc - p) < 0.13  # the touched vertices, on the shell
        assert outcome == 1.0 and t_done > t_trig  # settled
        assert log.reflex_active[k + 1, b] == 1
        # and it hovers at p_rec at the end (after = "hold")
        np.testing.assert_allclose(log.final_state[b, 0:3], p_rec, atol=0.05)
    assert set(log.status_names) == {"completed"}


def test_accelerometer_reflex_fires_on_the_impact_and_agnostic_never():
    _, log = wall_run("accelerometer", speed=3.0)
    assert (log.n_reflex_events >= 1).all()
    assert (log.reflex_events[:, 0]["n_c"][:, 0] > 0.7).all()  # n_c opposite the excess: toward the wall
    _, log = wall_run("agnostic", speed=3.0)
    assert (log.n_reflex_events == 0).all() and not log.reflex_active.any()


def test_accelerometer_reflex_does_not_fire_in_free_flight():
    d = tomllib.loads(SCENARIO.read_text())
    d.update(preset="accelerometer", trials=3, obstacles=[])
    d["sim"]["duration"] = 1.0
    log = scenario_from_dict(d).run()
    assert (log.n_reflex_events == 0).all()


def test_presets_set_filter_and_trigger_and_explicit_keys_win():
    for name, (jump, trig) in PRESETS.items():
        d = tomllib.loads(SCENARIO.read_text())
        d["preset"] = name
        sc = scenario_from_dict(d)
        assert sc.estimator.collision_jump is jump and sc.reflex.trigger == trig
    d = tomllib.loads(SCENARIO.read_text())
    d["preset"] = "tactile"
    d["reflex"]["trigger"] = "accelerometer"
    assert scenario_from_dict(d).reflex.trigger == "accelerometer"
    d["preset"] = "fearless"
    with pytest.raises(ConfigError, match="preset: 'fearless' is not one of"):
        scenario_from_dict(d)


def test_bad_reflex_parameters_are_rejected():
    with pytest.raises(ValueError, match="reflex.trigger"):
        ReflexParams(trigger="sonar")
    with pytest.raises(ValueError, match="reflex.settle_tilt_deg"):
        ReflexParams(settle_tilt_deg=95.0)


def test_trial_records_carry_both_success_criteria():
    from tactile_recovery.experiments.metrics import campaign_records

    sc, log = wall_run("tactile", speed=3.0, trials=3)
    recs = campaign_records(log, sc)
    assert all(r["success_paper"] and r["success_hover"] for r in recs)
    assert all(0.2 <= r["recovery_time"] < 3.0 for r in recs)  # at least settle_time
    assert all(r["velocity_error_after_impact"] < 1.0 for r in recs)
    sc, log = wall_run("agnostic", speed=3.0, trials=3)
    recs = campaign_records(log, sc)
    assert not any(r["success_hover"] for r in recs)  # it never stops at the wall
    assert all(np.isnan(r["recovery_time"]) for r in recs)
    for r, status in zip(recs, log.status_names):
        assert r["success_paper"] == (status == "completed")


def test_level_retreat_backs_off_level_from_a_side_contact_of_a_banked_body():
    """On the ellipse the first pole is met banked about 18 deg: the touched rods' mean
    direction has a vertical part, so Eq. 11 climbs or dives; level_retreat drops it."""
    d = tomllib.loads((SCENARIO.parent / "fig6-ellipse.toml").read_text())
    d.update(trials=6)
    d["sim"].update(duration=2.5, log_rate=500)
    out = {}
    d["reflex"]["recovery"] = "paper"  # (the recovery controller retreats level anyway)
    for level in (False, True):
        d["reflex"]["level_retreat"] = level
        sc = scenario_from_dict(d)
        log = sc.run()
        assert (log.n_reflex_events >= 1).all()
        ev = log.reflex_events[:, 0]
        k = np.array([int(np.argmin(np.abs(log.time - t))) for t in ev["t"]])
        p = log.est_position[k, np.arange(log.n_trials)]
        out[level] = (ev["n_c"], ev["p_rec"] - p)
    n_c, dp = out[False]
    assert np.abs(n_c[:, 2]).max() > 0.05 and np.abs(dp[:, 2]).max() > 0.1  # as printed
    n_c, dp = out[True]
    np.testing.assert_allclose(n_c[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(n_c, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(dp[:, 2], 0.0, atol=1e-9)  # p_rec at the trigger's altitude


def test_level_retreat_must_be_a_boolean():
    with pytest.raises(ValueError, match="level_retreat"):
        ReflexParams(level_retreat=1)
    d = tomllib.loads(SCENARIO.read_text())
    d["reflex"]["level_retreat"] = "yes"
    with pytest.raises(ConfigError, match="level_retreat"):
        scenario_from_dict(d)


def _pole_reflex(**params):
    from tactile_recovery.control.reflex import Reflex
    from tactile_recovery.vehicle.params import VehicleParams

    veh = VehicleParams()
    touched = np.zeros(12, bool)
    touched[[1, 3]] = True  # the two front vertices, flying along +x
    reflex = Reflex(ReflexParams(trigger="tactile", **params), veh)
    assert reflex.trigger_tactile([0.0, 0.0, 1.5], 4.0, [1, 0, 0, 0], touched)
    return reflex, veh.shell_radius


def test_a_retreat_past_a_narrow_obstacle_turns_to_the_side_the_vehicle_is_on():
    """side_retreat: once the shell's centre is more than a shell radius beyond the vertical
    plane through the contact facing n_c (it went around what it touched), p_rec is mirrored
    across that plane and n_c turned round; short of it (against a wall it cannot get
    further) the retreat of Eq. 11 is held."""
    reflex, r = _pole_reflex()
    n, p_rec, c = reflex.n_c, reflex.p_rec, reflex.location
    assert n[2] == 0.0 and n[0] > 0.99 and (c - [0.0, 0.0, 1.5]) @ n > 0.5 * r
    v, q, dt = [3.0, 0.0, 0.0], [1, 0, 0, 0], 0.002
    side = np.array([-n[1], n[0], 0.0])
    reflex.step(v, q, dt, c + (r - 1e-3) * n + 0.4 * side)  # not yet past the plane
    np.testing.assert_array_equal(reflex.p_rec, p_rec)
    reflex.step(v, q, dt)  # no position given: nothing to turn by
    np.testing.assert_array_equal(reflex.p_rec, p_rec)
    reflex.step(v, q, dt, c + (r + 1e-3) * n + 0.4 * side)  # past it
    new = reflex.p_rec
    assert (new - c) @ n == pytest.approx(-((p_rec - c) @ n), abs=1e-12)  # mirrored
    assert (new - p_rec) @ side == pytest.approx(0.0, abs=1e-12) and new[2] == p_rec[2]
    np.testing.assert_allclose(reflex.n_c, -n, atol=1e-15)
    reflex.step(v, q, dt, c + 3.0 * n)  # on its side now: held
    np.testing.assert_array_equal(reflex.p_rec, new)
    for params in ({"side_retreat": False}, {"recovery": "paper"}):
        reflex, r = _pole_reflex(**params)
        p_rec = reflex.p_rec
        reflex.step(v, q, dt, reflex.location + 3.0 * reflex.n_c)
        np.testing.assert_array_equal(reflex.p_rec, p_rec)
    with pytest.raises(ValueError, match="p must be a finite position"):
        reflex.step(v, q, dt, [0.0, np.nan, 1.0])


def test_both_ends_of_one_rod_touched_give_the_direction_toward_that_rod():
    """Eq. 11's tactile direction sums the touched vertices' rod directions; a thin pole along
    a rod presses both its ends, whose directions cancel. Then the direction is toward the
    rod (the touched vertices' positions, summed), at any attitude; any other set keeps the
    rod directions' sum."""
    from tactile_recovery.control.reflex import tactile_direction
    from tactile_recovery.math3d import quat_from_euler, quat_to_rotmat
    from tactile_recovery.vehicle.dynamics import VehicleArrays
    from tactile_recovery.vehicle.params import VehicleParams

    arr = VehicleArrays(VehicleParams())
    verts, dirs = arr.vertices, arr.rod_dirs
    rng = np.random.default_rng(5)
    R = np.empty((3, 3))
    n = np.zeros(3)
    for _ in range(20):
        quat_to_rotmat(quat_from_euler(*rng.uniform(-np.pi, np.pi, 3)), R)
        for a, b in VehicleParams().rods:
            active = np.zeros(len(verts), dtype=np.bool_)
            active[[a, b]] = True
            assert np.allclose(dirs[a] + dirs[b], 0.0)  # the printed sum has no direction
            tactile_direction(R, dirs, verts, active, n)
            mid = R @ (verts[a] + verts[b])
            assert np.linalg.norm(mid) > 0.05
            assert n == pytest.approx(mid, abs=1e-12)
            active[:] = False
            active[a] = True
            tactile_direction(R, dirs, verts, active, n)
            assert n == pytest.approx(R @ dirs[a], abs=1e-12)
            c = rng.choice([j for j in range(len(verts))
                            if j != a and np.linalg.norm(dirs[a] + dirs[j]) > 0.1])
            active[c] = True
            tactile_direction(R, dirs, verts, active, n)
            assert n == pytest.approx(R @ (dirs[a] + dirs[c]), abs=1e-12)
