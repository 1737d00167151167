"""One check for the parameter dataclasses: named fields must be finite and positive."""

from __future__ import annotations

import math


def require_finite(obj, section: str, positive=(), non_negative=()) -> None:
    """Raise ``ValueError("section.key: ...")`` unless every ``positive`` field of ``obj`` is
    a finite number > 0 and every ``non_negative`` one a finite number >= 0."""
    for keys, ok, bound in ((positive, lambda v: v > 0, "> 0"),
                            (non_negative, lambda v: v >= 0, ">= 0")):
        for key in keys:
            v = getattr(obj, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and ok(v)):
                raise ValueError(f"{section}.{key}: must be a finite number {bound}, got {v!r}")
