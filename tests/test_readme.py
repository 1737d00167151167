"""The README's Python example runs as written (it must not rot)."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.DOTALL)
    assert blocks
    for code in blocks:
        namespace = {}
        exec(compile(code, "README.md", "exec"), namespace)
        log = namespace["log"]
        assert log.n_trials == 1000
        assert set(log.status_names) <= {"completed", "ground_contact", "out_of_bounds"}
        assert namespace["d"].shape == (2, 12, 3)


def test_readme_names_the_two_setup_commands():
    text = README.read_text()
    assert "make reproduce" in text and "make test" in text
