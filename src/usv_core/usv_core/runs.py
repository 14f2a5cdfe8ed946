"""Which nodes of a DDS graph belong to this system, and whether another run shares the domain (pure).

A run of N vessels has exactly one ``/plant_node`` and one ``/usv<i>/guidance_node`` and
``/usv<i>/controller_node`` for i = 1..N (plus the orchestrator's ``/usvf_run`` and the
recorder). A second run on the same domain shows as a second node of one of these names (DDS
lists every participant's nodes), or as a vessel node beyond N.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable
from typing import Final

__all__ = ["SYSTEM_NODE", "system_nodes", "other_run_nodes"]

#: Fully qualified names of this system's nodes (any fleet size).
SYSTEM_NODE: Final[re.Pattern[str]] = re.compile(
    r"/plant_node|/usv[0-9]+/(?:guidance_node|controller_node)|/usvf_run|/usvf_recorder|/usvf_host[\w]*")


def _fqn(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


def system_nodes(names_and_namespaces: Iterable[tuple[str, str]]) -> list[str]:
    """This system's node names among ``(name, namespace)`` pairs (duplicates kept), sorted."""
    return sorted(f for n, ns in names_and_namespaces if SYSTEM_NODE.fullmatch(f := _fqn(ns, n)))


def other_run_nodes(names_and_namespaces: Iterable[tuple[str, str]], n_vessels: int) -> list[str]:
    """System nodes that cannot be of this run of ``n_vessels``: a name seen more than once, or a
    vessel node beyond N. Empty when the graph holds only (part of) this run."""
    counts = Counter(system_nodes(names_and_namespaces))
    out = []
    for fqn, c in sorted(counts.items()):
        m = re.fullmatch(r"/usv([0-9]+)/\w+", fqn)
        if c > 1:
            out.append(f"{fqn} x{c}")
        elif m and not 1 <= int(m.group(1)) <= n_vessels:
            out.append(fqn)
    return out
