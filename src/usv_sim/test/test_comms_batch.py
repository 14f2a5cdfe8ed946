"""Spec §16 in the batch simulator: ideal comms unchanged bit for bit, reproducible losses, fail-safes."""

from __future__ import annotations

import numpy as np

from usv_core.scenario import load_scenario
from usv_sim.batch import simulate
from usv_tools.metrics import MetricsConfig, compute_metrics


def test_comms_without_faults_is_bitwise_the_ideal_run() -> None:
    a = simulate(load_scenario("default"), steps=300)
    b = simulate(load_scenario("default", ["comms.seed=4"]), steps=300)
    assert a.link_counts is None and b.link_counts is not None
    for name, arr in a.arrays().items():
        assert np.array_equal(arr, getattr(b, name)), name
    assert (b.link_counts[:, :, 1:] == 0).all() and len(b.link_events) == 0


def test_lossy_run_is_reproducible_and_degrades() -> None:
    sc = load_scenario("default", ["comms.loss=0.3", "comms.seed=2", "comms.delay=0.02"])
    a = simulate(sc, steps=300)
    b = simulate(sc, steps=300)
    for name, arr in a.arrays().items():
        assert np.array_equal(arr, getattr(b, name)), name
    ideal = simulate(load_scenario("default"), steps=300)
    assert not np.array_equal(a.X, ideal.X)
    assert a.link_max_age.max() >= 3  # delay 2 steps plus losses


def test_guidance_fault_brings_vessel_to_rest_and_metrics_report_it() -> None:
    sc = load_scenario("default", ["sim.T=12.0", "metrics.ss_window=5.0",
                                   "comms.node_faults=[{t0: 3.0, t1: 10.0, vessel: 4, node: guidance}]",
                                   "comms.stop_time=2.0"])
    rec = simulate(sc)
    t = rec.t
    u4 = rec.X[:, 3, 3]
    rest = (t >= 3.0 + 1.0 + 2.0 + 0.5) & (t < 10.0)
    assert np.abs(u4[rest]).max() <= 0.05
    assert (rec.fail_state[(t[:-1] >= 3.0) & (t[:-1] < 10.0), 3, 0] == 1).all()
    m = compute_metrics(rec, MetricsConfig.from_scenario(sc))
    c = m["comms"]
    # vessel 2 listens to 4: stale after 0.2 s, lost after 1 s, each reported within one step
    tr = [(x["vessel"], x["neighbor"], x["to"]) for x in c["transitions"]]
    assert (2, 4, "stale") in tr and (2, 4, "lost") in tr and (2, 4, "fresh") in tr
    assert 0.0 < c["detection_latency_max"]["stale"] <= 0.01 + 1e-12
    assert 0.0 < c["detection_latency_max"]["lost"] <= 0.01 + 1e-12
    assert c["time_guidance_stopped"][3] == np.float64(7.0).item() or abs(c["time_guidance_stopped"][3] - 7.0) < 1e-9
    assert c["time_with_lost_neighbor"][1] > 5.0
    assert len(c["recovery"]) == 1 and c["recovery"][0]["t1"] == 10.0


def test_edge_classes_replay_the_monitors_of_the_batch_run() -> None:
    """§16.2 for the 3D markers: usv_guidance.degradation.EdgeClasses (what the plant colours the graph arrows
    by) gives at every step the class every receiver's monitor has, with loss, delay, jitter, an outage and a
    stopped guidance node (frozen classes); the monitors' classes are rebuilt from the run's transitions."""
    from usv_core.comms import LinkModel
    from usv_guidance.degradation import LOST, STALE, EdgeClasses
    from usv_sim import viz
    sc = load_scenario("default", ["sim.T=3.0", "metrics.ss_window=1.0", "comms.seed=3", "comms.loss=0.2", "comms.delay=0.02",
                                   "comms.jitter=0.03", "comms.stale_after=0.05", "comms.lost_after=0.2",
                                   "comms.links=[{from: 1, to: 2, delay: 0.1}]",
                                   "comms.outages=[{t0: 0.5, t1: 1.2, vessels: [3]}]",
                                   "comms.node_faults=[{t0: 1.5, t1: 2.2, vessel: 5, node: guidance}]"])
    rec = simulate(sc)
    edges = viz.FleetMarkers(sc).link_edges
    assert len(edges) == 6
    ec = EdgeClasses(LinkModel(sc.comms, n=sc.N, dt=sc.sim.dt_ctrl), edges)
    cls = {e: 0 for e in edges}
    ev = rec.link_events
    seen = set()
    for k in range(sc.sim.K):
        for _kk, i, j, old, new, _ in ev[ev[:, 0] == k]:
            assert cls[(i, j)] == old
            cls[(i, j)] = new
        got = ec.step(k)
        assert got == tuple(cls[e] for e in edges), k
        seen |= {(e, c) for e, c in zip(edges, got)}
    assert ((2, 1), STALE) in seen and ((5, 3), LOST) in seen and ((3, 5), LOST) in seen
    assert len(ev) > 20
    # steps skipped between calls are replayed: the classes at K - 1 are the same
    ec2 = EdgeClasses(LinkModel(sc.comms, n=sc.N, dt=sc.sim.dt_ctrl), edges)
    assert ec2.step(0) and ec2.step(137) and ec2.step(sc.sim.K - 1) == got
