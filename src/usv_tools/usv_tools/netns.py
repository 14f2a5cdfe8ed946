"""``usvf run --hosts netns``: the fleet on a virtual network, one network namespace per host (spec §16.5).

Topology of one run (owner pid ``P``; every name starts with ``usvf-P-``)::

    usvf-P-shore (10.77.x.1)   the orchestrator's DDS side: monitor and recorder (shore station)
    usvf-P-plant (10.77.x.2)   the plant (world and sensors)
    usvf-P-v<i>  (10.77.x.10+i) vessel i: its guidance and controller nodes (onboard computer)
    usvf-P-br                  the radio network: a bridge ``br0`` with one veth port ``p-<host>``
                               per host namespace (the peer is ``eth0`` there) and the nftables
                               table ``bridge usvf`` that impairs vessel-to-vessel frames

No namespace has a route out (only the subnet and the multicast route on ``eth0``) and no veth has
a peer in the caller's namespace, so no packet of the run can reach a real interface. Every
nftables rule lives in the bridge namespace: deleting the namespaces removes everything.

DDS inside: UDPv4 only (a Fast DDS profile without the shared-memory transport, so data really
crosses the bridge), discovery ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (multicast on the bridge,
which reaches only the run's namespaces). The caller's environment is never changed outside
:meth:`NetnsHosts.dds_side`, which moves the calling thread into the shore namespace first.

Leftovers (a ``usvf run`` killed with SIGKILL): namespaces whose owner pid is no longer a running
process are removed by the next ``--hosts netns`` run and by ``usvf clean``.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import os
import re
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Mapping, Sequence

log = logging.getLogger("usvf.netns")

PREFIX = "usvf-"
NETNS_DIR = Path("/run/netns")
_NAME_RE = re.compile(r"^usvf-(\d+)-[A-Za-z0-9]+$")
_CLONE_NEWNET = 0x40000000
#: Seconds between Fast DDS heartbeats of a reliable writer with unacknowledged samples, per mode:
#: the repair time of a lost sample. Fast DDS's default 3 s would stall a lockstep step for 3 s at
#: every lost last sample; in realtime every writer always has fresh samples, and 10 ms heartbeats
#: from ~40 writers to each reader flood a loaded host (measured: the shore's receive buffer
#: overflowed, 240 000 datagrams dropped in 10 s), so realtime repairs at 0.1 s.
HEARTBEAT_S = {"lockstep": 0.01, "realtime": 0.1}
#: Bytes of the UDP socket buffers (Fast DDS's default is the kernel's 208 KiB; capped by
#: net.core.rmem_max / wmem_max, 4 MiB here): a host starved of CPU for a moment must not drop.
SOCKET_BUFFER = 4 * 1024 * 1024
RADIO_PORT_RE = re.compile(r"^p-v(\d+)$")


class NetnsError(RuntimeError):
    """A namespace could not be set up (the message names the command and its error)."""


def requirements_missing(*, need_nft: bool) -> list[str]:
    """What ``--hosts netns`` lacks here, each as a sentence naming it (empty: all present)."""
    missing = []
    if os.geteuid() != 0:
        missing.append(f"root privileges (effective uid is {os.geteuid()}; network namespaces need "
                       "CAP_SYS_ADMIN and CAP_NET_ADMIN: run as root, e.g. with sudo)")
    if shutil.which("ip") is None:
        missing.append("the `ip` command (iproute2: apt-get install iproute2)")
    if need_nft and shutil.which("nft") is None:
        missing.append("the `nft` command for packet loss and outages (nftables: apt-get install nftables)")
    return missing


def _sh(argv: Sequence[str], *, stdin: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    p = subprocess.run(list(argv), input=stdin, capture_output=True, text=True)
    if check and p.returncode != 0:
        raise NetnsError(f"`{' '.join(argv)}` failed ({p.returncode}): {p.stderr.strip() or p.stdout.strip()}")
    return p


def ns_name(owner: int, role: str) -> str:
    """``usvf-<owner pid>-<role>``."""
    return f"{PREFIX}{owner}-{role}"


def list_namespaces() -> list[str]:
    """Every network namespace of a usvf run (by its name prefix)."""
    try:
        return sorted(p.name for p in NETNS_DIR.iterdir() if _NAME_RE.match(p.name))
    except FileNotFoundError:
        return []


def owner_of(name: str) -> int | None:
    """The owner pid encoded in a usvf namespace name."""
    m = _NAME_RE.match(name)
    return int(m.group(1)) if m else None


def owner_alive(pid: int) -> bool:
    """True if ``pid`` is a running (not zombie) process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[0] != "Z"


def _kill_ns_processes(name: str) -> int:
    pids = _sh(["ip", "netns", "pids", name], check=False).stdout.split()
    for p in pids:
        with contextlib.suppress(ProcessLookupError, ValueError):
            os.kill(int(p), signal.SIGKILL)
    return len(pids)


def remove_namespace(name: str) -> None:
    """SIGKILL every process in it, then delete it (with its veths, bridge and nftables rules)."""
    _kill_ns_processes(name)
    for _ in range(50):
        p = _sh(["ip", "netns", "del", name], check=False)
        if p.returncode == 0 or not (NETNS_DIR / name).exists():
            return
        time.sleep(0.05)
    raise NetnsError(f"could not delete network namespace {name}: {p.stderr.strip()}")


def clean(*, everything: bool = False, keep_owner: int | None = None) -> list[str]:
    """Remove the namespaces of usvf runs whose owner is gone (``everything``: of every run); the names."""
    removed = []
    for name in list_namespaces():
        owner = owner_of(name)
        if owner is None or owner == keep_owner:
            continue
        if everything or not owner_alive(owner):
            remove_namespace(name)
            removed.append(name)
    return removed


def fastdds_profile(heartbeat_s: float = HEARTBEAT_S["lockstep"], buffer: int = SOCKET_BUFFER) -> str:
    """A Fast DDS XML profile: UDPv4 only (no shared memory), large socket buffers, short heartbeats
    and announcements."""
    hb_s, hb_ns = divmod(int(round(heartbeat_s * 1e9)), 1_000_000_000)
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- usvf run --hosts netns: DDS over UDPv4 only, so every sample crosses the virtual network. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>usvf_udpv4</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>{buffer}</sendBufferSize>
      <receiveBufferSize>{buffer}</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="usvf_netns_participant" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>usvf_udpv4</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <initialAnnouncements><count>10</count><period><sec>0</sec><nanosec>100000000</nanosec></period></initialAnnouncements>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="usvf_netns_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>{hb_s}</sec><nanosec>{hb_ns}</nanosec></heartbeatPeriod>
      <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
    </times>
  </data_writer>
  <data_reader profile_name="usvf_netns_reader" is_default_profile="true">
    <times>
      <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
    </times>
  </data_reader>
</profiles>
"""


@dataclass(frozen=True)
class Impairment:
    """Vessel-to-vessel loss on the bridge: probability per frame and directed link (1-based), and
    outages: (t0, t1, directed links) in sim time, applied as cuts in realtime runs."""

    loss: float = 0.0  #: default for every vessel pair, [0, 1]
    links: Mapping[tuple[int, int], float] = field(default_factory=dict)  #: (sender, receiver) -> loss
    outages: tuple[tuple[float, float, frozenset[tuple[int, int]]], ...] = ()

    def cuts_at(self, t: float) -> frozenset[tuple[int, int]]:
        """The directed links cut at sim time t (every outage with t0 <= t < t1)."""
        out: set[tuple[int, int]] = set()
        for t0, t1, links in self.outages:
            if t0 <= t < t1:
                out |= links
        return frozenset(out)

    def loss_of(self, src: int, dst: int) -> float:
        return float(self.links.get((src, dst), self.loss))

    @property
    def any(self) -> bool:
        return self.loss > 0.0 or any(v > 0.0 for v in self.links.values())

    @classmethod
    def from_comms(cls, comms: object | None, n: int, extra_loss: float | None = None) -> "Impairment":
        """From a scenario's ``comms`` section (loss, links[].loss, outages) and/or ``--net-loss``
        (fraction, replacing the default loss; per-link losses of ``comms.links`` stay)."""
        loss = float(getattr(comms, "loss", 0.0) or 0.0) if comms is not None else 0.0
        links: dict[tuple[int, int], float] = {}
        for e in getattr(comms, "links", ()) or ():
            if getattr(e, "loss", None) is not None:
                links[(int(e.src), int(e.dst))] = float(e.loss)
        outages = []
        for o in getattr(comms, "outages", ()) or ():
            cut = {(int(a), int(b)) for a, b in o.links}
            for v in o.vessels:
                cut |= {(int(v), w) for w in range(1, n + 1) if w != v} | {(w, int(v)) for w in range(1, n + 1) if w != v}
            outages.append((float(o.t0), float(o.t1), frozenset(cut)))
        if extra_loss is not None:
            loss = float(extra_loss)
        return cls(loss=loss, links=links, outages=tuple(outages))


def nft_ruleset(n_vessels: int, imp: Impairment, cuts: Sequence[tuple[int, int]] = ()) -> str:
    """The bridge namespace's nftables table: per directed vessel link a counter, loss by a random draw.

    Loss hits the RTPS user traffic: UDP datagrams to an odd port (DDS ports: 7400 + 250 d + offset,
    even for discovery, 7400 + 250 d + 1 + ... odd for data, its heartbeats and acknowledgements), so
    the data and its repair are lossy while discovery forms the graph as after a radio's association
    (dropping 90 % of the discovery frames too would keep endpoints unmatched for many seconds).

    ``cuts``: directed links (sender, receiver) dropped entirely (an outage, applied in realtime)."""
    lines = ["table bridge usvf {", "  chain radio {", "    type filter hook forward priority 0; policy accept;"]
    cut = set(cuts)
    for j in range(1, n_vessels + 1):
        for i in range(1, n_vessels + 1):
            if i == j:
                continue
            sel = f'iifname "p-v{j}" oifname "p-v{i}"'
            if (j, i) in cut:
                lines.append(f"    {sel} counter drop comment \"cut v{j}->v{i}\"")
                continue
            p = imp.loss_of(j, i)
            if p >= 1.0:  # every data datagram (numgen's range is 0..999999: "< 1000000" is no valid rule)
                lines.append(f"    {sel} ether type ip udp dport & 1 == 1 counter drop comment \"loss v{j}->v{i}\"")
            elif p > 0.0:
                ppm = min(999_999, int(round(p * 1_000_000)))
                lines.append(f"    {sel} ether type ip udp dport & 1 == 1 numgen random mod 1000000 < {ppm} "
                             f"counter drop comment \"loss v{j}->v{i}\"")
            lines.append(f"    {sel} ether type ip udp dport & 1 == 1 counter comment \"data v{j}->v{i}\"")
            lines.append(f"    {sel} counter comment \"pass v{j}->v{i}\"")
    lines += ["  }", "}"]
    return "\n".join(lines) + "\n"


class NetnsHosts:
    """The namespaces, veths, bridge and rules of one run, and how children are started in them."""

    def __init__(self, n_vessels: int, *,
                 impairment: Impairment = Impairment(),  # noqa: B008 - frozen dataclass: an immutable default
                 owner: int | None = None,
                 workdir: Path | None = None, mode: str = "lockstep") -> None:
        self.n = int(n_vessels)
        self.mode = mode
        self.imp = impairment
        self.owner = os.getpid() if owner is None else int(owner)
        self.workdir = Path(workdir) if workdir is not None else None
        self.subnet = f"10.77.{self.owner % 250}"
        self.bridge_ns = ns_name(self.owner, "br")
        self.hosts: dict[str, str] = {"shore": f"{self.subnet}.1", "plant": f"{self.subnet}.2"}
        for i in range(1, self.n + 1):
            self.hosts[f"v{i}"] = f"{self.subnet}.{10 + i}"
        self.created: list[str] = []
        self.profile: Path | None = None
        self.cuts: tuple[tuple[int, int], ...] = ()
        self._orig_ns_fd: int | None = None

    # ---- names ------------------------------------------------------------------------------
    def ns(self, role: str) -> str:
        return ns_name(self.owner, role)

    def role_of_child(self, child_name: str) -> str:
        """The host of a child of the orchestrator: ``plant`` or ``v<i>`` (from ``usv<i>_...``)."""
        if child_name == "plant":
            return "plant"
        m = re.match(r"^usv(\d+)_", child_name)
        if m:
            return f"v{int(m.group(1))}"
        raise NetnsError(f"no host namespace for child {child_name!r} (netns hosts the plant and the vessels)")

    def wrap(self, child_name: str, argv: Sequence[str]) -> list[str]:
        """``ip netns exec <its namespace> argv`` (ip execs argv: the pid stays the child's)."""
        return ["ip", "netns", "exec", self.ns(self.role_of_child(child_name)), *argv]

    def child_env(self, env: Mapping[str, str]) -> dict[str, str]:
        """The environment of a process inside a namespace: UDP-only profile, discovery on the subnet."""
        out = dict(env)
        out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        out.pop("ROS_STATIC_PEERS", None)
        out["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
        if self.profile is not None:
            out["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(self.profile)
        out.pop("RMW_FASTRTPS_USE_QOS_FROM_XML", None)
        return out

    # ---- life cycle ----------------------------------------------------------------------------
    def up(self) -> None:
        """Remove leftovers of dead runs, then create every namespace, the bridge, veths and rules."""
        missing = requirements_missing(need_nft=True)
        if missing:
            raise NetnsError("--hosts netns needs " + "; ".join(missing))
        gone = clean(keep_owner=self.owner)
        if gone:
            log.info("removed leftover namespaces of dead runs: %s", ", ".join(gone))
        if self.workdir is not None:
            self.workdir.mkdir(parents=True, exist_ok=True)
            self.profile = self.workdir / "fastdds_udp.xml"
            self.profile.write_text(fastdds_profile(HEARTBEAT_S[self.mode]))
        try:
            self._add_ns(self.bridge_ns)
            br = ["ip", "-n", self.bridge_ns]
            _sh(br + ["link", "add", "br0", "type", "bridge"])
            # flood multicast to every port (no IGMP querier here): SPDP discovery reaches all hosts
            _sh(br + ["link", "set", "br0", "type", "bridge", "mcast_snooping", "0"])
            _sh(br + ["link", "set", "br0", "up"])
            for role, addr in self.hosts.items():
                ns = self.ns(role)
                self._add_ns(ns)
                port = f"p-{role}"
                _sh(br + ["link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", ns])
                _sh(br + ["link", "set", port, "master", "br0", "up"])
                h = ["ip", "-n", ns]
                _sh(h + ["link", "set", "lo", "up"])
                _sh(["ip", "netns", "exec", ns, "sysctl", "-q", "-w", "net.ipv6.conf.all.disable_ipv6=1"], check=False)
                _sh(h + ["addr", "add", f"{addr}/24", "dev", "eth0"])
                _sh(h + ["link", "set", "eth0", "up"])
                _sh(h + ["route", "add", "224.0.0.0/4", "dev", "eth0"])
            self.apply_rules()
        except BaseException:
            self.down()
            raise
        if self.workdir is not None:
            (self.workdir / "topology.json").write_text(json.dumps(self.describe(), indent=2) + "\n")

    def _add_ns(self, name: str) -> None:
        _sh(["ip", "netns", "add", name])
        self.created.append(name)

    def apply_rules(self, cuts: Sequence[tuple[int, int]] | None = None) -> None:
        """(Re)load the bridge's nftables table atomically (loss, and the current outage cuts)."""
        if cuts is not None:
            self.cuts = tuple(cuts)
        text = nft_ruleset(self.n, self.imp, self.cuts)
        flush = "" if not self._has_table() else "delete table bridge usvf\n"
        _sh(["ip", "netns", "exec", self.bridge_ns, "nft", "-f", "-"], stdin=flush + text)

    def tick(self, t_sim: float) -> None:
        """Realtime: apply the outages of sim time ``t_sim`` on the wire (reload only on a change)."""
        cuts = self.imp.cuts_at(t_sim)
        if cuts != frozenset(self.cuts):
            log.info("t = %.2f s: %d vessel links cut on the bridge", t_sim, len(cuts))
            self.apply_rules(sorted(cuts))

    def _has_table(self) -> bool:
        p = _sh(["ip", "netns", "exec", self.bridge_ns, "nft", "list", "tables"], check=False)
        return "bridge usvf" in p.stdout

    def down(self) -> None:
        """Kill whatever still runs in the namespaces and delete them (idempotent)."""
        errors = []
        for name in reversed(self.created):
            try:
                remove_namespace(name)
            except NetnsError as exc:
                errors.append(str(exc))
        self.created = []
        if errors:
            raise NetnsError("; ".join(errors))

    # ---- the orchestrator's DDS side ---------------------------------------------------------
    @contextlib.contextmanager
    def dds_side(self, role: str = "shore") -> Iterator[None]:
        """Move the calling thread into ``role``'s namespace (threads it starts follow) with the
        namespace environment; back to the original namespace and environment on exit.

        Call before any DDS participant of this process exists (the Fast DDS profile is read once)."""
        libc = ctypes.CDLL(None, use_errno=True)
        orig = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
        target = os.open(str(NETNS_DIR / self.ns(role)), os.O_RDONLY)
        saved = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS",
                                                 "FASTDDS_BUILTIN_TRANSPORTS", "FASTRTPS_DEFAULT_PROFILES_FILE",
                                                 "RMW_FASTRTPS_USE_QOS_FROM_XML")}
        try:
            if libc.setns(target, _CLONE_NEWNET) != 0:
                err = ctypes.get_errno()
                raise NetnsError(f"setns into {self.ns(role)} failed: {os.strerror(err)}")
            if os.stat("/proc/thread-self/ns/net").st_ino != os.fstat(target).st_ino:
                raise NetnsError(f"setns into {self.ns(role)} did not take effect")
            # only now, inside the namespace, may discovery leave localhost
            for k in saved:
                os.environ.pop(k, None)
            os.environ.update({k: v for k, v in self.child_env({}).items()})
            yield
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
            if libc.setns(orig, _CLONE_NEWNET) != 0:  # pragma: no cover - the original ns always exists
                log.error("could not return to the original network namespace: %s", os.strerror(ctypes.get_errno()))
            os.close(orig)
            os.close(target)

    # ---- evidence ------------------------------------------------------------------------------
    def port_counters(self) -> dict[str, dict[str, int]]:
        """Per bridge port (``p-<host>``): rx/tx packets and bytes as the bridge sees them."""
        p = _sh(["ip", "-n", self.bridge_ns, "-s", "-j", "link", "show", "master", "br0"], check=False)
        out: dict[str, dict[str, int]] = {}
        if p.returncode != 0:
            return out
        for e in json.loads(p.stdout or "[]"):
            s = e.get("stats64", {})
            out[e["ifname"]] = {"rx_packets": s.get("rx", {}).get("packets", 0),
                                "tx_packets": s.get("tx", {}).get("packets", 0),
                                "rx_bytes": s.get("rx", {}).get("bytes", 0),
                                "tx_bytes": s.get("tx", {}).get("bytes", 0)}
        return out

    def rule_counters(self) -> dict[str, int]:
        """Packets per nftables rule comment (``loss v1->v2``, ``pass v1->v2``, ``cut ...``)."""
        p = _sh(["ip", "netns", "exec", self.bridge_ns, "nft", "-j", "list", "table", "bridge", "usvf"], check=False)
        out: dict[str, int] = {}
        if p.returncode != 0:
            return out
        for item in json.loads(p.stdout).get("nftables", []):
            rule = item.get("rule")
            if not rule:
                continue
            pk = next((x["counter"]["packets"] for x in rule.get("expr", []) if "counter" in x), 0)
            out[rule.get("comment", f"handle {rule.get('handle')}")] = int(pk)
        return out

    def report(self) -> dict:
        """What run.json records: topology, impairment, bridge port and rule counters."""
        rules = self.rule_counters()
        dropped = sum(v for k, v in rules.items() if k.startswith(("loss", "cut")))
        passed = sum(v for k, v in rules.items() if k.startswith("pass"))
        data = sum(v for k, v in rules.items() if k.startswith("data"))
        return {**self.describe(), "bridge_ports": self.port_counters(), "rules": rules,
                "vessel_to_vessel_frames": {
                    "passed": passed, "dropped": dropped, "data_passed": data,
                    # of the frames the loss rules could hit (DDS data, odd ports; cuts drop every frame)
                    "drop_fraction": dropped / (data + dropped) if data + dropped else None}}

    def describe(self) -> dict:
        return {"owner_pid": self.owner, "namespaces": {r: self.ns(r) for r in ("br", *self.hosts)},
                "addresses": dict(self.hosts), "profile": str(self.profile) if self.profile else None,
                "loss_default": self.imp.loss,
                "loss_links": {f"{a}->{b}": v for (a, b), v in sorted(self.imp.links.items())}}


def hosts_for_run(sc: object, out: Path, *, isolation: str, net_loss: float | None, mode: str = "lockstep"
                  ) -> tuple["NetnsHosts | None", str | None]:
    """The NetnsHosts of ``usvf run --hosts netns`` (checked before anything starts), or the problem.

    ``net_loss``: percent of vessel-to-vessel frames dropped (``--net-loss``), else ``comms.loss``."""
    if isolation == "single":
        return None, ("--hosts netns needs one process per host: --isolation vessel or process "
                      "(single puts the plant and every vessel in one process)")
    if net_loss is not None and not 0.0 <= net_loss <= 100.0:
        return None, f"--net-loss must be a percentage in [0, 100], got {net_loss!r}"
    missing = requirements_missing(need_nft=True)
    if missing:
        return None, "--hosts netns needs " + "; ".join(missing)
    imp = Impairment.from_comms(getattr(sc, "comms", None), sc.N,  # type: ignore[attr-defined]
                                None if net_loss is None else net_loss / 100.0)
    return NetnsHosts(sc.N, impairment=imp, workdir=Path(out) / "netns", mode=mode), None  # type: ignore[attr-defined]
