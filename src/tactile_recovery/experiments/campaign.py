"""Campaigns: a scenario swept over a grid of parameter values, many trials per cell.

A campaign file (TOML; docs/campaigns.md)::

    name = "table2"                          # default: the file's stem
    scenario = "../scenarios/wall-4ms.toml"  # relative to the campaign file (required)
    seed = 0                                 # the campaign seed
    trials = 100                             # trials per cell (default: the scenario's)
    chunk = 50                               # trials per work unit (default 50)

    [grid]                                   # the cartesian product of every entry
    "contact.stiffness" = [5000.0, 7000.0]   # a dotted path into the scenario document
    speed = { paths = ["initial.velocity", "reference.velocity"],
              values = [[2.0, 0, 0], [4.0, 0, 0]] }   # one column setting several paths

Each cell's values are set into the scenario document *before* it is validated, so a bad
path or value is the scenario's own :class:`ConfigError`, prefixed with the campaign file
and the cell. Cell ``c``'s scenario seed is a hash of (campaign seed, the cell's grid
values) -- not of its index -- and trial ``k`` of a cell is the scenario's trial ``k``, so
every number depends on the trial's identity only: not on the chunking, the workers, the
machine (local or Dask), nor on interruptions.

:func:`run_campaign` runs the work units (:mod:`~tactile_recovery.experiments.runners`) and
writes ``DIR/campaign.json`` (the campaign as loaded), one Parquet file per work unit in
``DIR/parts`` (each written atomically; finished ones are skipped on a rerun) and, at the
end, all of them combined in ``DIR/trials.parquet``
(:mod:`~tactile_recovery.experiments.store`).
"""

from __future__ import annotations

import contextlib
import copy
import datetime as _dt
import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import validate as V
from ..errors import ConfigError
from . import runners, store

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

CAMPAIGN_KEYS = ("name", "scenario", "seed", "trials", "chunk", "grid")
#: columns the campaign adds to every record; a grid entry may not take these names
FIXED_COLUMNS = ("campaign", "cell", "trial", "seed")
#: scenario keys the campaign itself sets
RESERVED_PATHS = ("seed", "trials")
MAX_TRIALS = 1_000_000
MAX_CELLS = 100_000
FORMAT = 1
_SEGMENT = re.compile(r"^([A-Za-z0-9_-]+)((?:\[\d+\])*)$")
_INDEX = re.compile(r"\[(\d+)\]")


# --- the campaign file ------------------------------------------------------------------
@dataclass(frozen=True)
class GridColumn:
    """One grid entry: a column ``name`` whose ``values`` are set at every path of ``paths``."""

    name: str
    paths: tuple
    values: tuple
    #: the output column's type: "bool", "int", "float", "str" or "json" (lists, tables, mixes)
    kind: str

    def output(self, value):
        """``value`` as it goes into the results table."""
        if self.kind == "json":
            return json.dumps(value, sort_keys=True)
        if self.kind == "float":
            return float(value)
        return value


@dataclass
class Cell:
    index: int
    values: dict  # grid column name -> value
    seed: int
    document: dict = field(repr=False)  # the cell's scenario document (grid values and seed set)
    where: str = ""  # error prefix: "CAMPAIGN: cell 3 (k=v, ...): SCENARIO"

    def label(self) -> str:
        return ", ".join(f"{k}={json.dumps(v)}" for k, v in self.values.items())


@dataclass
class Campaign:
    name: str
    path: Path
    scenario_path: Path
    scenario_doc: dict  # the scenario file as parsed (name defaulted to its stem)
    seed: int
    trials: int
    chunk: int
    grid: list  # GridColumn
    cells: list  # Cell
    document: dict  # the campaign file as parsed

    def identity(self, trials: int | None = None) -> dict:
        """What must match for a rerun to resume into an existing output folder."""
        return _jsonable({
            "format": FORMAT,
            "campaign": {
                "name": self.name, "scenario": self.document["scenario"], "seed": self.seed,
                "trials": self.trials if trials is None else trials, "chunk": self.chunk,
                "grid": {c.name: {"paths": list(c.paths), "values": list(c.values)}
                         for c in self.grid},
            },
            "scenario": self.scenario_doc,
            "cells": [{"cell": c.index, "seed": c.seed, "values": c.values} for c in self.cells],
        })


def _jsonable(x):
    return json.loads(json.dumps(x, default=str))


def cell_seed(campaign_seed: int, values: dict) -> int:
    """The scenario seed of the cell with grid ``values``: a stable hash of the campaign seed
    and the values (their JSON, keys sorted), in ``[0, 2**63)``. Independent of the cell's
    index, so adding a value to the grid leaves every other cell's trials as they were."""
    text = json.dumps({"seed": campaign_seed, "values": values}, sort_keys=True,
                      separators=(",", ":"))
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big") >> 1


def _check_value(v, where: str) -> None:
    """Grid values are TOML values JSON can carry (no dates or times)."""
    if isinstance(v, (_dt.date, _dt.time, _dt.datetime)):
        raise ConfigError(f"{where}: dates and times cannot be grid values, got {v!r}")
    if isinstance(v, float) and not math.isfinite(v):
        raise ConfigError(f"{where}: must be finite, got {v!r}")
    if isinstance(v, list):
        for i, x in enumerate(v):
            _check_value(x, f"{where}[{i}]")
    elif isinstance(v, dict):
        for k, x in v.items():
            _check_value(x, f"{where}.{k}")


def _kind(values) -> str:
    if all(isinstance(v, bool) for v in values):
        return "bool"
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return "int"
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return "float"
    if all(isinstance(v, str) for v in values):
        return "str"
    return "json"


def _parse_path(path, where: str, reserved=RESERVED_PATHS) -> list:
    """``"a.b[2].c"`` -> ``["a", "b", 2, "c"]`` (``reserved``: top-level keys refused)."""
    if not isinstance(path, str) or not path:
        raise ConfigError(f"{where}: expected a dotted path such as \"contact.stiffness\", got {path!r}")
    out = []
    for seg in path.split("."):
        m = _SEGMENT.match(seg)
        if not m:
            raise ConfigError(f"{where}: {path!r} is not a dotted path of keys (and [index])")
        out.append(m.group(1))
        out.extend(int(i) for i in _INDEX.findall(m.group(2)))
    if out[0] in reserved:
        raise ConfigError(f"{where}: the campaign sets the scenario's {out[0]!r}; "
                          f"use the campaign's own {out[0]!r}")
    return out


def _set_path(doc: dict, keys: list, value, where: str) -> None:
    """Set ``value`` at ``keys`` in ``doc``, creating missing tables on the way."""
    node = doc
    for i, key in enumerate(keys):
        at = "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in keys[:i]).lstrip(".")
        if isinstance(key, int):
            if not isinstance(node, list) or key >= len(node):
                n = len(node) if isinstance(node, list) else 0
                raise ConfigError(f"{where}{at}: has no element [{key}] in the scenario "
                                  f"({n} element(s))")
        elif not isinstance(node, dict):
            raise ConfigError(f"{where}{at}: is not a table in the scenario; cannot set "
                              f"{key!r} in it")
        if i == len(keys) - 1:
            node[key] = copy.deepcopy(value)
        else:
            if isinstance(key, str) and key not in node:
                node[key] = {}
            node = node[key]


def set_dotted(doc: dict, path: str, value, where: str) -> None:
    """Set ``value`` at the dotted path ``path`` (``"initial.speed"``, ``"obstacles[0].radius"``,
    ``"seed"``) of the scenario document ``doc``, as a campaign's grid does; ``ConfigError``
    names ``where`` and the path."""
    _set_path(doc, _parse_path(path, where, reserved=()), value, f"{where}: ")


def _read_grid(g, where: str) -> list:
    if not isinstance(g, dict):
        raise ConfigError(f"{where}: expected a table of grid entries, got {g!r}")
    columns, seen_paths = [], {}
    for name, entry in g.items():
        w = f"{where}.{name}"
        if name in FIXED_COLUMNS:
            raise ConfigError(f"{w}: {name!r} is a column the campaign adds; name the entry "
                              f"otherwise (a table with paths and values)")
        if isinstance(entry, list):
            paths, values = [name], entry
        elif isinstance(entry, dict):
            V.check_keys(entry, ("paths", "values"), w)
            for k in ("paths", "values"):
                if k not in entry:
                    raise ConfigError(f"{w}.{k}: missing (a table entry needs paths and values)")
            paths, values = entry["paths"], entry["values"]
            if not isinstance(paths, list) or not paths:
                raise ConfigError(f"{w}.paths: expected a non-empty list of dotted paths, "
                                  f"got {paths!r}")
            if not isinstance(values, list):
                raise ConfigError(f"{w}.values: expected a list of values, got {values!r}")
            w = f"{w}.values"
        else:
            raise ConfigError(f"{w}: expected a list of values or a table "
                              f"{{paths = [...], values = [...]}}, got {entry!r}")
        if not values:
            raise ConfigError(f"{w}: expected a non-empty list of values")
        for i, v in enumerate(values):
            _check_value(v, f"{w}[{i}]")
        parsed = []
        for i, p in enumerate(paths):
            pw = f"{where}.{name}" if isinstance(entry, list) else f"{where}.{name}.paths[{i}]"
            parsed.append(_parse_path(p, pw))
            if p in seen_paths:
                raise ConfigError(f"{pw}: {p!r} is already set by grid entry {seen_paths[p]!r}")
            seen_paths[p] = name
        columns.append((GridColumn(name, tuple(paths), tuple(values), _kind(values)), parsed))
    return columns


def _load_toml(path: Path, what: str) -> dict:
    if not path.is_file():
        raise ConfigError(f"{path}: no such {what} file")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None


def load_campaign(path) -> Campaign:
    """Read and validate a campaign file and every cell's scenario; :class:`ConfigError` (one
    line) names the file, the key and, for a scenario error, the cell."""
    from .scenario import scenario_from_dict

    path = Path(path)
    d = _load_toml(path, "campaign")
    p = f"{path}: "
    V.check_keys(d, CAMPAIGN_KEYS, str(path))
    name = d.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{p}name: expected a non-empty string, got {name!r}")
    if "scenario" not in d:
        raise ConfigError(f"{p}scenario: missing (the scenario file, relative to this file)")
    if not isinstance(d["scenario"], str) or not d["scenario"]:
        raise ConfigError(f"{p}scenario: expected a file name, got {d['scenario']!r}")
    seed = V.number(d.get("seed", 0), f"{p}seed", 0, 2**63 - 1, integer=True)
    chunk = V.number(d.get("chunk", 50), f"{p}chunk", 1, MAX_TRIALS, integer=True)
    if "trials" in d:
        V.number(d["trials"], f"{p}trials", 1, MAX_TRIALS, integer=True)
    columns = _read_grid(d.get("grid", {}), f"{p}grid")
    n_cells = math.prod(len(c.values) for c, _ in columns)
    if n_cells > MAX_CELLS:
        raise ConfigError(f"{p}grid: {n_cells} cells, more than {MAX_CELLS}")

    scen_path = path.parent / d["scenario"]
    if not scen_path.is_file():
        raise ConfigError(f"{p}scenario: no such file {scen_path}")
    base = _load_toml(scen_path, "scenario")
    base.setdefault("name", scen_path.stem)
    base_sc = scenario_from_dict(copy.deepcopy(base), str(scen_path))
    trials = d.get("trials", base_sc.trials)

    cells = []
    for index, combo in enumerate(itertools.product(*(c.values for c, _ in columns))):
        values = {c.name: v for (c, _), v in zip(columns, combo)}
        s = cell_seed(seed, values)
        doc = copy.deepcopy(base)
        cell = Cell(index, values, s, doc)
        for (c, parsed), v in zip(columns, combo):
            for keys in parsed:
                _set_path(doc, keys, v, f"{p}cell {index} ({cell.label()}): grid.{c.name}: ")
        doc["seed"] = s
        cell.where = f"{p}cell {index} ({cell.label()}): {scen_path}"
        scenario_from_dict(copy.deepcopy(doc), cell.where)  # validate now, not in a worker
        cells.append(cell)
    return Campaign(name=name, path=path, scenario_path=scen_path, scenario_doc=base, seed=seed,
                    trials=trials, chunk=chunk, grid=[c for c, _ in columns], cells=cells,
                    document=d)


def work_units(campaign: Campaign, trials: int | None = None) -> list[dict]:
    """Every work unit, in (cell, first trial) order: plain dicts for
    :func:`~tactile_recovery.experiments.runners.run_unit`."""
    n_total = campaign.trials if trials is None else trials
    units = []
    for cell in campaign.cells:
        columns = {c.name: c.output(cell.values[c.name]) for c in campaign.grid}
        for first in range(0, n_total, campaign.chunk):
            n = min(campaign.chunk, n_total - first)
            units.append({"campaign": campaign.name, "file": str(campaign.path),
                          "cell": cell.index, "seed": cell.seed,
                          "first": first, "n": n, "columns": columns,
                          "document": cell.document, "where": cell.where})
    return units


# --- running ----------------------------------------------------------------------------
class Progress:
    """What a run reports as it goes, for its caller to show (the command line prints it on
    stderr). This one shows nothing."""

    def step(self, text: str) -> None:
        """A part of a longer run begins (an experiment of ``reproduce_all``)."""

    def warning(self, text: str) -> None:
        """Something the run goes on despite."""

    def chunk(self, name: str, done: int, total: int, trials: int, trials_left: int,
              elapsed: float) -> None:
        """Campaign ``name`` finished a chunk: ``done`` of ``total`` (those of earlier runs
        included), ``trials`` of the ``trials_left`` it had to run, ``elapsed`` s into it."""


class ArgumentError(ConfigError):
    """A bad argument of :func:`execute`: ``argument``, the parameter's name, and what is
    wrong with it. :meth:`message` names the argument as the caller knows it (the command
    line: by its option)."""

    def __init__(self, argument: str, text: str, use_new: bool = False):
        self.argument, self.text, self.use_new = argument, text, use_new
        super().__init__(self.message(argument))

    def message(self, name: str) -> str:
        """``name: text``, then ``; use a new name`` for an output folder that cannot be used."""
        return f"{name}: {self.text}" + (f"; use a new {name}" if self.use_new else "")


class CampaignInterrupted(KeyboardInterrupt):
    """Ctrl-C during a campaign: ``done`` of ``total`` chunks are in ``parts``, kept for a
    rerun."""

    def __init__(self, done: int, total: int, parts: Path):
        super().__init__(f"{done} of {total} chunks are in {parts}")
        self.done, self.total, self.parts = done, total, parts


def _differences(old: dict, new: dict) -> str:
    what = []
    for key in ("name", "scenario", "seed", "trials", "chunk", "grid"):
        a, b = old.get("campaign", {}).get(key), new["campaign"][key]
        if a != b:
            what.append(f"{key} {json.dumps(a)} there, {json.dumps(b)} here"
                        if key in ("trials", "chunk", "seed", "name") else f"{key} differs")
    if old.get("scenario") != new["scenario"]:
        what.append("the scenario file's content differs")
    if not what and old.get("format") != new["format"]:
        what.append("an older format")
    return "; ".join(what) or "the cells differ"


def _prepare_folder(out: Path, campaign: Campaign, trials: int) -> dict:
    """Write or check ``out/campaign.json`` and clear stale temp files. Returns the old
    ``versions`` when resuming (else ``None``)."""
    ident = campaign.identity(trials)
    manifest = out / "campaign.json"
    old_versions = None
    if manifest.exists():
        try:
            old = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            raise ArgumentError("out_dir", f"{manifest} is not a campaign.json", use_new=True) from None
        if {k: old.get(k) for k in ident} != ident:
            raise ArgumentError("out_dir", f"{out} holds a different campaign "
                                f"({_differences(old, ident)})", use_new=True)
        old_versions = old.get("versions", {})
    else:
        doc = {**ident, "file": str(campaign.path), "scenario_file": str(campaign.scenario_path),
               "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
               "versions": store.versions()}
        text = json.dumps(doc, indent=2) + "\n"
        store.atomic_write(manifest, lambda f: f.write(text.encode()))
    for folder in (out, out / "parts"):  # temp files of a run that was killed
        store.remove_temp_files(folder)
    return old_versions


@contextlib.contextmanager
def _folder_lock(out: Path):
    """One sweep per output folder at a time (an advisory lock on the folder itself)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover (Windows)
        yield
        return
    fd = os.open(out, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ArgumentError("out_dir", f"{out} is in use by another sweep") from None
        yield
    finally:
        os.close(fd)


def _dask_client(dask):
    try:
        from dask.distributed import Client
    except ImportError:
        raise ArgumentError("dask", "dask is not installed; pip install 'tactile-recovery[dask]'") from None
    if not isinstance(dask, str):
        return dask, False  # an existing Client
    try:
        return Client(dask, timeout="20s"), True
    except (OSError, TimeoutError, ValueError) as exc:
        raise ArgumentError("dask", f"cannot connect to {dask}: {exc}") from None


@dataclass
class CampaignResult:
    table: object  # pyarrow.Table
    cells: int
    trials: int  # per cell
    units: int
    skipped: int  # work units already finished before this run
    wall_s: float
    path: Path


def execute(campaign, out_dir, trials=None, workers=None, dask=None,
            progress: Progress | None = None) -> CampaignResult:
    """:func:`run_campaign` with the run's numbers (for the command line's summary). A bad
    argument is an :class:`ArgumentError`; Ctrl-C a :class:`CampaignInterrupted`."""
    t0 = time.perf_counter()
    if not isinstance(campaign, Campaign):
        campaign = load_campaign(campaign)
    n_trials = campaign.trials if trials is None else trials
    if not isinstance(n_trials, int) or isinstance(n_trials, bool) or not 1 <= n_trials <= MAX_TRIALS:
        raise ArgumentError("trials", f"expected an integer in [1, {MAX_TRIALS}], got {n_trials!r}")
    workers = (os.cpu_count() or 1) if workers is None else workers
    if not isinstance(workers, int) or workers < 1:
        raise ArgumentError("workers", f"expected an integer >= 1, got {workers!r}")
    client = own = None
    if dask is not None:  # fail early: before any folder is made
        client, own = _dask_client(dask)
    try:
        return _execute(campaign, Path(out_dir), n_trials, workers, client, progress or Progress(),
                        t0)
    finally:
        if own:
            with contextlib.suppress(Exception):
                client.close()


def _execute(campaign, out, n_trials, workers, client, progress, t0) -> CampaignResult:
    parts = out / "parts"
    try:
        parts.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ArgumentError("out_dir", f"cannot create {parts}: {exc.strerror or exc}") from None
    with _folder_lock(out):
        old_versions = _prepare_folder(out, campaign, n_trials)
        if old_versions is not None and old_versions.get("source") not in (None, store.source_hash()):
            progress.warning(f"the package source changed since {out} was started; its "
                             f"finished parts come from the old code")
        units = work_units(campaign, n_trials)
        todo = [u for u in units if not (parts / store.part_name(u["cell"], u["first"], u["n"])).exists()]
        skipped = len(units) - len(todo)
        left = sum(u["n"] for u in todo)
        done, ran, t_run = skipped, 0, time.perf_counter()

        def write(unit, rows):
            nonlocal done, ran
            path = parts / store.part_name(unit["cell"], unit["first"], unit["n"])
            store.write_parquet(store.part_table(rows, campaign.grid), path)
            done, ran = done + 1, ran + unit["n"]
            progress.chunk(campaign.name, done, len(units), ran, left, time.perf_counter() - t_run)

        try:
            if client is not None:
                key = hashlib.sha1(json.dumps(campaign.identity(n_trials), sort_keys=True)
                                   .encode()).hexdigest()[:12]
                runners.run_dask(todo, client, write, f"tactile-recovery-{key}")
            else:
                runners.run_local(todo, min(workers, len(todo)), write)
        except KeyboardInterrupt:
            finished = sum(1 for u in units
                           if (parts / store.part_name(u["cell"], u["first"], u["n"])).exists())
            raise CampaignInterrupted(finished, len(units), parts) from None

        table = store.combine([parts / store.part_name(u["cell"], u["first"], u["n"])
                               for u in units], out / "trials.parquet")
    return CampaignResult(table=table, cells=len(campaign.cells), trials=n_trials,
                          units=len(units), skipped=skipped, wall_s=time.perf_counter() - t0,
                          path=out / "trials.parquet")


def run_campaign(campaign, out_dir, trials=None, workers=None, dask=None,
                 progress: Progress | None = None):
    """Run every work unit of ``campaign`` (a :class:`Campaign` or a campaign file) not yet in
    ``out_dir/parts``, then combine all of them into ``out_dir/trials.parquet``.

    ``trials`` overrides the trials per cell; ``workers`` (default: the CPU count) local
    processes, ``workers=1`` in this process; ``dask``: a scheduler address (or a
    ``dask.distributed.Client``) to run the units on instead; ``progress``: a
    :class:`Progress` told of every finished chunk. Returns the combined table, sorted by
    (cell, trial). A KeyboardInterrupt leaves the finished parts for a rerun.
    """
    return execute(campaign, out_dir, trials, workers, dask, progress).table
