"""Make the source packages importable when this test dir is run on its own.

(The repository-root conftest.py does the same when pytest runs from the root; this one covers
``pytest src/usv_sim/test/...`` where the rootdir is the test dir.)
"""

from __future__ import annotations

import sys
from pathlib import Path

_SRC = Path(__file__).resolve().parents[2]
for _pkg in ("usv_guidance", "usv_control", "usv_sim"):
    _p = str(_SRC / _pkg)
    if _p not in sys.path:
        sys.path.insert(0, _p)
