"""Spec §16.2: neighbour classes at their thresholds, dead reckoning, dropped edges, parent-edge pin, ramp."""

from __future__ import annotations

import pytest

from usv_core.scenario import load_scenario
from usv_guidance.degradation import (FRESH, LOST, STALE, NeighborMonitor, classify, dead_reckon,
                                      guidance_step_with_links, ramp_factor)
from usv_guidance.guidance import Broadcast, GuidanceLaw
from usv_sim import fleet

DT = 0.01


def test_classify_thresholds() -> None:
    assert classify(None, 20, 100) == LOST
    assert classify(0, 20, 100) == FRESH
    assert classify(20, 20, 100) == FRESH
    assert classify(21, 20, 100) == STALE
    assert classify(100, 20, 100) == STALE
    assert classify(101, 20, 100) == LOST


def test_dead_reckon() -> None:
    b = Broadcast(vessel_id=2, k=10, hx=1.0, hy=2.0, hdx=0.5, hdy=-1.0)
    assert dead_reckon(b, 0, DT) is b
    d = dead_reckon(b, 20, DT)
    assert d.hx == pytest.approx(1.1) and d.hy == pytest.approx(1.8) and (d.hdx, d.hdy) == (0.5, -1.0)


def test_ramp_factor() -> None:
    assert ramp_factor(0, DT) == 0.0
    assert ramp_factor(50, DT) == pytest.approx(0.5)
    assert ramp_factor(100, DT) == 1.0
    assert ramp_factor(150, DT) == 1.0


def _monitor(i: int):
    sc = load_scenario("default")
    p = fleet.guidance_params(sc, i)
    return p, NeighborMonitor(vessel_id=i + 1, neighbors=p.neighbors, a0=p.a0, dt=DT, stale_steps=20, lost_steps=100)


def test_transitions_reported_within_one_step_of_threshold() -> None:
    p, m = _monitor(3)  # vessel 4 listens to vessel 2 only (parent edge)
    assert [n.vessel_id for n in p.neighbors] == [2] and p.neighbors[0].parent
    seen = []
    last = 500  # vessel 2 heard last at k = 500
    for k in range(0, 800):
        st = m.update(k, [min(k, last)])
        seen += [(t.k, t.old, t.new, t.age) for t in st.transitions]
    # stale when the age exceeds 20 steps (0.2 s): at k = 521; lost when it exceeds 100: at k = 601
    assert seen == [(521, FRESH, STALE, 21), (601, STALE, LOST, 101)]


def test_pin_when_every_parent_edge_is_lost_and_ramp_back() -> None:
    p, m = _monitor(1)  # vessel 2 <- 1 (parent), 4 (child)
    assert [(n.vessel_id, n.parent) for n in p.neighbors] == [(1, True), (4, False)]
    st = m.update(0, [0, 0])
    assert (st.a0, st.weights) == (0.0, (1.0, 1.0))
    for k in range(1, 102):
        st = m.update(k, [0, k])  # leader silent since k = 0
    assert st.classes == (LOST, FRESH) and st.weights == (0.0, 1.0) and st.a0 == 1.0  # pinned, keeps edge 4
    # the leader returns at k = 102: ramp in over 1 s, the pin fades as 1 - rho
    ws = []
    for k in range(102, 260):
        st = m.update(k, [k, k])
        ws.append((st.weights[0], st.a0))
        assert st.weights[0] + st.a0 == pytest.approx(1.0)
        assert sum(st.weights) + st.a0 > 0.0
    assert ws[0] == (0.0, 1.0)
    assert ws[50] == (pytest.approx(0.5), pytest.approx(0.5))
    assert ws[100] == (1.0, 0.0) and ws[-1] == (1.0, 0.0)


def test_non_parent_loss_keeps_reference_off() -> None:
    p, m = _monitor(1)
    for k in range(0, 200):
        st = m.update(k, [k, 0])  # vessel 4 silent
    assert st.classes == (FRESH, LOST) and st.weights == (1.0, 0.0) and st.a0 == 0.0


def test_set_weights_nominal_is_bitwise_identity_and_degree_recomputed() -> None:
    sc = load_scenario("default")
    p = fleet.guidance_params(sc, 1)
    law = GuidanceLaw(p)
    names = ("_d", "_gc", "_eps2", "_delta0", "_kc", "_ko", "_a0", "_nbrs")
    before = [getattr(law, n) for n in names]
    law.set_weights(1.0, (0.5, 0.0))
    assert law._d == 1.5 and law._a0 == 1.0 and len(law._nbrs) == 1  # noqa: SLF001
    assert law._gc[0] == 1.5 * p.K[0] and law._gc[2] == 1.5  # noqa: SLF001  (G0) K_i = d_i K, d_i in (G5)
    law.set_weights(p.a0, tuple(n.weight for n in p.neighbors))
    assert [getattr(law, n) for n in names] == before


def test_step_with_ideal_links_equals_plain_step() -> None:
    sc = load_scenario("default")
    p = fleet.guidance_params(sc, 1)
    a, b = GuidanceLaw(p), GuidanceLaw(p)
    m = NeighborMonitor(vessel_id=2, neighbors=p.neighbors, a0=p.a0, dt=DT, stale_steps=20, lost_steps=100)
    for k in range(50):
        nb = {1: Broadcast(vessel_id=1, k=k, hx=3.0 + 0.01 * k, hy=4.0, hdx=1.0, hdy=1.1),
              4: Broadcast(vessel_id=4, k=k, hx=-18.0, hy=2.0 + 0.01 * k, hdx=0.9, hdy=1.0)}
        kw = dict(k=k, x=2.0, y=-7.0, psi=0.8, v=0.01, others=[(3.0, 4.0)], obstacles=[])
        ga = a.step(neighbors=nb, **kw)
        gb, st = guidance_step_with_links(b, m, usable=nb, **kw)
        assert ga == gb and st.n_fresh == 2 and st.max_age == 0 and not st.transitions
