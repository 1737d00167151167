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
from .experiments.validate import ConfigError

EXIT_BAD_INPUT = 2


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
    run.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file (TOML)")
    run.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    run.add_argument("--plot", action="store_true", help="also write PNG plots")
    run.add_argument("--trials", type=_int_at_least(1), metavar="N",
                     help="override the scenario's trial count")
    run.add_argument("--seed", type=_int_at_least(0), metavar="N", help="override the scenario's seed")
    run.add_argument("--plot-trial", type=_int_at_least(0), default=0, metavar="K",
                     help="trial shown in the contact raster (default 0)")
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
    sweep.add_argument("campaign", metavar="CAMPAIGN.toml", help="campaign file (TOML)")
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
        help="reproduce one of the paper's experiments (table2, fig6)",
        description="Run an experiment of the paper and write its table, figures and "
        "summary.json. table2: campaigns/table2.toml -> DIR/trials.parquet, table2.csv, "
        "table2.md, table2.png, summary.json. fig6: scenarios fig6-ellipse, fig6-concave and "
        "fig8-prototype -> DIR/trials.parquet, fig6.md, <scenario>_flights.png, "
        "<scenario>_field.png, <scenario>/log.npz, summary.json.",
    )
    rep.add_argument("experiment", choices=("table2", "fig6"), help="which experiment")
    rep.add_argument("--out", required=True, metavar="DIR", help="output folder")
    rep.add_argument("--trials", type=_int_at_least(1), metavar="N",
                     help="trials per cell or scenario (default 100)")
    rep.add_argument("--workers", type=_int_at_least(1), metavar="N",
                     help="worker processes for table2 (default: all cores; fig6 runs "
                     "in this process on all cores)")
    rep.add_argument("--quiet", action="store_true", help="no progress line")
    rep.set_defaults(func=cmd_reproduce)
    return p


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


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
    from .estimation.identification import generate_collisions, write_parquet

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
    from .estimation.identification import identify, read_collisions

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
    from .experiments.metrics import batch_summary
    from .experiments.scenario import load_scenario

    sc = load_scenario(args.scenario)
    if args.trials is not None:
        sc.trials = args.trials
    if args.seed is not None:
        sc.seed = args.seed
    if args.plot_trial >= sc.trials:
        raise ConfigError(f"--plot-trial: {args.plot_trial} is not a trial (0..{sc.trials - 1})")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out: cannot create {out}: {exc.strerror}") from None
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
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    counts = ", ".join(f"{k} {v}" for k, v in summary["status_counts"].items() if v)
    print(f"{sc.name}: {sc.trials} trial(s) in {wall:.2f} s: {counts}")
    if args.plot:
        from .viz.plots import plot_log

        paths = plot_log(log, out, trial=args.plot_trial)
        print(f"plots: {', '.join(p.name for p in paths)}")
    print(f"wrote {out / 'log.npz'} and {out / 'summary.json'}")
    return 0


def cmd_sweep(args) -> int:
    from .experiments.campaign import execute, load_campaign

    campaign = load_campaign(args.campaign)
    r = execute(campaign, args.out, trials=args.trials, workers=args.workers, dask=args.dask,
                progress=not args.quiet)
    counts = {}
    for status in r.table.column("status").to_pylist():
        counts[status] = counts.get(status, 0) + 1
    done = f" ({r.skipped} of {r.units} chunks were already done)" if r.skipped else ""
    print(f"{campaign.name}: {r.cells} cell(s) x {r.trials} trial(s) = {r.table.num_rows} trials "
          f"in {r.wall_s:.2f} s{done}: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    print(f"wrote {r.path} (parts in {Path(args.out) / 'parts'})")
    return 0


def cmd_reproduce(args) -> int:
    if args.experiment == "fig6":
        from .experiments.fig6 import reproduce_fig6

        summary = reproduce_fig6(args.out, trials=args.trials)
        out = Path(args.out)
        print((out / "fig6.md").read_text())
        print(f"wrote {out / 'trials.parquet'}, fig6.md, the plots and summary.json "
              f"({summary['wall_s']:.1f} s)")
        return 0
    from .experiments.table2 import reproduce_table2

    summary = reproduce_table2(args.out, trials=args.trials, workers=args.workers,
                               progress=not args.quiet)
    out = Path(args.out)
    print((out / "table2.md").read_text())
    print(f"wrote {out / 'table2.csv'}, table2.md, table2.png, summary.json "
          f"({summary['wall_s']:.1f} s)")
    return 0


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"tactile-recovery: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("tactile-recovery: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
