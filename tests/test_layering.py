"""The package imports one way: a module may import from its own layer and the layers below,
never from a higher one. Every import counts -- top-level and inside functions, relative and
absolute, and a name taken from the package root counts as the module the root took it from.
"""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
ROOT = "tactile_recovery"

#: The layers, from the bottom up: top-level modules and subpackages of the package.
LAYERS = (
    ("errors", "validate", "parameters", "_numba_cache", "math3d", "world"),
    ("vehicle", "contact", "sensing"),
    ("estimation", "control", "planning"),
    ("simulation",),
    ("experiments",),
    ("envs",),
    ("viz",),
    ("reproduce",),
    ("cli", "__main__"),
)
LAYER = {name: k for k, names in enumerate(LAYERS) for name in names}


def _modules():
    """``(dotted name, is a package, path)`` of every module of the package."""
    for path in sorted((SRC / ROOT).rglob("*.py")):
        parts = path.relative_to(SRC).with_suffix("").parts
        package = parts[-1] == "__init__"
        yield ".".join(parts[:-1] if package else parts), package, path


def _is_module(dotted: str) -> bool:
    base = SRC.joinpath(*dotted.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _root_exports() -> dict:
    """Name -> the module the package root imports it from (its re-exports)."""
    out = {}
    for node in ast.walk(ast.parse((SRC / ROOT / "__init__.py").read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
            for alias in node.names:
                out[alias.asname or alias.name] = f"{ROOT}.{node.module}"
    return out


def _imports(name: str, package: bool, source: str, exports: dict):
    """``(line, module)`` for every import in ``source``, the code of module ``name``:
    ``from M import n`` imports ``M.n`` if that is a module, and a name the package root
    re-exports is imported from where the root has it."""
    here = name.split(".") if package else name.split(".")[:-1]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module
            if node.level:
                base = ".".join(here[:len(here) - node.level + 1] + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                if _is_module(sub):
                    yield node.lineno, sub
                elif base == ROOT:
                    yield node.lineno, exports.get(alias.name, ROOT)
                else:
                    yield node.lineno, base


def _layer(module: str):
    """The layer of a module of the package (the root's own names: the bottom), None for a
    module outside it."""
    parts = module.split(".")
    if parts[0] != ROOT:
        return None
    return 0 if len(parts) == 1 else LAYER.get(parts[1], -1)


def upward_imports(name: str, package: bool, source: str, exports: dict) -> list[str]:
    """Every import of module ``name`` (code ``source``) from a layer above its own."""
    own = _layer(name)
    found = dict.fromkeys(_imports(name, package, source, exports))  # in order, once each
    return [f"{name} (layer {own}) imports {module} (layer {k}) at line {line}"
            for line, module in found if (k := _layer(module)) is not None and k > own]


def test_every_module_is_in_a_layer():
    unplaced = {name.split(".")[1] for name, _, _ in _modules() if name != ROOT} - set(LAYER)
    assert not unplaced, f"modules in no layer of LAYERS: {sorted(unplaced)}"


def test_no_module_imports_from_a_higher_layer():
    exports = _root_exports()
    bad = []
    for name, package, path in _modules():
        if name == ROOT:
            continue  # the package root re-exports the public names, from any layer
        bad += upward_imports(name, package, path.read_text(encoding="utf-8"), exports)
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_the_check_sees_every_kind_of_import():
    exports = {"simulate": f"{ROOT}.simulation"}
    cases = {
        "from ..simulation.simulator import simulate": "simulation",   # relative
        "import tactile_recovery.viz.plots": "viz",                      # absolute
        "def f():\n    from ..experiments import metrics": "experiments",  # in a function
        "from .. import simulate": "simulation",                        # a root re-export
        "from tactile_recovery import cli": "cli",                       # a root module
    }
    for source, target in cases.items():
        bad = upward_imports(f"{ROOT}.world.sdf", False, source, exports)
        assert len(bad) == 1 and f"imports {ROOT}.{target}" in bad[0], (source, bad)
    # the root's own names, the same layer and the layers below are fine
    for source in ("from .. import __version__", "from .obstacles import World",
                   "from ..errors import ConfigError"):
        assert upward_imports(f"{ROOT}.world.sdf", False, source, exports) == []
