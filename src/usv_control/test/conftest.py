"""pytest setup for usv_control: the source packages import from the tree even when not installed."""

from __future__ import annotations

import sys
from pathlib import Path

_SRC = Path(__file__).resolve().parents[2]
for _pkg in sorted(p.name for p in _SRC.iterdir() if (p / "setup.py").is_file()):
    _p = str(_SRC / _pkg)
    if _p not in sys.path:
        sys.path.insert(0, _p)
