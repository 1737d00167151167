"""Every experiment of the paper from one command, written up beside the paper's outcome.

The experiments compute and write their results (:mod:`~tactile_recovery.experiments.table2`,
:mod:`~tactile_recovery.experiments.fig7`, :mod:`~tactile_recovery.experiments.fig6`); the
functions here run them, draw their figures (:mod:`tactile_recovery.viz`) and write the
report (:mod:`~tactile_recovery.experiments.report`). ``reproduce_all(out_dir, trials)``
runs, into sub-folders of ``out_dir``:

* ``table2/`` -- Table 2 (:func:`reproduce_table2`): both success criteria, the outcome
  classes and the velocity estimate after the impact;
* ``sensitivity/`` -- where Table 2's numbers sit (:func:`reproduce_sensitivity`): each
  controller's all-recovered speed against the motion-capture latency, rate and gate;
* ``fig7/`` -- the prototype's recovery (Figure 7, :func:`reproduce_fig7`):
  ``campaigns/prototype-fig7.toml`` (two front sensors, 4 ms contact latency, 2.3-3.7 m/s)
  tabulated like Table 2 (``fig7.csv``, ``fig7.md``, ``fig7.png``), plus one example flight
  per speed (``example-<speed>/log.npz``) drawn like the paper's Figure 7
  (``fig7_flights.png``: position and velocity along the approach, estimate against truth)
  and an animation of the fastest (``recovery.gif``);
* ``fig6/`` -- both Figure 6 scenarios and the prototype path scenario of Figure 8, each
  with its own field model and with the paper's (:func:`reproduce_fig6`);
* ``envelope/`` -- the impact envelope beyond the paper (:func:`reproduce_envelope`):
  impacts out of a turn at 1-8 m/s and 0-60 deg of bank into a wall and three poles, each
  recovery controller against the physical-limit oracle;
* ``faults/`` -- faults beyond the paper (:func:`reproduce_faults`): each fault alone at a
  few severities on Table 2's wall at 2/4/6 m/s and on fig6-ellipse;

then ``REPORT.md`` (figures linked), ``report.html`` (one self-contained file: figures and
the animation embedded as data URIs, no scripts, no external resources) and
``summary.json`` (every experiment's summary and the run's metadata).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

from .experiments import envelope, faults, fig6, fig7, sensitivity, table2
from .experiments.campaign import Progress
from .experiments.metrics import json_safe
from .experiments.report import build_report, render_html, render_markdown
from .viz.animate import animate
from .viz.envelope import plot_envelope
from .viz.faults import plot_faults
from .viz.paths import most_known_trial, plot_clearance, plot_field_models, plot_flights_models, plot_passes
from .viz.recovery import plot_recoveries
from .viz.success import plot_estimate_error, plot_outcomes, plot_sensitivity, plot_success_rates


# --- the run ------------------------------------------------------------------------------
def reproduce_all(out_dir, trials: int | None = None, workers: int | None = None,
                  progress: Progress | None = None, animation: bool = True,
                  command: str | None = None) -> dict:
    """Run every experiment into ``out_dir`` and write the report; returns the summary.

    ``trials``: per campaign cell and per path scenario (default: each one's own, 100).
    Re-running into the same folder resumes the campaigns (their finished chunks are kept).
    ``progress`` is told of every experiment begun and every campaign chunk finished.
    ``command``: the command line to record in the report (the CLI passes its own).
    """
    t0 = time.perf_counter()
    progress = progress or Progress()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta = run_metadata(trials, command)
    walls: dict = {}
    results: dict = {}

    campaign_kw = {"trials": trials, "workers": workers, "progress": progress}
    experiments = (  # (name, what the progress line says, the run into out/name)
        ("table2", "Table 2 (head-on wall impacts, three controllers)",
         lambda d: reproduce_table2(d, **campaign_kw)),
        ("sensitivity", "Where Table 2's numbers sit (motion-capture latency, rate and gate)",
         lambda d: reproduce_sensitivity(d, **campaign_kw)),
        ("fig7", "Figure 7 (the prototype's recovery)",
         lambda d: reproduce_fig7(d, animation=animation, **campaign_kw)),
        ("fig6", "Figures 6 and 8 (path recovery)", lambda d: reproduce_fig6(d, trials=trials)),
        ("envelope", "The impact envelope (banked and off-centre impacts, each recovery "
                     "controller against the physical limit)",
         lambda d: reproduce_envelope(d, **campaign_kw)),
        ("faults", "Faults (stuck and false touches, lost motion capture, weak motors, ...)",
         lambda d: reproduce_faults(d, **campaign_kw)),
    )
    for name, text, run in experiments:
        progress.step(text)
        t = time.perf_counter()
        results[name] = run(out / name)
        walls[name] = time.perf_counter() - t

    # the seeds the experiments ran with, as their summaries report them
    meta["seeds"] = {"table2 campaign": results["table2"]["seed"],
                     **{f"sensitivity {name} campaign": s["seed"]
                        for name, s in results["sensitivity"]["sweeps"].items()},
                     "fig7 campaign": results["fig7"]["seed"],
                     "envelope campaign": results["envelope"]["seed"],
                     **{f"faults {k} campaign": v for k, v in results["faults"]["seeds"].items()},
                     **{n: s["seed"] for n, s in results["fig6"]["scenarios"].items()}}
    meta["wall_s"] = {k: round(v, 1) for k, v in walls.items()}
    meta["wall_s"]["total"] = round(time.perf_counter() - t0, 1)
    meta["finished"] = _now()
    doc = build_report(results, meta, out)
    (out / "REPORT.md").write_text(render_markdown(doc), encoding="utf-8")
    (out / "report.html").write_text(render_html(doc, out), encoding="utf-8")
    summary = json_safe({"experiments": results, "metadata": meta})
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary


def reproduce_table2(out_dir, trials: int | None = None, workers: int | None = None,
                     campaign=None, progress: Progress | None = None, stem: str = "table2",
                     title: str = table2.TITLE, paper: dict | None = None) -> dict:
    """Table 2 (:func:`~tactile_recovery.experiments.table2.run_table2`: its campaign or
    ``campaign``) and its figures: ``<stem>.png`` (success by both criteria),
    ``<stem>_outcomes.png`` (the outcome classes stacked per speed) and
    ``<stem>_estimate.png`` (the velocity estimate's error and re-convergence after the
    impact); returns the summary."""
    rows, summary = table2.run_table2(out_dir, trials=trials, workers=workers, campaign=campaign,
                                      progress=progress, stem=stem, title=title, paper=paper)
    plot_success_rates(rows, Path(out_dir) / f"{stem}.png")
    plot_outcomes(rows, Path(out_dir) / f"{stem}_outcomes.png")
    plot_estimate_error(rows, Path(out_dir) / f"{stem}_estimate.png")
    return summary


def reproduce_sensitivity(out_dir, trials: int | None = None, workers: int | None = None,
                          progress: Progress | None = None) -> dict:
    """Where Table 2's numbers sit (:func:`~tactile_recovery.experiments.sensitivity.
    run_sensitivity`: the latency, rate and gate sweeps) and its figure,
    ``sensitivity.png``; returns the summary."""
    _, summary = sensitivity.run_sensitivity(out_dir, trials=trials, workers=workers,
                                             progress=progress)
    plot_sensitivity(summary, Path(out_dir) / "sensitivity.png")
    return summary


def reproduce_faults(out_dir, trials: int | None = None, workers: int | None = None,
                     progress: Progress | None = None) -> dict:
    """The fault campaigns (:func:`~tactile_recovery.experiments.faults.run_faults`: each
    fault alone at a few severities on Table 2's wall and fig6-ellipse) and their figure,
    ``faults.png``; returns the summary."""
    _, summary = faults.run_faults(out_dir, trials=trials, workers=workers, progress=progress)
    plot_faults(summary, Path(out_dir) / "faults.png")
    return summary


def reproduce_envelope(out_dir, trials: int | None = None, workers: int | None = None,
                       campaign=None, progress: Progress | None = None) -> dict:
    """The impact envelope (:func:`~tactile_recovery.experiments.envelope.run_envelope`: its
    campaign or ``campaign``) and its heat maps, ``envelope.png``; returns the summary."""
    rows, summary = envelope.run_envelope(out_dir, trials=trials, workers=workers,
                                          campaign=campaign, progress=progress)
    plot_envelope(rows, Path(out_dir) / "envelope.png")
    return summary


def reproduce_fig7(out_dir, trials: int | None = None, workers: int | None = None,
                   progress: Progress | None = None, animation: bool = True) -> dict:
    """Figure 7 (:mod:`~tactile_recovery.experiments.fig7`): the prototype campaign
    tabulated like Table 2, then :func:`fig7_examples`; ``summary.json`` holds both
    (``"examples"``)."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    summary = reproduce_table2(out, trials=trials, workers=workers, campaign=fig7.CAMPAIGN,
                               progress=progress, stem="fig7", title=fig7.TITLE,
                               paper=fig7.PAPER)
    summary["examples"] = fig7_examples(out, animation=animation)
    summary["wall_s"] = round(time.perf_counter() - t0, 2)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def fig7_examples(out: Path, animation: bool = True) -> dict:
    """Figure 7's example flights (:func:`~tactile_recovery.experiments.fig7.fly_examples`)
    drawn like the paper's Figure 7, and an animation of the fastest. Returns
    ``{"speeds": [...], "recovered": [...], ...}``."""
    examples = fig7.fly_examples(out)
    speeds = [e.speed for e in examples]
    plot_recoveries([e.log for e in examples], [f"{s:.1f} m/s" for s in speeds],
                    out / "fig7_flights.png")
    result = {"speeds": speeds, "recovered": [e.recovered for e in examples],
              "plot": "fig7_flights.png"}
    if animation:
        k = int(np.argmax(speeds))
        start, end = examples[k].animation_window()
        animate(examples[k].log, out / "recovery.gif", trial=0, start=start, end=end,
                camera="fit")
        result.update(animation="recovery.gif", animation_speed=speeds[k],
                      animation_window=[round(start, 3), round(end, 3)])
    return result


def reproduce_fig6(out_dir, trials: int | None = None, scenarios=fig6.SCENARIOS) -> dict:
    """Figures 6 and 8: every path scenario flown with its own field model and with the
    paper's (same seed and trials), drawn, then all written up
    (:mod:`~tactile_recovery.experiments.fig6`); returns the summary."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    per: dict = {}
    paper: dict = {}
    for name in scenarios:
        recs, own, other = _fig6_scenario(name, out, trials)
        rows += recs
        key = Path(name).stem if Path(name).suffix else name
        per[key], paper[key] = own, other
    return fig6.write_outputs(rows, per, out, t0, paper=paper)


def _pct_note(s: dict) -> str:
    return f"success {100 * s['success_rate']:.0f} %"


def _fig6_scenario(name, out: Path, trials: int | None):
    """One path scenario flown with its own field model and with the paper's (their logs
    saved) and drawn: (records of both, own model's summary, paper model's summary)."""
    sc, log, recs, summary = fig6.run_scenario(name, out, trials)
    if sc.field_params.model == fig6.PAPER_MODEL:  # the paper's model already: flown once
        psc, plog, precs, psummary = sc, log, [], summary
    else:
        psc, plog, precs, psummary = fig6.run_scenario(name, out, trials, model=fig6.PAPER_MODEL)
    models = [(sc.field_params.model, sc, log, summary)]
    if psc is not sc:
        models.append((psc.field_params.model, psc, plog, psummary))
    lengths = sc.field_params.lengths(sc.vehicle, sc.controller)
    plot_flights_models([(m, lg, _pct_note(s)) for m, _, lg, s in models],
                        out / f"{sc.name}_flights.png", sc.name)
    plot_field_models([(m, lg, s.field_params, most_known_trial(lg)) for m, s, lg, _ in models],
                      out / f"{sc.name}_field.png", lengths, sc.name, sc.vehicle, sc.controller)
    plot_clearance([(m, [a["distance"] for a in fig6.closest_approaches(lg)])
                    for m, _, lg, _ in models], out / f"{sc.name}_clearance.png",
                   float(sc.vehicle.shell_radius), lengths["clearance"],
                   lengths["pass_distance"], sc.name)
    if fig6.blocked_ellipse(sc):
        plot_passes([(m, lg) for m, _, lg, _ in models], out / f"{sc.name}_passes.png", sc.path,
                    sc.name)
    return recs + precs, summary, psummary


# --- metadata -----------------------------------------------------------------------------
def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def git_commit(folder: Path | None = None):
    """``(commit, dirty)`` of the checkout the package runs from, or ``(None, None)``."""
    folder = folder or Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=folder, capture_output=True,
                              text=True, timeout=10)
        if head.returncode != 0:
            return None, None
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                cwd=folder, capture_output=True, text=True, timeout=10)
        return head.stdout.strip(), bool(status.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return None, None


def _memory_gib():
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        return round(pages * size / 2**30, 1)
    except (ValueError, OSError, AttributeError):
        return None


def run_metadata(trials, command: str | None = None) -> dict:
    import numba
    import scipy

    from . import __version__

    commit, dirty = git_commit()
    return {
        "package": "tactile-recovery", "version": __version__,
        "git_commit": commit, "git_dirty": dirty,
        "command": command,
        "trials": trials if trials is not None else "default (100 per cell / scenario)",
        "started": _now(),
        "machine": {"platform": platform.platform(), "machine": platform.machine(),
                    "processor": platform.processor() or None, "cpus": os.cpu_count(),
                    "memory_gib": _memory_gib(), "python": platform.python_version(),
                    "numpy": np.__version__, "scipy": scipy.__version__,
                    "numba": numba.__version__},
    }
