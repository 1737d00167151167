"""The README's Python examples run as written (they must not rot)."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) == 2
    namespace = {}  # the blocks build on each other, as a reader would run them
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    log = namespace["log"]
    assert log.n_trials == 1000
    assert set(log.status_names) <= {"completed", "ground_contact", "out_of_bounds"}
    assert namespace["d"].shape == (2, 12, 3)
    exec(compile(blocks[1], "README.md", "exec"), namespace)
    assert namespace["dv"][0] == pytest.approx([-7.2, 0, 0])
    assert namespace["log"].est_velocity.shape[1] == 10


def test_readme_names_the_two_setup_commands():
    text = README.read_text()
    assert "make reproduce" in text and "make test" in text
