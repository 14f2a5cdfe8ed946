"""Micro-benchmark of QuantizedController.step (not collected by pytest): µs per vessel step.

Run: ``.venv/bin/python src/usv_control/test/bench_controller_step.py``. USV2 of the `default`
scenario (sat, leakage, actuator limits); the measurements sweep a slow trajectory so that
every branch (boundary layer in and out, both signs, saturation) is taken.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usv_control.rbf import RbfParams  # noqa: E402
from usv_control.smc import ChannelParams, ControllerParams, QuantizedController  # noqa: E402

log = logging.getLogger("bench_controller_step")


def make_controller() -> QuantizedController:
    """(C1)-(C5), (Q1): USV2 of the default scenario (§11.2)."""
    common = {"l": 1.0, "b": 0.5, "eta": 2.0, "rho": 0.5, "gamma_W": 3.0, "gamma_alpha": 3.0, "sigma_a": 0.1,
              "sigma_W": 0.05, "alpha0": 1.0, "alpha_min": 0.2, "alpha_max": 3.0, "sign": "sat",
              "phi_b": 0.1, "I_max": 2.0, "o": 0.1}
    surge = ChannelParams(m=25.8, dbar=1.0 / 25.8, tau_max=300.0, **common)
    yaw = ChannelParams(m=2.76, dbar=math.sqrt(2.0) / 2.76, tau_max=60.0, **common)
    nn = RbfParams(c_u=(-1.0, 0.0, 1.0, 2.0, 3.0), c_v=(-0.5, 0.0, 0.5), c_r=(-1.0, 0.0, 1.0), w_u=1.0, w_v=0.5, w_r=1.0)
    return QuantizedController(ControllerParams(vessel_id=2, dt_ctrl=0.01, surge=surge, yaw=yaw, nn=nn))


def main(n: int = 20_000, repeat: int = 7) -> float:
    """Best-of-`repeat` mean cost of one step (µs)."""
    ctrl = make_controller()
    xs = [(1.5 + 0.5 * math.sin(0.01 * k), 0.2 * math.cos(0.013 * k), 0.3 * math.sin(0.007 * k),
           1.5 + 0.6 * math.sin(0.011 * k), 0.1 * math.cos(0.02 * k)) for k in range(n)]
    step = ctrl.step
    best = math.inf
    for _ in range(repeat):
        ctrl.reset()
        t0 = time.perf_counter()
        for k, (u, v, r, ud, udd) in enumerate(xs):
            step(k=k, u=u, v=v, r=r, u_dc=ud, u_dc_dot=udd, r_dc=-r, r_dc_dot=udd)
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    us = main()
    log.info("QuantizedController.step: %.2f us per vessel step; x80000 = %.2f s per run", us, us * 0.08)
