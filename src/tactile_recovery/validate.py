"""Small typed readers for TOML values: every failure names the key and what was allowed.

The bottom of the package (beside :mod:`.errors`): parameter declarations and the scenario
and campaign readers all use them."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from .errors import ConfigError

__all__ = ["ConfigError", "boolean", "check_keys", "choice", "get_table", "matrix", "number",
           "vector"]


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_keys(table: dict, allowed: Iterable[str], where: str) -> None:
    allowed = list(allowed)
    for key in table:
        if key not in allowed:
            raise ConfigError(f"{where}: unknown key {key!r} (allowed: {', '.join(allowed)})")


def get_table(d: dict, key: str, where: str) -> dict:
    v = d.get(key, {})
    if not isinstance(v, dict):
        raise ConfigError(f"{where}{key}: expected a table, got {type(v).__name__}")
    return v


def number(v: Any, where: str, lo: float = -math.inf, hi: float = math.inf,
           lo_open: bool = False, integer: bool = False, hi_open: bool = False) -> float:
    """A finite number in ``[lo, hi]`` (an end open when ``lo_open`` / ``hi_open``)."""
    if integer:
        if not isinstance(v, int) or isinstance(v, bool):
            raise ConfigError(f"{where}: expected an integer, got {v!r}")
    elif not _is_number(v):
        raise ConfigError(f"{where}: expected a number, got {v!r}")
    if not math.isfinite(v):
        raise ConfigError(f"{where}: must be finite, got {v!r}")
    below = v <= lo if lo_open else v < lo
    above = v >= hi if hi_open else v > hi
    if below or above:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        raise ConfigError(f"{where}: {v!r} is out of range {left}{lo:g}, {hi:g}{right}")
    return int(v) if integer else float(v)


def _as_list(v: Any) -> Any:
    """A TOML array as it is; a Python tuple or a numpy array (a parameter given from
    Python) as a list of plain numbers; anything else unchanged (and then rejected)."""
    if isinstance(v, tuple):
        return list(v)
    if hasattr(v, "tolist") and getattr(v, "ndim", 0) > 0:
        return v.tolist()
    return v


def vector(v: Any, where: str, n: int = 3) -> list[float]:
    """A list of ``n`` finite numbers."""
    items = _as_list(v)
    if not isinstance(items, list) or len(items) != n:
        raise ConfigError(f"{where}: expected a list of {n} numbers, got {v!r}")
    return [number(x, f"{where}[{i}]") for i, x in enumerate(items)]


def matrix(v: Any, where: str, cols: int = 3, rows: int | None = None) -> list[list[float]]:
    """A list of rows, each ``cols`` finite numbers (``rows`` of them when given)."""
    items = _as_list(v)
    if not isinstance(items, list) or not items or (rows is not None and len(items) != rows):
        count = f"{rows} " if rows is not None else ""
        raise ConfigError(f"{where}: expected a list of {count}rows of {cols} numbers, got {v!r}")
    return [vector(r, f"{where}[{i}]", cols) for i, r in enumerate(items)]


def boolean(v: Any, where: str) -> bool:
    if not isinstance(v, bool):
        raise ConfigError(f"{where}: expected true or false, got {v!r}")
    return v


def choice(v: Any, where: str, options: Iterable[str]) -> str:
    options = list(options)
    if not isinstance(v, str) or v not in options:
        raise ConfigError(f"{where}: {v!r} is not one of {options}")
    return v
