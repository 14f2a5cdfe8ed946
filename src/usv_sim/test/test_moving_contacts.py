"""Spec §17 in the plant and the batch simulator: moving contacts propagated at constant velocity,
p_b(t_k) = p_b(0) + v_b k dt_ctrl, and what the laws receive."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from usv_core.scenario import load_raw, load_scenario, scenario_from_dict
from usv_sim import fleet
from usv_sim.batch import simulate
from usv_sim.viz import NS_OBSTACLE_TRACKS, FleetMarkers


def test_obstacle_positions_analytic() -> None:
    p0 = [(10.0, -3.0), (40.75, 41.52), (0.1, 0.2)]
    vel = [(1.5, -0.25), (0.0, 0.0), (-2.0, 1.0)]
    dt = 0.01
    for k in (0, 1, 7, 1234, 16000):
        t = k * dt
        got = fleet.obstacle_positions(p0, vel, t)
        assert got[0] == (10.0 + 1.5 * t, -3.0 - 0.25 * t)
        assert got[1] is p0[1]  # a fixed obstacle keeps its very position
        assert math.isclose(got[2][0], 0.1 - 2.0 * k / 100, abs_tol=1e-12)
        assert math.isclose(got[2][1], 0.2 + 1.0 * k / 100, abs_tol=1e-12)
    assert fleet.obstacle_positions(p0, None, 12.0) is p0  # no moving contact: the list itself


def test_in_range_index_matches_in_range() -> None:
    pts = [(0.0, 0.0), (5.0, 0.0), (9.0, 0.0), (20.0, 1.0)]
    for rng in (None, 4.0, 9.0, 30.0):
        idx = fleet.in_range_index(0.5, 0.0, pts, rng)
        assert [pts[b] for b in idx] == fleet.in_range(0.5, 0.0, pts, rng)


def _single_vessel(obstacles: list, T: float = 30.0) -> dict:
    """`default` reduced to its leader (no pairs: z_if is the obstacle term alone)."""
    raw = copy.deepcopy(load_raw("default"))
    for k in ("m_u", "m_r", "m_v"):
        raw["vessels"][k] = raw["vessels"][k][:1]
    raw["formation"].update(base=[[0.0, 0.0]], amp=[[0.0, 0.0]], div=[1.0])
    raw["init"]["p"] = raw["init"]["p"][:1]
    raw["graph"] = {"A": [[0]], "a0": [1]}
    raw["sim"]["T"] = T
    raw["metrics"]["ss_window"] = 5.0
    raw["obstacles"] = obstacles
    return raw


def test_batch_repels_from_the_contact_where_it_is_at_t() -> None:
    """A ship coming down the leader's lane from 60 m ahead, 6 m to port: the leader's repulsion z_if is
    nonzero exactly at the steps where ‖p_1(k) − p_b(t_k)‖ < Ro_hi (the contact's position at t_k), and
    the target moves away from that position."""
    sc = scenario_from_dict(_single_vessel([{"p": [2.0 + 0.666 * 60 - 4.47, 3.0 + 0.746 * 60 + 4.0],
                                             "v": [-1.332, -1.492]}]))
    rec = simulate(sc)
    K = sc.sim.K
    t = np.arange(K) * sc.sim.dt_ctrl
    pb = np.array(sc.obstacles[0]) + t[:, None] * np.array(sc.obstacle_v[0])
    r = rec.X[:K, 0, :2] - pb
    D = np.hypot(r[:, 0], r[:, 1])
    active = np.any(rec.z_if[:, 0, :] != 0.0, axis=1)
    assert active.any() and not active.all()
    assert np.array_equal(active, D < sc.apf.Ro_hi)
    push = -(rec.z_if[:, 0, 0] * r[:, 0] + rec.z_if[:, 0, 1] * r[:, 1])
    assert np.all(push[active] > 0.0)
    # the same ship frozen at its start position never comes near: no repulsion at all
    frozen = simulate(scenario_from_dict(_single_vessel([list(sc.obstacles[0])])))
    assert not np.any(frozen.z_if != 0.0)


def test_markers_move_with_the_contact_and_draw_its_track() -> None:
    sc = load_scenario("crossing")
    fm = FleetMarkers(sc)
    tracks = [m for m in fm.msg.markers if m.ns == NS_OBSTACLE_TRACKS]
    assert len(tracks) == 1
    (ox, oy), (vx, vy) = sc.obstacles[0], sc.obstacle_v[0]
    a, b = tracks[0].points
    assert (a.x, a.y) == (ox, oy)
    assert (b.x, b.y) == pytest.approx((ox + vx * sc.sim.T, oy + vy * sc.sim.T))
    t = 12.5
    pos = fleet.obstacle_positions(list(sc.obstacles), list(sc.obstacle_v), t)
    states = [[0.0, 0.0, 0.0]] * sc.N
    msg = fm.update(12, 500_000_000, states, (0.0, 0.0), [(0.0, 0.0)] * sc.N, pos)
    moved = [m for m in msg.markers if m.ns in ("obstacles", "obstacle_influence")]
    assert len(moved) == 2
    for m in moved:
        assert (m.pose.position.x, m.pose.position.y) == pos[0]
    # fixed obstacles: no track, markers where they are
    fd = FleetMarkers(load_scenario("default"))
    assert not [m for m in fd.msg.markers if m.ns == NS_OBSTACLE_TRACKS]
