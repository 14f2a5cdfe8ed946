"""In-process fleet simulator: every vessel's guidance and controller step, in the order of spec §8.

It calls exactly the per-vessel functions that the ROS 2 nodes wrap (no vectorised copy of the
laws), so that a lockstep distributed run reproduces it bit for bit.
"""

from __future__ import annotations

import gc
import logging
import math
from collections.abc import Iterable
from itertools import chain
from dataclasses import dataclass, field
from operator import attrgetter
from typing import Callable

import numpy as np

from usv_control.failsafe import CommandHold, FailsafeParams
from usv_control.hold import GuidanceHold
from usv_control.smc import ControlOutput, QuantizedController
from usv_core.comms import LinkModel, LinkReceiver
from usv_guidance.degradation import LinkStatus, NeighborMonitor, Transition, guidance_step_with_links
from usv_guidance.guidance import Broadcast, GuidanceLaw, GuidanceOutput, broadcast

from . import fleet
from .failsafe import InputHold
from .model import true_accelerations
from usv_core.record import RunRecord
from usv_core.scenario import Scenario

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
    vortex: bool = field(init=False)  #: §15 escape on: the laws read the own ground velocity and log σ
    every: int = field(init=False)  #: m = sim.dt_guid / dt_ctrl: guidance at the steps k % m == 0
    #: (F2) per controller, the latest guidance command continued between guidance steps (m > 1 only)
    holds: list[GuidanceHold] = field(init=False)
    g_last: list[GuidanceOutput] = field(init=False)  #: m > 1: the latest guidance outputs (logged again)

    def __post_init__(self) -> None:
        sc = self.scenario
        gp = [fleet.guidance_params(sc, i) for i in range(sc.N)]
        self.guidance = [GuidanceLaw(p) for p in gp]
        self.control = [QuantizedController(fleet.controller_params(sc, i)) for i in range(sc.N)]
        self.ell = [p.ell for p in gp]  # what each guidance node broadcasts with (G2)
        self.neighbor_ids = [tuple(n.vessel_id for n in p.neighbors) for p in gp]
        self.vortex = sc.apf.escape == "vortex"
        self.every = sc.sim.guid_every
        self.holds = [GuidanceHold(fleet.hold_params(sc)) for _ in range(sc.N)] if self.every > 1 else []
        self.g_last = []


@dataclass
class FleetComms:
    """§16: the link model, one receiver per directed communication edge, the per-vessel neighbour
    monitors (§16.2), command holds and plant input holds (§16.3), built from a scenario's ``comms``."""

    scenario: Scenario
    laws: FleetLaws
    model: LinkModel = field(init=False)
    receivers: list[dict[int, LinkReceiver]] = field(init=False)  #: [i][j]: link j -> i at receiver i
    monitors: list[NeighborMonitor] = field(init=False)
    holds: list[CommandHold] = field(init=False)
    inputs: list[InputHold] = field(init=False)
    senders_to: list[list[int]] = field(init=False)
    has_node_faults: bool = field(init=False)
    direct: list[bool] = field(init=False)
    offers: list[tuple[Callable[[int, Broadcast], None], ...]] = field(init=False)
    takes: list[tuple[tuple[int, Callable[[int], Broadcast | None]], ...]] = field(init=False)
    guidance_faults: list[bool] = field(init=False)
    controller_faults: list[bool] = field(init=False)
    hold_commands: list[Callable] = field(init=False)
    input_functions: list[Callable] = field(init=False)

    def __post_init__(self) -> None:
        sc = self.scenario
        if sc.comms is None:
            raise ValueError("FleetComms needs a scenario with a comms section")
        dt = sc.sim.dt_ctrl
        m = self.model = LinkModel(sc.comms, n=sc.N, dt=dt)
        self.receivers = [{j: m.receiver(j, i + 1) for j in self.laws.neighbor_ids[i]} for i in range(sc.N)]
        self.monitors = [
            NeighborMonitor(vessel_id=i + 1, neighbors=g.params.neighbors, a0=g.params.a0, dt=dt,
                            stale_steps=m.stale_steps, lost_steps=m.lost_steps)
            for i, g in enumerate(self.laws.guidance)]
        fp = FailsafeParams(dt_ctrl=dt, stale_steps=m.cmd_stale_steps, lost_steps=m.cmd_lost_steps,
                            stop_time=sc.comms.stop_time)
        self.holds = [CommandHold(fp) for _ in range(sc.N)]
        self.inputs = [InputHold(m.cmd_lost_steps) for _ in range(sc.N)]
        #: [i]: every link into vessel i is ideal (no loss, delay, jitter, outage or stopped sender): the newest
        #: usable broadcast of each neighbour is its broadcast of the step, so i reads the step's table itself
        self.direct = [all(rc.direct for rc in self.receivers[i].values()) for i in range(sc.N)]
        #: [j]: receivers i (0-based) that listen to vessel j (0-based) and apply the link model
        self.senders_to = [[i for i in range(sc.N) if j + 1 in self.receivers[i] and not self.direct[i]]
                           for j in range(sc.N)]
        self.has_node_faults = bool(sc.comms.node_faults)
        #: [j]: the offer methods of the receivers in senders_to[j] (per step: broadcast k of j to each)
        self.offers = [tuple(self.receivers[i][j + 1].offer for i in self.senders_to[j]) for j in range(sc.N)]
        #: [i]: (j, take method) of every receiver of vessel i, in neighbour order
        self.takes = [tuple((j, rc.take) for j, rc in self.receivers[i].items()) for i in range(sc.N)]
        #: [i]: vessel i has a scheduled stop of its guidance / controller node (else node_down is False at every k)
        self.guidance_faults = [m.has_node_fault(i + 1, "guidance") for i in range(sc.N)]
        self.controller_faults = [m.has_node_fault(i + 1, "controller") for i in range(sc.N)]
        self.hold_commands = [h.command for h in self.holds]  #: [i]: CommandHold.command of vessel i
        self.input_functions = [h.input for h in self.inputs]  #: [i]: InputHold.input of vessel i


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
    vel = fleet.obstacle_velocities(sc)  # §17 moving contacts (None: all fixed)
    rng = sc.sensing.range
    nh = sc.guidance.neighbor_hand
    dt = sc.sim.dt_ctrl

    comms = FleetComms(sc, laws) if sc.comms is not None else None
    if comms is not None and laws.every > 1:
        raise ValueError("sim.dt_guid: a guidance period above dt_ctrl is not supported with a comms section")

    gc_was_enabled = gc.isenabled()
    gc.disable()  # the loop makes no reference cycles: collections would only rescan the growing logs
    try:
        if comms is None:
            rows = _loop(K, plant, laws, obstacles, rng, nh, progress, vel)
        else:
            rows = _loop_comms(K, plant, laws, comms, obstacles, rng, nh, progress, vel)
    finally:
        if gc_was_enabled:
            gc.enable()
    x_rows, v_rows, g_rows, c_rows, ci_rows, s_rows = rows[:6]
    states = np.array(x_rows, dtype=float).reshape(K + 1, N, 6)
    pdot = np.array(v_rows, dtype=float).reshape(K + 1, N, 2)
    rec = _assemble(K=K, N=N, dt=dt, states=states, pdot=pdot, g_rows=g_rows, c_rows=c_rows,
                    ci_rows=ci_rows, F=true_dynamics(states[:K], plant.hulls), ref=ref, offsets=offsets,
                    s_rows=s_rows if laws.vortex else None, B=len(obstacles))
    if comms is not None:
        l_rows, f_rows, events = rows[6:]
        rec.link_counts = _int_array(map(_COUNTS_GET, l_rows), (K, N, 3))
        rec.link_max_age = np.fromiter(map(_MAX_AGE_GET, l_rows), dtype=np.int64, count=K * N).reshape(K, N)
        rec.fail_state = _int_array(f_rows, (K, N, 3))
        rec.link_events = _int_array(((e.k, e.vessel, e.neighbor, e.old, e.new, e.age) for e in events),
                                     (len(events), 6))
    return rec


_COUNTS_GET = attrgetter("n_fresh", "n_stale", "n_lost")
_MAX_AGE_GET = attrgetter("max_age")


def _int_array(rows: Iterable[tuple[int, ...]], shape: tuple[int, ...]) -> np.ndarray:
    """The int64 array of the given shape from its rows of ints, in order (np.fromiter on the flattened
    rows: the values of np.array(list(rows), dtype=np.int64).reshape(shape), without a tuple per row)."""
    return np.fromiter(chain.from_iterable(rows), dtype=np.int64, count=math.prod(shape)).reshape(shape)


def _loop(K: int, plant, laws: FleetLaws, obstacles, rng, nh, progress, vel=None):
    """Spec §8 steps 1-12 for k = 0..K-1 (and the measurement of state K): the logged rows."""
    x_rows: list[tuple] = []
    v_rows: list[list] = []
    g_rows: list[tuple] = []
    c_rows: list[tuple] = []
    ci_rows: list[tuple] = []
    s_rows: list[tuple] = []
    vortex = laws.vortex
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
        obst = obstacles if vel is None else fleet.obstacle_positions(obstacles, vel, plant.time(k))  # §17
        gouts, couts = step_fleet(k, xs, vg, laws, obst, rng, nh, vel)
        for g, c in zip(gouts, couts):
            g_rows.append(g_get(g))
            c_rows.append(c_get(c))
            ci_rows.append(ci_get(c))
            if vortex:
                s_rows.append(g.sigma)
        plant.advance([c.Q_u for c in couts], [c.Q_r for c in couts])
        if progress is not None and (k + 1) % every == 0:
            progress(k + 1, K)
    return x_rows, v_rows, g_rows, c_rows, ci_rows, s_rows


def _loop_comms(K: int, plant, laws: FleetLaws, comms: FleetComms, obstacles, rng, nh, progress, vel=None):
    """Spec §8 steps 1-12 with the link model and fail-safes of §16 (same rows as :func:`_loop`, plus
    per step and vessel the link counts (fresh, stale, lost, largest age), the fail-safe states, and
    the list of neighbour-class transitions).

    Per step k (:func:`step_fleet_comms`): every vessel's broadcast is offered to its receivers
    (§16.1), each guidance node whose node is not stopped runs §16.2 on the newest usable broadcasts,
    each running controller uses the command hold (§16.3), and the plant applies the input hold."""
    x_rows: list[tuple] = []
    v_rows: list[list] = []
    g_rows: list[tuple] = []
    c_rows: list[tuple] = []
    ci_rows: list[tuple] = []
    s_rows: list[tuple] = []
    l_rows: list[tuple] = []
    f_rows: list[tuple] = []
    events: list[Transition] = []
    N = len(laws.guidance)
    state = _CommsLog(N, laws)
    vortex = laws.vortex
    every = max(1, K // 100)
    for k in range(K + 1):
        xs = plant.states
        vg = plant.ground_velocities()
        x_rows.append(tuple(xs))
        v_rows.append(vg)
        if k == K:
            break
        obst = obstacles if vel is None else fleet.obstacle_positions(obstacles, vel, plant.time(k))  # §17
        q_u, q_r = step_fleet_comms(k, xs, vg, laws, comms, obst, rng, nh, events, state, vel)
        g_rows.extend(state.g)
        c_rows.extend(state.c)
        ci_rows.extend(state.ci)
        l_rows.extend(state.link)
        f_rows.extend(state.fail)
        if vortex:
            s_rows.extend(state.sigma)
        plant.advance(q_u, q_r)
        if progress is not None and (k + 1) % every == 0:
            progress(k + 1, K)
    return x_rows, v_rows, g_rows, c_rows, ci_rows, s_rows, l_rows, f_rows, events


_NO_FAIL = (0, 0, 0)
#: the guidance command (u_dc, u̇_dc, r_dc, ṙ_dc) of a GuidanceOutput, and the input (Q_u, Q_r) of a ControlOutput
_CMD_GET = attrgetter("u_dc", "u_dc_dot", "r_dc", "r_dc_dot")
_Q_GET = attrgetter("Q_u", "Q_r")
#: the link row of a guidance node stopped from k = 0 (nothing heard, nothing reported)
_NO_STATUS = LinkStatus(a0=0.0, weights=(), classes=(), ages=(), n_fresh=0, n_stale=0, n_lost=0, max_age=-1,
                        transitions=())


class _CommsLog:
    """The rows of one step of :func:`step_fleet_comms` (per vessel), and what a stopped node repeats."""

    __slots__ = ("g", "c", "ci", "link", "fail", "sigma", "g_get", "c_get", "ci_get")

    def __init__(self, N: int, laws: FleetLaws) -> None:
        self.g: list[tuple] = [(0.0,) * len(_G_FIELDS)] * N  #: guidance row (repeated while the node is stopped)
        self.c: list[tuple] = [(0.0,) * len(_C_FIELDS)] * N
        self.ci: list[tuple] = [(0, 0)] * N
        self.link: list[LinkStatus] = [_NO_STATUS] * N
        self.fail: list[tuple] = [(0, 0, 0)] * N
        self.sigma: list[tuple] = [(0,) * len(laws.scenario.obstacles)] * N  #: (E4) latch, held while stopped
        self.g_get = attrgetter(*_G_FIELDS)
        self.c_get = attrgetter(*_C_FIELDS)
        self.ci_get = attrgetter(*_C_INT_FIELDS)


def step_fleet_comms(k: int, xs: list, vg: list, laws: FleetLaws, comms: FleetComms,
                     obstacles: list[tuple[float, float]], rng: float | None, neighbor_hand: bool,
                     events: list[Transition], log: _CommsLog,
                     vel: list[tuple[float, float]] | None = None) -> tuple[list[float], list[float]]:
    """Spec §8 steps 3-9 and §16 for every vessel at step k: broadcasts offered to the receivers
    (§16.1), guidance with the newest usable ones (§16.2) unless its node is stopped, controller
    with the command hold and the plant's input hold (§16.3). Fills ``log`` with the step's rows;
    returns the inputs (Q_u, Q_r) the plant applies, one list per channel."""
    N = len(xs)
    model = comms.model
    offers = comms.offers
    ell = laws.ell
    bcs: dict[int, Broadcast] = {}
    for j in range(N):
        x, y, psi, _, _, r = xs[j]
        vj = vg[j]
        b = bcs[j + 1] = broadcast(vessel_id=j + 1, k=k, x=x, y=y, psi=psi, r=r, xdot=vj[0], ydot=vj[1],
                                   ell=ell[j], neighbor_hand=neighbor_hand)
        for offer in offers[j]:
            offer(k, b)
    direct = comms.direct
    takes = comms.takes
    positions = [(s[0], s[1]) for s in xs]
    g_faulty, c_faulty = comms.guidance_faults, comms.controller_faults
    vortex = laws.vortex
    guidance = laws.guidance
    control = laws.control
    monitors = comms.monitors
    hold_cmds = comms.hold_commands
    input_fns = comms.input_functions
    log_g, log_c, log_ci, log_link, log_fail = log.g, log.c, log.ci, log.link, log.fail
    g_get, c_get, ci_get = log.g_get, log.c_get, log.ci_get
    cmd_get, q_get = _CMD_GET, _Q_GET
    q_u: list[float] = []
    q_r: list[float] = []
    for i in range(N):
        vid = i + 1
        x, y, psi, u, v, r = xs[i]
        g_down = g_faulty[i] and model.node_down(vid, "guidance", k)
        if not g_down:
            # ideal links: the step's table (GuidanceLaw.step reads its neighbours' entries only, as in step_fleet)
            if direct[i]:
                usable = bcs
            else:  # the newest usable broadcast of each neighbour (a loop: no comprehension frame per vessel)
                usable = {}
                for j, take in takes[i]:
                    usable[j] = take(k)
            others = positions[:i] + positions[i + 1:]
            obst = obstacles
            if rng is not None:
                others, obst = fleet.in_range(x, y, others, rng), fleet.in_range(x, y, obstacles, rng)
            if vortex:  # (E3) own ground velocity; §17 (E5): the contacts' measured velocities
                extra = {"xdot": vg[i][0], "ydot": vg[i][1]}
                if vel is not None:
                    extra["obstacle_velocities"] = vel
                g, st = guidance_step_with_links(guidance[i], monitors[i], k=k, x=x, y=y, psi=psi, v=v,
                                                 usable=usable, others=others, obstacles=obst, **extra)
                log.sigma[i] = g.sigma
            else:
                g, st = guidance_step_with_links(guidance[i], monitors[i], k=k, x=x, y=y, psi=psi, v=v,
                                                 usable=usable, others=others, obstacles=obst)
            if st.transitions:
                events.extend(st.transitions)
            log_link[i] = st  # LinkStatus; (fresh, stale, lost, largest age) taken at the end
            cmd = cmd_get(g)
            log_g[i] = g_get(g)
        else:  # stopped: its last command is logged again (what a lockstep node re-sends)
            cmd = None
        if not (c_faulty[i] and model.node_down(vid, "controller", k)):
            (u_dc, u_dc_dot, r_dc, r_dc_dot), cstate = hold_cmds[i](k, cmd)
            c = control[i].step(k=k, u=u, v=v, r=r, u_dc=u_dc, u_dc_dot=u_dc_dot, r_dc=r_dc,
                                r_dc_dot=r_dc_dot)
            q, istate = input_fns[i](k, q_get(c))
            log_c[i] = c_get(c)
            log_ci[i] = ci_get(c)
        else:  # controller stopped: its last outputs are logged again (what a lockstep node re-sends)
            cstate = -1
            q, istate = input_fns[i](k, None)
        log_fail[i] = _NO_FAIL if not (g_down or cstate or istate) else (int(g_down), cstate, istate)
        q_u.append(q[0])
        q_r.append(q[1])
    return q_u, q_r


def true_dynamics(states: np.ndarray, hulls) -> np.ndarray:
    """(K, N, 2) true f_u/m_u and f_r/m_r at the measured states (for metric M8 only)."""
    F = np.empty(states.shape[:2] + (2,))
    for i, hull in enumerate(hulls):
        F_u, _, F_r = true_accelerations(states[:, i, 3], states[:, i, 4], states[:, i, 5], hull)
        F[:, i, 0] = F_u
        F[:, i, 1] = F_r
    return F


def step_fleet(k: int, xs: list, vg: list, laws: FleetLaws, obstacles: list[tuple[float, float]],
               rng: float | None, neighbor_hand: bool, vel: list[tuple[float, float]] | None = None
               ) -> tuple[list[GuidanceOutput], list[ControlOutput]]:
    """Spec §8 steps 3-9 for every vessel at step k, from the measured states ``xs``.

    Every law gets the whole broadcast table: GuidanceLaw.step reads its communication neighbours'
    entries only (what the node receives), so the result is the node's, without a dict per vessel.
    ``obstacles`` are the contacts' positions at t_k, ``vel`` their velocities (§17; None: all fixed).

    With ``sim.dt_guid = m·dt_ctrl`` (m > 1) guidance runs at the steps ``k % m == 0`` only; in between
    every controller uses the (F2) continuation of the latest command, and the latest guidance
    outputs are returned (and logged) again, as a recorded run repeats the latest guidance_cmd.
    """
    if laws.every > 1:
        return _step_fleet_slow_guidance(k, xs, vg, laws, obstacles, rng, neighbor_hand, vel)
    gouts = _guidance_all(k, xs, vg, laws, obstacles, rng, neighbor_hand, vel)
    couts = [laws.control[i].step(k=k, u=s[3], v=s[4], r=s[5], u_dc=g.u_dc, u_dc_dot=g.u_dc_dot,
                                  r_dc=g.r_dc, r_dc_dot=g.r_dc_dot) for i, (s, g) in enumerate(zip(xs, gouts))]
    return gouts, couts


def _guidance_all(k: int, xs: list, vg: list, laws: FleetLaws, obstacles: list[tuple[float, float]],
                  rng: float | None, neighbor_hand: bool, vel: list[tuple[float, float]] | None
                  ) -> list[GuidanceOutput]:
    """Every vessel's guidance law at step k (each reads its neighbours' entries of one broadcast table)."""
    N = len(xs)
    bcs: dict[int, Broadcast] = {}
    for j in range(N):
        x, y, psi, _, _, r = xs[j]
        bcs[j + 1] = broadcast(vessel_id=j + 1, k=k, x=x, y=y, psi=psi, r=r, xdot=vg[j][0],
                               ydot=vg[j][1], ell=laws.ell[j], neighbor_hand=neighbor_hand)
    positions = [(s[0], s[1]) for s in xs]
    gouts: list[GuidanceOutput] = []
    for i in range(N):
        x, y, psi, _, v, _ = xs[i]
        others = positions[:i] + positions[i + 1:]
        obst = obstacles
        if rng is not None:
            others, obst = fleet.in_range(x, y, others, rng), fleet.in_range(x, y, obstacles, rng)
        if laws.vortex:  # (E3) reads the own measured ground velocity, §17 the contacts' velocities
            g = laws.guidance[i].step(k=k, x=x, y=y, psi=psi, v=v, neighbors=bcs, others=others, obstacles=obst,
                                      xdot=vg[i][0], ydot=vg[i][1], obstacle_velocities=vel)
        else:
            g = laws.guidance[i].step(k=k, x=x, y=y, psi=psi, v=v, neighbors=bcs, others=others, obstacles=obst)
        gouts.append(g)
    return gouts


def _step_fleet_slow_guidance(k: int, xs: list, vg: list, laws: FleetLaws, obstacles: list[tuple[float, float]],
                              rng: float | None, neighbor_hand: bool, vel: list[tuple[float, float]] | None = None
                              ) -> tuple[list[GuidanceOutput], list[ControlOutput]]:
    """:func:`step_fleet` with m = laws.every > 1: guidance at k % m == 0 (then put into the (F2) holds),
    every controller at every step with the (F2) command of its hold."""
    holds = laws.holds
    if k % laws.every == 0:
        gouts = _guidance_all(k, xs, vg, laws, obstacles, rng, neighbor_hand, vel)
        for hold, g in zip(holds, gouts):
            hold.put(k, (g.u_dc, g.u_dc_dot, g.r_dc, g.r_dc_dot))
        laws.g_last = gouts
    couts: list[ControlOutput] = []
    for i, s in enumerate(xs):
        u_dc, u_dc_dot, r_dc, r_dc_dot = holds[i].at(k)  # type: ignore[misc]
        couts.append(laws.control[i].step(k=k, u=s[3], v=s[4], r=s[5], u_dc=u_dc, u_dc_dot=u_dc_dot,
                                          r_dc=r_dc, r_dc_dot=r_dc_dot))
    return laws.g_last, couts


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
              offsets, s_rows=None, B: int = 0) -> RunRecord:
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
        E=np.stack([g["ex"], g["ey"]], axis=-1),
        sigma=None if s_rows is None else np.array(s_rows, dtype=np.int8).reshape(K, N, B))

