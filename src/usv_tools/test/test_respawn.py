"""usv_tools.respawn: kill schedule, restart policy (delay, limit) and the events it reports."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from usv_tools.respawn import KillAt, RespawnPolicy, Supervisor, parse_kill, vessel_of


def _child(name: str, rc: int = -9) -> SimpleNamespace:
    return SimpleNamespace(name=name, label=f"label of {name}", returncode=rc, proc=SimpleNamespace(pid=4242))


def test_parse_kill_and_vessel_of():
    assert parse_kill("usv4_guidance@100") == KillAt("usv4_guidance", 100.0)
    assert parse_kill("usv12_host@0.5") == KillAt("usv12_host", 0.5)
    for bad in ("usv4_guidance", "plant@3", "usv4_guidance@-1", "usv4_guidance@x", "usv4_guidance@nan"):
        with pytest.raises(ValueError, match="CHILD@T"):
            parse_kill(bad)
    assert vessel_of("usv3_controller") == 3 and vessel_of("plant") is None and vessel_of("single_host") is None


def test_kills_fire_once_when_sim_time_comes():
    sup = Supervisor(None, [KillAt("usv4_guidance", 1.0), KillAt("usv2_host", 2.0)])
    assert sup.due_kills(0.99) == []
    assert sup.due_kills(1.5) == [KillAt("usv4_guidance", 1.0)]
    assert sup.due_kills(5.0) == [KillAt("usv2_host", 2.0)] and sup.due_kills(9.0) == []


def test_restart_after_delay_up_to_the_limit_with_events():
    events = []
    sup = Supervisor(RespawnPolicy(delay_s=0.05, limit=2), publish=lambda v, k, t: events.append((v, k, t)))
    c = _child("usv4_guidance")
    assert sup.on_death(c, 100, "killed by SIGKILL")
    assert sup.due_restarts() == []  # not before the delay
    time.sleep(0.06)
    assert sup.due_restarts() == ["usv4_guidance"] and sup.due_restarts() == []
    sup.restarted(c, 110)
    assert sup.on_death(c, 200, "killed by SIGKILL")
    time.sleep(0.06)
    assert sup.due_restarts() == ["usv4_guidance"]
    assert not sup.on_death(c, 300, "killed by SIGKILL")  # limit 2 reached: a failure of the run
    assert [e[0] for e in events] == [4, 4, 4, 4]
    assert "restart 1 of 2 in 0.05 s" in events[0][2] and "restarted (restart 1" in events[1][2]
    assert "restart limit 2 reached" in events[3][2] and events[3][1] == 300
    assert [e["k"] for e in sup.log] == [100, 110, 200, 300]


def test_no_restart_for_the_plant_a_clean_exit_or_without_policy():
    sup = Supervisor(RespawnPolicy())
    assert not sup.on_death(_child("plant"), 5, "exit code 1")
    assert not sup.on_death(_child("usv1_controller", rc=0), 5, "exit code 0")  # it saw DONE
    assert not Supervisor(None).on_death(_child("usv1_controller"), 5, "killed")


def test_rejoin_verdict_judges_pairs_and_the_slot_after_the_restart():
    """The respawn criteria of issue 9 on a real simulated record: a vessel already in its slot is
    back at once (PASS); pushed 3 m off its slot for 50 s after the restart it is not back within
    40 s (FAIL); a record that ends too early is not judged; no restart, no verdict."""
    import copy

    import numpy as np

    from usv_core.scenario import load_scenario
    from usv_sim.batch import simulate
    from usv_tools.respawn import rejoin_verdict

    sc = load_scenario("default", ["sim.T=90.0", "metrics.ss_window=30.0"])
    rec = simulate(sc)
    k_r = round(30.0 / sc.sim.dt_ctrl)
    log = [{"child": "usv4_guidance", "vessel": 4, "k": k_r - 100, "what": "died", "text": "died"},
           {"child": "usv4_guidance", "vessel": 4, "k": k_r, "what": "restarted", "text": "restarted"}]
    assert rejoin_verdict(rec, sc, log[:1]) is None
    ok = rejoin_verdict(rec, sc, log)
    err4 = np.linalg.norm(rec.X[:, 3, :2] - rec.p0 - rec.pd[:, 3], axis=1)
    first_ok = next(k for k in range(k_r, len(err4)) if (err4[k:k + 501] < 0.5).all())
    assert ok["vessels"][0]["back_in_slot_after_s"] == round((first_ok - k_r) * sc.sim.dt_ctrl, 3)
    assert ok["pass"] and ok["judged"] and ok["pairs_pass"] and ok["min_pair_distance"] > sc.apf.R_lo

    off = copy.deepcopy(rec)
    k_end = k_r + round(50.0 / sc.sim.dt_ctrl)
    off.X[k_r:k_end, 3, 1] += 3.0  # 3 m off its slot until 50 s after the restart
    bad = rejoin_verdict(off, sc, log)
    v = bad["vessels"][0]
    assert not bad["pass"] and bad["judged"] and v["back_in_slot_after_s"] >= 50.0 - 1e-9

    short = copy.deepcopy(off)
    for name in ("t", "X", "p0", "pd"):
        setattr(short, name, getattr(off, name)[:k_r + round(20.0 / sc.sim.dt_ctrl)])
    cut = rejoin_verdict(short, sc, log)
    assert not cut["judged"] and not cut["pass"] and cut["vessels"][0]["back_in_slot_after_s"] is None
