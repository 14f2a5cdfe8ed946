"""In-process fleet simulator: every vessel's guidance and controller step, in the order of spec §8.

It calls exactly the per-vessel functions that the ROS 2 nodes wrap (no vectorised copy of the
laws), so that a lockstep distributed run reproduces it bit for bit.
"""

from __future__ import annotations

import gc
import logging
from dataclasses import dataclass, field
from operator import attrgetter
from typing import Callable

import numpy as np

from usv_control.smc import ControlOutput, QuantizedController
from usv_guidance.guidance import Broadcast, GuidanceLaw, GuidanceOutput, broadcast

from . import fleet
from .model import hydrodynamics
from .record import RunRecord
from .scenario import Scenario

log = logging.getLogger(__name__)

#: progress(k_done, K) is called about 100 times per run.
ProgressFn = Callable[[int, int], None]

_G_FIELDS = ("u_d", "r_d", "u_dc", "r_dc", "u_dc_dot", "r_dc_dot", "u_sat", "r_sat",
             "qx", "qy", "zifx", "zify", "ex", "ey")
_C_FIELDS = ("tau_u", "tau_r", "Q_u", "Q_r", "s_u", "s_r", "alpha_u", "alpha_r", "Fhat_u", "Fhat_r")
_C_INT_FIELDS = ("n_u", "n_r")


@dataclass
class FleetLaws:
    """One guidance law and one quantized controller per vessel, built from a scenario."""

    scenario: Scenario
    guidance: list[GuidanceLaw] = field(init=False)
    control: list[QuantizedController] = field(init=False)
    ell: list[float] = field(init=False)
    neighbor_ids: list[tuple[int, ...]] = field(init=False)

    def __post_init__(self) -> None:
        sc = self.scenario
        gp = [fleet.guidance_params(sc, i) for i in range(sc.N)]
        self.guidance = [GuidanceLaw(p) for p in gp]
        self.control = [QuantizedController(fleet.controller_params(sc, i)) for i in range(sc.N)]
        self.ell = [p.ell for p in gp]  # what each guidance node broadcasts with (G2)
        self.neighbor_ids = [tuple(n.vessel_id for n in p.neighbors) for p in gp]


def simulate(sc: Scenario, *, steps: int | None = None, progress: ProgressFn | None = None) -> RunRecord:
    """Run ``steps`` control steps (default: the whole scenario, K = T/dt_ctrl) and log them (§8)."""
    K = sc.sim.K if steps is None else int(steps)
    if not 0 <= K <= sc.sim.K:
        raise ValueError(f"steps: must be in [0, {sc.sim.K}], got {steps}")
    N = sc.N
    laws = FleetLaws(sc)
    plant = fleet.fleet_plant(sc)
    ref = fleet.reference_path(sc)
    offsets = [fleet.formation_offset(sc, i) for i in range(N)]
    obstacles = [tuple(map(float, o)) for o in sc.obstacles]
    rng = sc.sensing.range
    nh = sc.guidance.neighbor_hand
    dt = sc.sim.dt_ctrl

    gc_was_enabled = gc.isenabled()
    gc.disable()  # the loop makes no reference cycles: collections would only rescan the growing logs
    try:
        rows = _loop(K, plant, laws, obstacles, rng, nh, progress)
    finally:
        if gc_was_enabled:
            gc.enable()
    x_rows, v_rows, g_rows, c_rows, ci_rows = rows
    states = np.array(x_rows, dtype=float).reshape(K + 1, N, 6)
    pdot = np.array(v_rows, dtype=float).reshape(K + 1, N, 2)
    return _assemble(K=K, N=N, dt=dt, states=states, pdot=pdot, g_rows=g_rows, c_rows=c_rows,
                     ci_rows=ci_rows, F=true_dynamics(states[:K], plant.hulls), ref=ref, offsets=offsets)


def _loop(K: int, plant, laws: FleetLaws, obstacles, rng, nh, progress):
    """Spec §8 steps 1-12 for k = 0..K-1 (and the measurement of state K): the logged rows."""
    x_rows: list[tuple] = []
    v_rows: list[list] = []
    g_rows: list[tuple] = []
    c_rows: list[tuple] = []
    ci_rows: list[tuple] = []
    g_get = attrgetter(*_G_FIELDS)
    c_get = attrgetter(*_C_FIELDS)
    ci_get = attrgetter(*_C_INT_FIELDS)
    every = max(1, K // 100)
    for k in range(K + 1):
        xs = plant.states
        vg = plant.ground_velocities()
        x_rows.append(tuple(xs))
        v_rows.append(vg)
        if k == K:
            break
        gouts, couts = step_fleet(k, xs, vg, laws, obstacles, rng, nh)
        for g, c in zip(gouts, couts):
            g_rows.append(g_get(g))
            c_rows.append(c_get(c))
            ci_rows.append(ci_get(c))
        plant.advance([c.Q_u for c in couts], [c.Q_r for c in couts])
        if progress is not None and (k + 1) % every == 0:
            progress(k + 1, K)
    return x_rows, v_rows, g_rows, c_rows, ci_rows


def true_dynamics(states: np.ndarray, hulls) -> np.ndarray:
    """(K, N, 2) true f_u/m_u and f_r/m_r at the measured states (for metric M8 only)."""
    F = np.empty(states.shape[:2] + (2,))
    for i, hull in enumerate(hulls):
        f_u, _, f_r = hydrodynamics(states[:, i, 3], states[:, i, 4], states[:, i, 5], hull)
        F[:, i, 0] = f_u / hull.m_u
        F[:, i, 1] = f_r / hull.m_r
    return F


def step_fleet(k: int, xs: list, vg: list, laws: FleetLaws, obstacles: list[tuple[float, float]],
               rng: float | None, neighbor_hand: bool
               ) -> tuple[list[GuidanceOutput], list[ControlOutput]]:
    """Spec §8 steps 3-9 for every vessel at step k, from the measured states ``xs``."""
    N = len(xs)
    bcs: dict[int, Broadcast] = {}
    for j in range(N):
        x, y, psi, _, _, r = xs[j]
        bcs[j + 1] = broadcast(vessel_id=j + 1, k=k, x=x, y=y, psi=psi, r=r, xdot=vg[j][0],
                               ydot=vg[j][1], ell=laws.ell[j], neighbor_hand=neighbor_hand)
    positions = [(s[0], s[1]) for s in xs]
    gouts: list[GuidanceOutput] = []
    couts: list[ControlOutput] = []
    for i in range(N):
        x, y, psi, u, v, r = xs[i]
        nb = {j: bcs[j] for j in laws.neighbor_ids[i]}
        others = positions[:i] + positions[i + 1:]
        obst = obstacles
        if rng is not None:
            others, obst = fleet.in_range(x, y, others, rng), fleet.in_range(x, y, obstacles, rng)
        g = laws.guidance[i].step(k=k, x=x, y=y, psi=psi, v=v, neighbors=nb, others=others, obstacles=obst)
        c = laws.control[i].step(k=k, u=u, v=v, r=r, u_dc=g.u_dc, u_dc_dot=g.u_dc_dot,
                                 r_dc=g.r_dc, r_dc_dot=g.r_dc_dot)
        gouts.append(g)
        couts.append(c)
    return gouts, couts


def reference_series(t: np.ndarray, ref, offsets) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """p_0(t_k), p_0dot(t_k) and the original offsets p_id(t_k) (G1) at the given times (for metrics).

    Vectorised form of ReferencePath.at / FormationOffset.at (numpy's cos may differ from math.cos
    in the last bit; these series feed metrics and figures only, never the laws)."""
    t = np.asarray(t, dtype=float)
    p0 = np.stack([ref.x0 + ref.vx * t, ref.y0 + ref.vy * t], axis=-1)
    p0dot = np.broadcast_to(np.array([float(ref.vx), float(ref.vy)]), (len(t), 2)).copy()
    pd = np.empty((len(t), len(offsets), 2))
    for i, off in enumerate(offsets):
        c = np.cos((t + off.phase) / off.div)
        pd[:, i, 0] = off.bx + off.ax * c
        pd[:, i, 1] = off.by + off.ay * c
    return p0, p0dot, pd


def _assemble(*, K: int, N: int, dt: float, states, pdot, g_rows, c_rows, ci_rows, F, ref,
              offsets) -> RunRecord:
    """Turn the per-step output tuples into a :class:`RunRecord`."""
    t = np.arange(K + 1) * dt
    p0, p0dot, pd = reference_series(t, ref, offsets)
    G = np.array(g_rows, dtype=float).reshape(K, N, len(_G_FIELDS))
    C = np.array(c_rows, dtype=float).reshape(K, N, len(_C_FIELDS))
    CI = np.array(ci_rows, dtype=np.int64).reshape(K, N, 2)
    g = {name: G[:, :, n] for n, name in enumerate(_G_FIELDS)}
    c = {name: C[:, :, n] for n, name in enumerate(_C_FIELDS)}
    return RunRecord(
        t=t, X=states, pdot=pdot, p0=p0, p0dot=p0dot, pd=pd,
        u_d=g["u_d"], r_d=g["r_d"], u_dc=g["u_dc"], r_dc=g["r_dc"], u_dc_dot=g["u_dc_dot"],
        r_dc_dot=g["r_dc_dot"], ud_sat=g["u_sat"].astype(bool), rd_sat=g["r_sat"].astype(bool),
        tau_u=c["tau_u"], tau_r=c["tau_r"], n_u=CI[:, :, 0], n_r=CI[:, :, 1], Q_u=c["Q_u"], Q_r=c["Q_r"],
        s_u=c["s_u"], s_r=c["s_r"], alpha_u=c["alpha_u"], alpha_r=c["alpha_r"],
        Fhat_u=c["Fhat_u"], Fhat_r=c["Fhat_r"], F_u=F[:, :, 0], F_r=F[:, :, 1],
        q=np.stack([g["qx"], g["qy"]], axis=-1), z_if=np.stack([g["zifx"], g["zify"]], axis=-1),
        E=np.stack([g["ex"], g["ey"]], axis=-1))

