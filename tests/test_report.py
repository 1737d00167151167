"""`reproduce all`: every promised file, a report whose figures all resolve, and an HTML page
that a real headless browser loads with every image decoded and no console errors."""

import json
import os
import re
import shutil
import time

import pytest

from tactile_recovery.cli import main
from tactile_recovery.experiments.fig6 import SCENARIOS
from tactile_recovery.experiments.report import render_html, render_markdown

TRIALS = 2


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("all") / "results"
    assert main(["reproduce", "all", "--out", str(out), "--trials", str(TRIALS), "--workers",
                 "1", "--quiet"]) == 0
    return out


def test_reproduce_all_writes_every_promised_file(report_dir):
    out = report_dir
    expected = ["REPORT.md", "report.html", "summary.json",
                "table2/trials.parquet", "table2/table2.csv", "table2/table2.md",
                "table2/table2.png", "table2/table2_outcomes.png", "table2/table2_estimate.png",
                "table2/summary.json",
                "sensitivity/sensitivity.csv", "sensitivity/sensitivity.md",
                "sensitivity/sensitivity.png", "sensitivity/summary.json",
                *(f"sensitivity/{s}/trials.parquet" for s in ("latency", "rate", "gate", "rejects")),
                "fig7/trials.parquet", "fig7/fig7.csv", "fig7/fig7.md", "fig7/fig7.png",
                "fig7/fig7_outcomes.png", "fig7/fig7_estimate.png",
                "fig7/summary.json", "fig7/fig7_flights.png", "fig7/recovery.gif",
                "fig6/trials.parquet", "fig6/fig6.md", "fig6/summary.json",
                "envelope/trials.parquet", "envelope/envelope.csv", "envelope/envelope.md",
                "envelope/envelope.png", "envelope/summary.json",
                "faults/faults.csv", "faults/faults.md", "faults/faults.png", "faults/summary.json",
                "faults/wall/trials.parquet", "faults/ellipse/trials.parquet"]
    for speed in ("2.3", "2.6", "3.0", "3.3", "3.7"):
        expected.append(f"fig7/example-{speed}/log.npz")
    for name in SCENARIOS:
        expected += [f"fig6/{name}_flights.png", f"fig6/{name}_field.png", f"fig6/{name}/log.npz",
                     f"fig6/{name}_clearance.png", f"fig6/{name}/paper/log.npz"]
    expected.append("fig6/fig8-prototype_passes.png")
    missing = [f for f in expected if not (out / f).is_file() or (out / f).stat().st_size == 0]
    assert not missing


def test_summary_holds_every_experiment_and_the_metadata(report_dir):
    s = json.loads((report_dir / "summary.json").read_text())
    assert set(s["experiments"]) == {"table2", "sensitivity", "fig7", "fig6", "envelope",
                                     "faults"}
    f = s["experiments"]["faults"]
    assert f["trials"] == TRIALS and set(f["fault_free"]) == {"wall 2 m/s", "wall 4 m/s",
                                                              "wall 6 m/s", "fig6-ellipse", "all"}
    assert {"tactile_stuck_on", "false_touch_rate", "mocap_outage", "motor_scale"} <= set(f["faults"])
    assert set(f["faults"]["mocap_outage"]) == {"0.2", "0.5"}  # the durations, both scenes
    assert s["experiments"]["sensitivity"]["trials_per_cell"] == TRIALS
    assert set(s["experiments"]["sensitivity"]["sweeps"]) == {"latency", "rate", "gate", "rejects"}
    rates = s["experiments"]["table2"]["outcome_rates"]
    assert set(rates) == {"agnostic", "accelerometer", "tactile"}
    for per in rates.values():
        for cell in per.values():  # every trial in exactly one class
            assert abs(sum(cell.values()) - 1.0) < 1e-9
    assert s["experiments"]["envelope"]["trials"] == TRIALS * 320
    assert s["experiments"]["table2"]["trials_per_cell"] == TRIALS
    assert s["experiments"]["fig7"]["trials_per_cell"] == TRIALS
    assert {v["trials"] for v in s["experiments"]["fig6"]["scenarios"].values()} == {TRIALS}
    m = s["metadata"]
    assert m["version"] and m["trials"] == TRIALS
    assert m["command"] == f"tactile-recovery reproduce all --out {report_dir} --trials {TRIALS} " \
                           "--workers 1 --quiet"
    assert m["wall_s"]["total"] >= m["wall_s"]["table2"] > 0
    assert set(m["seeds"]) >= {"table2 campaign", "fig7 campaign", "envelope campaign",
                               *SCENARIOS}
    assert m["machine"]["cpus"] >= 1 and m["machine"]["python"]
    # a checkout: the commit is a 40-hex sha; an sdist/wheel install: null
    assert m["git_commit"] is None or re.fullmatch(r"[0-9a-f]{40}", m["git_commit"])


def test_report_links_every_figure_and_sets_ours_beside_the_paper(report_dir):
    md = (report_dir / "REPORT.md").read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    figures = {str(p.relative_to(report_dir)) for ext in ("png", "gif")
               for p in report_dir.rglob(f"*.{ext}")}
    assert set(links) == figures  # every figure written is in the report, and only those
    # table2 3 (success, outcome classes, estimate), the sensitivity figure, fig7 5, fig6 3
    # per scenario (flights, field, clearance) + fig8's passes, the envelope's heat maps, the
    # faults' figure
    assert len(links) == len(set(links)) == 21
    assert "fig7/recovery.gif" in links
    for heading in ("Table 2", "Figure 7", "Figure 6", "Figure 8", "This run"):
        assert f"## {heading}" in md
    assert md.count("paper") >= 5
    s = json.loads((report_dir / "summary.json").read_text())
    for ctrl, speed in s["experiments"]["table2"]["max_speed_all_recovered"].items():
        shown = "none" if speed is None else f"{speed:.1f} m/s"
        assert re.search(rf"\| {ctrl} \| {re.escape(shown)} \|", md)


def test_html_report_is_self_contained(report_dir):
    page = (report_dir / "report.html").read_text()
    md = (report_dir / "REPORT.md").read_text()
    n_fig = len(re.findall(r"!\[", md))
    assert page.count("<img ") == n_fig
    assert page.count('src="data:image/') == n_fig  # every figure inlined
    assert "<script" not in page and "http://" not in page and "https://" not in page


def test_renderers_escape_text_and_reject_missing_figures(tmp_path):
    doc = [("h1", "a <b> & c"), ("p", "x `k < 1` **y**"), ("table", ["h|1"], [["1 | 2"]])]
    page = render_html(doc, tmp_path)
    assert "a &lt;b&gt; &amp; c" in page and "<code>k &lt; 1</code>" in page
    assert "<strong>y</strong>" in page
    assert "| h\\|1 |" in render_markdown(doc)
    with pytest.raises(FileNotFoundError, match="missing"):
        render_html([("img", "nope.png", "x")], tmp_path)


def _chromium():
    for name in ("chromium", "chromium-browser"):
        exe = shutil.which(name)
        if exe:
            return exe, shutil.which("chromedriver")
    return None, None


def test_html_report_loads_in_headless_chromium(report_dir, tmp_path):
    browser, driver_exe = _chromium()
    if not (browser and driver_exe):
        if os.environ.get("CI"):
            pytest.fail("chromium / chromedriver missing: .ci/run installs Debian's chromium")
        pytest.skip("Debian's chromium and chromium-driver are not installed")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--disable-dev-shm-usage", f"--user-data-dir={tmp_path}"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    drv = webdriver.Chrome(service=Service(driver_exe), options=opts)
    try:
        drv.get((report_dir / "report.html").resolve().as_uri())
        # a page of some MB of inlined figures: wait until it is parsed and every image decoded
        n_fig = len(re.findall(r"!\[", (report_dir / "REPORT.md").read_text()))
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not drv.execute_script(
                "return document.readyState === 'complete' && document.images.length >= "
                f"{n_fig} && Array.from(document.images).every(i => i.complete)"):
            time.sleep(0.2)
        images = drv.execute_script(
            "return Array.from(document.images).map(i => [i.complete, i.naturalWidth, "
            "i.naturalHeight, i.src.slice(0, 15)])")
        logs = drv.get_log("browser")
        title = drv.title
    finally:
        drv.quit()
    md = (report_dir / "REPORT.md").read_text()
    assert len(images) == len(re.findall(r"!\[", md))
    undecoded = [im for im in images if not (im[0] and im[1] > 0 and im[2] > 0)]
    assert not undecoded
    assert any(im[3].startswith("data:image/gif") for im in images)
    errors = [e for e in logs if e["level"] in ("SEVERE", "WARNING")]
    assert not errors
    assert "reproduced" in title


def _fake_results(fig7_rate=1.0, ellipse=0.0):
    sp = {"0.5": 1.0, "3.0": 1.0, "8.0": 1.0}
    t2 = {"success_rate": {"agnostic": {"0.5": 1.0, "3.0": 0.0, "8.0": 0.9},
                           "accelerometer": sp, "tactile": sp},
          "hover_rate": {"agnostic": {"0.5": 0.0, "3.0": 0.0, "8.0": 0.0},
                         "accelerometer": sp, "tactile": sp},
          "max_speed_all_recovered": {"agnostic": 0.5, "accelerometer": 8.0, "tactile": 8.0},
          "max_speed_all_hovering": {"agnostic": None, "accelerometer": 8.0, "tactile": 8.0},
          "trials_per_cell": 3, "seed": 1}
    f7 = {"success_rate": {"tactile": {"2.3": 1.0, "3.7": fig7_rate}},
          "hover_rate": {"tactile": {"2.3": 1.0, "3.7": 1.0}},
          "max_speed_all_recovered": {"tactile": 3.7 if fig7_rate == 1.0 else 2.3},
          "max_speed_all_hovering": {"tactile": 3.7}, "trials_per_cell": 3, "seed": 7}

    def scen(rate, free):
        return {"success_rate": rate, "recollision_free_rate": free, "trials": 3,
                "no_ground_contact_rate": 0.5, "path_completed_rate": rate,
                "mean_collisions_per_lap": [2.0, None]}

    f6 = {"scenarios": {"fig6-ellipse": scen(ellipse, 0.25), "fig6-concave": scen(1.0, 1.0),
                        "fig8-prototype": scen(1.0, 0.75)}}
    meta = {"package": "tactile-recovery", "version": "x", "git_commit": None, "command": None,
            "trials": 3, "seeds": {"a": 1}, "started": "s", "finished": "f",
            "wall_s": {"total": 1.0}, "machine": {"platform": "p", "cpus": 2, "memory_gib": 1,
                                                  "python": "3", "numpy": "n", "scipy": "s",
                                                  "numba": "b"}}
    return {"table2": t2, "fig7": f7, "fig6": f6}, meta


def test_report_verdicts_follow_the_data(tmp_path):
    from tactile_recovery.experiments.report import WHY_FIG6, WHY_TABLE2, build_report

    results, meta = _fake_results()
    md = render_markdown(build_report(results, meta, tmp_path))
    assert "| accelerometer | 8.0 m/s | 8.0 m/s | 3.0 m/s | differs |" in md
    assert "| tactile | 8.0 m/s | 8.0 m/s | 8.0 m/s | matches |" in md
    assert WHY_TABLE2["accelerometer"][:60] in md  # why it differs: said where it differs
    assert WHY_TABLE2["tactile"][:60] not in md     # and only there
    assert "every trial recovered and hovered again at every speed" in md
    assert "| Figure 6 | fig6-ellipse success 0 %; fig6-concave success 100 % | differs |" in md
    assert WHY_FIG6[:60] in md
    assert "25 % of the trials touched the cube again" in md  # Figure 8: 1 - 0.75
    assert "reproduce_all() from Python" in md
    # a Figure 7 cell short of 100 %, and Figure 6 met: the verdicts turn
    results, meta = _fake_results(fig7_rate=0.5, ellipse=1.0)
    md = render_markdown(build_report(results, meta, tmp_path))
    assert "not every trial recovered and hovered again" in md
    assert "| Figure 7 | not all recovered | differs |" in md
    assert "| Figure 6 | fig6-ellipse success 100 %; fig6-concave success 100 % | matches |" in md
    assert WHY_FIG6[:60] not in md


def test_reproduce_fig7_alone_without_animation(tmp_path):
    out = tmp_path / "f7"
    assert main(["reproduce", "fig7", "--out", str(out), "--trials", "1", "--workers", "1",
                 "--quiet", "--no-animation"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["trials_per_cell"] == 1 and s["examples"]["speeds"] == [2.3, 2.6, 3.0, 3.3, 3.7]
    assert "animation" not in s["examples"] and not (out / "recovery.gif").exists()
    assert (out / "fig7_flights.png").stat().st_size > 0


@pytest.mark.parametrize("experiment", ["all", "fig6", "table2"])
def test_reproduce_rejects_an_output_it_cannot_create(tmp_path, capsys, experiment):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    assert main(["reproduce", experiment, "--out", str(blocker / "sub"), "--trials", "1",
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tactile-recovery: error: --out: cannot create") and "\n" not in err
