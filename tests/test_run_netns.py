"""`usvf run --hosts netns`: the fleet over a virtual network (spec §16.5), as root.

One network namespace per vessel, the plant and the shore station (orchestrator: monitor and
recorder) on a bridge in a namespace of its own. The tests check the data really crosses the bridge
(its port counters), that nothing reaches an interface outside (a counting nftables table in the
test's own namespace sees none of the run's addresses or DDS ports), loss on the wire with RELIABLE
broadcasts keeps lockstep bit-identical to the batch simulator, and that every namespace is gone
after every exit path (done, child killed, SIGINT, SIGKILL of usvf run + `usvf clean`).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from system_runs import children, usvf, wait_stepping  # noqa: E402

from usv_core.scenario import LinkCfg, OutageCfg, load_scenario  # noqa: E402
from usv_sim.batch import simulate  # noqa: E402
from usv_tools import netns  # noqa: E402
from usv_tools.bag import BagReader  # noqa: E402
from usv_tools.rundecode import read_run_record  # noqa: E402
from usv_tools.topics import EVENTS_TOPIC  # noqa: E402

VENV_BIN = Path(sys.executable).parent
SHORT = ["sim.T=2.0", "metrics.ss_window=1.0"]
#: Inside the run's namespaces any domain is safe; 230 puts every DDS port at >= 64900, outside
#: this machine's ephemeral range (32768-60999) and every other session's domains (0-101).
NETNS_DOMAIN = 230
WATCH_PORTS = "64900-65535"

needs_root = pytest.mark.skipif(bool(netns.requirements_missing(need_nft=True)),
                                reason="needs root, ip and nft: " + "; ".join(netns.requirements_missing(need_nft=True)))


def _sets(extra: list[str] = ()) -> list[str]:
    out: list[str] = []
    for s in [*SHORT, *extra]:
        out += ["--set", s]
    return out


def _owned(pid: int) -> list[str]:
    return [n for n in netns.list_namespaces() if netns.owner_of(n) == pid]


class Runs:
    """Every `usvf run` a test starts; on teardown, whatever they left is removed (even on failure)."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, args: list[str], env: dict) -> subprocess.Popen:
        p = usvf(args, env)
        self.procs.append(p)
        return p

    def close(self) -> list[str]:
        left = []
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait(30)
            for n in _owned(p.pid):
                left.append(n)
                netns.remove_namespace(n)
        return left


@pytest.fixture
def runs():
    r = Runs()
    try:
        yield r
    finally:
        r.close()


@pytest.fixture
def leak_watch():
    """A table in this (the test's) namespace counting any packet of the run: addresses 10.77/16 or
    UDP ports of domain 230. Yields a function returning the packet count; removed afterwards."""
    table = f"usvf-{os.getpid()}-watch"
    rules = f"""table inet {table} {{
  chain out {{ type filter hook output priority -300; policy accept;
    ip daddr 10.77.0.0/16 counter
    ip saddr 10.77.0.0/16 counter
    udp dport {WATCH_PORTS} counter
    udp sport {WATCH_PORTS} counter
  }}
  chain in {{ type filter hook prerouting priority -300; policy accept;
    ip daddr 10.77.0.0/16 counter
    ip saddr 10.77.0.0/16 counter
    udp dport {WATCH_PORTS} counter
    udp sport {WATCH_PORTS} counter
  }}
}}
"""
    subprocess.run(["nft", "-f", "-"], input=rules, text=True, check=True)

    def packets() -> int:
        js = json.loads(subprocess.run(["nft", "-j", "list", "table", "inet", table], capture_output=True,
                                       text=True, check=True).stdout)
        return sum(x["counter"]["packets"] for item in js["nftables"] if "rule" in item
                   for x in item["rule"]["expr"] if "counter" in x)
    try:
        yield packets
    finally:
        subprocess.run(["nft", "delete", "table", "inet", table], check=False)


@pytest.fixture(scope="module")
def short():
    sc = load_scenario("default", SHORT)
    return sc, simulate(sc)


def test_nft_ruleset_counts_every_vessel_link_and_drops_only_there():
    imp = netns.Impairment(loss=0.1, links={(1, 2): 0.5})
    text = netns.nft_ruleset(3, imp, cuts=[(3, 1)])
    assert text.count("pass v") == 5 and text.count("data v") == 5 and 'iifname "p-v3" oifname "p-v1" counter drop' in text
    assert "mod 1000000 < 500000" in text and text.count("mod 1000000 < 100000") == 4
    assert "plant" not in text and "shore" not in text  # sensing and shore links stay clean


def test_nft_ruleset_of_total_loss_is_valid():
    """comms.loss = 1 (the §16.4 total-loss case): every data datagram dropped by a plain rule (numgen's range is
    0..999999, so "< 1000000" was rejected by nft and the run could not start); nft itself checks the table."""
    text = netns.nft_ruleset(3, netns.Impairment(loss=1.0, links={(1, 2): 0.9999999}))
    assert text.count("counter drop comment \"loss v") == 6 and "< 999999" in text and "< 1000000" not in text
    if not netns.requirements_missing(need_nft=True):
        r = subprocess.run(["unshare", "-n", "nft", "-c", "-f", "-"], input=text, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr


def _others_can_reach(path: Path) -> bool:
    """Every directory above ``path`` lets other users through (o+x): uid 65534 can run what is there."""
    return all(os.stat(p).st_mode & 0o001 for p in path.resolve().parents)


@pytest.mark.skipif(os.geteuid() != 0, reason="drops root privileges itself")
@pytest.mark.skipif(not _others_can_reach(VENV_BIN / "usvf"),
                    reason=f"a directory above {VENV_BIN} is closed to other users (e.g. a mktemp -d checkout, "
                           "mode 0700): uid 65534 cannot run usvf")
def test_without_root_the_error_names_what_is_missing(tmp_path):
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "HOME": str(tmp_path)}
    out = tmp_path / "run"
    r = subprocess.run(["setpriv", "--reuid", "65534", "--regid", "65534", "--clear-groups",
                        str(VENV_BIN / "usvf"), "run", "default", "--hosts", "netns", "--out", str(out)],
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "--hosts netns needs root privileges" in r.stderr and "effective uid is 65534" in r.stderr
    assert not out.exists()


@needs_root
@pytest.mark.slow
def test_lockstep_over_lossy_network_equals_sim(short, tmp_path, ros_env, runs, leak_watch):
    """10 % of the vessel-to-vessel frames dropped on the bridge; RELIABLE repairs: bitwise usvf sim."""
    sc, rec = short
    out = tmp_path / "run"
    proc = runs.start(["run", "default", *_sets(), "--out", str(out), "--no-figures", "--isolation", "vessel",
                       "--hosts", "netns", "--net-loss", "10", "--domain-id", str(NETNS_DOMAIN)], ros_env)
    wait_stepping(out, proc, timeout=120)
    # while it runs: every host has its own namespace and none has a route out
    names = _owned(proc.pid)
    assert sorted(names) == sorted(netns.ns_name(proc.pid, r) for r in
                                   ["br", "shore", "plant", *(f"v{i}" for i in range(1, sc.N + 1))])
    for r in ("shore", "plant", "v1"):
        ns = netns.ns_name(proc.pid, r)
        routes = subprocess.run(["ip", "-n", ns, "route"], capture_output=True, text=True).stdout
        assert "default" not in routes, routes
        get = subprocess.run(["ip", "-n", ns, "route", "get", "1.1.1.1"], capture_output=True, text=True)
        assert get.returncode != 0 and "unreachable" in get.stderr
        links = subprocess.run(["ip", "-n", ns, "-o", "link"], capture_output=True, text=True).stdout
        assert {ln.split(":")[1].strip().split("@")[0] for ln in links.splitlines()} == {"lo", "eth0"}
    stdout, stderr = proc.communicate(timeout=400)
    assert proc.returncode == 0, stdout + stderr
    assert _owned(proc.pid) == []  # everything removed on a normal exit

    got, _ = read_run_record(out / "bag")
    assert np.array_equal(got.X, rec.X) and np.array_equal(got.n_u, rec.n_u)

    net = json.loads((out / "run.json").read_text())["network"]
    ports = net["bridge_ports"]
    assert set(ports) == {"p-shore", "p-plant", *(f"p-v{i}" for i in range(1, sc.N + 1))}
    # the data crossed the bridge: every host sent and received frames through its port
    for name, c in ports.items():
        assert c["rx_packets"] > 100 and c["tx_packets"] > 100, (name, c)
    frames = net["vessel_to_vessel_frames"]
    assert frames["dropped"] > 0 and 0.05 < frames["drop_fraction"] < 0.15, frames
    assert leak_watch() == 0  # no interface outside the run's namespaces saw one of its packets


@needs_root
@pytest.mark.slow
def test_realtime_over_network_and_child_death_cleans_up(tmp_path, ros_env, runs):
    out = tmp_path / "rt"
    proc = runs.start(["run", "default", "--set", "sim.T=4.0", "--set", "metrics.ss_window=1.0", "--out", str(out),
                       "--no-figures", "--isolation", "process", "--mode", "realtime", "--hosts", "netns",
                       "--domain-id", str(NETNS_DOMAIN),
                       # about the network and the clean-up, not realtime health (a busy machine stalls nodes)
                       "--max-missed-fraction", "1", "--stale", "100000"], ros_env)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stdout + stderr
    assert _owned(proc.pid) == []
    s = json.loads((out / "run.json").read_text())
    assert s["steps_done"] == 400
    for name, c in s["network"]["bridge_ports"].items():
        assert c["rx_packets"] > 100 and c["tx_packets"] > 100, (name, c)
    rec, _ = read_run_record(out / "bag")
    assert rec.K > 300  # the shore station recorded the plant's states over the network

    # a vessel host killed in the middle of a lockstep run: failure exit, nothing left
    out = tmp_path / "killed"
    proc = runs.start(["run", "default", "--set", "sim.T=60.0", "--set", "metrics.ss_window=1.0", "--out", str(out),
                       "--no-figures", "--isolation", "vessel", "--hosts", "netns", "--step-timeout", "60",
                       "--domain-id", str(NETNS_DOMAIN)], ros_env)
    wait_stepping(out, proc, timeout=120)
    time.sleep(1.0)
    victim = next(c for c in children(out) if c["name"] == "usv3_host")
    os.kill(victim["pid"], signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, stdout + stderr
    assert "vessel host of usv3" in stderr and "SIGKILL" in stderr
    assert _owned(proc.pid) == []


@needs_root
@pytest.mark.slow
def test_sigint_and_sigkill_leave_nothing(tmp_path, ros_env, runs):
    args = ["run", "default", "--set", "sim.T=60.0", "--set", "metrics.ss_window=1.0", "--no-figures",
            "--isolation", "vessel", "--hosts", "netns", "--domain-id", str(NETNS_DOMAIN)]
    out = tmp_path / "int"
    proc = runs.start([*args, "--out", str(out)], ros_env)
    wait_stepping(out, proc, timeout=120)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stdout + stderr
    assert _owned(proc.pid) == []

    out = tmp_path / "kill"
    proc = runs.start([*args, "--out", str(out)], ros_env)
    wait_stepping(out, proc, timeout=120)
    kids = children(out)
    proc.kill()
    proc.wait(30)
    left = _owned(proc.pid)
    assert len(left) == 5 + 3  # SIGKILL: nothing could clean up
    t_end = time.monotonic() + 30  # the children die with their parent (PR_SET_PDEATHSIG)
    while any(netns.owner_alive(c["pid"]) for c in kids) and time.monotonic() < t_end:
        time.sleep(0.2)
    r = subprocess.run([str(VENV_BIN / "usvf"), "clean"], env=ros_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert all(f"removed network namespace {n}" in r.stdout for n in left), r.stdout
    assert _owned(proc.pid) == []
    assert not any(netns.owner_alive(c["pid"]) for c in kids)


@needs_root
@pytest.mark.slow
def test_killed_guidance_is_respawned_with_events(tmp_path, ros_env, runs):
    """--kill usv4_guidance@1.5 --respawn (realtime, over the network): the run goes on to its end,
    the bag holds the WARN events of the death and of the restart, run.json the respawn log."""
    out = tmp_path / "respawn"
    # 20 s: room for the restart and the rejoin judgement even on a machine kept at 100 %, where the
    # kill comes a little late (the monitor hears /clock best effort, polled every 0.2 s)
    proc = runs.start(["run", "default", "--set", "sim.T=20.0", "--set", "metrics.ss_window=1.0", "--out", str(out),
                       "--no-figures", "--isolation", "process", "--mode", "realtime", "--hosts", "netns",
                       "--domain-id", str(NETNS_DOMAIN), "--kill", "usv4_guidance@1.5", "--respawn",
                       "--respawn-delay", "0.5", "--respawn-limit", "1",
                       # stalled: silent for 0.8 s (the restart alone takes longer: death seen at the next
                       # poll, 0.5 s delay, a new Python process); deadlines not judged (a busy machine)
                       "--stale", "80", "--max-missed-fraction", "1"], ros_env)
    stdout, stderr = proc.communicate(timeout=300)
    # the killed node was silent until its restart: the run is complete but degraded (exit 5), and
    # the stall names that node (realtime health, issue 8); on a busy machine others may stall too
    assert proc.returncode == 5, stdout + stderr
    degraded = next(ln for ln in stderr.splitlines() if "realtime run degraded: stalled node(s): " in ln)
    assert "/usv4/guidance_node (silent up to " in degraded, stderr
    assert _owned(proc.pid) == []
    s = json.loads((out / "run.json").read_text())
    stalled = s["realtime_health"]["stalled"]
    assert "/usv4/guidance_node" in stalled and stalled["/usv4/guidance_node"] > 0.8, s["realtime_health"]
    texts = [e["text"] for e in s["respawn"]]
    assert len(texts) == 2 and "died (killed by SIGKILL)" in texts[0] and "restarted" in texts[1], texts
    assert s["processes"]["usv4_guidance"]["exit"] in ("exit code 0", "still running")
    # the rejoin verdict is added to the same run.json (its exit code kept)
    rj = s["rejoin"]
    assert s["exit_code"] == 5 and [v["vessel"] for v in rj["vessels"]] == [4] and rj["R_lo"] == 5.0
    assert rj["record_ends_s"] == 20.0 and (rj["judged"] or rj["vessels"][0]["back_in_slot_after_s"] is None)
    assert "vessel 4 restarted at t = " in stderr
    log4 = (out / "logs" / "usv4_guidance.log").read_text()
    assert log4.count("$ ip netns exec") == 2  # the same command line, started twice

    r = BagReader(out / "bag")
    evs = [r.decode(tn, data) for _, tn, _, data in r.messages([EVENTS_TOPIC])]
    warn = [e for e in evs if e.level == 1 and e.node == "/usvf_run"]
    assert [e.vessel_id for e in warn] == [4, 4] and "died" in warn[0].text and "restarted" in warn[1].text
    assert 150 <= warn[0].k < 2000  # killed at sim time 1.5 s (k = 150) as the monitor heard it: never early


def test_kill_and_respawn_options_are_checked(tmp_path, ros_env):
    base = [str(VENV_BIN / "usvf"), "run", "default", "--out", str(tmp_path / "x")]
    for extra, msg in ((["--respawn"], "need --mode realtime"),
                       (["--mode", "realtime", "--kill", "usv9_guidance@3"], "no process 'usv9_guidance'"),
                       (["--mode", "realtime", "--kill", "usv4_guidance"], "expected CHILD@T"),
                       (["--mode", "realtime", "--isolation", "vessel", "--kill", "usv4_guidance@3"], "usv4_host"),
                       (["--mode", "realtime", "--respawn", "--respawn-limit", "0"], "--respawn-limit >= 1")):
        r = subprocess.run(base + extra, env=ros_env, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and msg in r.stderr, (extra, r.stderr)
    assert not (tmp_path / "x").exists()


def test_impairment_from_comms_section():
    sc = load_scenario("default", [*SHORT, "comms.loss=0.2"])
    imp = netns.Impairment.from_comms(sc.comms, sc.N)
    assert imp.loss == 0.2 and imp.outages == ()
    assert netns.Impairment.from_comms(sc.comms, sc.N, 0.05).loss == 0.05  # --net-loss replaces it
    comms = replace(sc.comms, links=(LinkCfg(src=1, dst=2, loss=0.5),),
                    outages=(OutageCfg(t0=1.0, t1=2.0, vessels=(3,)), OutageCfg(t0=1.5, t1=3.0, links=((1, 2),))))
    imp = netns.Impairment.from_comms(comms, sc.N)
    assert imp.loss_of(1, 2) == 0.5 and imp.loss_of(2, 1) == 0.2
    assert imp.cuts_at(0.99) == frozenset()
    assert imp.cuts_at(1.0) == {(3, w) for w in (1, 2, 4, 5)} | {(w, 3) for w in (1, 2, 4, 5)}
    assert imp.cuts_at(1.7) == imp.cuts_at(1.0) | {(1, 2)} and imp.cuts_at(2.0) == {(1, 2)}


@needs_root
@pytest.mark.slow
def test_lockstep_comms_loss_on_wire_and_model_equals_sim(tmp_path, ros_env, runs):
    """comms.loss = 0.1: the bridge drops 10 % of the vessel frames (DDS repairs them) and the receivers'
    model of §16.1 drops 10 % of the broadcasts: the run equals usvf sim of the same scenario bit for bit."""
    extra = ["comms.loss=0.1", "comms.seed=2"]
    sc = load_scenario("default", [*SHORT, *extra])
    rec = simulate(sc)
    out = tmp_path / "run"
    proc = runs.start(["run", "default", *_sets(extra), "--out", str(out), "--no-figures", "--isolation", "vessel",
                       "--hosts", "netns", "--domain-id", str(NETNS_DOMAIN)], ros_env)
    stdout, stderr = proc.communicate(timeout=400)
    assert proc.returncode == 0, stdout + stderr
    assert _owned(proc.pid) == []
    got, _ = read_run_record(out / "bag")
    assert np.array_equal(got.X, rec.X) and np.array_equal(got.n_u, rec.n_u)
    frames = json.loads((out / "run.json").read_text())["network"]["vessel_to_vessel_frames"]
    assert 0.05 < frames["drop_fraction"] < 0.15, frames


@needs_root
@pytest.mark.slow
def test_best_effort_radio_lets_loss_reach_the_law(tmp_path, ros_env, runs):
    """--radio best-effort --net-loss 90 (realtime): broadcasts are lost for good, so the guidance nodes
    report neighbours going from fresh to stale (WARN RunEvents of §16.2: 20 broadcasts in a row lost, about
    12 % of the 0.2 s windows); lockstep refuses best-effort."""
    r = subprocess.run([str(VENV_BIN / "usvf"), "run", "default", "--radio", "best-effort", "--out", str(tmp_path / "x")],
                       env=ros_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--radio best-effort needs --mode realtime" in r.stderr
    out = tmp_path / "be"
    proc = runs.start(["run", "default", "--set", "sim.T=5.0", "--set", "metrics.ss_window=1.0", "--set", "comms.seed=1",
                       "--out", str(out), "--no-figures", "--isolation", "process", "--mode", "realtime",
                       "--hosts", "netns", "--domain-id", str(NETNS_DOMAIN), "--radio", "best-effort",
                       "--net-loss", "90",
                       # what is tested is the loss reaching the law, not the deadlines (load-tolerant)
                       "--max-missed-fraction", "1", "--stale", "100000"], ros_env)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stdout + stderr
    assert _owned(proc.pid) == []
    assert "radio: best_effort" in (out / "params" / "usv2_guidance.yaml").read_text()
    frames = json.loads((out / "run.json").read_text())["network"]["vessel_to_vessel_frames"]
    assert 0.85 < frames["drop_fraction"] < 0.95, frames
    r = BagReader(out / "bag")
    evs = [r.decode(tn, data) for _, tn, _, data in r.messages([EVENTS_TOPIC])]
    stale = [e for e in evs if e.level == 1 and e.node.endswith("guidance_node") and "fresh -> stale" in e.text]
    assert stale, [e.text for e in evs]
