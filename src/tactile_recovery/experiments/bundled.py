"""The scenarios and campaigns shipped inside the package, found by name or by path.

``tactile-recovery run wall-4ms`` and ``run scenarios/wall-4ms.toml`` name the same file in a
checkout; after a plain ``pip install`` only the name works, because the files then live in
the installed package (``tactile_recovery/scenarios``, ``tactile_recovery/campaigns``; the
repository's top-level ``scenarios`` and ``campaigns`` are links to them).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError

PACKAGE_DIR = Path(__file__).resolve().parents[1]
SCENARIO_DIR = PACKAGE_DIR / "scenarios"
CAMPAIGN_DIR = PACKAGE_DIR / "campaigns"


def names(folder: Path) -> list[str]:
    """The bundled files of ``folder`` by name (file stem), sorted."""
    return sorted(p.stem for p in folder.glob("*.toml"))


def _resolve(name_or_path, folder: Path, what: str) -> Path:
    p = Path(name_or_path)
    if p.is_file():
        return p
    if p.is_dir():
        raise ConfigError(f"{name_or_path}: is a folder, not a {what} file")
    bundled = folder / (p.name if p.suffix == ".toml" else f"{p.name}.toml")
    if p.parent == Path(".") and bundled.is_file():
        return bundled
    known = ", ".join(names(folder)) or "none"
    raise ConfigError(f"{name_or_path}: no such {what} file, nor a bundled {what} "
                      f"(bundled: {known})")


def scenario_path(name_or_path) -> Path:
    """A scenario file given as a path, or the bundled scenario of that name."""
    return _resolve(name_or_path, SCENARIO_DIR, "scenario")


def campaign_path(name_or_path) -> Path:
    """A campaign file given as a path, or the bundled campaign of that name."""
    return _resolve(name_or_path, CAMPAIGN_DIR, "campaign")
