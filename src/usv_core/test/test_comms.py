"""Spec §16.1: the link model (SplitMix64 counter draws, loss rates, delays with FIFO, outages, node faults)."""

from __future__ import annotations

import math

import pytest

from usv_core.comms import LinkModel, mix, steps_ceil, steps_floor, uniform
from usv_core.scenario import CommsCfg, LinkCfg, NodeFaultCfg, OutageCfg, ScenarioError, load_scenario


def test_mix_is_splitmix64() -> None:
    # SplitMix64 reference: state 0 -> first output 0xE220A8397B1DCDAF, second 0x6E789E6AA1B965F4
    assert mix(0) == 0xE220A8397B1DCDAF
    assert mix(0x9E3779B97F4A7C15) == 0x6E789E6AA1B965F4


def test_uniform_formula_and_range() -> None:
    h = mix(mix(mix(mix(mix(7) ^ 2) ^ 3) ^ 1234) ^ 1)
    assert uniform(7, 2, 3, 1234, 1) == (h >> 11) * 2.0 ** -53
    us = [uniform(1, 1, 2, k, 0) for k in range(2000)]
    assert all(0.0 <= u < 1.0 for u in us)
    # counter-based: the same arguments give the same draw, in any order of calls
    assert [uniform(1, 1, 2, k, 0) for k in reversed(range(2000))][::-1] == us
    assert uniform(1, 1, 2, 5, 0) != uniform(1, 2, 1, 5, 0) != uniform(2, 1, 2, 5, 0)


def test_step_rounding() -> None:
    assert steps_ceil(0.05, 0.01) == 5
    assert steps_ceil(60.0, 0.01) == 6000
    assert steps_ceil(0.051, 0.01) == 6
    assert steps_floor(0.2, 0.01) == 20
    assert steps_floor(1.0, 0.01) == 100


@pytest.mark.parametrize("p", [0.1, 0.3, 0.5])
def test_loss_rate_within_binomial_bounds(p: float) -> None:
    m = LinkModel(CommsCfg(seed=3, loss=p), n=5, dt=0.01)
    n_draws = 0
    lost = 0
    for j, i in ((1, 2), (1, 3), (2, 4), (4, 2), (3, 5)):
        r = m.receiver(j, i)
        for k in range(4000):
            lost += r.dropped(k)
            n_draws += 1
    mean = n_draws * p
    sd = math.sqrt(n_draws * p * (1 - p))
    assert abs(lost - mean) < 5 * sd


def test_loss_extremes_and_per_link_override() -> None:
    cfg = CommsCfg(loss=0.0, links=(LinkCfg(src=1, dst=2, loss=1.0),))
    m = LinkModel(cfg, n=3, dt=0.01)
    assert all(m.receiver(1, 2).dropped(k) for k in range(100))
    assert not any(m.receiver(2, 1).dropped(k) for k in range(100))


def test_fixed_delay_newest_usable() -> None:
    m = LinkModel(CommsCfg(delay=0.05), n=2, dt=0.01)
    r = m.receiver(1, 2)
    got = []
    for k in range(20):
        r.offer(k, k)
        got.append(r.take(k))
    assert got[:5] == [None] * 5
    assert got[5:] == list(range(0, 15))


def test_jitter_fifo_and_bounds() -> None:
    m = LinkModel(CommsCfg(seed=9, delay=0.2, jitter=0.05), n=2, dt=0.01)
    r = m.receiver(1, 2)
    ms = [r.delay_steps(k) for k in range(3000)]
    assert min(ms) >= 20 and max(ms) <= 25 and len(set(ms)) > 3
    out = []
    for k in range(3000):
        r.offer(k, k)
        out.append(r.take(k))
    heard = [x for x in out if x is not None]
    assert heard == sorted(heard)  # order preserved (FIFO)
    for k, x in enumerate(out):
        if x is not None:
            assert k - x >= 20  # never earlier than the fixed delay


def test_outage_and_node_fault_step_ranges() -> None:
    cfg = CommsCfg(outages=(OutageCfg(t0=0.6, t1=0.7, vessels=(3,)), OutageCfg(t0=0.2, t1=0.3, links=((1, 2),))),
                   node_faults=(NodeFaultCfg(t0=1.0, t1=1.05, vessel=4, node="guidance"),))
    m = LinkModel(cfg, n=4, dt=0.01)
    cut = [k for k in range(200) if m.receiver(3, 1).dropped(k)]
    assert cut == list(range(60, 70))
    assert [k for k in range(200) if m.receiver(1, 3).dropped(k)] == list(range(60, 70))
    assert [k for k in range(200) if m.receiver(1, 2).dropped(k)] == list(range(20, 30))
    assert not any(m.receiver(2, 1).dropped(k) for k in range(200))
    assert [k for k in range(200) if m.receiver(4, 2).dropped(k)] == list(range(100, 105))
    assert m.node_down(4, "guidance", 100) and not m.node_down(4, "guidance", 105)
    assert not m.node_down(4, "controller", 100)


def test_draws_independent_of_who_asks() -> None:
    """Receivers built separately (another process, another isolation) give the same deliveries."""
    cfg = CommsCfg(seed=5, loss=0.3, delay=0.03, jitter=0.02)
    a = LinkModel(cfg, n=5, dt=0.01).receiver(2, 4)
    b = LinkModel(cfg, n=5, dt=0.01).receiver(2, 4)
    ra, rb = [], []
    for k in range(500):
        a.offer(k, k)
        ra.append(a.take(k))
    for k in range(500):
        b.offer(k, k)
        rb.append(b.take(k))
    assert ra == rb


@pytest.mark.parametrize(("override", "key", "text"), [
    ("comms.bogus=1", "comms.bogus", "unknown key"),
    ("comms.loss=1.5", "comms.loss", "in [0, 1]"),
    ("comms.links=[{from: 1, to: 2, loss: -0.1}]", "comms.links[0].loss", "in [0, 1]"),
    ("comms.delay=-0.1", "comms.delay", ">= 0"),
    ("comms.jitter=-1", "comms.jitter", ">= 0"),
    ("comms.outages=[{t0: 60, t1: 70, vessels: [6]}]", "comms.outages[0].vessels[0]", "1..5"),
    ("comms.outages=[{t0: 60, t1: 70, links: [[1, 9]]}]", "comms.outages[0].links[0][1]", "1..5"),
    ("comms.outages=[{t0: 70, t1: 70, vessels: [3]}]", "comms.outages[0].t1", "must be > t0"),
    ("comms.node_faults=[{t0: 10, t1: 5, vessel: 4, node: guidance}]", "comms.node_faults[0].t1", "must be > t0"),
    ("comms.node_faults=[{t0: 1, t1: 5, vessel: 4, node: radio}]", "comms.node_faults[0].node", "'guidance'"),
    ("comms.lost_after=0.1", "comms.lost_after", ">= 0.2"),
])
def test_bad_comms_is_a_scenario_error(override: str, key: str, text: str) -> None:
    with pytest.raises(ScenarioError) as ei:
        load_scenario("default", [override])
    assert ei.value.key == key
    assert text in ei.value.message
    assert ei.value.source in ("default.yaml", "<override>")  # an unknown key is caught by the override layer


def test_bad_comms_in_usvf_validate(tmp_path, capsys) -> None:
    from usv_core.scenario import load_raw
    import yaml
    from usv_tools.cli import main
    raw = load_raw("default")
    raw["comms"] = {"loss": 0.1, "outages": [{"t0": 60.0, "t1": 50.0, "vessels": [3]}]}
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(raw))
    assert main(["validate", str(f)]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "comms.outages[0].t1" in err and "must be > t0" in err
    raw["comms"] = {"loss": 0.1, "outages": [{"t0": 60.0, "t1": 70.0, "vessels": [3]}]}
    f.write_text(yaml.safe_dump(raw))
    assert main(["validate", str(f)]) == 0


def test_comms_roundtrip_and_absent() -> None:
    from usv_core.scenario import scenario_from_dict, scenario_to_dict
    sc = load_scenario("default", ["comms.loss=0.2", "comms.links=[{from: 1, to: 2, delay: 0.05}]",
                                   "comms.outages=[{t0: 1, t1: 2, vessels: [3], links: [[1, 2]]}]",
                                   "comms.node_faults=[{t0: 1, t1: 2, vessel: 4, node: controller}]"])
    assert scenario_from_dict(scenario_to_dict(sc)) == sc
    assert load_scenario("default").comms is None
    assert "comms" not in scenario_to_dict(load_scenario("default"))


def test_planned_drops_and_delays_are_the_scalar_formula() -> None:
    """The receiver's block plan (uniform_block, numpy uint64) gives exactly §16.1's scalar U_c: every drop is
    U_0 < loss (or a cut) and every m_k is ceil((delay + U_1 jitter)/dt - 1e-9), across block edges."""
    from usv_core.comms import PLAN_BLOCK, link_key, uniform_block
    for seed, j, i in ((0, 1, 2), (7, 3, 1), (2 ** 64 - 1, 5, 4)):
        key = link_key(seed, j, i)
        for c in (0, 1):
            got = uniform_block(key, 3 * PLAN_BLOCK - 5, 10, c).tolist()
            assert got == [uniform(seed, j, i, k, c) for k in range(3 * PLAN_BLOCK - 5, 3 * PLAN_BLOCK + 5)]
    cfg = CommsCfg(seed=11, loss=0.3, delay=0.2, jitter=0.05,
                   outages=(OutageCfg(t0=10.2, t1=10.31, links=((2, 1),)),))
    m = LinkModel(cfg, n=3, dt=0.01)
    r = m.receiver(2, 1)
    ks = list(range(0, 2 * PLAN_BLOCK + 50)) + [5 * PLAN_BLOCK + 3, 7, 2 ** 40]  # any order, far ahead
    for k in ks:
        cut = 1020 <= k < 1031
        lost = cut or uniform(11, 2, 1, k, 0) < 0.3
        assert r.dropped(k) == lost, k
        if not lost:
            assert r.delay_steps(k) == steps_ceil(0.2 + uniform(11, 2, 1, k, 1) * 0.05, 0.01), k
