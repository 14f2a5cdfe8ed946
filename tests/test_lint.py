"""The linter (ruff, pinned in requirements.txt, configured in ruff.toml) is clean on the tree."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_is_clean_on_the_tree() -> None:
    r = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", str(ROOT)], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def test_ruff_finds_what_it_is_configured_for(tmp_path: Path) -> None:
    """The configuration is the one in force (an unused import and an undefined name are reported)."""
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\n\ndef f():\n    return undefined_name\n")
    r = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--config", str(ROOT / "ruff.toml"), str(bad)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and "F401" in r.stdout and "F821" in r.stdout, r.stdout
