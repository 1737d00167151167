"""The report of ``reproduce all`` (:func:`tactile_recovery.reproduce.reproduce_all`): every
experiment's summary set beside the paper's outcome, with its figures and the run's
metadata, as a list of blocks (:func:`build_report`) rendered to Markdown
(:func:`render_markdown`, figures linked) and to one self-contained HTML page
(:func:`render_html`: figures and the animation embedded as data URIs, no scripts, no
external resources).
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

import numpy as np

from .fig6 import PAPER as FIG6_PAPER
from .fig6 import PAPER_PATTERN as FIG8_PATTERN
from .table2 import CONTROLLERS, PAPER_MAX_SPEED, outcome_text


# --- the report as data: blocks rendered to Markdown and to HTML --------------------------
# A block is ("h1"|"h2"|"p", text), ("table", header, rows), ("img", file, caption) or
# ("list", items). Text may hold `code` spans.
def _pct(x) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.0f} %"


def _speed(x) -> str:
    return "none" if x is None else f"{x:.1f} m/s"


WHY_TABLE2 = {
    "accelerometer": (
        "Our accelerometer baseline survives faster impacts than the paper's because our "
        "filter (the paper's: every motion-capture pose accepted) is pulled back to the truth "
        "within tens of milliseconds of the impact (the estimate figure below). A gate on "
        "the motion capture that never takes a rejected fix back keeps the collision-"
        "agnostic filter flying on the pre-impact velocity -- the paper's description -- and "
        "puts the baseline at 2.5-3.5 m/s, the paper's figure, for every gate from 3 to 25 "
        "sigma; let it reject at most a few poses in a row (`estimator.mocap_max_rejected`) "
        "and the baseline survives to 8 m/s again (the sensitivity figure below, 30 trials "
        "per cell). We do not pick the gate that lands on the paper's number; README "
        "\"What we measured\" and docs/estimator.md give the study."),
    "agnostic": (
        "The agnostic controller never triggers a reflex and its line reference runs on "
        "through the wall; where the paper's criterion (no ground contact) scores it as "
        "recovered, the outcome classes below show what those trials did -- mostly end "
        "pinned against the wall -- and our criterion (hovering clear) what none did."),
    "tactile": (
        "Off-axis impacts leave the vehicle spinning fast in yaw; our rate loop feeds forward "
        "the spin's effect on the tilt-rate command (control/cascade.py), without which the "
        "tactile controller recovers only to 5.5 m/s."),
}

WHY_FIG6 = (
    "Every trial that ran out of time, and most of those that ended on the ground, had "
    "re-collided with an obstacle the field already knew (docs/field.md, \"Failure anatomy\"). "
    "After a reflex the reference restarts about 2 m back and the path "
    "leads it straight at the known point; Eq. 14 removes the repulsion's component along the "
    "direction of travel, so with the paper's gains (kp 10, kv 0.1, kc 2.5) and the tangent term "
    "`kv |h'| / d` (`h'` per unit `tau`: it grows with the path's length) the reference passes "
    "the point some 0.2 m off -- less than the shell's radius plus the pole's -- and the vehicle "
    "hits it again, six to nine times per trial. Each impact, often met banked in a turn, "
    "carries a few per cent risk of a flip, so many trials end on the ground; the rest run out "
    "of time. The field options `tangent_floor`, `repulsion_offset` and `tangent = \"unit\"` "
    "(measured in docs/field.md) do not change this; the paper gives neither its path's size "
    "nor its obstacles', and we did not tune gains toward its outcome.")


def _table2_rows(s: dict) -> tuple[list, list]:
    """Cells: the paper's criterion / ours, then the other outcome classes (summaries
    written before the classes existed have none)."""
    ctrls = [c for c in CONTROLLERS if c in s["success_rate"]]
    speeds = sorted({float(k) for c in ctrls for k in s["success_rate"][c]})
    header = ["speed [m/s]"] + ctrls
    classes = s.get("outcome_rates") or {}
    rows = []
    for v in speeds:
        key = f"{v:.1f}"
        cells = []
        for c in ctrls:
            text = f"{_pct(s['success_rate'][c].get(key))} / {_pct(s['hover_rate'][c].get(key))}"
            other = outcome_text(classes.get(c, {}).get(key))
            cells.append(f"{text} · {other}" if other else text)
        rows.append([key] + cells)
    return header, rows


def _outcome_reading(s: dict) -> str:
    """One sentence on the classes: what the trials that touched no ground really did."""
    parts = []
    for c, per in s["outcome_rates"].items():
        ok = sum(v for v in s["success_rate"].get(c, {}).values() if v is not None)
        if ok <= 0:
            parts.append(f"none of the {c} controller's trials stayed off the ground")
            continue

        def share(cls, per=per, ok=ok):
            return _pct(sum(r.get(cls) or 0.0 for r in per.values()) / ok)

        parts.append(f"the {c} controller's {share('recovered')} hovered clear, "
                     f"{share('pinned')} ended pinned to the wall and {share('unsettled')} "
                     "were still moving")
    return ("Reading: a trial that touched no ground (the paper's success) is not always a "
            "recovered one -- of those, " + "; ".join(parts) + ".")


def _estimate_reading(s: dict) -> str:
    """One sentence on the estimate after the fastest impact, per controller."""
    speeds = sorted({float(k) for per in s["estimate_error"].values() for k in per})
    key = f"{speeds[-1]:.1f}"
    parts = []
    for c, per in s["estimate_error"].items():
        e = per.get(key)
        if not e:
            continue
        t, rate = e.get("median_converged_time"), e.get("converged_rate")
        if t is not None:
            when = f"back within 0.5 m/s after a median {1000 * t:.0f} ms"
        elif rate is not None:
            when = f"back within 0.5 m/s by the trial's end in only {_pct(rate)} of the trials"
        else:
            when = "no impact to measure"
        err = e.get("median_velocity_error_after_20ms")
        parts.append(f"{c} {err:.1f} m/s off 20 ms after the impact, {when}" if err is not None
                     else f"{c}: {when}")
    text = (f"Reading, at {key} m/s: " + "; ".join(parts) + ". Without the contact jump the "
            "estimate flies on in its pre-impact direction until the motion capture pulls it "
            "back.")
    # the agnostic filter pinned to the wall: its model keeps predicting the commanded push
    agn = s["estimate_error"].get("agnostic", {}).get(key)
    pinned = (s.get("outcome_rates", {}).get("agnostic", {}).get(key) or {}).get("pinned") or 0
    if agn and agn.get("median_converged_time") is None and pinned >= 0.5:
        text += (" The agnostic filter, pinned to the wall, never settles: its model keeps "
                 "predicting the commanded push, so its estimate carries a standing velocity "
                 "error.")
    return text


def _sensitivity_reading(s: dict) -> str:
    """One sentence per baseline: the range of its all-recovered speed per sweep and the
    settings that land within 0.5 m/s of the paper's figure ("none": not even the slowest
    speed recovered every trial)."""
    from .sensitivity import SWEEPS, value_text

    parts = []
    for c, paper in s["paper"].items():
        if c == "tactile":
            continue
        ranges, near = [], []
        for name, _, _, _ in SWEEPS:
            sw = s["sweeps"].get(name)
            if not sw or c not in sw["max_speed_all_recovered"]:
                continue
            v = sw["max_speed_all_recovered"][c]
            got = [x for x in v if x is not None]
            span = ("none" if not got else f"{min(got):.1f}" if min(got) == max(got) else
                    f"{min(got):.1f}-{max(got):.1f}")
            ranges.append(f"{name} {span} m/s" + (" or none" if got and len(got) < len(v)
                                                    else ""))
            hits = [value_text(name, val) for val, x in zip(sw["values"], v)
                    if x is not None and abs(x - paper) <= 0.5 + 1e-9]
            if hits:
                near.append(f"every {name}" if len(hits) == len(v) else
                            f"{name} {', '.join(hits)}")
        if ranges:
            parts.append(f"{c} (paper {paper:.1f} m/s): {', '.join(ranges)}; within 0.5 m/s "
                         f"of the paper's with {'; '.join(near) if near else 'no setting'}")
    return "Reading, by the paper's criterion -- " + "; ".join(parts) + "."


def _verdict_rows(s: dict, paper: dict) -> list:
    rows = []
    for c, ours in s["max_speed_all_recovered"].items():
        p = paper.get(c)
        if isinstance(p, (int, float)):
            same = ours is not None and abs(ours - p) < 1e-9
            rows.append([c, _speed(ours), _speed(s["max_speed_all_hovering"][c]), _speed(p),
                         "matches" if same else "differs"])
        else:
            rows.append([c, _speed(ours), _speed(s["max_speed_all_hovering"][c]),
                         p or "not reported", ""])
    return rows


def _fig6_row(name: str, s: dict, model: str | None) -> list:
    per_lap = ", ".join("n/a" if c is None else f"{c:.2f}" for c in s["mean_collisions_per_lap"])
    row = [name] + ([model] if model is not None else [])
    return row + [str(s["trials"]), _pct(s["success_rate"]), _pct(s["no_ground_contact_rate"]),
                  _pct(s["path_completed_rate"]), _pct(s["recollision_free_rate"]), per_lap]


def _fig6_blocks(s6: dict, out: Path, overview: list) -> list:
    """Figures 6 and 8: each scenario's rows -- with its own field model and, when the run
    flew it (``s6["paper_model"]``; older folders lack it), with the paper's -- beside the
    paper's outcome, the figures that exist, the side of each pass at Figure 8's cube."""
    per = s6["scenarios"]
    paper = (s6.get("paper_model") or {}).get("scenarios") or {}
    both = bool(paper)
    header = (["scenario"] + (["field model"] if both else []) +
              ["trials", "success", "no ground contact", "path completed", "recollision-free",
               "collisions per lap"])

    def rows(name):
        if not both:
            return [_fig6_row(name, per[name], None)]
        out_rows = [_fig6_row(name, per[name], per[name].get("model", "as run"))]
        if name in paper and paper[name] != per[name]:
            out_rows.append(_fig6_row(name, paper[name], paper[name].get("model", "paper")))
        return out_rows

    def figures(name, fig8: bool):
        blocks = [("img", f"fig6/{name}_flights.png",
                   f"{name}: every trial's flight over the path and the obstacles" +
                   (", one panel per field model." if both else ", top view and 3D.")),
                  ("img", f"fig6/{name}_field.png",
                   f"{name}: the field with the known contact points of the trial that learnt "
                   "most, the clearance model's barrier and pass distance drawn around them, "
                   "one panel per field model." if both else
                   f"{name}: the field with trial 0's known contact points.")]
        if (out / f"fig6/{name}_clearance.png").is_file():
            blocks.append(("img", f"fig6/{name}_clearance.png",
                           f"{name}: the closest approach of the vehicle's centre to each known "
                           "point after it became known, both field models, against the shell "
                           "radius and the clearance model's clearance and pass distance."))
        if fig8 and (out / f"fig6/{name}_passes.png").is_file():
            blocks.append(("img", f"fig6/{name}_passes.png",
                           f"{name}: a few trials' passes at the cube, coloured by lap "
                           "(triangle: inside the ellipse, circle: outside)."))
        return blocks

    def paper_why(names) -> list:
        short = [n for n in names if n in paper and paper[n] != per[n]
                 and paper[n]["success_rate"] < 1.0]
        if not short:
            return []
        return [("p", "With the paper's field (`field.model = \"paper\"`, Eqs. 12-18 as "
                      "printed; " + ", ".join(f"{n} success {_pct(paper[n]['success_rate'])}"
                                               for n in short) + "): " + WHY_FIG6)]

    doc: list = []
    fig6 = [n for n in per if n != "fig8-prototype"]
    model = per[fig6[0]].get("model") if fig6 else None
    doc += [("h2", "Figure 6: path recovery in clutter and from a concave trap"),
            ("p", "Success: no vertex touched the ground, the trial ran to its end and "
                  "completed the path (all laps of the ellipse, the end of the line). "
                  "Recollision-free: no collision with an obstacle whose contact point the "
                  "field already knew. " +
                  ("Each scenario is flown twice with the same seed and trials: with the "
                   f"scenario's field model (`{model or 'clearance'}`, the default) and with "
                   "the paper's (`paper`, Eqs. 12-18 as printed). " if both else "") +
                  "Paper: " + "; ".join(f"{n}: {FIG6_PAPER.get(n, '')}" for n in fig6) +
                  ". Issue 5's target: 100 % success in both, recollision-free in at least "
                  "95 % of ellipse trials."),
            ("table", header, [r for n in fig6 for r in rows(n)])]
    short = [n for n in fig6 if per[n]["success_rate"] < 1.0]
    if short and not both:
        doc.append(("p", "Where we differ, and why: " + WHY_FIG6))
    elif short:
        doc.append(("p", "Where we differ: with the scenario's field model " +
                         ", ".join(f"{n} succeeded in {_pct(per[n]['success_rate'])} of the "
                                   "trials" for n in short) +
                         "; the figures below show their flights (red: those that ended "
                         "early) and the clearance they kept."))
    doc += paper_why(fig6)
    for n in fig6:
        doc += figures(n, False)
    overview.append(["Figure 6", "; ".join(f"{n} success {_pct(per[n]['success_rate'])}"
                                           for n in fig6),
                     "differs" if short else "matches"])
    if "fig8-prototype" in per:
        n = "fig8-prototype"
        s = per[n]
        doc += [("h2", "Figure 8: the prototype's path, blocked by a cube"),
                ("p", "An ellipse blocked by a 60 cm cube, only the two front sensors, 4 ms "
                      "latency. Paper: " + FIG6_PAPER[n] + "."),
                ("table", header, rows(n))]
        if s["success_rate"] < 1.0 or s["recollision_free_rate"] < 1.0:
            doc.append(("p", "Where we differ, and why: the field is Figure 6's (see there); "
                             f"{_pct(1 - s['recollision_free_rate'])} of the trials touched "
                             "the cube again after it was known, "
                             f"{_pct(1 - s['no_ground_contact_rate'])} touched the ground."))
        pattern = [(m.get("model", "as run"), m) for m in [s] + ([paper[n]] if n in paper
                                                                 and paper[n] != s else [])
                   if m.get("pass_pattern")]
        if pattern:
            doc += [("p", "The side of each pass at the cube (the sign of the vehicle's radial "
                          "offset from the ellipse at the cube's polar angle; lap k: the k-th "
                          "time it gets there). Paper: " + FIG8_PATTERN + "."),
                    ("table", ["field model", "lap", "trials passing", "inside", "outside"],
                     [[m, str(r["lap"]), f"{r['passes']} of {ms['trials']}",
                       _pct(r["inside_rate"]), _pct(r["outside_rate"])]
                      for m, ms in pattern for r in ms["pass_pattern"]])]
        doc += figures(n, True)
        overview.append(["Figure 8", f"success {_pct(s['success_rate'])}, recollision-free "
                         f"{_pct(s['recollision_free_rate'])}",
                         "matches" if s["success_rate"] == 1.0 else "differs"])
    return doc



def _envelope_blocks(se: dict, overview: list) -> list:
    """The impact envelope (beyond the paper): each recovery controller's totals, the heat
    maps."""
    def pct1(x):
        return "n/a" if x is None else f"{100 * x:.1f} %"

    rows = []
    for rec, t in se["recovery"].items():
        w = t["worst_cell"]
        rows.append([rec, str(t["impacts"]), pct1(t["recovered_of_recoverable"]),
                     pct1(t["recoverable_rate"]), str(t["controller_failures"]),
                     f"{t['unrecoverable']} ({t.get('proved_unrecoverable', 0)})",
                     f"{t['cells_at_995']} / {t['cells']}",
                     str(t.get("cells_short_at_95", "n/a")),
                     "-" if w is None else f"{w['obstacle']}, {w['speed']:g} m/s, "
                     f"{w['bank_deg']:g} deg: {pct1(w['recovered_of_recoverable'])}"])
    main = se["recovery"].get("upright", {})
    overview.append(["Impact envelope (not in the paper)",
                     f"{pct1(se['recovered_of_recoverable'])} of the recoverable impacts "
                     f"recovered (printed reflex "
                     f"{pct1(se['printed_reflex']['recovered_of_recoverable'])})",
                     f"{main.get('cells_at_995', 0)} / {main.get('cells', 0)} cells at 99.5 %"])
    return [("h2", "The impact envelope (beyond the paper)"),
            ("p", "Impacts out of a level coordinated turn, the bank the controller itself "
                  "commands, at 1-8 m/s and 0-60 deg into a wall and poles of 0.05-0.2 m radius "
                  "met off-centre, at any approach yaw (docs/envelope.md); flyable cells only. "
                  "A failed trial is a controller failure when a demonstration policy with "
                  "perfect knowledge of the state keeps the shell off the ground from the true "
                  "state after the collision, and physically unrecoverable when none does; in "
                  "brackets, those a provable lower bound on the altitude loss shows no "
                  "controller could save. The true limit lies between the two, so the "
                  "recoverable share is the policies', not a proof. Cells short at 95 %: "
                  "those whose failures are evidence (a one-sided exact binomial test at 5 %) "
                  "of fewer than 99.5 % recovered; with 100 trials a cell one failure short "
                  "is not."),
            ("table", ["recovery", "impacts", "recovered of recoverable", "recoverable",
                       "controller failures", "unrecoverable (proved)", "cells >= 99.5 %",
                       "cells short at 95 %", "worst cell"], rows),
            ("img", "envelope/envelope.png",
             "Recovered of recoverable (%) per impact speed and bank, one panel per obstacle, "
             "the default recovery controller (top) and the printed reflex (bottom); C: "
             "controller failures, U: unrecoverable; hatched: a turn too tight to fly.")]


def _faults_blocks(sf: dict, overview: list) -> list:
    """The fault campaigns (beyond the paper): success per fault and severity beside the
    fault-free row, the figure, one sentence of reading."""
    scen = list(sf["by_scenario"])
    rows = [["none (fault-free)", "-"] + [_pct(sf["fault_free"].get(s)) for s in scen]]
    for name in sorted(sf["faults"]):
        for sev in sf["faults"][name]:
            rows.append([name, sev] + [_pct(sf["by_scenario"][s].get(name, {}).get(sev))
                                       for s in scen])
    free = sf["fault_free"].get("all")
    worst = sorted(((r, n, sev) for n, per in sf["faults"].items() for sev, r in per.items()
                    if r is not None))[:3]
    within = sum(1 for n, per in sf["faults"].items() for r in per.values()
                 if r is not None and free is not None and r >= free - 0.02)
    total = sum(len(per) for per in sf["faults"].values())
    reading = (f"Reading: {within} of the {total} fault settings keep the mean success within "
               f"2 points of the fault-free {_pct(free)}; the hardest are "
               + ", ".join(f"{n} {sev} ({_pct(r)})" for r, n, sev in worst) + ".")
    overview.append(["Faults (not in the paper)",
                     f"{within} of {total} settings within 2 points of fault-free", ""])
    return [("h2", "Faults (beyond the paper)"),
            ("p", f"{sf['trials']} trials per cell, the tactile preset with the method's "
                  "defaults: stuck domes dropped, touches confirmed by the accelerometer "
                  "(docs/faults.md). Success: on the wall, recovered (hovering clear); on "
                  "fig6-ellipse, Figure 6's."),
            ("table", ["fault", "severity"] + scen, rows),
            ("img", "faults/faults.png",
             "Success against severity, one panel per fault, one line per scenario, the "
             "fault-free success dashed."),
            ("p", reading)]


def build_report(results: dict, meta: dict, out: Path) -> list:
    """The report as a list of blocks (see :func:`render_markdown`)."""
    doc: list = [("h1", "tactile-recovery: the paper's experiments, reproduced"),
                 ("p", "Bredenbeck, Yang, Hamaza and Mueller, *A Tactile Feedback Approach to Path "
                       "Recovery After High-Speed Impacts for Collision-Resilient Drones*, Drones "
                       "2025, 9, 758. Every figure below was produced by this run "
                       f"(`{meta.get('command') or 'reproduce_all() from Python'}`), finished "
                       f"{meta.get('finished', '')}; each experiment's outcome is set beside the "
                       "paper's, and where they differ we say why.")]
    overview = []
    # Table 2
    s2 = results.get("table2")
    if s2:
        header, rows = _table2_rows(s2)
        verdict = _verdict_rows(s2, PAPER_MAX_SPEED)
        doc += [("h2", "Table 2: recovery from head-on wall impacts"),
                ("p", f"{s2['trials_per_cell']} trials per cell, campaign seed {s2.get('seed')}. "
                      "Level flight into a wall at 0.5-8 m/s (height, lateral point and approach "
                      "angle randomised), recovered by each of the paper's three controllers. "
                      "Cells: success by the paper's criterion (no vertex touches the ground in "
                      "the 3 s after the impact) / by ours (recovered: hovering clear of the "
                      "wall at the end), then what became of the other trials (docs/metrics.md): "
                      "pinned to the wall, airborne but not settled (unsettled), fallen upright "
                      "(fell_upright), slid down the wall (slid_down), flipped."),
                ("table", header, rows),
                ("p", "All trials recovered up to:"),
                ("table", ["controller", "ours (paper's criterion)", "ours (hovering)", "paper",
                           ""], verdict)]
        why = [f"**{r[0]}**: {WHY_TABLE2[r[0]]}" for r in verdict
               if r[4] == "differs" and r[0] in WHY_TABLE2]
        if why:
            doc.append(("p", "Where we differ, and why:"))
            doc.append(("list", why))
        doc.append(("img", "table2/table2.png", "Success rate against impact speed."))
        if s2.get("outcome_rates") and (out / "table2/table2_outcomes.png").is_file():
            doc += [("img", "table2/table2_outcomes.png",
                     "What became of every trial, stacked per speed (docs/metrics.md): "
                     "recovered (hovering clear of the wall), airborne but not settled, pinned "
                     "to the wall, or fallen -- upright, sliding down the wall, or flipped; "
                     "the dashed line is the paper's criterion."),
                    ("p", _outcome_reading(s2))]
        if s2.get("estimate_error") and (out / "table2/table2_estimate.png").is_file():
            doc += [("img", "table2/table2_estimate.png",
                     "The velocity estimate after the impact per controller: its median error "
                     "20 ms after the impact and over the 100 ms after it, and the median time "
                     "until it stays within 0.5 m/s of the truth."),
                    ("p", _estimate_reading(s2))]
        sens = results.get("sensitivity")
        if sens and (out / "sensitivity/sensitivity.png").is_file():
            doc += [("img", "sensitivity/sensitivity.png",
                     f"Where the paper's numbers sit ({sens['trials_per_cell']} trials per cell, "
                     "0.5-8 m/s): each controller's all-recovered speed against the "
                     "motion-capture latency, its rate and the position innovation gate "
                     "(k sigma: NIS <= k^2), the paper's speeds dotted; docs/estimator.md "
                     "argues which is the better model of the paper's filter."),
                    ("p", _sensitivity_reading(sens))]
        overview.append(["Table 2", ", ".join(f"{r[0]} {r[1]} (paper {r[3]})" for r in verdict),
                         "matches" if all(r[4] == "matches" for r in verdict) else
                         "differs: " + ", ".join(r[0] for r in verdict if r[4] == "differs")])
    # Figure 7
    s7 = results.get("fig7")
    if s7:
        header, rows = _table2_rows(s7)
        ex = s7.get("examples", {})
        all_ok = all(v == 1.0 for key in ("success_rate", "hover_rate")
                     for c in s7[key].values() for v in c.values())
        doc += [("h2", "Figure 7: the prototype's recovery"),
                ("p", f"{s7['trials_per_cell']} trials per speed, campaign seed {s7.get('seed')}: "
                      "the tactile controller with only the two front sensors (the prototype's) "
                      "and 4 ms of contact-signal latency, head-on impacts at 2.3-3.7 m/s. "
                      "Paper: five flights of the physical prototype at 2.3-3.7 m/s, all "
                      "recovered, hovering at a stable recovery position."),
                ("table", header, rows),
                ("p", "Ours: " + ("every trial recovered and hovered again at every speed, as in "
                                  "the paper." if all_ok else "not every trial recovered and "
                                  "hovered again (table above); the paper reports all five of "
                                  "its flights recovered.")),
                ("img", "fig7/fig7.png", "Success rate against impact speed.")]
        for name, caption in (("outcomes", "What became of every trial, stacked per speed "
                               "(the outcome classes of Table 2)."),
                              ("estimate", "The velocity estimate after the impact: its error "
                               "20 ms after it and over the 100 ms after it, and the time until "
                               "it stays within 0.5 m/s of the truth.")):
            if (out / f"fig7/fig7_{name}.png").is_file():
                doc.append(("img", f"fig7/fig7_{name}.png", caption))
        if ex:
            ok = ", ".join(f"{v:.1f} m/s {'recovered' if r else 'failed'}"
                           for v, r in zip(ex["speeds"], ex["recovered"]))
            doc += [("img", f"fig7/{ex['plot']}",
                     f"One flight per speed ({ok}): position and velocity along the approach "
                     "direction, truth (solid) and the filter's estimate (dashed); the shaded "
                     "span is the reflex. Compare the paper's Figure 7 (bottom).")]
            if ex.get("animation"):
                w = ex["animation_window"]
                doc.append(("img", f"fig7/{ex['animation']}",
                            f"The {ex['animation_speed']:.1f} m/s flight, t = {w[0]:.2f}-"
                            f"{w[1]:.2f} s: touch sensors light up red at the impact, the "
                            "reflex backs the vehicle away and it hovers."))
        overview.append(["Figure 7", "all recovered" if all_ok else "not all recovered",
                         "matches" if all_ok else "differs"])
    # Figures 6 and 8
    s6 = results.get("fig6")
    if s6:
        doc += _fig6_blocks(s6, out, overview)
    se = results.get("envelope")
    if se:
        doc += _envelope_blocks(se, overview)
    sf = results.get("faults")
    if sf and (out / "faults/faults.png").is_file():
        doc += _faults_blocks(sf, overview)
    doc[2:2] = [("h2", "Overview"), ("table", ["experiment", "ours", "vs the paper"], overview)]
    # metadata
    m = meta
    mach = m["machine"]
    commit = m.get("git_commit")
    doc += [("h2", "This run"),
            ("table", ["", ""], [
                ["package", f"{m['package']} {m['version']}"],
                ["git commit", "not a git checkout" if commit is None else
                 commit + (" (with uncommitted changes)" if m.get("git_dirty") else "")],
                ["command", m.get("command") or "reproduce_all() from Python"],
                ["trials", str(m["trials"])],
                ["seeds", ", ".join(f"{k} {v}" for k, v in m["seeds"].items())],
                ["started / finished (UTC)", f"{m['started']} / {m.get('finished', '')}"],
                ["wall time", ", ".join(f"{k} {v:.0f} s" for k, v in m.get("wall_s", {}).items())],
                ["machine", f"{mach['platform']}, {mach['cpus']} CPUs, "
                            f"{mach['memory_gib']} GiB"],
                ["software", f"Python {mach['python']}, numpy {mach['numpy']}, scipy "
                             f"{mach['scipy']}, numba {mach['numba']}"],
            ]),
            ("p", "Files: `table2/`, `sensitivity/`, `fig7/`, `fig6/`, `envelope/`, `faults/` "
                  "hold each "
                  "experiment's trial tables "
                  "(Parquet), logs (`log.npz`, `SimLog.load`), tables and figures; "
                  "`summary.json` holds every summary and this metadata.")]
    return doc


# --- rendering ----------------------------------------------------------------------------
def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def render_markdown(doc: list) -> str:
    lines: list[str] = []
    for block in doc:
        kind = block[0]
        if kind == "h1":
            lines += [f"# {block[1]}", ""]
        elif kind == "h2":
            lines += [f"## {block[1]}", ""]
        elif kind == "p":
            lines += [block[1], ""]
        elif kind == "list":
            lines += [f"* {item}" for item in block[1]] + [""]
        elif kind == "table":
            header, rows = block[1], block[2]
            lines.append("| " + " | ".join(_md_cell(h) for h in header) + " |")
            lines.append("|" + "---|" * len(header))
            lines += ["| " + " | ".join(_md_cell(c) for c in r) + " |" for r in rows]
            lines.append("")
        elif kind == "img":
            lines += [f"![{Path(block[1]).name}]({block[1]})", "", f"*{block[2]}*", ""]
        else:  # pragma: no cover - a programming error
            raise ValueError(f"unknown block {kind!r}")
    return "\n".join(lines)


def _inline(text: str) -> str:
    """Escape, then `code` and **bold** spans (the only inline markup the report uses)."""
    t = html.escape(text, quote=False)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    t = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", t)
    return re.sub(r"\*([^*]+)\*", r"<em>\1</em>", t)


_MIME = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg", ".svg": "image/svg+xml"}

_CSS = """
body { font-family: system-ui, sans-serif; max-width: 64rem; margin: 2rem auto; padding: 0 1rem;
       color: #1b1b1b; line-height: 1.45; }
h1 { font-size: 1.6rem; } h2 { font-size: 1.25rem; margin-top: 2.2rem; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.8rem 0; font-size: 0.92rem; }
th, td { border: 1px solid #ccc; padding: 0.25rem 0.6rem; text-align: left; }
th { background: #f2f2f2; }
figure { margin: 1rem 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.88rem; color: #444; }
code { background: #f4f4f4; padding: 0 0.2rem; }
"""


def render_html(doc: list, base: Path) -> str:
    """One self-contained page: images (PNG, GIF) inlined as data URIs from ``base``."""
    title = next((b[1] for b in doc if b[0] == "h1"), "report")
    parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             f"<title>{html.escape(title)}</title>", f"<style>{_CSS}</style>", "</head>",
             "<body>"]
    for block in doc:
        kind = block[0]
        if kind in ("h1", "h2"):
            parts.append(f"<{kind}>{_inline(block[1])}</{kind}>")
        elif kind == "p":
            parts.append(f"<p>{_inline(block[1])}</p>")
        elif kind == "list":
            parts.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in block[1]) + "</ul>")
        elif kind == "table":
            header, rows = block[1], block[2]
            head = "".join(f"<th>{_inline(str(h))}</th>" for h in header)
            body = "".join("<tr>" + "".join(f"<td>{_inline(str(c))}</td>" for c in r) + "</tr>"
                           for r in rows)
            parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif kind == "img":
            path = base / block[1]
            mime = _MIME.get(path.suffix.lower())
            if mime is None or not path.is_file():
                raise FileNotFoundError(f"report figure {path} is missing")
            data = base64.b64encode(path.read_bytes()).decode("ascii")
            cap = _inline(block[2])
            parts.append(f'<figure><img src="data:{mime};base64,{data}" '
                         f'alt="{html.escape(block[2])}"><figcaption>{cap}</figcaption></figure>')
    parts += ["</body>", "</html>"]
    return "\n".join(parts) + "\n"
