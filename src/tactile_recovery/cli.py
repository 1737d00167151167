"""The ``tactile-recovery`` command line.

Exit codes: 0 success; 2 bad input (malformed or invalid scenario, missing file, bad
option), with one line on stderr naming the problem; 1 an unexpected internal error.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from . import __version__
from .errors import ConfigError
from .experiments.campaign import ArgumentError, CampaignInterrupted, Progress

EXIT_BAD_INPUT = 2
#: The option of each argument an :class:`ArgumentError` can name.
OPTIONS = {"out_dir": "--out", "trials": "--trials", "workers": "--workers", "dask": "--dask"}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors: one line, exit 2
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def _int_at_least(lo: int):
    """An argparse type: an integer >= ``lo``."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or v < lo:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {text!r}")
        return v

    return parse


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="tactile-recovery",
        description="Simulate a collision-resilient tensegrity drone with tactile feedback.",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    run = sub.add_parser(
        "run",
        help="run one scenario file (a batch of trials)",
        description="Run SCENARIO.toml and write DIR/log.npz, DIR/summary.json and, with "
        "--plot, PNG plots.",
    )
    run.add_argument("scenario", metavar="SCENARIO.toml",
                     help="scenario file (TOML), or the name of a bundled scenario (e.g. wall-4ms)")
    run.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    run.add_argument("--plot", action="store_true", help="also write PNG plots")
    run.add_argument("--trials", type=_int_at_least(1), metavar="N",
                     help="override the scenario's trial count")
    run.add_argument("--seed", type=_int_at_least(0), metavar="N", help="override the scenario's seed")
    run.add_argument("--plot-trial", type=_int_at_least(0), default=0, metavar="K",
                     help="trial whose contacts, phases, estimate and top view are plotted (default 0)")
    run.set_defaults(func=cmd_run)

    col = sub.add_parser(
        "collisions",
        help="simulate unactuated wall impacts: a dataset for identify",
        description="Simulate N randomised unactuated wall impacts and write their pre- and "
        "post-collision states to a Parquet file (docs/identification.md).",
    )
    col.add_argument("--out", required=True, metavar="DATA.parquet", help="output file")
    col.add_argument("--n", type=_int_at_least(1), default=500, metavar="N",
                     help="number of trials (default 500)")
    col.add_argument("--seed", type=_int_at_least(0), default=0, metavar="N", help="seed (default 0)")
    col.add_argument("--speed-min", type=_positive_float, default=1.0, metavar="M/S",
                     help="lowest impact speed (default 1)")
    col.add_argument("--speed-max", type=_positive_float, default=8.0, metavar="M/S",
                     help="highest impact speed (default 8)")
    col.add_argument("--attitude-deg", type=_attitude, default=10.0, metavar="DEG",
                     help="roll, pitch and yaw uniform in +-DEG, or 'uniform' for a uniform "
                     "random rotation (default 10)")
    col.set_defaults(func=cmd_collisions)

    ident = sub.add_parser(
        "identify",
        help="fit restitution e and friction mu to a collision dataset",
        description="Least-squares fit of the impulse model's e and mu to DATA.parquet.",
    )
    ident.add_argument("data", metavar="DATA.parquet", help="dataset (from 'collisions' or your logs)")
    ident.add_argument("--model", choices=("simultaneous", "paper"), default="simultaneous",
                       help="impulse model (default simultaneous)")
    ident.add_argument("--json", metavar="OUT.json", help="also write the result as JSON")
    ident.set_defaults(func=cmd_identify)

    sweep = sub.add_parser(
        "sweep",
        help="run a campaign: a scenario over a grid of values, many trials per cell",
        description="Run CAMPAIGN.toml (docs/campaigns.md): one Parquet file per chunk in "
        "DIR/parts, all trials combined in DIR/trials.parquet. Rerun the same command to resume.",
    )
    sweep.add_argument("campaign", metavar="CAMPAIGN.toml",
                       help="campaign file (TOML), or the name of a bundled campaign (e.g. table2)")
    sweep.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    sweep.add_argument("--trials", type=_int_at_least(1), metavar="N",
                       help="override the campaign's trials per cell")
    where = sweep.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_int_at_least(1), metavar="N",
                       help="local worker processes (default: the CPU count; 1: in this process)")
    where.add_argument("--dask", metavar="ADDR",
                       help="run on a Dask cluster, e.g. tcp://host:8786 (needs the dask extra)")
    sweep.add_argument("--quiet", action="store_true", help="no progress line")
    sweep.set_defaults(func=cmd_sweep)

    rep = sub.add_parser(
        "reproduce",
        help="reproduce the paper's experiments (all, table2, sensitivity, fig7, fig6, "
             "envelope, faults)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="""\
Run experiments of the paper; write their tables, figures and summary.json beside the
paper's outcome.

  all     every experiment below into DIR/table2, DIR/sensitivity, DIR/fig7, DIR/fig6,
          DIR/envelope and DIR/faults, then DIR/REPORT.md, a self-contained DIR/report.html (figures and
          the animation embedded) and DIR/summary.json (every summary and the run's
          metadata: version, git commit, seeds, trials, wall times, machine); a few minutes
          on 2 cores
  table2  campaigns/table2.toml -> DIR/trials.parquet, table2.csv, table2.md,
          table2.png (both criteria), table2_outcomes.png (outcome classes per speed),
          table2_estimate.png (the velocity estimate after the impact), summary.json
  sensitivity  campaigns/table2-latency.toml, table2-rate.toml, table2-gate.toml and
          table2-rejects.toml (Table 2 with the motion-capture latency, rate, position
          gate or the gate's limit on rejections varied; 30 trials per cell) -> DIR/<sweep>/trials.parquet, sensitivity.csv,
          sensitivity.md, sensitivity.png, summary.json
  fig7    campaigns/prototype-fig7.toml (two front sensors, 4 ms latency, 2.3-3.7 m/s)
          -> the same files named fig7.*, example-<speed>/log.npz (one flight per
          speed), fig7_flights.png and recovery.gif
  fig6    scenarios fig6-ellipse, fig6-concave and fig8-prototype, each with the
          default field model and the paper's -> DIR/trials.parquet, fig6.md,
          <scenario>_flights.png, <scenario>_field.png, <scenario>_clearance.png,
          fig8-prototype_passes.png, <scenario>/log.npz, <scenario>/paper/log.npz,
          summary.json
  envelope  campaigns/impact-envelope.toml (impacts out of a turn at 1-8 m/s, 0-60 deg of
          bank, into a wall and poles; both recovery controllers) -> DIR/trials.parquet,
          envelope.csv, envelope.md, envelope.png (heat maps), summary.json
  faults  campaigns/faults-wall.toml (Table 2's wall at 2/4/6 m/s) and faults-ellipse.toml
          (fig6-ellipse): each fault alone at a few severities, tactile preset ->
          DIR/wall/, DIR/ellipse/ (trials), faults.csv, faults.md, faults.png, summary.json

Campaigns resume: rerun the same command after an interruption.""",
    )
    rep.add_argument("experiment", choices=("all", "table2", "sensitivity", "fig7", "fig6",
                                            "envelope", "faults"),
                     help="which experiment (all: every one, and the report)")
    rep.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    rep.add_argument("--trials", type=_int_at_least(1), metavar="N",
                     help="trials per campaign cell and per path scenario (default 100)")
    rep.add_argument("--workers", type=_int_at_least(1), metavar="N",
                     help="worker processes for the campaigns (default: all cores; the path "
                     "scenarios run in this process, batched)")
    rep.add_argument("--no-animation", action="store_true",
                     help="fig7 / all: skip the recovery animation")
    rep.add_argument("--quiet", action="store_true", help="no progress lines")
    rep.set_defaults(func=cmd_reproduce)

    anim = sub.add_parser(
        "animate",
        help="render one trial of a log as a GIF or MP4 animation",
        description="Render trial K of a log (DIR/log.npz from run or reproduce) as an "
        "animation: the tensegrity shell with its vertices lit red while in contact, the "
        "rotors, the obstacles, the path (or the line reference) and the known contact "
        "points, the trail of past positions and a time stamp (docs/animate.md). FILE.gif is "
        "written with Pillow; FILE.mp4 needs imageio-ffmpeg (pip install "
        "'tactile-recovery[video]'). The animation has round((END - START) * FPS / SPEED) "
        "frames.",
    )
    anim.add_argument("log", metavar="LOG.npz", help="a saved log (or the folder holding log.npz)")
    anim.add_argument("--out", required=True, metavar="FILE.gif|FILE.mp4", help="output file")
    anim.add_argument("--trial", type=_int_at_least(0), default=0, metavar="K",
                      help="the trial to show (default 0)")
    anim.add_argument("--start", type=_nonnegative_float, metavar="S",
                      help="start of the simulated window, s (default 0)")
    anim.add_argument("--end", type=_nonnegative_float, metavar="S",
                      help="end of the window, s (default and at most: the trial's end)")
    anim.add_argument("--fps", type=_positive_float, default=20.0, metavar="N",
                      help="frames per second of video, at most 60 (default 20)")
    anim.add_argument("--speed", type=_positive_float, default=1.0, metavar="X",
                      help="simulated seconds per second of video; 0.25 is 4x slow motion "
                      "(default 1)")
    anim.add_argument("--size", type=_size, default=(640, 480), metavar="WxH",
                      help="frame size in pixels (default 640x480; even numbers for MP4)")
    anim.add_argument("--camera", choices=("follow", "fit"), default="follow",
                      help="follow: keep the vehicle centred; fit: one view of the whole "
                      "window's flight (default follow)")
    anim.add_argument("--view", type=_positive_float, default=1.2, metavar="M",
                      help="size of the followed view, m (default 1.2)")
    anim.add_argument("--trail", type=_nonnegative_float, default=3.0, metavar="S",
                      help="seconds of past positions drawn; inf for all (default 3)")
    anim.add_argument("--lit", choices=("contact", "tactile"), default="contact",
                      help="light a vertex on physical contact or on its touch sensor's "
                      "signal (default contact)")
    anim.add_argument("--elev", type=float, default=20.0, metavar="DEG",
                      help="camera elevation, degrees (default 20)")
    anim.add_argument("--azim", type=float, metavar="DEG",
                      help="camera azimuth, degrees (default: behind the vehicle and to its "
                      "right, along the window's direction of travel)")
    anim.add_argument("--title", metavar="TEXT",
                      help="label in the top right corner (default: the log's folder name)")
    anim.set_defaults(func=cmd_animate)
    return p


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def _nonnegative_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (v >= 0 and (math.isfinite(v) or v == math.inf)):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def _size(text: str) -> tuple[int, int]:
    from .viz.animate import parse_size

    try:
        return parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _attitude(text: str):
    if text == "uniform":
        return None
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and 0 <= v <= 180):
        raise argparse.ArgumentTypeError(f"expected degrees in [0, 180] or 'uniform', got {text!r}")
    return v


def cmd_collisions(args) -> int:
    from .experiments.identification import generate_collisions, write_parquet

    if args.speed_min > args.speed_max:
        raise ConfigError(f"--speed-min: {args.speed_min:g} is above --speed-max {args.speed_max:g}")
    out = Path(args.out)
    if not out.parent.is_dir():
        raise ConfigError(f"--out: folder {out.parent} does not exist")
    t0 = time.perf_counter()
    cols = generate_collisions(args.n, seed=args.seed, speeds=(args.speed_min, args.speed_max),
                               attitude_deg=args.attitude_deg)
    wall = time.perf_counter() - t0
    kept = len(cols["trial"])
    meta = {"generator": "tactile-recovery collisions", "n": args.n, "seed": args.seed,
            "speed_min": args.speed_min, "speed_max": args.speed_max,
            "attitude_deg": "uniform" if args.attitude_deg is None else args.attitude_deg}
    try:
        write_parquet(cols, out, metadata=meta)
    except OSError as exc:
        raise ConfigError(f"--out: cannot write {out}: {exc.strerror or exc}") from None
    print(f"collisions: {kept} of {args.n} trials kept ({args.n - kept} dropped: no contact, "
          f"or contact not over in the window) in {wall:.2f} s")
    print(f"wrote {out}")
    return 0


def cmd_identify(args) -> int:
    from .experiments.identification import identify, read_collisions

    cols = read_collisions(args.data)
    try:
        r = identify(cols, model=args.model)
    except ValueError as exc:
        raise ConfigError(f"{args.data}: {exc}") from None
    print(f"identify: {r['n']} collisions, impulse model {r['model']}")
    print(f"  e  = {r['e']:.4f} +- {r['e_sd']:.4f}")
    print(f"  mu = {r['mu']:.4f} +- {r['mu_sd']:.4f}")
    print(f"  RMS residual: v {r['rms_v']:.3f} m/s (no-impulse {r['rms_v_null']:.3f}), "
          f"w {r['rms_w']:.2f} rad/s (no-impulse {r['rms_w_null']:.2f})")
    if args.json:
        path = Path(args.json)
        try:
            path.write_text(json.dumps({"data": str(args.data), **r}, indent=2) + "\n")
        except OSError as exc:
            raise ConfigError(f"--json: cannot write {path}: {exc.strerror or exc}") from None
        print(f"wrote {path}")
    return 0


def cmd_run(args) -> int:
    from .experiments.bundled import scenario_path
    from .experiments.metrics import batch_summary, json_safe, path_batch_summary
    from .experiments.scenario import load_scenario

    sc = load_scenario(scenario_path(args.scenario))
    if args.trials is not None:
        sc.trials = args.trials
    if args.seed is not None:
        sc.seed = args.seed
    if args.plot_trial >= sc.trials:
        raise ConfigError(f"--plot-trial: {args.plot_trial} is not a trial (0..{sc.trials - 1})")
    out = _output_folder(args.out)
    t0 = time.perf_counter()
    try:
        log = sc.run()
    except ValueError as exc:  # limits the scenario reader cannot see (e.g. log size)
        raise ConfigError(f"{args.scenario}: {exc}") from None
    wall = time.perf_counter() - t0
    log.save(out / "log.npz")
    summary = batch_summary(log, sc.vehicle.vertices)
    summary = {"scenario": sc.name, "seed": sc.seed, "wall_s": round(wall, 3),
               "duration_s": sc.sim.duration, **summary}
    if sc.reference.get("type") == "path":  # scored like Figure 6 (NaN -> null)
        summary["path"] = path_batch_summary(log, sc)
    # strict JSON: a non-finite metric (an estimate that never re-converged) becomes null
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=2,
                                                 allow_nan=False) + "\n")
    counts = ", ".join(f"{k} {v}" for k, v in summary["status_counts"].items() if v)
    print(f"{sc.name}: {sc.trials} trial(s) in {wall:.2f} s: {counts}")
    if "path" in summary:
        ps = summary["path"]
        print(f"path: success {ps['success_rate']:.0%}, path completed "
              f"{ps['path_completed_rate']:.0%}, recollision-free "
              f"{ps['recollision_free_rate']:.0%}, {ps['mean_collisions']:.2f} collision(s) "
              "per trial")
    if args.plot:
        from .viz.plots import plot_log

        paths = plot_log(log, out, trial=args.plot_trial, field_params=sc.field_params,
                         vehicle=sc.vehicle, controller=sc.controller)
        print(f"plots: {', '.join(p.name for p in paths)}")
    print(f"wrote {out / 'log.npz'} and {out / 'summary.json'}")
    return 0


def cmd_sweep(args) -> int:
    from .experiments.bundled import campaign_path
    from .experiments.campaign import execute, load_campaign

    campaign = load_campaign(campaign_path(args.campaign))
    with _Progress(args.quiet) as progress:
        r = execute(campaign, args.out, trials=args.trials, workers=args.workers, dask=args.dask,
                    progress=progress)
    counts = {}
    for status in r.table.column("status").to_pylist():
        counts[status] = counts.get(status, 0) + 1
    done = f" ({r.skipped} of {r.units} chunks were already done)" if r.skipped else ""
    print(f"{campaign.name}: {r.cells} cell(s) x {r.trials} trial(s) = {r.table.num_rows} trials "
          f"in {r.wall_s:.2f} s{done}: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    print(f"wrote {r.path} (parts in {Path(args.out) / 'parts'})")
    return 0


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    s = round(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class _Progress(Progress):
    """Progress on stderr: the experiments ``reproduce all`` begins, warnings, and a campaign's
    chunks done/total, trials/s and ETA -- one line updated in place on a terminal, plain
    lines at most every ``every`` seconds otherwise. ``quiet``: the warnings only. A context
    manager: leaving it ends the line in place."""

    def __init__(self, quiet: bool, stream=None, every: float = 5.0):
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every = every if not self.tty else 0.2
        self.last = -math.inf
        self.shown = False

    def step(self, text: str) -> None:
        if not self.quiet:
            self.close()
            print(f"reproduce all: {text}", file=self.stream, flush=True)

    def warning(self, text: str) -> None:
        self.close()
        print(f"sweep: warning: {text}", file=self.stream)

    def chunk(self, name, done, total, trials, trials_left, elapsed) -> None:
        now = time.perf_counter()
        if self.quiet or (now - self.last < self.every and done < total):
            return
        self.last = now
        rate = trials / elapsed if elapsed > 0 and trials else 0.0
        eta = (trials_left - trials) / rate if rate else math.inf
        line = f"sweep {name}: {done}/{total} chunks, {rate:.1f} trials/s, ETA {_clock(eta)}"
        if self.tty:
            self.stream.write("\r" + line + "\033[K")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        """End the line in place; the next campaign's progress starts afresh."""
        if self.tty and self.shown:
            self.stream.write("\n")
            self.stream.flush()
        self.last = -math.inf
        self.shown = False

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _output_folder(path) -> Path:
    """``--out DIR``: created (with its parents); one line if that is impossible."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out: cannot create {out}: {exc.strerror or exc}") from None
    return out


def cmd_reproduce(args) -> int:
    out = _output_folder(args.out)
    if args.experiment == "all":
        from .reproduce import reproduce_all

        with _Progress(args.quiet) as progress:
            summary = reproduce_all(out, trials=args.trials, workers=args.workers,
                                    progress=progress, animation=not args.no_animation,
                                    command=" ".join(["tactile-recovery", *args.argv]))
            progress.step(f"done in {summary['metadata']['wall_s']['total']:.0f} s")
        print(f"wrote {out / 'REPORT.md'}, {out / 'report.html'} and {out / 'summary.json'} "
              f"({summary['metadata']['wall_s']['total']:.0f} s)")
        return 0
    if args.experiment == "fig6":
        from .reproduce import reproduce_fig6

        summary = reproduce_fig6(out, trials=args.trials)
        print((out / "fig6.md").read_text())
        print(f"wrote {out / 'trials.parquet'}, fig6.md, the plots and summary.json "
              f"({summary['wall_s']:.1f} s)")
        return 0
    if args.experiment == "sensitivity":
        return _campaign_experiment(args, out, "sensitivity", (
            "sensitivity.csv", "sensitivity.md, sensitivity.png, summary.json and each sweep's "
            "trials in DIR/<sweep>/"))
    if args.experiment == "faults":
        return _campaign_experiment(args, out, "faults", (
            "faults.csv", "faults.md, faults.png, summary.json and the trials in DIR/wall/ "
            "and DIR/ellipse/"))
    if args.experiment == "envelope":
        return _campaign_experiment(args, out, "envelope", (
            "trials.parquet", "envelope.csv, envelope.md, envelope.png and summary.json"))
    if args.experiment == "fig7":
        return _campaign_experiment(args, out, "fig7", (
            "fig7.csv", "fig7.md, fig7.png, fig7_flights.png, the example logs"
            f"{'' if args.no_animation else ', recovery.gif'} and summary.json"),
            animation=not args.no_animation)
    return _campaign_experiment(args, out, "table2", (
        "table2.csv", "table2.md, table2.png, table2_outcomes.png, table2_estimate.png, "
        "summary.json"))


def _campaign_experiment(args, out: Path, name: str, wrote: tuple, **kw) -> int:
    """``reproduce NAME`` of a campaign experiment: run it with progress lines, print its
    table (``NAME.md``) and what it wrote (``wrote``: the first file, then the others)."""
    from . import reproduce

    with _Progress(args.quiet) as progress:
        summary = getattr(reproduce, f"reproduce_{name}")(out, trials=args.trials,
                                                          workers=args.workers,
                                                          progress=progress, **kw)
    print((out / f"{name}.md").read_text())
    print(f"wrote {out / wrote[0]}, {wrote[1]} ({summary['wall_s']:.1f} s)")
    return 0


def cmd_animate(args) -> int:
    from .viz.animate import SUFFIXES, animate, load_log

    out = Path(args.out)
    if out.suffix.lower() not in SUFFIXES:  # before the (slow) loading of the log
        raise ConfigError(f"--out: {out.name}: unknown format "
                          f"{repr(out.suffix) if out.suffix else '(no suffix)'} (allowed: .gif, .mp4)")
    if out.is_dir():
        raise ConfigError(f"--out: {out} is a folder; name a .gif or .mp4 file")
    if not out.parent.is_dir():
        raise ConfigError(f"--out: folder {out.parent} does not exist")
    log = load_log(args.log)
    src = Path(args.log)
    title = args.title if args.title is not None else (src if src.is_dir() else src.parent).resolve().name
    t0 = time.perf_counter()
    try:
        path = animate(log, out, trial=args.trial, fps=args.fps, start=args.start, end=args.end,
                       speed=args.speed, size=args.size, camera=args.camera, view=args.view,
                       trail=args.trail, lit=args.lit, elev=args.elev, azim=args.azim, title=title)
    except ConfigError as exc:
        raise ConfigError(f"--{exc}") from None  # the messages start with the option's name
    except OSError as exc:
        raise ConfigError(f"--out: cannot write {out}: {exc.strerror or exc}") from None
    wall = time.perf_counter() - t0
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB) in {wall:.1f} s")
    return 0


def main(argv=None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    args.argv = argv  # the command as given (the report records it)
    try:
        return args.func(args)
    except ConfigError as exc:
        text = exc.message(OPTIONS[exc.argument]) if isinstance(exc, ArgumentError) else exc
        print(f"tactile-recovery: error: {text}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as exc:
        if isinstance(exc, CampaignInterrupted):
            print(f"sweep: interrupted; {exc.done} of {exc.total} chunks are in {exc.parts}: run "
                  f"the same command again to resume", file=sys.stderr)
        print("tactile-recovery: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
