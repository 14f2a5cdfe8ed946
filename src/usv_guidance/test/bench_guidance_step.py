"""Micro-benchmark of GuidanceLaw.step (not collected by pytest): µs per step, 4 others + 3 obstacles.

Run: ``.venv/bin/python src/usv_guidance/test/bench_guidance_step.py``. Uses USV2 of the default
scenario (two neighbours, every C1-C4 switch on), two of the others inside R_hi and one obstacle
inside Ro_hi, so every branch of (A2), (A4) and the injection term is exercised.
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usv_guidance.apf import ApfParams  # noqa: E402
from usv_guidance.guidance import Broadcast, GuidanceLaw, GuidanceParams, NeighborSpec  # noqa: E402
from usv_guidance.reference import FormationOffset, ReferencePath  # noqa: E402

log = logging.getLogger("bench_guidance_step")


def make_law() -> GuidanceLaw:
    """(G0)-(G5): USV2 of the default scenario (§11.2)."""
    apf = ApfParams(R_lo=5.0, R_hi=8.0, inside="clamp", eps_b=0.05, Ro_lo=3.0, Ro_hi=10.0, R_ts=5.0,
                    eta_s=100.0, rho_min=0.01, dg_floor=1.5, T_c=0.02, T_o=1.0)
    nbrs = (
        NeighborSpec(vessel_id=1, weight=1.0, offset=FormationOffset.constant(0.0, 0.0), ell=1.5),
        NeighborSpec(vessel_id=4, weight=1.0,
                     offset=FormationOffset(bx=-21.0, by=0.0, ax=1.0, ay=0.0, div=16.0, phase=30.0), ell=1.5),
    )
    p = GuidanceParams(
        vessel_id=2, dt_ctrl=0.01, a0=0.0, neighbors=nbrs,
        offset=FormationOffset(bx=-10.5, by=0.0, ax=1.0, ay=0.0, div=32.0, phase=30.0),
        reference=ReferencePath(x0=0.0, vx=1.0, y0=-2.61, vy=1.12), K=(2.0, 2.0), delta0=1.5, eps=2.0,
        u_min=-0.5, u_max=2.5, r_max=0.6, T_f=0.2, degree_normalize=True, neighbor_hand=True, lead_comp=True,
        sway_comp="injection", eps_v=0.5, m_u=25.8, current_x=0.0866, current_y=0.05, current_known=True, apf=apf,
    )
    return GuidanceLaw(p)


def main(n: int = 50_000, repeat: int = 7) -> float:
    """Best-of-`repeat` mean cost of one step (µs)."""
    law = make_law()
    nb = {1: Broadcast(vessel_id=1, k=0, hx=3.0, hy=4.0, hdx=1.0, hdy=1.1),
          4: Broadcast(vessel_id=4, k=0, hx=-15.0, hy=4.0, hdx=1.0, hdy=1.1)}
    others = [(2.0, 3.0), (-1.0, -4.0), (-19.0, 3.0), (9.0, -18.0)]  # the first two inside R_hi
    obstacles = [(40.75, 41.52), (69.25, 64.96), (6.0, -5.0)]  # the last inside Ro_hi
    step = law.step
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for k in range(n):
            step(k=k, x=2.0, y=-2.5, psi=0.84, v=0.1, neighbors=nb, others=others, obstacles=obstacles)
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    us = main()
    log.info("GuidanceLaw.step: %.2f us per step (4 others, 3 obstacles); x80000 = %.2f s per run", us, us * 0.08)
