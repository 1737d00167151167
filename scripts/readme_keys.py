"""Regenerate the README's scenario key tables from the parameter declarations.

    python scripts/readme_keys.py [README.md]

Each block's table sits between ``<!-- keys:NAME -->`` and ``<!-- /keys:NAME -->``;
``tests/test_readme.py`` fails while a table is out of date.
"""

import sys
from pathlib import Path

from tactile_recovery.experiments.scenario import readme_key_tables

readme = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "README.md")
readme.write_text(readme_key_tables(readme.read_text(encoding="utf-8")), encoding="utf-8")
print(f"updated {readme}")
