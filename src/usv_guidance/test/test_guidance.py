"""Tests of the guidance law (G0)-(G5), (G9), the command filter (F1) and the broadcast (G2)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_guidance.apf import ApfParams, obstacle_gradient, repulsive_gains, repulsive_term, vessel_gradient
from usv_guidance.guidance import (
    SWAY_MODES,
    Broadcast,
    GuidanceLaw,
    GuidanceOutput,
    GuidanceParams,
    NeighborSpec,
    broadcast,
    vessel_ell,
)
from usv_guidance.reference import FormationOffset, ReferencePath

DT = 0.01
REF = ReferencePath(x0=0.0, vx=1.0, y0=-2.61, vy=1.12)
VC = (0.1 * math.cos(math.radians(30.0)), 0.1 * math.sin(math.radians(30.0)))
PAPER_APF = ApfParams(R_lo=5.0, R_hi=8.0, inside="zero", eps_b=0.05, Ro_lo=2.0, Ro_hi=4.5, R_ts=5.0,
                      eta_s=100000.0, rho_min=0.01, dg_floor=0.0, T_c=1.0, T_o=1.0)
DEFAULT_APF = ApfParams(R_lo=5.0, R_hi=8.0, inside="clamp", eps_b=0.05, Ro_lo=3.0, Ro_hi=10.0, R_ts=5.0,
                        eta_s=100.0, rho_min=0.01, dg_floor=1.5, T_c=0.02, T_o=1.0)
# spec §3 graph (R2), 0-based rows: USV2 <- USV1, USV4 etc.
GRAPH_A = ((0, 0, 0, 0, 0), (1, 0, 0, 1, 0), (1, 0, 0, 0, 1), (0, 1, 0, 0, 0), (0, 0, 1, 0, 0))
GRAPH_A0 = (1, 0, 0, 0, 0)
M_U = (12.9, 25.8, 38.7, 51.6, 64.5)


def offsets(scale: float) -> tuple[FormationOffset, ...]:
    """(G1), §11 formation block; scale 1 = paper, 3 = default."""
    base = ((0.0, 0.0), (-3.5, 0.0), (0.0, -3.5), (-7.0, 0.0), (0.0, -7.0))
    amp = ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 0.0), (0.0, 1.0))
    div = (1.0, 32.0, 32.0, 16.0, 16.0)
    return tuple(
        FormationOffset(bx=scale * b[0], by=scale * b[1], ax=a[0], ay=a[1], div=dv, phase=30.0)
        for b, a, dv in zip(base, amp, div)
    )


def fleet(
    *,
    scale: float = 3.0,
    degree_normalize: bool = True,
    neighbor_hand: bool = True,
    lead_comp: bool = True,
    current_known: bool = True,
    K: tuple[float, float] = (2.0, 2.0),
    delta0: float = 1.5,
    eps: float = 2.0,
    sway_comp: str = "injection",
    apf: ApfParams = DEFAULT_APF,
) -> list[GuidanceParams]:
    """All five GuidanceParams of the spec §3 fleet (default-scenario values unless overridden)."""
    offs = offsets(scale)
    deg = [sum(GRAPH_A[i]) + GRAPH_A0[i] for i in range(5)]
    ells = [vessel_ell(delta0=delta0, degree=deg[i], degree_normalize=degree_normalize) for i in range(5)]
    out = []
    for i in range(5):
        nbrs = tuple(
            NeighborSpec(vessel_id=j + 1, weight=float(GRAPH_A[i][j]), offset=offs[j], ell=ells[j])
            for j in range(5) if GRAPH_A[i][j]
        )
        out.append(GuidanceParams(
            vessel_id=i + 1, dt_ctrl=DT, a0=float(GRAPH_A0[i]), neighbors=nbrs, offset=offs[i], reference=REF,
            K=K, delta0=delta0, eps=eps, u_min=-0.5, u_max=2.5, r_max=0.6, T_f=0.2,
            degree_normalize=degree_normalize, neighbor_hand=neighbor_hand, lead_comp=lead_comp,
            sway_comp=sway_comp, eps_v=0.5, m_u=M_U[i], current_x=VC[0], current_y=VC[1],
            current_known=current_known, apf=apf,
        ))
    return out


def rot_t(psi: float, a: np.ndarray) -> np.ndarray:
    """R(psi)^T a."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, s], [-s, c]]) @ a


def lead_shift(pdx: float, pdy: float, vdx: float, vdy: float, v0x: float, v0y: float, ell: float) -> tuple[float, float]:
    """(G1), C4, written independently: p_id + ell c_hat, c_hat = (p0dot + pdot_id)/max(||.||, 1e-6)."""
    c = np.array([v0x + vdx, v0y + vdy])
    shifted = np.array([pdx, pdy]) + ell * c / max(float(np.hypot(*c)), 1e-6)
    return float(shifted[0]), float(shifted[1])


def reference_step(
    p: GuidanceParams, *, k: int, x: float, y: float, psi: float, v: float,
    neighbors: Mapping[int, Broadcast], others: Sequence[tuple[float, float]],
    obstacles: Sequence[tuple[float, float]],
) -> dict[str, Any]:
    """(G1)-(G5) written independently with numpy and the public (G1)/(A*) functions."""
    t = k * p.dt_ctrl
    p0x, p0y, v0x, v0y = p.reference.at(t)
    p0, v0 = np.array([p0x, p0y]), np.array([v0x, v0y])

    def slot(off: FormationOffset, ell: float) -> tuple[np.ndarray, np.ndarray]:
        """(G1): (p~_id, pdot_id)."""
        pdx, pdy, vdx, vdy = off.at(t)
        if p.lead_comp:
            pdx, pdy = lead_shift(pdx, pdy, vdx, vdy, v0x, v0y, ell)
        return np.array([pdx, pdy]), np.array([vdx, vdy])

    pi = np.array([x, y])
    pt_i, vd_i = slot(p.offset, p.ell)
    E = p.a0 * (pi - p0 - pt_i)
    F = p.a0 * (v0 + vd_i)
    for n in p.neighbors:
        b = neighbors[n.vessel_id]
        pt_j, vd_j = slot(n.offset, n.ell)
        E = E + n.weight * (pi - np.array([b.hx, b.hy]) - (pt_i - pt_j))
        F = F + n.weight * (np.array([b.hdx, b.hdy]) + vd_i - vd_j)
    d = p.degree
    e = E / d
    Gc = np.zeros(2)
    for ox, oy in others:
        Gc += np.array(vessel_gradient(x, y, ox, oy, p.apf))
    Go = np.zeros(2)
    for bx, by in obstacles:
        Go += np.array(obstacle_gradient(x, y, bx, by, float(e[0]), float(e[1]), p.apf))
    zif = np.array(repulsive_term(*Gc, *Go, *repulsive_gains(m_u=p.m_u, n_i=p.n_i, apf=p.apf)))
    z = rot_t(psi, E)
    zbar = z + np.array([p.delta0_i, 0.0])
    wif = rot_t(psi, zif)
    q = zbar + wif
    Pi = math.sqrt(float(q @ q) + p.eps_i**2)
    Kq = np.array(p.K_i) * q / Pi
    ff = rot_t(psi, F)
    cur = d * rot_t(psi, np.array([p.current_x, p.current_y])) if p.current_known else np.zeros(2)
    if p.sway_comp == "injection":
        sw = -q * d * v * q[1] / (float(q @ q) + (p.n_i * p.eps_v) ** 2)
    elif p.sway_comp == "direct":
        sw = np.array([0.0, -d * v])
    elif p.sway_comp == "paper":
        sw = -(q / Pi) * z[1] * d * v - (q / Pi) * wif[1] * v
    else:
        sw = np.zeros(2)
    w = -Kq + ff - cur + sw
    mag = np.abs(Kq) + np.abs(ff) + np.abs(cur) + np.abs(sw)
    return dict(E=E, F=F, z=z, q=q, zif=zif, Pi=Pi, w=w, mag=mag, u_raw=w[0] / d, r_raw=w[1] / p.delta0_i,
                Gc=Gc, Go=Go)


def close(a: float, b: float, scale: float = 1.0, rel: float = 1e-9) -> bool:
    """|a − b| <= rel (1 + scale + |b|)."""
    return abs(a - b) <= rel * (1.0 + abs(scale) + abs(b))


# ---------------------------------------------------------------- (G2) broadcast


@settings(deadline=None)
@given(x=st.floats(-100, 100), y=st.floats(-100, 100), psi=st.floats(-7, 7), r=st.floats(-1, 1),
       xd=st.floats(-3, 3), yd=st.floats(-3, 3), ell=st.floats(0, 5))
def test_broadcast_hand_point_and_rate(x: float, y: float, psi: float, r: float, xd: float, yd: float,
                                       ell: float) -> None:
    """(G2): h = p + ℓ[cos ψ, sin ψ], ḣ = ṗ + ℓ r[−sin ψ, cos ψ] (= d/dt h), or h = p, ḣ = ṗ."""
    b = broadcast(vessel_id=3, k=7, x=x, y=y, psi=psi, r=r, xdot=xd, ydot=yd, ell=ell, neighbor_hand=True)
    assert (b.vessel_id, b.k) == (3, 7)
    assert b.hx == pytest.approx(x + ell * math.cos(psi), abs=1e-12)
    assert b.hy == pytest.approx(y + ell * math.sin(psi), abs=1e-12)
    assert b.hdx == pytest.approx(xd - ell * r * math.sin(psi), abs=1e-12)
    assert b.hdy == pytest.approx(yd + ell * r * math.cos(psi), abs=1e-12)
    h = 1e-5

    def hand(s: float) -> Broadcast:
        """(G2) along the motion, at time offset s."""
        return broadcast(vessel_id=3, k=7, x=x + xd * s, y=y + yd * s, psi=psi + r * s, r=r, xdot=xd,
                         ydot=yd, ell=ell, neighbor_hand=True)

    assert (hand(h).hx - hand(-h).hx) / (2 * h) == pytest.approx(b.hdx, abs=1e-6)
    assert (hand(h).hy - hand(-h).hy) / (2 * h) == pytest.approx(b.hdy, abs=1e-6)
    b0 = broadcast(vessel_id=3, k=7, x=x, y=y, psi=psi, r=r, xdot=xd, ydot=yd, ell=ell, neighbor_hand=False)
    assert (b0.hx, b0.hy, b0.hdx, b0.hdy) == (x, y, xd, yd)


# ---------------------------------------------------------------- (G0) derived parameters


def test_derived_parameters() -> None:
    """(G0), (A5), R3: d_i, K_i, eps_i, delta0_i, ℓ_i, n_i for both degree_normalize settings."""
    f = fleet()
    assert [p.degree for p in f] == [1.0, 2.0, 2.0, 1.0, 1.0]
    p2 = f[1]
    assert p2.K_i == (4.0, 4.0) and p2.eps_i == 4.0 and p2.delta0_i == 3.0 and p2.ell == 1.5 and p2.n_i == 2.0
    q2 = fleet(degree_normalize=False)[1]
    assert q2.K_i == (2.0, 2.0) and q2.eps_i == 2.0 and q2.delta0_i == 1.5 and q2.ell == 0.75 and q2.n_i == 1.0
    assert vessel_ell(delta0=1.5, degree=2.0, degree_normalize=True) == 1.5
    assert vessel_ell(delta0=1.5, degree=2.0, degree_normalize=False) == 0.75
    assert [n.ell for n in p2.neighbors] == [1.5, 1.5]
    with pytest.raises(ValueError, match="degree"):
        vessel_ell(delta0=1.5, degree=0.0, degree_normalize=True)


# ---------------------------------------------------------------- equilibrium


def equilibrium(params: list[GuidanceParams], k: int) -> tuple[list[tuple[float, float, float]], dict[int, Broadcast]]:
    """Positions/headings where every q_i = 0 (no APF), and consistent broadcasts (ḣ_j = slot velocity).

    Solves (diag(d) − A) x = −delta0_i e_i + [neighbor_hand] sum_j a_ij ℓ_j e_j for x_i = p_i − p_0 − p~_id,
    with e_i = [cos ψ_i, sin ψ_i] and ψ_i the desired course of slot i (G1).
    """
    t = k * DT
    p0x, p0y, v0x, v0y = REF.at(t)
    n = len(params)
    psi, pt, vslot = [], [], []
    for p in params:
        pdx, pdy, vdx, vdy = p.offset.at(t)
        if p.lead_comp:
            pdx, pdy = lead_shift(pdx, pdy, vdx, vdy, v0x, v0y, p.ell)
        psi.append(math.atan2(v0y + vdy, v0x + vdx))
        pt.append((pdx, pdy))
        vslot.append((v0x + vdx, v0y + vdy))
    M = np.zeros((n, n))
    rhs = np.zeros((n, 2))
    for i, p in enumerate(params):
        M[i, i] = p.degree
        e_i = np.array([math.cos(psi[i]), math.sin(psi[i])])
        rhs[i] = -p.delta0_i * e_i
        for nb in p.neighbors:
            j = nb.vessel_id - 1
            M[i, j] -= nb.weight
            if p.neighbor_hand:
                rhs[i] += nb.weight * nb.ell * np.array([math.cos(psi[j]), math.sin(psi[j])])
    X = np.linalg.solve(M, rhs)
    states = [(p0x + pt[i][0] + X[i, 0], p0y + pt[i][1] + X[i, 1], psi[i]) for i in range(n)]
    bcs = {
        i + 1: broadcast(vessel_id=i + 1, k=k, x=states[i][0], y=states[i][1], psi=psi[i], r=0.0,
                         xdot=vslot[i][0], ydot=vslot[i][1], ell=params[i].ell,
                         neighbor_hand=params[i].neighbor_hand)
        for i in range(n)
    }
    return states, bcs


@pytest.mark.parametrize("current_known", [True, False])
@pytest.mark.parametrize(("degree_normalize", "neighbor_hand", "lead_comp"),
                         list(itertools.product([True, False], repeat=3)))
@pytest.mark.parametrize("k", [0, 1234, 15999])
def test_equilibrium_gives_feed_forward(degree_normalize: bool, neighbor_hand: bool, lead_comp: bool,
                                        current_known: bool, k: int) -> None:
    """(G5) at equilibrium: q = 0, w = R^T F − d_i R^T V_c, so u_d = |ṗ_slot| − (R^T V_c)_x, r_d = −d_i (R^T V_c)_y/δ0_i."""
    params = fleet(degree_normalize=degree_normalize, neighbor_hand=neighbor_hand, lead_comp=lead_comp,
                   current_known=current_known)
    states, bcs = equilibrium(params, k)
    t = k * DT
    for i, p in enumerate(params):
        x, y, psi = states[i]
        law = GuidanceLaw(p)
        nb = {n.vessel_id: bcs[n.vessel_id] for n in p.neighbors}
        out = law.step(k=k, x=x, y=y, psi=psi, v=0.0, neighbors=nb, others=[], obstacles=[])
        assert math.hypot(out.qx, out.qy) < 1e-9
        # z_i = −delta0_i e1 (the hand point is in its slot)
        assert out.zx == pytest.approx(-p.delta0_i, abs=1e-9) and abs(out.zy) < 1e-9
        # feed-forward from the broadcasts, computed here
        F = p.a0 * (np.array(REF.at(t)[2:]) + np.array(p.offset.at(t)[2:]))
        for n in p.neighbors:
            b = bcs[n.vessel_id]
            F = F + n.weight * (np.array([b.hdx, b.hdy]) + np.array(p.offset.at(t)[2:]) - np.array(n.offset.at(t)[2:]))
        ff = rot_t(psi, F)
        vcb = rot_t(psi, np.array(VC)) if current_known else np.zeros(2)
        assert out.u_d_raw == pytest.approx(ff[0] / p.degree - vcb[0], abs=1e-9)
        assert out.r_d_raw == pytest.approx((ff[1] - p.degree * vcb[1]) / p.delta0_i, abs=1e-9)
        # psi is the desired course: R^T F is along the surge axis, |.| = d_i |slot speed|
        vx, vy = REF.at(t)[2] + p.offset.at(t)[2], REF.at(t)[3] + p.offset.at(t)[3]
        assert ff[1] == pytest.approx(0.0, abs=1e-12)
        assert out.u_d_raw == pytest.approx(math.hypot(vx, vy) - vcb[0], abs=1e-9)
        assert out.r_d_raw == pytest.approx(-p.degree * vcb[1] / p.delta0_i, abs=1e-9)
        assert not out.vessel_active and not out.obstacle_active
        # first call: x_f = x_c
        assert (out.u_dc, out.r_dc, out.u_dc_dot, out.r_dc_dot) == (out.u_d, out.r_d, 0.0, 0.0)


def test_equilibrium_default_fleet_with_real_others() -> None:
    """(A2), R27: in the default geometry the desired spacing is > R_hi, so the real fleet is no perturbation."""
    params = fleet()
    k = 4321
    states, bcs = equilibrium(params, k)
    for i, p in enumerate(params):
        x, y, psi = states[i]
        nb = {n.vessel_id: bcs[n.vessel_id] for n in p.neighbors}
        others = [(s[0], s[1]) for j, s in enumerate(states) if j != i]
        out = GuidanceLaw(p).step(k=k, x=x, y=y, psi=psi, v=0.0, neighbors=nb, others=others, obstacles=[])
        ref = GuidanceLaw(p).step(k=k, x=x, y=y, psi=psi, v=0.0, neighbors=nb, others=[], obstacles=[])
        assert not out.vessel_active
        assert out == ref
        # slot speed ≈ 1.5 m/s minus the along-course current 0.1 cos(30° − 48.24°) ≈ 0.095 m/s
        assert out.u_d == pytest.approx(1.5014 - 0.095, abs=0.08) and not out.u_sat and not out.r_sat


# ---------------------------------------------------------------- against the independent reference


@st.composite
def scenarios(draw: st.DrawFn) -> tuple[GuidanceParams, dict[str, Any]]:
    """Random parameters (every flag and sway mode) and a random state with nearby vessels/obstacles."""
    coord = st.floats(-15.0, 15.0)
    apf = draw(st.sampled_from([PAPER_APF, DEFAULT_APF, dataclasses.replace(DEFAULT_APF, inside="zero")]))
    n_nb = draw(st.integers(0, 2))
    a0 = draw(st.sampled_from([0.0, 1.0])) if n_nb else 1.0

    def offset() -> FormationOffset:
        """(G1): a random slot."""
        return FormationOffset(bx=draw(coord), by=draw(coord), ax=draw(st.floats(-2, 2)), ay=draw(st.floats(-2, 2)),
                               div=draw(st.floats(1.0, 40.0)), phase=draw(st.floats(-30, 30)))

    nbrs = tuple(NeighborSpec(vessel_id=j + 2, weight=draw(st.floats(0.25, 2.0)), offset=offset(),
                              ell=draw(st.floats(0.0, 3.0))) for j in range(n_nb))
    params = GuidanceParams(
        vessel_id=1, dt_ctrl=draw(st.sampled_from([0.005, 0.01, 0.02])), a0=a0, neighbors=nbrs, offset=offset(),
        reference=ReferencePath(x0=draw(coord), vx=draw(st.floats(-2, 2)), y0=draw(coord), vy=draw(st.floats(-2, 2))),
        K=(draw(st.floats(0.05, 3.0)), draw(st.floats(0.05, 3.0))), delta0=draw(st.floats(0.05, 2.0)),
        eps=draw(st.floats(0.01, 3.0)), u_min=-0.5, u_max=2.5, r_max=0.6, T_f=0.2,
        degree_normalize=draw(st.booleans()), neighbor_hand=draw(st.booleans()), lead_comp=draw(st.booleans()),
        sway_comp=draw(st.sampled_from(SWAY_MODES)), eps_v=draw(st.floats(0.05, 1.0)), m_u=draw(st.floats(5.0, 70.0)),
        current_x=draw(st.floats(-0.2, 0.2)), current_y=draw(st.floats(-0.2, 0.2)), current_known=draw(st.booleans()),
        apf=apf,
    )
    k = draw(st.integers(0, 20000))
    x, y = draw(coord), draw(coord)
    near = st.tuples(st.floats(-12, 12), st.floats(-12, 12)).map(lambda d: (x + d[0], y + d[1]))
    state = dict(
        k=k, x=x, y=y, psi=draw(st.floats(-4.0, 4.0)), v=draw(st.floats(-0.5, 0.5)),
        neighbors={n.vessel_id: Broadcast(vessel_id=n.vessel_id, k=k, hx=draw(coord), hy=draw(coord),
                                          hdx=draw(st.floats(-2, 2)), hdy=draw(st.floats(-2, 2))) for n in nbrs},
        others=draw(st.lists(near, max_size=4)), obstacles=draw(st.lists(near, max_size=3)),
    )
    return params, state


@settings(max_examples=300, deadline=None)
@given(sc=scenarios())
def test_step_matches_independent_reference(sc: tuple[GuidanceParams, dict[str, Any]]) -> None:
    """(G1)-(G5), (G9): the inlined law equals a plain re-implementation from the public functions."""
    params, state = sc
    out = GuidanceLaw(params).step(**state)
    ref = reference_step(params, **state)
    zs = float(np.abs(ref["zif"]).sum())
    assert close(out.ex, ref["E"][0], 1e3) and close(out.ey, ref["E"][1], 1e3)
    assert close(out.zx, ref["z"][0], 1e3) and close(out.zy, ref["z"][1], 1e3)
    assert close(out.zifx, ref["zif"][0], zs) and close(out.zify, ref["zif"][1], zs)
    assert close(out.qx, ref["q"][0], zs + 1e3) and close(out.qy, ref["q"][1], zs + 1e3)
    assert close(out.Pi, ref["Pi"], zs + 1e3)
    d, dl = params.degree, params.delta0_i
    assert close(out.u_d_raw, ref["u_raw"], float(ref["mag"][0]) / d, rel=1e-8)
    assert close(out.r_d_raw, ref["r_raw"], float(ref["mag"][1]) / dl, rel=1e-8)
    # (G9) clip and flags
    assert out.u_d == min(params.u_max, max(params.u_min, out.u_d_raw))
    assert out.r_d == min(params.r_max, max(-params.r_max, out.r_d_raw))
    assert out.u_sat == (not params.u_min <= out.u_d_raw <= params.u_max)
    assert out.r_sat == (not -params.r_max <= out.r_d_raw <= params.r_max)
    assert out.vessel_active == bool(np.any(ref["Gc"] != 0.0) or any(
        vessel_gradient(state["x"], state["y"], ox, oy, params.apf) != (0.0, 0.0) for ox, oy in state["others"]))
    assert out.obstacle_active == any(
        math.hypot(state["x"] - bx, state["y"] - by) < params.apf.Ro_hi for bx, by in state["obstacles"])
    assert (out.vessel_id, out.k) == (1, state["k"])


# ---------------------------------------------------------------- (G5) sway modes


def _perturbed(p: GuidanceParams) -> dict[str, Any]:
    """A state of the leader away from equilibrium, with sway, one nearby vessel and one obstacle."""
    k = 500
    t = k * DT
    p0x, p0y, _, _ = REF.at(t)
    return dict(k=k, x=p0x + 1.2, y=p0y - 0.7, psi=0.6, v=0.3, neighbors={},
                others=[(p0x + 7.0, p0y - 0.5)], obstacles=[(p0x + 6.0, p0y + 5.0)])


@pytest.mark.parametrize("mode", SWAY_MODES)
def test_sway_modes(mode: str) -> None:
    """(G5): each sway-compensation term exactly as written, relative to mode "none"."""
    base = fleet()[0]
    p = dataclasses.replace(base, sway_comp=mode)
    s = _perturbed(p)
    out = GuidanceLaw(p).step(**s)
    none = GuidanceLaw(dataclasses.replace(base, sway_comp="none")).step(**s)
    assert out.vessel_active and out.obstacle_active
    d, dl, v = p.degree, p.delta0_i, s["v"]
    q = np.array([out.qx, out.qy])
    wif = rot_t(s["psi"], np.array([out.zifx, out.zify]))
    if mode == "injection":
        dw = -q * d * v * q[1] / (float(q @ q) + (p.n_i * p.eps_v) ** 2)
    elif mode == "direct":
        dw = np.array([0.0, -d * v])
    elif mode == "paper":
        dw = -(q / out.Pi) * out.zy * d * v - (q / out.Pi) * wif[1] * v
    else:
        dw = np.zeros(2)
    assert (out.u_d_raw - none.u_d_raw) * d == pytest.approx(dw[0], rel=1e-9, abs=1e-12)
    assert (out.r_d_raw - none.r_d_raw) * dl == pytest.approx(dw[1], rel=1e-9, abs=1e-12)
    # v = 0: every mode reduces to "none"
    s0 = dict(s, v=0.0)
    a = GuidanceLaw(p).step(**s0)
    b = GuidanceLaw(dataclasses.replace(base, sway_comp="none")).step(**s0)
    assert (a.u_d_raw, a.r_d_raw) == pytest.approx((b.u_d_raw, b.r_d_raw), abs=1e-15)


def test_injection_cancels_the_sway_scalar() -> None:
    """(G5)/(G6): q · Δw = −d_i v q_y ||q||²/(||q||² + (n_i eps_v)²) -> −d_i v q_y for ||q|| ≫ eps_v."""
    base = fleet()[0]
    s = dict(_perturbed(base), others=[], obstacles=[])
    s["x"] += 20.0  # large error: ||q|| ≫ n eps_v
    out = GuidanceLaw(base).step(**s)
    none = GuidanceLaw(dataclasses.replace(base, sway_comp="none")).step(**s)
    q = np.array([out.qx, out.qy])
    dw = np.array([(out.u_d_raw - none.u_d_raw) * base.degree, (out.r_d_raw - none.r_d_raw) * base.delta0_i])
    target = -base.degree * s["v"] * q[1]
    assert float(q @ dw) == pytest.approx(target * (q @ q) / (q @ q + (base.n_i * base.eps_v) ** 2), rel=1e-9)
    assert float(q @ dw) == pytest.approx(target, rel=1e-3)


# ---------------------------------------------------------------- (G9) clip flags


def test_clip_flags() -> None:
    """(G9): u_d in [u_min, u_max], |r_d| <= r_max, with the flags set exactly when clipped."""
    p = fleet()[0]
    k = 100
    p0x, p0y, v0x, v0y = REF.at(k * DT)
    course = math.atan2(v0y, v0x)
    law = GuidanceLaw(p)

    def run(dx: float, dy: float, psi: float) -> GuidanceOutput:
        """(G9): one fresh step with the leader at p_0 + (dx, dy)."""
        law.reset()
        return law.step(k=k, x=p0x + dx, y=p0y + dy, psi=psi, v=0.0, neighbors={}, others=[], obstacles=[])

    far = 30.0
    behind = run(-far * math.cos(course), -far * math.sin(course), course)  # slot far ahead
    assert behind.u_sat and behind.u_d == p.u_max and behind.u_d_raw > p.u_max
    ahead = run(far * math.cos(course), far * math.sin(course), course)  # slot far behind
    assert ahead.u_sat and ahead.u_d == p.u_min and ahead.u_d_raw < p.u_min
    left = run(-far * math.sin(course), far * math.cos(course), course)  # slot to starboard
    assert left.r_sat and left.r_d == -p.r_max and left.r_d_raw < -p.r_max
    right = run(far * math.sin(course), -far * math.cos(course), course)  # slot to port
    assert right.r_sat and right.r_d == p.r_max and right.r_d_raw > p.r_max
    ok = run(0.2, -0.1, course)
    assert not ok.u_sat and not ok.r_sat
    assert (ok.u_d, ok.r_d) == (ok.u_d_raw, ok.r_d_raw)


# ---------------------------------------------------------------- (F1) command filter


def test_filter_exact_discretisation() -> None:
    """(F1): x_f[0] = x_c[0]; derivative with the old state; step response 1 − exp(−n dt/T_f)."""
    p = fleet(current_known=True)[0]
    law = GuidanceLaw(p)
    states, _ = equilibrium([p], 0)
    x, y, psi = states[0]
    out0 = law.step(k=0, x=x, y=y, psi=psi, v=0.0, neighbors={}, others=[], obstacles=[])
    c0u, c0r = out0.u_d, out0.r_d
    assert (out0.u_dc, out0.r_dc, out0.u_dc_dot, out0.r_dc_dot) == (c0u, c0r, 0.0, 0.0)
    assert law.filter_state == (c0u, c0r)
    # from k = 1 on: a constant error that moves with the path -> constant commands c1
    p0x0, p0y0, _, _ = REF.at(0.0)
    n_steps = 120
    for m in range(1, n_steps + 1):
        p0x, p0y, _, _ = REF.at(m * DT)
        out = law.step(k=m, x=x + (p0x - p0x0) - 0.6, y=y + (p0y - p0y0) + 0.3, psi=psi, v=0.0,
                       neighbors={}, others=[], obstacles=[])
        if m == 1:
            c1u, c1r = out.u_d, out.r_d
            assert not out.u_sat and not out.r_sat and abs(c1u - c0u) > 0.1 and abs(c1r - c0r) > 0.05
        assert (out.u_d, out.r_d) == pytest.approx((c1u, c1r), abs=1e-12)
        n = m - 1  # steps of the filter since the input changed
        lam = 1.0 - math.exp(-n * DT / p.T_f)
        assert out.u_dc == pytest.approx(c0u + (c1u - c0u) * lam, abs=1e-12)
        assert out.r_dc == pytest.approx(c0r + (c1r - c0r) * lam, abs=1e-12)
        assert out.u_dc_dot == pytest.approx((c1u - out.u_dc) / p.T_f, abs=1e-10)
        assert out.r_dc_dot == pytest.approx((c1r - out.r_dc) / p.T_f, abs=1e-10)
    # reset: uninitialised again, the next call sets x_f = x_c
    law.reset()
    assert law.filter_state is None
    out = law.step(k=7, x=x, y=y, psi=psi, v=0.0, neighbors={}, others=[], obstacles=[])
    assert (out.u_dc, out.u_dc_dot, out.r_dc, out.r_dc_dot) == (out.u_d, 0.0, out.r_d, 0.0)


# ---------------------------------------------------------------- neighbours


def test_missing_or_wrong_neighbour_broadcast() -> None:
    """(G3): the mapping must hold every NeighborSpec id, each under its own id."""
    p = fleet()[1]  # USV2 <- USV1, USV4
    law = GuidanceLaw(p)
    b1 = Broadcast(vessel_id=1, k=0, hx=0.0, hy=0.0, hdx=1.0, hdy=1.0)
    b4 = Broadcast(vessel_id=4, k=0, hx=-20.0, hy=0.0, hdx=1.0, hdy=1.0)
    kw = dict(k=0, x=-10.0, y=0.0, psi=0.8, v=0.0, others=[], obstacles=[])
    with pytest.raises(KeyError):
        law.step(neighbors={1: b1}, **kw)
    with pytest.raises(ValueError, match="vessel 1"):
        law.step(neighbors={1: b1, 4: b1}, **kw)
    out = law.step(neighbors={1: b1, 4: b4, 3: b1}, **kw)  # extra entries are ignored
    assert isinstance(out, GuidanceOutput)


def test_output_is_an_immutable_record() -> None:
    """(G5) output: an immutable named tuple equal to one built by its own constructor, typed fields."""
    p = fleet()[0]
    out = GuidanceLaw(p).step(k=0, x=1.0, y=2.0, psi=0.5, v=0.1, neighbors={}, others=[], obstacles=[])
    with pytest.raises(AttributeError):
        out.u_d = 0.0  # type: ignore[misc]
    twin = GuidanceOutput(**out._asdict())
    assert twin == out and hash(twin) == hash(out) and repr(twin) == repr(out)
    assert out._replace(k=3).k == 3
    assert type(out.k) is int and type(out.u_sat) is bool and type(out.u_d) is float


# ---------------------------------------------------------------- closed loop


def test_closed_loop_kinematic_two_vessels() -> None:
    """(G3)-(G5) closed loop on unicycles with current: the errors decrease, hand points reach their slots."""
    offs = offsets(3.0)
    common = dict(dt_ctrl=DT, reference=REF, K=(2.0, 2.0), delta0=1.5, eps=2.0, u_min=-0.5, u_max=2.5,
                  r_max=0.6, T_f=0.2, degree_normalize=True, neighbor_hand=True, lead_comp=True,
                  sway_comp="injection", eps_v=0.5, current_x=VC[0], current_y=VC[1], current_known=True,
                  apf=DEFAULT_APF)
    leader = GuidanceParams(vessel_id=1, a0=1.0, neighbors=(), offset=offs[0], m_u=12.9, **common)
    ell1 = vessel_ell(delta0=1.5, degree=leader.degree, degree_normalize=True)
    follower = GuidanceParams(
        vessel_id=2, a0=0.0, neighbors=(NeighborSpec(vessel_id=1, weight=1.0, offset=offs[0], ell=ell1),),
        offset=offs[1], m_u=25.8, **common)
    laws = [GuidanceLaw(leader), GuidanceLaw(follower)]
    course = REF.course()
    X = [[2.0, 3.0, course], [-12.0, -8.0, course]]  # [x, y, psi]
    K = 3000
    err0: list[float] = []
    errE: list[list[float]] = [[], []]
    q_last = [0.0, 0.0]
    min_pair = math.inf
    cmds_prev = [(0.0, 0.0), (0.0, 0.0)]  # u = v = r = 0 at t = 0 (R23)
    for k in range(K):
        # broadcasts from the measured state (G2), then every vessel's guidance step
        outs = []
        cmds = []
        bcs = {}
        for i, (x, y, psi) in enumerate(X):
            u_prev, r_prev = cmds_prev[i]  # the velocity the plant has now
            xdot = u_prev * math.cos(psi) + VC[0]
            ydot = u_prev * math.sin(psi) + VC[1]
            bcs[i + 1] = broadcast(vessel_id=i + 1, k=k, x=x, y=y, psi=psi, r=r_prev, xdot=xdot, ydot=ydot,
                                   ell=laws[i].params.ell, neighbor_hand=True)
        for i, (x, y, psi) in enumerate(X):
            nb = {n.vessel_id: bcs[n.vessel_id] for n in laws[i].params.neighbors}
            other = [(X[1 - i][0], X[1 - i][1])]
            out = laws[i].step(k=k, x=x, y=y, psi=psi, v=0.0, neighbors=nb, others=other, obstacles=[])
            outs.append(out)
            cmds.append((out.u_d, out.r_d))
            errE[i].append(math.hypot(out.ex, out.ey))
            q_last[i] = math.hypot(out.qx, out.qy)
        if k == 0:
            err0 = [errE[0][0], errE[1][0]]
        cmds_prev = cmds
        for i in range(2):  # forward Euler of the unicycle (P1) with v = 0
            x, y, psi = X[i]
            u, r = cmds[i]
            X[i] = [x + DT * (u * math.cos(psi) + VC[0]), y + DT * (u * math.sin(psi) + VC[1]), psi + DT * r]
        min_pair = min(min_pair, math.hypot(X[0][0] - X[1][0], X[0][1] - X[1][1]))
    t = K * DT
    p0x, p0y, _, _ = REF.at(t)
    for i, law in enumerate(laws):
        E = errE[i]
        assert E[-1] < 0.5 * err0[i]  # ||E|| decreased ...
        # ... to ||E|| = delta0_i (E -> −delta0_i e_psi: the hand point, not the CG, is in the slot) and stays
        assert all(abs(e - law.params.delta0_i) < 0.05 for e in E[-500:])
        assert q_last[i] < 0.05
        pdx, pdy, _, _ = law.params.offset.at(t)
        # metric error of spec §12 (original offsets): the lead compensation puts the CG on the slot
        assert math.hypot(X[i][0] - p0x - pdx, X[i][1] - p0y - pdy) < 0.3
    assert min_pair > DEFAULT_APF.R_lo


# ---------------------------------------------------------------- validation


def _good() -> dict[str, Any]:
    """Keyword arguments of a valid GuidanceParams (USV2 of the default fleet)."""
    p = fleet()[1]
    return {f.name: getattr(p, f.name) for f in dataclasses.fields(p)}


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("vessel_id", 1.5),
        ("dt_ctrl", 0.0),
        ("dt_ctrl", -0.01),
        ("dt_ctrl", math.nan),
        ("a0", -1.0),
        ("K", (0.0, 1.0)),
        ("K", (1.0,)),
        ("K", "ab"),
        ("K", (1.0, math.inf)),
        ("delta0", 0.0),
        ("eps", -1.0),
        ("u_max", -0.5),
        ("u_min", 3.0),
        ("r_max", 0.0),
        ("T_f", 0.0),
        ("T_f", -0.2),
        ("sway_comp", "bogus"),
        ("eps_v", 0.0),
        ("m_u", -1.0),
        ("current_x", math.nan),
        ("degree_normalize", 1),
        ("neighbor_hand", "yes"),
        ("lead_comp", None),
        ("current_known", 0),
        ("apf", {"R_lo": 5.0}),
        ("offset", (0.0, 0.0)),
        ("reference", None),
        ("neighbors", 3),
    ],
)
def test_guidance_params_validation(field: str, value: object) -> None:
    """(G0)-(G9), (F1): invalid values raise ValueError naming the field."""
    kw = _good()
    kw[field] = value
    with pytest.raises(ValueError, match=field):
        GuidanceParams(**kw)


def test_guidance_params_neighbour_validation() -> None:
    """(G3), R3: no self-loop, no duplicate neighbour, d_i > 0; NeighborSpec needs a_ij > 0, ℓ >= 0."""
    kw = _good()
    nb = kw["neighbors"][0]
    with pytest.raises(ValueError, match="neighbors"):
        GuidanceParams(**dict(kw, neighbors=(dataclasses.replace(nb, vessel_id=kw["vessel_id"]),)))
    with pytest.raises(ValueError, match="neighbors"):
        GuidanceParams(**dict(kw, neighbors=(nb, nb)))
    with pytest.raises(ValueError, match="neighbors"):
        GuidanceParams(**dict(kw, neighbors=("x",)))
    with pytest.raises(ValueError, match="degree"):
        GuidanceParams(**dict(kw, neighbors=(), a0=0.0))
    with pytest.raises(ValueError, match="weight"):
        NeighborSpec(vessel_id=1, weight=0.0, offset=nb.offset, ell=1.0)
    with pytest.raises(ValueError, match="ell"):
        NeighborSpec(vessel_id=1, weight=1.0, offset=nb.offset, ell=-1.0)
    with pytest.raises(ValueError, match="offset"):
        NeighborSpec(vessel_id=1, weight=1.0, offset=None, ell=1.0)  # type: ignore[arg-type]
    # lists are accepted and stored as tuples (hashable, frozen)
    p = GuidanceParams(**dict(kw, K=[2.0, 2.0], neighbors=list(kw["neighbors"])))
    assert p.K == (2.0, 2.0) and isinstance(p.neighbors, tuple)
    hash(p)
    with pytest.raises(ValueError, match="params"):
        GuidanceLaw(kw)  # type: ignore[arg-type]
