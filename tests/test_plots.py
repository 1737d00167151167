"""Single-run plots (run --plot): the promised PNGs, the phases they mark, the estimate
figures and the path top view, for a wall impact with the reflex, a path, no filter, no
contact, a trial that ended early and a 1-trial log."""

import tomllib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tactile_recovery.experiments.scenario import load_scenario, scenario_from_dict  # noqa: E402
from tactile_recovery.math3d import quat_from_euler  # noqa: E402
from tactile_recovery.viz.plots import (SPAN_STYLE, _mark_phases, active_spans,  # noqa: E402
                                        attitude_error, plot_log, reflex_spans, trial_phases)

SCEN = Path(__file__).resolve().parents[1] / "scenarios"
SERIES = ["position", "velocity", "attitude", "body_rates", "motor_thrusts", "contacts",
          "estimate", "estimate_error"]
# the reflex-active shading (tab:purple at alpha 0.12) over the white background
SPAN_RGB = np.array([242, 237, 247]) / 255.0


def _toml(name):
    return tomllib.loads((SCEN / name).read_text())


@pytest.fixture(scope="module")
def wall():
    """Two head-on wall impacts at 3 m/s with the tactile reflex (it triggers and settles)."""
    d = _toml("table2-wall.toml")
    d["trials"] = 2
    d["sim"]["duration"] = 2.0
    d["initial"]["speed"] = d["reference"]["speed"] = 3.0
    return scenario_from_dict(d).run()


@pytest.fixture(scope="module")
def fig8():
    """One trial of the lab ellipse into the cube, cut short: the first of a few whose
    first lap meets the cube (one reflex, a known point; the start is jittered per trial,
    and some trials pass it untouched)."""
    sc = load_scenario(SCEN / "fig8-prototype.toml")
    sc.sim.duration = 8.0
    log = sc.run(trials=6)
    hit = np.flatnonzero(log.n_known >= 1)
    assert hit.size, "no trial of six met the cube"
    return sc, log.trial(int(hit[0]))


@pytest.fixture(scope="module")
def crash():
    """No filter, a hover reference below the ground: both trials end early on the ground."""
    d = _toml("hover.toml")
    d["trials"] = 2
    d["reference"]["position"] = [0.0, 0.0, -1.0]
    d["sim"].update(duration=2.0, log_rate=100, end_on_ground_contact=True)
    d["estimator"] = {"enabled": False}
    return scenario_from_dict(d).run()


def _is_png(path, min_size=10_000):
    return path.stat().st_size > min_size and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _span_pixels(path):
    img = mpimg.imread(path)[..., :3]
    return int(np.all(np.abs(img - SPAN_RGB) < 2.5 / 255, axis=-1).sum())


def test_active_spans_are_the_runs_of_true_rows():
    assert active_spans([0, 1, 1, 0, 0, 1, 0, 1, 1]) == [(1, 3), (5, 6), (7, 9)]
    assert active_spans([1, 1]) == [(0, 2)]
    assert active_spans(np.zeros(5, bool)) == []
    assert active_spans([]) == []


def test_reflex_spans_match_the_rows_and_the_reflex_events(wall):
    dt = wall.time[1] - wall.time[0]
    for b in range(wall.n_trials):
        spans = reflex_spans(wall, b)
        active = wall.reflex_active[:, b].astype(bool)
        assert len(spans) == len(active_spans(active)) == wall.n_reflex_events[b] >= 1
        covered = np.zeros_like(active)
        for t0, t1 in spans:
            covered |= (wall.time >= t0 - 1e-9) & (wall.time < t1 - 1e-9)
        np.testing.assert_array_equal(covered, active)  # shaded exactly on the active rows
        for (t0, t1), ev in zip(spans, wall.reflex_events[b]):
            # the trigger falls in the row before the first active one; the reflex ends
            # (settled) within the last active row
            assert t0 - dt - 1e-9 <= ev["t"] <= t0 + 1e-9
            assert ev["outcome"] == 1.0 and t1 - dt - 1e-9 <= ev["t_end"] <= t1 + 1e-9


def test_reflex_spans_stop_where_the_trial_ended(crash):
    log = crash.trial(0)
    assert log.status_names == ["ground_contact"] and log.t_end[0] < 1.0
    log.reflex_active = log.reflex_active.copy()
    k_end = int(np.searchsorted(log.time, log.t_end[0]))
    log.reflex_active[k_end - 10:, 0] = 1  # as if a reflex were active when the trial ended
    (t0, t1), = reflex_spans(log, 0)
    assert t0 == pytest.approx(log.time[k_end - 10]) and t1 == pytest.approx(log.t_end[0])


def test_phase_marks_draw_one_shaded_span_per_active_run_and_a_line_per_event(wall):
    ph = trial_phases(wall, 1)
    assert len(ph.triggers) == wall.n_reflex_events[1] and ph.t_end is None
    np.testing.assert_allclose(ph.triggers, wall.reflex_events[1, :len(ph.triggers)]["t"])
    assert len(ph.contacts) == np.count_nonzero(wall.contact_events[:, 1])
    fig, ax = plt.subplots()
    _mark_phases(ax, ph)
    shaded = [p for p in ax.patches if np.allclose(p.get_facecolor()[3], SPAN_STYLE["alpha"])]
    x = [p.get_patch_transform().transform(p.get_path().vertices)[:, 0] for p in shaded]
    np.testing.assert_allclose([(v.min(), v.max()) for v in x], reflex_spans(wall, 1))
    assert len(ax.lines) == len(ph.contacts) + len(ph.triggers)
    plt.close(fig)


def test_attitude_error_is_the_rotation_from_truth_to_estimate():
    q = quat_from_euler(0.1, -0.2, 0.3)
    q_est = quat_from_euler(0.1, -0.2, 0.3 + 0.05)  # the estimate yawed 0.05 rad further
    e = attitude_error(q, q_est)  # R_est = R_true Exp(e): body z = world z at zero tilt here
    assert np.linalg.norm(e) == pytest.approx(0.05, rel=1e-6)
    np.testing.assert_allclose(attitude_error(q_est, q), -e, atol=1e-12)
    np.testing.assert_allclose(attitude_error(q, -q), 0.0, atol=1e-12)  # q and -q: one rotation


def test_wall_plots_mark_the_reflex_and_have_no_top_view(wall, tmp_path):
    paths = plot_log(wall, tmp_path, trial=1)
    assert [p.name for p in paths] == [f"{n}.png" for n in SERIES]
    assert all(p.parent == tmp_path and _is_png(p) for p in paths)
    assert not (tmp_path / "path_field.png").exists()
    # the reflex was active from ~0.2 s to ~1.6 s of 2 s: its shading fills much of the raster
    assert _span_pixels(tmp_path / "contacts.png") > 20_000
    assert _span_pixels(tmp_path / "estimate_error.png") > 20_000


def test_path_plots_add_the_top_view_with_the_field(fig8, tmp_path):
    sc, log = fig8
    assert log.n_trials == 1 and log.path.shape[1] > 0
    assert log.n_reflex_events[0] >= 1 and log.n_known[0] >= 1
    paths = plot_log(log, tmp_path, trial=0, field_params=sc.field_params)
    assert [p.name for p in paths] == [f"{n}.png" for n in SERIES] + ["path_field.png"]
    assert all(_is_png(p) for p in paths)
    img = mpimg.imread(tmp_path / "path_field.png")
    assert img.shape[0] > 500 and img.shape[1] > 600
    # the quiver (viridis) covers the plot: many saturated, non-grey pixels
    rgb = img[..., :3]
    assert np.count_nonzero(rgb.max(axis=-1) - rgb.min(axis=-1) > 0.3) > 10_000


def test_no_filter_no_reflex_and_an_early_end_still_plot(crash, tmp_path):
    assert (crash.est_cov_diag == 0).all() and np.array_equal(crash.est_position, crash.position)
    ph = trial_phases(crash, 1)
    assert ph.t_end == pytest.approx(crash.t_end[1]) and ph.status == "ground_contact"
    assert ph.spans == [] and len(ph.triggers) == 0
    paths = plot_log(crash, tmp_path, trial=1)
    assert [p.name for p in paths] == [f"{n}.png" for n in SERIES]
    assert all(_is_png(p) for p in paths)
    assert _span_pixels(tmp_path / "contacts.png") == 0  # nothing shaded without a reflex


def test_no_contact_single_trial_plots(tmp_path):
    d = _toml("hover.toml")
    d["sim"].update(duration=1.0, log_rate=100)
    log = scenario_from_dict(d).run()
    assert log.n_trials == 1 and not log.contact_events.any() and not log.reflex_active.any()
    ph = trial_phases(log, 0)
    assert len(ph.contacts) == len(ph.triggers) == 0 and ph.spans == [] and ph.t_end is None
    paths = plot_log(log, tmp_path)
    assert [p.name for p in paths] == [f"{n}.png" for n in SERIES]
    assert all(_is_png(p) for p in paths)
    with pytest.raises(ValueError, match="not a trial"):
        plot_log(log, tmp_path, trial=1)
