"""Benchmark of the in-process simulator: real-time factor of ``default`` and per-step cost by part.

Run: ``.venv/bin/python benchmarks/bench_sim.py [--steps 300] [--sizes 5 10 20 50]``.
Prints simulated seconds per wall second for the whole ``default`` run, and the cost per
control step of guidance (all vessels), controller (all vessels) and plant (whole fleet) for
N = 5, 10, 20, 50 vessels on a ring graph. Figures, not assertions.
"""

from __future__ import annotations

import argparse
import copy
import math
import time

import yaml

from usv_sim import fleet
from usv_sim.batch import FleetLaws, simulate
from usv_core.scenario import resolve_scenario, scenario_from_dict


def ring_scenario(n: int) -> dict:
    """``default`` with n vessels: line abreast 10.5 m apart, vessel 1 sees p_0, ring among vessels."""
    raw = yaml.safe_load(resolve_scenario("default").read_text())
    raw = copy.deepcopy(raw)
    raw["name"] = f"ring{n}"
    for key in ("m_u", "m_r", "m_v"):
        base = raw["vessels"][key]
        raw["vessels"][key] = [base[i % len(base)] for i in range(n)]
    side = [((i + 1) // 2) * (1 if i % 2 else -1) for i in range(n)]  # 0, 1, -1, 2, -2, ...
    cx, cy = -1.12 / math.hypot(1, 1.12), 1 / math.hypot(1, 1.12)  # left normal of the path
    raw["formation"]["base"] = [[10.5 * s * cx, 10.5 * s * cy] for s in side]
    raw["formation"]["amp"] = [[0.0, 0.0]] * n
    raw["formation"]["div"] = [1.0] * n
    raw["init"]["p"] = [[2.0 + 10.5 * s * cx, 3.0 + 10.5 * s * cy] for s in side]
    A = [[0] * n for _ in range(n)]
    for i in range(1, n):
        A[i][i - 1] = 1
        if i + 1 < n:
            A[i][i + 1] = 1
    if n > 2:
        A[1][n - 1] = 1
        A[n - 1][1] = 1
    raw["graph"] = {"A": A, "a0": [1] + [0] * (n - 1)}
    return raw


def per_part_cost(n: int, steps: int) -> dict[str, float]:
    """Mean seconds per control step for guidance, controller and plant (the whole fleet each)."""
    from usv_guidance.guidance import broadcast
    sc = scenario_from_dict(ring_scenario(n), source=f"ring{n}")
    laws = FleetLaws(sc)
    plant = fleet.fleet_plant(sc)
    obstacles = [tuple(o) for o in sc.obstacles]
    tg = tc = tp = 0.0
    for k in range(steps):
        xs, vg = plant.states, plant.ground_velocities()
        t0 = time.perf_counter()
        bcs = {j + 1: broadcast(vessel_id=j + 1, k=k, x=s[0], y=s[1], psi=s[2], r=s[5], xdot=vg[j][0],
                                ydot=vg[j][1], ell=laws.ell[j], neighbor_hand=sc.guidance.neighbor_hand)
               for j, s in enumerate(xs)}
        pos = [(s[0], s[1]) for s in xs]
        gouts = [laws.guidance[i].step(k=k, x=s[0], y=s[1], psi=s[2], v=s[4],
                                       neighbors={j: bcs[j] for j in laws.neighbor_ids[i]},
                                       others=pos[:i] + pos[i + 1:], obstacles=obstacles)
                 for i, s in enumerate(xs)]
        t1 = time.perf_counter()
        couts = [laws.control[i].step(k=k, u=s[3], v=s[4], r=s[5], u_dc=g.u_dc, u_dc_dot=g.u_dc_dot,
                                      r_dc=g.r_dc, r_dc_dot=g.r_dc_dot)
                 for i, (s, g) in enumerate(zip(xs, gouts))]
        t2 = time.perf_counter()
        plant.advance([c.Q_u for c in couts], [c.Q_r for c in couts])
        t3 = time.perf_counter()
        tg += t1 - t0
        tc += t2 - t1
        tp += t3 - t2
    return {"guidance": tg / steps, "controller": tc / steps, "plant": tp / steps}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=300, help="control steps per fleet size")
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 10, 20, 50])
    ap.add_argument("--skip-full", action="store_true", help="skip the whole default run")
    args = ap.parse_args()
    if not args.skip_full:
        from usv_core.scenario import load_scenario
        sc = load_scenario("default")
        t0 = time.perf_counter()
        simulate(sc)
        wall = time.perf_counter() - t0
        print(f"usvf sim default (loop only, no figures): {sc.sim.T:.0f} s simulated in {wall:.2f} s wall "
              f"= {sc.sim.T / wall:.1f}x real time ({1e3 * wall / sc.sim.K:.3f} ms per control step)")
    print(f"{'N':>4} {'guidance/step':>15} {'per vessel':>11} {'controller/step':>16} {'per vessel':>11} "
          f"{'plant/step':>11} {'per vessel':>11} {'total/step':>11} {'x real time':>12}")
    for n in args.sizes:
        c = per_part_cost(n, args.steps)
        tot = sum(c.values())
        print(f"{n:>4} {1e6 * c['guidance']:>12.1f} us {1e6 * c['guidance'] / n:>8.1f} us "
              f"{1e6 * c['controller']:>13.1f} us {1e6 * c['controller'] / n:>8.1f} us "
              f"{1e6 * c['plant']:>8.1f} us {1e6 * c['plant'] / n:>8.1f} us {1e6 * tot:>8.1f} us "
              f"{0.01 / tot:>11.1f}x")


if __name__ == "__main__":
    main()
