"""Point numba's on-disk cache at a folder keyed by a hash of this package's source.

numba's ``cache=True`` invalidates a cached kernel only when the file that defines it
changes, not when a function it calls (in another module) does: an edited contact model
would silently keep running the old compiled code. Keying the cache folder by the hash of
every source file that compiled code can reach makes any such edit start a fresh cache.
The layers above the simulator (experiments, viz, reproduce, the command line) hold no
compiled code and nothing below imports them, so editing them keeps the cache. A ``NUMBA_CACHE_DIR`` set
by the user wins.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


# top-level names (subpackages or modules) that no compiled kernel can reach
_NOT_COMPILED = ("experiments", "viz", "reproduce.py", "cli.py", "__main__.py")


def configure() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    pkg = Path(__file__).resolve().parent
    digest = hashlib.sha1()
    for path in sorted(pkg.rglob("*.py")):
        rel = path.relative_to(pkg)
        if rel.parts[0] in _NOT_COMPILED:
            continue
        digest.update(str(path.relative_to(pkg)).encode())
        digest.update(path.read_bytes())
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    cache = base / "tactile-recovery" / f"numba-{digest.hexdigest()[:16]}"
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # unwritable home: numba falls back to __pycache__ (or no cache)
    import numba

    numba.config.CACHE_DIR = str(cache)
