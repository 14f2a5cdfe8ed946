"""Root pytest configuration: the source packages import from the tree even before ./setup.sh."""

from __future__ import annotations

import itertools
import os
import sys
from pathlib import Path

import pytest

_ROOT = Path(__file__).resolve().parent
for _pkg in sorted(p.name for p in (_ROOT / "src").iterdir() if (p / "setup.py").is_file()):
    _p = str(_ROOT / "src" / _pkg)
    if _p not in sys.path:
        sys.path.insert(0, _p)


_DOMAIN_COUNTER = itertools.count()


@pytest.fixture
def ros_domain() -> int:
    """A ROS_DOMAIN_ID for one test (0..101), distinct from the other tests of this run.

    Base: ROS_DOMAIN_ID of the run (test.sh picks one per run); each test gets the next id, so
    consecutive tests never see each other's late messages. Discovery stays on localhost.
    ``USVF_TEST_DOMAIN_SPAN=n`` keeps the ids in base+1..base+n (cycling; a test then shares its
    domain only with the test n places before it), e.g. BASE=70 SPAN=9: 71..79.
    """
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    base = int(os.environ.get("USVF_TEST_DOMAIN_BASE", os.environ.get("ROS_DOMAIN_ID", "0")))
    n = next(_DOMAIN_COUNTER)
    span = os.environ.get("USVF_TEST_DOMAIN_SPAN")
    if span:
        n %= max(1, int(span))
    return (base + 1 + n) % 102


@pytest.fixture
def ros_env(ros_domain: int) -> dict[str, str]:
    """Environment for child processes of one test: localhost discovery and the test's domain."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(ros_domain)
    env.setdefault("USVF_DOMAIN_SPAN", "1")  # `usvf run` uses the test's domain or fails (usv_tools.domains)
    return env
