"""A campaign's files, safe against a crash at any moment (docs/campaigns.md, "Outputs").

Every file is written atomically: into a temporary file beside it (``.NAME.PID-XXXX.tmp``),
fsynced, then renamed over the final name, so a file with a final name is complete. One
Parquet part per work unit (:func:`part_name`); at the end :func:`combine` joins them.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
import uuid
from pathlib import Path


def write_csv(path: Path, rows: list[dict], missing=None) -> None:
    """``rows`` (dicts with the same keys, in order) as a CSV table at ``path``, a header
    first; ``missing``, when given, stands for ``None`` values."""
    import csv

    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows if missing is None else
                    ({k: missing if v is None else v for k, v in r.items()} for r in rows))


def part_name(cell: int, first: int, n: int) -> str:
    return f"cell-{cell:04d}-trials-{first:06d}-{first + n - 1:06d}.parquet"


def part_table(rows: list[dict], grid):
    """One work unit's rows as a table, the grid columns (``GridColumn``) typed by their kind."""
    import pyarrow as pa

    types = {"campaign": pa.string(), "cell": pa.int64(), "trial": pa.int64(),
             "seed": pa.int64()}
    kinds = {"bool": pa.bool_(), "int": pa.int64(), "float": pa.float64(), "str": pa.string(),
             "json": pa.string()}
    types.update({c.name: kinds[c.kind] for c in grid})
    names = list(rows[0])
    arrays = [pa.array([r[n] for r in rows], type=types.get(n)) for n in names]
    return pa.Table.from_arrays(arrays, names=names)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover (not on every platform)
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")


def atomic_write(path: Path, write) -> None:
    """``write(file)`` into a temporary file beside ``path``, fsync, then rename it over."""
    tmp = _tmp_name(path)
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(path.parent)


def write_parquet(table, path: Path) -> None:
    import pyarrow.parquet as pq

    atomic_write(path, lambda f: pq.write_table(table, f))


def remove_temp_files(folder: Path) -> None:
    """Remove the temporary files a killed run left in ``folder``."""
    for stale in folder.glob(".*.tmp"):
        with contextlib.suppress(OSError):
            stale.unlink()


def combine(parts: list[Path], path: Path):
    """All ``parts`` in one table sorted by (cell, trial), written to ``path``; returns it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.concat_tables([pq.read_table(p) for p in parts], promote_options="permissive")
    table = table.sort_by([("cell", "ascending"), ("trial", "ascending")])
    write_parquet(table, path)
    return table


def source_hash() -> str:
    """A hash of the package's source files: which code wrote the parts."""
    pkg = Path(__file__).resolve().parents[1]
    digest = hashlib.sha1()
    for p in sorted(pkg.rglob("*.py")):
        digest.update(str(p.relative_to(pkg)).encode())
        digest.update(p.read_bytes())
    return digest.hexdigest()[:16]


def versions() -> dict:
    """The package (and its source hash), Python, numpy, numba and pyarrow versions."""
    import numba
    import numpy
    import pyarrow

    from .. import __version__

    return {"tactile_recovery": __version__, "source": source_hash(),
            "python": sys.version.split()[0], "numpy": numpy.__version__,
            "numba": numba.__version__, "pyarrow": pyarrow.__version__}
