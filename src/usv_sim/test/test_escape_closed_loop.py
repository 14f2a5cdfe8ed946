"""Closed-loop outcomes of the §15 escape in the batch simulator (the code the nodes run)."""

from __future__ import annotations

import math

import numpy as np

from usv_sim.batch import simulate
from usv_core.scenario import load_scenario


def _closest(rec) -> tuple[float, float, float]:
    """(min distance, vessel 2's left offset in vessel 1's frame at that instant, final along-track order)."""
    r = rec.X[:, 1, :2] - rec.X[:, 0, :2]
    d = np.hypot(r[:, 0], r[:, 1])
    k = int(np.argmin(d))
    psi = rec.X[k, 0, 2]
    left = -math.sin(psi) * r[k, 0] + math.cos(psi) * r[k, 1]
    t = np.array([1.0, 1.12]) / math.hypot(1.0, 1.12)
    return float(d[k]), float(left), float(r[-1] @ t)


def test_head_on_passes_port_to_port_with_the_vortex() -> None:
    """Two vessels head-on on one lane: with (E5) both turn to starboard, pass port to port above R_lo, and
    regain their slots; σ is logged (no obstacles: shape (K, N, 0))."""
    sc = load_scenario("headon", ["apf.escape=vortex", "sim.T=40.0"])
    rec = simulate(sc)
    dmin, left, along = _closest(rec)
    assert dmin > sc.apf.R_lo
    assert left > 0.0  # vessel 2 on vessel 1's port side: port to port
    assert along < -10.0  # they have passed each other
    e = rec.X[-1, :, :2] - (rec.p0[-1] + rec.pd[-1])
    assert float(np.max(np.hypot(e[:, 0], e[:, 1]))) < 1.0
    assert rec.sigma is not None and rec.sigma.shape == (rec.K, 2, 0)


def test_escape_none_is_the_default_bit_for_bit() -> None:
    """apf.escape = none given explicitly runs the same laws as the shipped default: identical records, no σ."""
    a = simulate(load_scenario("default"), steps=300)
    b = simulate(load_scenario("default", ["apf.escape=none"]), steps=300)
    assert a.sigma is None and b.sigma is None
    assert a.X.tobytes() == b.X.tobytes() and a.Q_u.tobytes() == b.Q_u.tobytes() and a.z_if.tobytes() == b.z_if.tobytes()


def test_vortex_latches_at_O1_and_releases() -> None:
    """default + vortex: the leader latches O1 when it enters Ro_hi (O1 lies 1 m to the right of its path, beyond
    ell_b = 0.5 m: clearly to starboard, passed the short way, σ = −1) and releases it after passing."""
    sc = load_scenario("default", ["apf.escape=vortex", "sim.T=70.0"])
    rec = simulate(sc)
    s = rec.sigma[:, 0, 0]
    first = int(np.argmax(s != 0))
    assert s[first] == -1
    D = np.hypot(*(rec.X[:-1, 0, :2] - np.array([40.75, 41.52])).T)  # σ of step k is decided at state k
    assert D[first - 1] >= sc.apf.Ro_hi > D[first]
    assert s[-1] == 0 and float(D[-1]) > sc.apf.Ro_hi + sc.apf.esc_hyst
