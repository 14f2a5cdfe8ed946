"""From a validated scenario to the per-vessel parameter objects of the pure laws and the plant.

This is the one place where scenario keys meet the laws' parameter classes: the in-process
simulator, ``usvf params`` (ROS 2 parameter files) and the plant node all go through it.
"""

from __future__ import annotations

import math

from usv_control.hold import HoldParams
from usv_control.rbf import RbfParams
from usv_control.smc import ChannelParams, ControllerParams
from usv_guidance.apf import ApfParams
from usv_guidance.guidance import GuidanceParams, NeighborSpec, vessel_ell
from usv_guidance.reference import FormationOffset, ReferencePath

from .model import Current, Disturbance, FleetPlant, HullParams, State
from usv_core.scenario import Scenario


def reference_path(sc: Scenario) -> ReferencePath:
    """Eq. (G1): the virtual leader p_0(t) = p_d(t)."""
    r = sc.reference
    return ReferencePath(x0=r.x0, vx=r.vx, y0=r.y0, vy=r.vy)


def formation_offset(sc: Scenario, i: int) -> FormationOffset:
    """Eq. (G1): offset p_id(t) of vessel index i (0-based)."""
    f = sc.formation
    return FormationOffset(bx=f.base[i][0], by=f.base[i][1], ax=f.amp[i][0], ay=f.amp[i][1],
                           div=f.div[i], phase=f.phase)


def apf_params(sc: Scenario) -> ApfParams:
    """Eqs. (A1)-(A5): the potential-field constants."""
    a = sc.apf
    return ApfParams(R_lo=a.R_lo, R_hi=a.R_hi, inside=a.inside, eps_b=a.eps_b, Ro_lo=a.Ro_lo,
                     Ro_hi=a.Ro_hi, R_ts=a.R_ts, eta_s=a.eta_s, rho_min=a.rho_min,
                     dg_floor=a.dg_floor, T_c=a.T_c, T_o=a.T_o, escape=a.escape, esc_kappa_o=a.esc_kappa_o,
                     esc_ell_b=a.esc_ell_b, esc_hyst=a.esc_hyst, esc_gate=a.esc_gate,
                     esc_gate_follower=a.esc_gate if a.esc_gate_follower is None else a.esc_gate_follower,
                     esc_v_stall=a.esc_v_stall, esc_ahead_pow=a.esc_ahead_pow, esc_kappa_c=a.esc_kappa_c,
                     esc_pair_gate=a.esc_pair_gate)


def hand_distance(sc: Scenario, i: int) -> float:
    """(G0): l_i = delta_{0,i} / d_i, the hand point's distance ahead of vessel i's CG."""
    g = sc.guidance
    return vessel_ell(delta0=g.delta0, degree=sc.graph.degree(i), degree_normalize=g.degree_normalize)


def guidance_params(sc: Scenario, i: int) -> GuidanceParams:
    """Guidance-law parameters (G0)-(G9), (F1) of vessel index i (0-based)."""
    g = sc.guidance
    cvx, cvy = sc.current.velocity
    hops = sc.graph.hops()
    neighbors = tuple(
        NeighborSpec(vessel_id=j + 1, weight=float(a_ij), offset=formation_offset(sc, j),
                     ell=hand_distance(sc, j), parent=hops[j] < hops[i])
        for j, a_ij in sc.graph.neighbors(i))
    return GuidanceParams(
        vessel_id=i + 1, dt_ctrl=sc.sim.dt_ctrl, a0=float(sc.graph.a0[i]), neighbors=neighbors,
        offset=formation_offset(sc, i), reference=reference_path(sc),
        K=(float(g.K[0]), float(g.K[1])), delta0=g.delta0, eps=g.eps,
        u_min=g.u_min, u_max=g.u_max, r_max=g.r_max, T_f=g.T_f,
        degree_normalize=g.degree_normalize, neighbor_hand=g.neighbor_hand, lead_comp=g.lead_comp,
        sway_comp=g.sway_comp, eps_v=g.eps_v, m_u=sc.vessels.m_u[i],
        current_x=cvx, current_y=cvy, current_known=sc.current.known, apf=apf_params(sc),
        course_slots=tuple(formation_offset(sc, j) for j in range(sc.N)) if sc.apf.escape == "vortex" else (),
        guid_every=sc.sim.guid_every)


def hold_params(sc: Scenario) -> HoldParams:
    """(F2): how a controller continues the guidance command between guidance steps (sim.dt_guid)."""
    return HoldParams(dt_ctrl=sc.sim.dt_ctrl, every=sc.sim.guid_every, T_f=sc.guidance.T_f)


def rbf_params(sc: Scenario) -> RbfParams:
    """Eq. (C3): the RBF grid."""
    n = sc.nn
    return RbfParams(c_u=tuple(n.c_u), c_v=tuple(n.c_v), c_r=tuple(n.c_r), w_u=n.w_u, w_v=n.w_v, w_r=n.w_r)


def controller_params(sc: Scenario, i: int) -> ControllerParams:
    """Controller parameters (C1)-(C5), (Q1) of vessel index i (0-based)."""
    c, d = sc.control, sc.disturbance
    m_u, m_r = sc.vessels.m_u[i], sc.vessels.m_r[i]
    common = dict(sigma_a=c.sigma_a, sigma_W=c.sigma_W, alpha0=c.alpha0, alpha_min=c.alpha_min,
                  alpha_max=c.alpha_max, sign=c.sign, phi_b=c.phi_b, I_max=c.I_max)
    surge = ChannelParams(m=m_u, l=c.l_u, b=c.b_u, eta=c.eta_u,
                          dbar=(d.A_u / m_u) if c.use_dbar else 0.0,
                          rho=c.rho_u, gamma_W=c.gamma1, gamma_alpha=c.gamma2,
                          tau_max=c.tau_u_max, o=sc.quant.o_u, **common)
    yaw = ChannelParams(m=m_r, l=c.l_r, b=c.b_r, eta=c.eta_r,
                        dbar=(math.sqrt(2.0) * d.A_r / m_r) if c.use_dbar else 0.0,
                        rho=c.rho_r, gamma_W=c.gamma3, gamma_alpha=c.gamma4,
                        tau_max=c.tau_r_max, o=sc.quant.o_r, **common)
    return ControllerParams(vessel_id=i + 1, dt_ctrl=sc.sim.dt_ctrl, surge=surge, yaw=yaw, nn=rbf_params(sc))


def hull_params(sc: Scenario, i: int) -> HullParams:
    """Eq. (P3): hull of vessel index i (0-based)."""
    v = sc.vessels
    return HullParams(m_u=v.m_u[i], m_v=v.m_v[i], m_r=v.m_r[i], X_uuu=v.X_uuu, X_uu=v.X_uu, X_u=v.X_u,
                      m_23=v.m_23, N_rr=v.N_rr, N_r=v.N_r, N_vr=v.N_vr, Y_v=v.Y_v, Y_vv=v.Y_vv, Y_rv=v.Y_rv)


def initial_state(sc: Scenario, i: int) -> State:
    """Initial condition of vessel index i (spec §8, R23)."""
    p = sc.init.p[i]
    return (float(p[0]), float(p[1]), sc.init.psi0(i, sc.reference), sc.init.u, sc.init.v, sc.init.r)


def current(sc: Scenario) -> Current:
    """Eq. (P1): the ocean current."""
    vx, vy = sc.current.velocity
    return Current(vx=vx, vy=vy)


def disturbance(sc: Scenario) -> Disturbance:
    """Eq. (P3): the wave disturbance amplitudes."""
    d = sc.disturbance
    return Disturbance(A_u=d.A_u, A_v=d.A_v, A_r=d.A_r)


def fleet_plant(sc: Scenario) -> FleetPlant:
    """The plant of the whole fleet at k = 0."""
    return FleetPlant(hulls=[hull_params(sc, i) for i in range(sc.N)], disturbance=disturbance(sc),
                      current=current(sc), dt_ctrl=sc.sim.dt_ctrl, dt_plant=sc.sim.dt_plant,
                      initial=[initial_state(sc, i) for i in range(sc.N)])


def obstacle_velocities(sc: Scenario) -> list[tuple[float, float]] | None:
    """§17: the constant velocity of every obstacle (scenario order), None when none moves (fixed obstacles:
    the plant and the laws then run exactly the code of a fixed-obstacle scenario)."""
    return [tuple(map(float, v)) for v in sc.obstacle_velocities()] if sc.moving else None  # type: ignore[misc]


def obstacle_positions(p0: list[tuple[float, float]], vel: list[tuple[float, float]] | None, t: float
                       ) -> list[tuple[float, float]]:
    """§17, the plant's contacts: p_b(t) = p_b(0) + v_b t (constant velocity, t = k dt_ctrl, never
    accumulated); a fixed obstacle (v = 0, or ``vel`` None) keeps its position object exactly."""
    if vel is None:
        return p0
    return [p if (v[0] == 0.0 and v[1] == 0.0) else (p[0] + v[0] * t, p[1] + v[1] * t) for p, v in zip(p0, vel)]


def in_range_index(xi: float, yi: float, points: list[tuple[float, float]], rng: float | None) -> list[int]:
    """Indices of the contacts within the sensor range (``sensing.range``; None = unlimited), in order."""
    if rng is None:
        return list(range(len(points)))
    r2 = rng * rng
    return [b for b, p in enumerate(points) if (p[0] - xi) ** 2 + (p[1] - yi) ** 2 <= r2]


def in_range(xi: float, yi: float, points: list[tuple[float, float]], rng: float | None
             ) -> list[tuple[float, float]]:
    """Contacts within the sensor range (``sensing.range``; None = unlimited)."""
    if rng is None:
        return points
    r2 = rng * rng
    return [p for p in points if (p[0] - xi) ** 2 + (p[1] - yi) ** 2 <= r2]
