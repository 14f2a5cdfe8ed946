"""Spec §17 through the real nodes (plant_node, guidance_node, controller_node in lockstep, in process):
the plant publishes each contact at p_b(0) + v_b t_k with its velocity, the guidance uses them, and the
run equals usv_sim.batch.simulate bit for bit (also with the §15 vortex, whose (E5) reads the velocity)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from system_runs import run_in_process  # noqa: E402

from usv_core.scenario import load_scenario  # noqa: E402
from usv_sim.batch import simulate  # noqa: E402
from usv_tools.params import write_params  # noqa: E402

#: the leader starts at (2, 3) on the course (0.666, 0.746); a ship 9 m ahead of it comes head-on at 2 m/s,
#: a fixed obstacle (O2 of default), and a second ship far away drifting south-east
HEADON = "{p: [7.994, 9.714], v: [-1.332, -1.492]}"
OBST = f"obstacles=[{HEADON}, [69.25, 64.96], {{p: [79.48, 108.72], v: [0.5, -0.5]}}]"


def _X(res: dict, N: int, K: int) -> np.ndarray:
    return np.array([[res["states"][(i + 1, k)] for i in range(N)] for k in range(K + 1)])


def test_lockstep_with_moving_contacts_and_vortex_equals_batch(tmp_path, ros_domain):
    sc = load_scenario("default", ["sim.T=2.0", "metrics.ss_window=1.0", "apf.escape=vortex", OBST])
    assert sc.moving
    rec = simulate(sc)
    assert rec.sigma is not None and rec.sigma[:, 0, 0].any()  # the leader latched the head-on ship
    write_params(sc, tmp_path)
    res = run_in_process(tmp_path, ros_domain)
    assert res["code"] == 0, res["reason"]
    K, N, dt = sc.sim.K, sc.N, sc.sim.dt_ctrl
    assert np.array_equal(_X(res, N, K), rec.X)  # bitwise: the nodes ran what the batch simulator ran
    vel = sc.obstacle_velocities()
    for k in range(K):
        t = k * dt
        want = [o if v == (0.0, 0.0) else (o[0] + v[0] * t, o[1] + v[1] * t) for o, v in zip(sc.obstacles, vel)]
        for i in range(N):
            _, _, _, ox, oy = res["contacts"][(i + 1, k)]
            assert list(zip(ox, oy)) == want, (k, i + 1)
            vx, vy = res["contacts_v"][(i + 1, k)]
            assert list(zip(vx, vy)) == list(vel), (k, i + 1)


def test_lockstep_moving_contacts_sensing_range_equals_batch(tmp_path, ros_domain):
    """sensing.range = 9 m, escape none: the ship is sensed once it is within 9 m of a vessel (at its
    position at t_k), with its velocity; the fixed obstacle far away never; the run equals the batch."""
    rng = 9.0
    sc = load_scenario("default", ["sim.T=3.0", "metrics.ss_window=1.0", f"sensing.range={rng}",
                                   "obstacles=[{p: [12.0, 12.0], v: [-1.5, -1.5]}, [40.0, -3.0]]"])
    write_params(sc, tmp_path)
    res = run_in_process(tmp_path, ros_domain)
    assert res["code"] == 0, res["reason"]
    K, N, dt = sc.sim.K, sc.N, sc.sim.dt_ctrl
    X = _X(res, N, K)
    assert np.array_equal(X, simulate(sc).X)
    seen = not_seen = 0
    for k in range(K):
        t = k * dt
        ship = (12.0 - 1.5 * t, 12.0 - 1.5 * t)
        for i in range(N):
            _, _, _, ox, oy = res["contacts"][(i + 1, k)]
            vx, vy = res["contacts_v"][(i + 1, k)]
            inside = math.hypot(ship[0] - X[k, i, 0], ship[1] - X[k, i, 1]) <= rng
            assert list(zip(ox, oy)) == ([ship] if inside else []), (k, i + 1)
            assert list(zip(vx, vy)) == ([(-1.5, -1.5)] if inside else []), (k, i + 1)
            seen += inside
            not_seen += not inside
    assert seen and not_seen
