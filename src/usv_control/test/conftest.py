"""Put src/usv_control on sys.path when the package is not installed (plain pytest, colcon test)."""

from __future__ import annotations

import sys
from pathlib import Path

_PKG = str(Path(__file__).resolve().parents[1])
if _PKG not in sys.path:
    sys.path.insert(0, _PKG)
