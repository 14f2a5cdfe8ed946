"""DDS domains of ``usvf run``: one run per domain on this machine (lock files), an empty graph at start.

A run holds an exclusive ``flock`` on ``<lock dir>/domain-<N>.lock`` for its whole life (the lock
goes with the process, also on SIGKILL). Before it starts, the domain's graph must hold none of
this system's nodes (:data:`usv_core.runs.SYSTEM_NODE`): another machine's run, or nodes started
by hand, are seen there.

* ``--domain-id N`` given: that domain or an error;
* not given: the first free domain of ``ROS_DOMAIN_ID`` (default 0) ... + ``USVF_DOMAIN_SPAN`` - 1
  (default 10).

Environment: ``USVF_LOCK_DIR`` (default ``/tmp/usvf-domains``), ``USVF_DOMAIN_SPAN``.
"""

from __future__ import annotations

import fcntl
import os
import time
from dataclasses import dataclass
from pathlib import Path

from usv_core.runs import system_nodes

__all__ = ["DISCOVERY_WAIT_S", "DomainBusy", "DomainLease", "lock_dir", "try_lock", "graph_system_nodes", "acquire_domain"]

#: Largest ROS_DOMAIN_ID (Fast DDS port arithmetic).
MAX_DOMAIN_ID = 232
#: Seconds of discovery before the graph of a domain is read.
DISCOVERY_WAIT_S = 2.0


class DomainBusy(RuntimeError):
    """No usable domain: the asked one (or every candidate) is used by another run."""


@dataclass
class DomainLease:
    """A locked domain; :meth:`release` (or process exit) frees it."""

    domain_id: int
    path: Path
    fd: int | None

    def release(self) -> None:
        """Unlock and close the lock file."""
        if self.fd is not None:
            try:
                fcntl.flock(self.fd, fcntl.LOCK_UN)
            finally:
                os.close(self.fd)
                self.fd = None


def lock_dir() -> Path:
    """The machine-wide directory of the domain locks (created world-writable, sticky)."""
    d = Path(os.environ.get("USVF_LOCK_DIR", "/tmp/usvf-domains"))
    if not d.is_dir():
        d.mkdir(parents=True, exist_ok=True)
        try:
            os.chmod(d, 0o1777)
        except OSError:
            pass
    return d


def _holder(path: Path) -> str:
    try:
        return path.read_text().strip() or "unknown"
    except OSError:
        return "unknown"


def try_lock(domain_id: int) -> DomainLease | None:
    """Lock ``domain_id`` for this process (None: another run holds it)."""
    path = lock_dir() / f"domain-{domain_id}.lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    os.ftruncate(fd, 0)
    os.write(fd, f"pid {os.getpid()} since {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}\n".encode())
    return DomainLease(domain_id=domain_id, path=path, fd=fd)


def graph_system_nodes(domain_id: int, wait_s: float = DISCOVERY_WAIT_S) -> list[str]:
    """This system's nodes visible on ``domain_id`` after ``wait_s`` s of discovery."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = Node("usvf_domain_probe", context=ctx, start_parameter_services=False)
        t_end = time.monotonic() + wait_s
        found: list[str] = []
        while time.monotonic() < t_end:
            time.sleep(0.1)
            found = system_nodes(node.get_node_names_and_namespaces())
            if found:
                break
        return found
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def acquire_domain(domain_id: int | None, *, wait_s: float = DISCOVERY_WAIT_S, check_graph: bool = True) -> DomainLease:
    """Lock the given domain or the first free candidate whose graph is empty of system nodes.

    ``check_graph=False``: the lock only (``--hosts netns``: the run's DDS traffic stays on its own
    virtual network, and no participant may exist in this process before it joins that network).

    Raises:
        DomainBusy: the given domain is locked or has system nodes; no candidate is free.
    """
    if domain_id is not None:
        lease = try_lock(domain_id)
        if lease is None:
            path = lock_dir() / f"domain-{domain_id}.lock"
            raise DomainBusy(f"--domain-id {domain_id}: used by another usvf run on this machine "
                             f"({_holder(path)}; lock {path}); choose another domain or omit --domain-id")
        nodes = graph_system_nodes(domain_id, wait_s) if check_graph else []
        if nodes:
            lease.release()
            raise DomainBusy(f"--domain-id {domain_id}: another run is on this domain (nodes {', '.join(nodes)}); "
                             f"choose another domain or omit --domain-id")
        return lease
    base = int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    span = max(1, int(os.environ.get("USVF_DOMAIN_SPAN", "10") or 10))
    tried: list[str] = []
    for d in range(base, min(base + span, MAX_DOMAIN_ID + 1)):
        lease = try_lock(d)
        if lease is None:
            tried.append(f"{d} (locked by {_holder(lock_dir() / f'domain-{d}.lock')})")
            continue
        nodes = graph_system_nodes(d, wait_s) if check_graph else []
        if nodes:
            lease.release()
            tried.append(f"{d} (nodes {', '.join(nodes[:4])}{' ...' if len(nodes) > 4 else ''})")
            continue
        return lease
    raise DomainBusy(f"no free DDS domain in {base}..{base + span - 1} (ROS_DOMAIN_ID .. + USVF_DOMAIN_SPAN - 1): "
                     + "; ".join(tried))
