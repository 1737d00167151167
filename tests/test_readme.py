"""The README is the user's manual, and it must not rot: its Python examples run as written,
its shell commands run (with fewer trials), and it names every command-line option and
every scenario and campaign key."""

import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from tactile_recovery.cli import build_parser, main
from tactile_recovery.experiments import scenario as S
from tactile_recovery.experiments.campaign import CAMPAIGN_KEYS

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
TEXT = README.read_text()


def _section(title: str) -> str:
    start = TEXT.index(f"\n## {title}")
    end = TEXT.find("\n## ", start + 4)
    return TEXT[start:end if end > 0 else None]


def test_readme_python_examples_run(monkeypatch):
    monkeypatch.chdir(ROOT)  # the examples name files as a reader in the checkout would
    blocks = re.findall(r"```python\n(.*?)```", TEXT, flags=re.S)
    assert len(blocks) == 5
    ns = {}  # the blocks build on each other, as a reader would run them
    exec(compile(blocks[0], "README.md", "exec"), ns)
    # one's own loop: one collision with the pole, which becomes a known point, then avoided
    assert ns["contacts"] == 1 and ns["ref"].n_known == 1
    assert np.linalg.norm(ns["ref"].known[0, :2] - ns["pole"]) < 0.2
    exec(compile(blocks[1], "README.md", "exec"), ns)
    assert ns["log"].n_trials == 1000
    assert set(ns["log"].status_names) <= {"completed", "ground_contact", "out_of_bounds"}
    assert ns["d"].shape == (2, 12, 3)
    exec(compile(blocks[2], "README.md", "exec"), ns)
    assert ns["dv"][0] == pytest.approx([-7.2, 0, 0])
    assert ns["log"].est_velocity.shape[1] == 10
    assert ns["log"].n_reflex_events.max() >= 1  # the tactile reflex fired at the wall
    assert ns["flights"].n_trials == 5
    exec(compile(blocks[3], "README.md", "exec"), ns)  # Gymnasium
    assert ns["obs"].shape == (1024, 41) and np.isfinite(ns["obs"]).all()
    assert ns["env"].reset(seed=0)[0].shape == (41,)
    exec(compile(blocks[4], "README.md", "exec"), ns)  # the physical limit, both sides
    lim = ns["lim"]
    assert 0.1 < lim.altitude_loss[0] < 0.3 and not lim.unrecoverable[0]
    low = ns["demonstrated_recovery"](ns["x"], ns["veh"])[0]
    assert 0.05 < low <= lim.min_height[0] - 0.095


def _commands() -> list[list[str]]:
    """Every ``tactile-recovery`` command of the README's ``sh`` blocks, as argv lists."""
    cmds = []
    for block in re.findall(r"```sh\n(.*?)```", TEXT, flags=re.S):
        for line in block.splitlines():
            line = line.split("#")[0].strip()
            if not line:
                continue
            argv = shlex.split(line)
            if Path(argv[0]).name == "tactile-recovery":
                cmds.append(argv[1:])
            else:
                assert argv[0] == "make" and argv[1] in ("reproduce", "test"), line
    return cmds


def _fewer_trials(argv: list[str], n: int = 2) -> list[str]:
    out = list(argv)
    if "--trials" in out:
        i = out.index("--trials") + 1
        out[i] = str(min(int(out[i]), n))
    elif out[0] in ("reproduce", "sweep"):
        out += ["--trials", str(n)]
    return out


def test_readme_commands_run(tmp_path, monkeypatch):
    cmds = _commands()
    assert {c[0] for c in cmds} >= {"reproduce", "run", "animate"}
    for name in ("scenarios", "campaigns"):
        (tmp_path / name).symlink_to(ROOT / name)
    monkeypatch.chdir(tmp_path)
    for argv in cmds:  # in order: later commands use what earlier ones wrote
        args = _fewer_trials(argv)
        if args[0] in ("reproduce", "sweep"):
            args += ["--quiet", "--workers", "1"]
        assert main(args) == 0, " ".join(argv)
    assert (tmp_path / "quick" / "report.html").is_file()
    assert (tmp_path / "recovery.gif").stat().st_size > 0


def _options(parser) -> dict:
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return {name: [s for a in p._actions for s in a.option_strings if s not in ("-h", "--help")]
            for name, p in sub.choices.items()}


def test_readme_documents_every_command_and_option():
    cli = _section("Command line")
    for command, options in _options(build_parser()).items():
        assert f"tactile-recovery {command} " in cli, command
        usage = cli[cli.index(f"tactile-recovery {command} "):]
        usage = usage[:usage.find("\ntactile-recovery ", 1) if "\ntactile-recovery " in usage[1:]
                      else None]
        missing = [o for o in options if not re.search(rf"{re.escape(o)}(?![\w-])", usage)]
        assert not missing, f"{command}: {missing}"
    assert "--version" in cli


def _toml_tables(block: str) -> dict:
    """The README's annotated TOML split by table header (``[t]``, ``# [t]``, ``[[t]]``):
    {table: its lines}; the top level is ``""``."""
    tables, name = {"": []}, ""
    for line in block.splitlines():
        m = re.match(r"^(?:# )?\[\[?([a-z_.]+)\]\]?", line)
        if m:
            name = m.group(1)
            tables.setdefault(name, [])
        else:
            tables[name].append(line)
    return {k: "\n".join(v) for k, v in tables.items()}


def _has_key(text: str, key: str) -> bool:
    return re.search(rf"^#?\s*{re.escape(key)}\s*=", text, flags=re.M) is not None


def test_readme_documents_every_scenario_and_campaign_key():
    fmt = _section("Scenario format")
    tables = _toml_tables(re.search(r"```toml\n(.*?)```", fmt, flags=re.S).group(1))
    specs = {**S.EXTRA_KEYS, "initial": S.INITIAL_SPEC,
             "reference": ("type", "position", "yaw_deg", "start", "velocity", "speed", "laps", *S.TURN_SPEC,
                           "max_known"),
             "world": ("ground", "ground_height")}
    missing = [f"{t}.{k}" for t, keys in specs.items() for k in keys
               if not _has_key(tables.get(t, ""), k)]
    missing += [k for k in S.TOP_KEYS if k not in tables and not _has_key(tables[""], k)
                and not (k == "preset" and any(_has_key(v, "preset") for v in tables.values()))]
    path = tables.get("path", "")
    missing += [f"path.{kind}.{k}" for kind, keys in S.PATH_SPEC.items()
                for k in (kind, *keys) if not re.search(rf"\b{k}\b", path)]
    obstacles = "\n".join(f"[{k}]\n{v}" for k, v in tables.items() if k.startswith("obstacles"))
    missing += [f"obstacles.{kind}.{k}" for kind, keys in S.OBSTACLE_KEYS.items()
                for k in (kind, *keys) if not re.search(rf"\b{k}\b", obstacles)]
    assert not missing
    camp = _section("Campaign format")
    assert not [k for k in CAMPAIGN_KEYS if not re.search(rf"^\[?{k}\b", camp, flags=re.M)]


def test_readme_key_tables_are_the_declarations():
    """Each parameter block's README table is the one its declarations generate (every key
    with its default, unit and range); ``python scripts/readme_keys.py`` rewrites them."""
    assert S.readme_key_tables(TEXT) == TEXT, "README key tables are stale: run scripts/readme_keys.py"
    fmt = _section("Scenario format")
    for name, cls in S.BLOCKS.items():
        table = fmt[fmt.index(f"<!-- keys:{name} -->"):fmt.index(f"<!-- /keys:{name} -->")]
        for key, p in cls.PARAMS.items():
            if p.toml:
                row = next(r for r in table.splitlines() if r.startswith(f"| `{key}` |"))
                assert p.range().replace("|", "\\|") in row, (name, key)


def test_readme_names_the_two_setup_commands():
    setup = _section("Set up")
    assert "make reproduce" in setup and "make test" in setup
    makefile = (ROOT / "Makefile").read_text()
    assert "reproduce all --out results" in makefile  # the main job the README promises
