"""Root pytest configuration: the source packages import from the tree even before ./setup.sh."""

from __future__ import annotations

import sys
from pathlib import Path

_ROOT = Path(__file__).resolve().parent
for _pkg in ("usv_guidance", "usv_control", "usv_sim"):
    _p = str(_ROOT / "src" / _pkg)
    if _p not in sys.path:
        sys.path.insert(0, _p)
