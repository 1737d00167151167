"""The ``tactile-recovery`` command line.

Exit codes: 0 success; 2 bad input (malformed or invalid scenario, missing file, bad
option), with one line on stderr naming the problem; 1 an unexpected internal error.
"""

from __future__ import annotations

import argparse
import json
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
    return p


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
