"""Distributed kinematic guidance law of one vessel: (G0)-(G5), (G9) and the command filter (F1).

Spec ALGORITHM.md §3, §5, §6 and the execution order of §8 (steps 2-7 and the filter part of 11).
Pure math on floats (no numpy, no rclpy). Each equation is one module function with its label in
the docstring ((G1) in :mod:`usv_guidance.reference`, (A2)-(A5) in :mod:`usv_guidance.apf`, (G2),
(G3), (G4), (G5), (G9), (F1) here); :meth:`GuidanceLaw.step` calls them in the order of §8, with
their per-vessel constants precomputed as plain tuples in :meth:`GuidanceLaw.__init__`. The
functions take and return floats and tuples only, so that a later vectorised fleet step can take
them over unchanged in form.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from .apf import (
    ApfParams,
    obstacle_constants,
    obstacle_gradient_sum,
    repulsive_gains,
    repulsive_term,
    vessel_constants,
    vessel_gradient_sum,
)
from .escape import escape_constants, vortex_obstacle_gradient_sum, vortex_vessel_gradient_sum
from .reference import FormationOffset, ReferencePath, SlotConstants, path_at, slot_at, slot_constants, slot_course

__all__ = [
    "SWAY_MODES",
    "Broadcast",
    "broadcast",
    "NeighborSpec",
    "GuidanceParams",
    "vessel_ell",
    "GuidanceOutput",
    "GuidanceLaw",
    "distributed_error",
    "constrained_error",
    "guidance_law",
    "output_limits",
    "command_filter",
]

#: Allowed values of GuidanceParams.sway_comp (G5).
SWAY_MODES: tuple[str, ...] = ("injection", "direct", "none", "paper")
_SWAY_CODE: dict[str, int] = {"injection": 0, "direct": 1, "none": 2, "paper": 3}


#: Builds a named tuple (Broadcast, GuidanceOutput) from one tuple without NamedTuple's keyword-parsing __new__.
_new = tuple.__new__


def _is_real(value: object) -> bool:
    """Validation helper for (G0)-(G5) parameters: a finite int/float that is not a bool."""
    return (not isinstance(value, bool)) and isinstance(value, (int, float)) and math.isfinite(value)


class Broadcast(NamedTuple):
    """Eq. (G2): what vessel j sends at step k, its hand point (or position) h_j and its rate ḣ_j (immutable)."""

    vessel_id: int  #: sender id
    k: int  #: control step the data belong to
    hx: float  #: h_j x, Earth frame, m
    hy: float  #: h_j y, Earth frame, m
    hdx: float  #: ḣ_j x, m/s
    hdy: float  #: ḣ_j y, m/s


def broadcast(
    *,
    vessel_id: int,
    k: int,
    x: float,
    y: float,
    psi: float,
    r: float,
    xdot: float,
    ydot: float,
    ell: float,
    neighbor_hand: bool,
) -> Broadcast:
    """Eq. (G2), R28: h = p + ℓ[cos ψ, sin ψ], ḣ = ṗ + ℓ r[−sin ψ, cos ψ] (or h = p, ḣ = ṗ); ṗ measured incl. current."""
    if neighbor_hand:
        c = math.cos(psi)
        s = math.sin(psi)
        lr = ell * r
        return _new(Broadcast, (vessel_id, k, x + ell * c, y + ell * s, xdot - lr * s, ydot + lr * c))
    return _new(Broadcast, (vessel_id, k, x, y, xdot, ydot))


@dataclass(frozen=True, kw_only=True, slots=True)
class NeighborSpec:
    """Eq. (G3): one communication neighbour j of vessel i (a_ij > 0), its slot and its ℓ_j."""

    vessel_id: int  #: j
    weight: float  #: a_ij > 0
    offset: FormationOffset  #: p_jd(t)
    ell: float  #: ℓ_j = delta_{0,j}/d_j of vessel j (see vessel_ell), m
    parent: bool = False  #: §16.2 parent edge: hop(j) < hop(i) in the nominal graph

    def __post_init__(self) -> None:
        """Eq. (G3): validate a_ij > 0, ℓ_j >= 0 and the offset type."""
        if isinstance(self.vessel_id, bool) or not isinstance(self.vessel_id, int):
            raise ValueError(f"NeighborSpec.vessel_id must be an int (got {self.vessel_id!r})")
        if not (_is_real(self.weight) and self.weight > 0.0):
            raise ValueError(f"NeighborSpec.weight must be a finite number > 0 (got {self.weight!r})")
        if not isinstance(self.offset, FormationOffset):
            raise ValueError(f"NeighborSpec.offset must be a FormationOffset (got {type(self.offset).__name__})")
        if not (_is_real(self.ell) and self.ell >= 0.0):
            raise ValueError(f"NeighborSpec.ell must be a finite number >= 0 (got {self.ell!r})")


def vessel_ell(*, delta0: float, degree: float, degree_normalize: bool) -> float:
    """Eqs. (G0), (G1): ℓ = delta_{0,i}/d_i, i.e. delta0 if degree_normalize else delta0/d_i."""
    if not degree > 0.0:
        raise ValueError(f"degree must be > 0 (got {degree!r})")
    delta0_i = degree * delta0 if degree_normalize else delta0
    return delta0_i / degree


@dataclass(frozen=True, kw_only=True, slots=True)
class GuidanceParams:
    """Eqs. (G0)-(G5), (G9), (F1), (A5): everything vessel i's guidance needs (spec §11 `guidance`)."""

    vessel_id: int  #: i (1-based in messages, §8.1)
    dt_ctrl: float  #: control step Δt (s)
    a0: float  #: a_i0, weight of the virtual leader (>= 0)
    neighbors: tuple[NeighborSpec, ...]  #: communication neighbours j with a_ij > 0
    offset: FormationOffset  #: own slot p_id(t)
    reference: ReferencePath  #: p_0(t)
    K: tuple[float, float]  #: (k_1, k_2) before (G0), m/s
    delta0: float  #: delta_0 before (G0), m
    eps: float  #: eps before (G0), m
    u_min: float  #: (G9) lower surge limit, m/s
    u_max: float  #: (G9) upper surge limit, m/s
    r_max: float  #: (G9) yaw-rate limit, rad/s
    T_f: float  #: (F1) filter time constant, s
    degree_normalize: bool  #: C1
    neighbor_hand: bool  #: C3 (how neighbours broadcast; must match the fleet)
    lead_comp: bool  #: C4
    sway_comp: str  #: "injection" | "direct" | "none" | "paper"
    eps_v: float  #: injection regulariser, m
    m_u: float  #: m_iu, kg (A5)
    current_x: float  #: V_c x, Earth frame, m/s
    current_y: float  #: V_c y, Earth frame, m/s
    current_known: bool  #: use − d_i R^T V_c in (G5)
    apf: ApfParams
    #: (E5): the slots p_jd of all vessels (entry j−1 = vessel j), for the desired courses ĉ_j of the
    #: others; only read with apf.escape = "vortex" (empty = every other vessel counts as head-on-free).
    course_slots: tuple[FormationOffset, ...] = ()
    #: (F1) at the guidance rate: the law runs every ``guid_every`` control steps (sim.dt_guid / dt_ctrl),
    #: so the filter advances by guid_every·Δt per step (the controller continues it in between, (F2))
    guid_every: int = 1

    def __post_init__(self) -> None:
        """Eqs. (G0)-(G9), (F1): coerce K/neighbors to tuples and validate; ValueError names the field."""
        if isinstance(self.vessel_id, bool) or not isinstance(self.vessel_id, int):
            raise ValueError(f"GuidanceParams.vessel_id must be an int (got {self.vessel_id!r})")
        try:
            K = tuple(float(k) for k in self.K)
        except (TypeError, ValueError):
            raise ValueError(f"GuidanceParams.K must be a pair of numbers > 0 (got {self.K!r})") from None
        if len(K) != 2 or not all(math.isfinite(k) and k > 0.0 for k in K):
            raise ValueError(f"GuidanceParams.K must be a pair of finite numbers > 0 (got {self.K!r})")
        object.__setattr__(self, "K", K)
        try:
            neighbors = tuple(self.neighbors)
        except TypeError:
            raise ValueError(f"GuidanceParams.neighbors must be a sequence of NeighborSpec (got {self.neighbors!r})") from None
        object.__setattr__(self, "neighbors", neighbors)
        ids: set[int] = set()
        for n in neighbors:
            if not isinstance(n, NeighborSpec):
                raise ValueError(f"GuidanceParams.neighbors must contain NeighborSpec (got {type(n).__name__})")
            if n.vessel_id == self.vessel_id:
                raise ValueError(f"GuidanceParams.neighbors must not contain the vessel itself (id {n.vessel_id})")
            if n.vessel_id in ids:
                raise ValueError(f"GuidanceParams.neighbors has duplicate vessel_id {n.vessel_id}")
            ids.add(n.vessel_id)
        for name in ("dt_ctrl", "a0", "delta0", "eps", "u_min", "u_max", "r_max", "T_f", "eps_v", "m_u",
                     "current_x", "current_y"):
            if not _is_real(getattr(self, name)):
                raise ValueError(f"GuidanceParams.{name} must be a finite real number (got {getattr(self, name)!r})")
        for name in ("dt_ctrl", "delta0", "eps", "r_max", "T_f", "eps_v", "m_u"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"GuidanceParams.{name} must be > 0 (got {getattr(self, name)!r})")
        if not self.a0 >= 0.0:
            raise ValueError(f"GuidanceParams.a0 must be >= 0 (got {self.a0!r})")
        if isinstance(self.guid_every, bool) or not isinstance(self.guid_every, int) or self.guid_every < 1:
            raise ValueError(f"GuidanceParams.guid_every must be an int >= 1 (got {self.guid_every!r})")
        if not self.u_min < self.u_max:
            raise ValueError(f"GuidanceParams.u_max must be > u_min = {self.u_min!r} (got {self.u_max!r})")
        for name in ("degree_normalize", "neighbor_hand", "lead_comp", "current_known"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"GuidanceParams.{name} must be a bool (got {getattr(self, name)!r})")
        if self.sway_comp not in SWAY_MODES:
            raise ValueError(f"GuidanceParams.sway_comp must be one of {SWAY_MODES} (got {self.sway_comp!r})")
        if not isinstance(self.offset, FormationOffset):
            raise ValueError(f"GuidanceParams.offset must be a FormationOffset (got {type(self.offset).__name__})")
        if not isinstance(self.reference, ReferencePath):
            raise ValueError(f"GuidanceParams.reference must be a ReferencePath (got {type(self.reference).__name__})")
        if not isinstance(self.apf, ApfParams):
            raise ValueError(f"GuidanceParams.apf must be an ApfParams (got {type(self.apf).__name__})")
        try:
            slots = tuple(self.course_slots)
        except TypeError:
            raise ValueError(f"GuidanceParams.course_slots must be a sequence of FormationOffset "
                             f"(got {self.course_slots!r})") from None
        if not all(isinstance(o, FormationOffset) for o in slots):
            raise ValueError("GuidanceParams.course_slots must contain FormationOffset only")
        object.__setattr__(self, "course_slots", slots)
        if not self.degree > 0.0:
            raise ValueError(
                f"GuidanceParams.a0/neighbors: degree d_i = sum a_ij + a_i0 must be > 0 (got {self.degree!r}); "
                "a vessel must listen to the virtual leader or to at least one neighbour (R3)"
            )

    @property
    def degree(self) -> float:
        """Eq. (G3), R3: d_i = sum_j a_ij + a_i0."""
        return float(sum(n.weight for n in self.neighbors) + self.a0)

    @property
    def K_i(self) -> tuple[float, float]:
        """Eq. (G0): K_i = d_i K if degree_normalize else K."""
        s = self.degree if self.degree_normalize else 1.0
        return (s * self.K[0], s * self.K[1])

    @property
    def eps_i(self) -> float:
        """Eq. (G0): eps_i = d_i eps if degree_normalize else eps."""
        return self.degree * self.eps if self.degree_normalize else float(self.eps)

    @property
    def delta0_i(self) -> float:
        """Eq. (G0): delta_{0,i} = d_i delta_0 if degree_normalize else delta_0."""
        return self.degree * self.delta0 if self.degree_normalize else float(self.delta0)

    @property
    def ell(self) -> float:
        """Eqs. (G0), (G1): ℓ_i = delta_{0,i}/d_i, hand-point distance ahead of the CG."""
        return self.delta0_i / self.degree

    @property
    def n_i(self) -> float:
        """Eq. (A5), C1: n_i = d_i if degree_normalize else 1."""
        return self.degree if self.degree_normalize else 1.0


class GuidanceOutput(NamedTuple):
    """Eqs. (G3)-(G5), (G9), (F1), (A5): everything one guidance step produces for vessel i.

    An immutable named tuple (built by one ``tuple.__new__`` per step: a frozen dataclass costs
    1.5 us more per step, a fifth of the whole law).
    """

    vessel_id: int
    k: int
    u_d: float  #: surge command after (G9), m/s
    r_d: float  #: yaw-rate command after (G9), rad/s
    u_d_raw: float  #: before the clip
    r_d_raw: float  #: before the clip
    u_sat: bool  #: u_d was clipped
    r_sat: bool  #: r_d was clipped
    u_dc: float  #: filtered command x_f[k] (F1)
    r_dc: float  #: filtered command x_f[k] (F1)
    u_dc_dot: float  #: (x_c[k] − x_f[k])/T_f
    r_dc_dot: float  #: (x_c[k] − x_f[k])/T_f
    ex: float  #: E_i (G3), Earth frame
    ey: float
    zx: float  #: z_i = R^T E_i (G4), body frame
    zy: float
    qx: float  #: q_i (G4), body frame
    qy: float
    zifx: float  #: z_if (A5), Earth frame
    zify: float
    Pi: float  #: Pi_i (G4)
    vessel_active: bool  #: some pair gradient (A2) is non-zero
    obstacle_active: bool  #: some obstacle within Ro_hi (A4)
    sigma: tuple[int, ...] = ()  #: (E4) latched σ per obstacle after this step (() with escape "none")


#: (G3) one communication neighbour as the law holds it: (j, a_ij, (G1) constants of its slot p̃_jd).
NeighborConstants = tuple[int, float, SlotConstants]


def distributed_error(
    t: float,
    x: float,
    y: float,
    a0: float,
    p0: tuple[float, float, float, float],
    slot: tuple[float, float, float, float],
    nbrs: Sequence[NeighborConstants],
    neighbors: Mapping[int, Broadcast],
) -> tuple[float, float, float, float]:
    """Eq. (G3), paper (10)/(16): (E_i, F_i) with the neighbours' slots p̃_jd(t) by (G1).

    E_i = sum_j a_ij (p_i − h_j − (p̃_id − p̃_jd)) + a_i0 (p_i − p_0 − p̃_id),
    F_i = sum_j a_ij (ḣ_j + ṗ_id − ṗ_jd) + a_i0 (ṗ_0 + ṗ_id); p0 = (p_0, ṗ_0), slot = (p̃_id, ṗ_id).
    """
    p0x, p0y, v0x, v0y = p0
    pdx, pdy, vdx, vdy = slot
    Ex = a0 * (x - p0x - pdx)
    Ey = a0 * (y - p0y - pdy)
    Fx = a0 * (v0x + vdx)
    Fy = a0 * (v0y + vdy)
    for jid, w, jslot in nbrs:
        b = neighbors[jid]
        if b.vessel_id != jid:
            raise ValueError(f"neighbors[{jid}] holds the broadcast of vessel {b.vessel_id}")
        qdx, qdy, wdx, wdy = slot_at(t, jslot)
        Ex += w * (x - b.hx - (pdx - qdx))
        Ey += w * (y - b.hy - (pdy - qdy))
        Fx += w * (b.hdx + vdx - wdx)
        Fy += w * (b.hdy + vdy - wdy)
    return Ex, Ey, Fx, Fy


def constrained_error(
    Ex: float, Ey: float, zifx: float, zify: float, cs: float, sn: float, delta0: float, eps2: float
) -> tuple[float, float, float, float, float, float, float]:
    """Eq. (G4), paper (10)/(13): z = R(ψ)^T E, z̄ = z + [delta_{0,i}, 0], q = z̄ + R(ψ)^T z_if, Pi = sqrt(||q||² + eps_i²).

    (cs, sn) = (cos ψ, sin ψ), eps2 = eps_i²; returns (z_x, z_y, (R^T z_if)_y, q_x, q_y, ||q||², Pi).
    """
    zx = cs * Ex + sn * Ey
    zy = -sn * Ex + cs * Ey
    wfx = cs * zifx + sn * zify
    wfy = -sn * zifx + cs * zify
    qx = zx + delta0 + wfx
    qy = zy + wfy
    qq = qx * qx + qy * qy
    return zx, zy, wfy, qx, qy, qq, math.sqrt(qq + eps2)


#: (G5) constants (k_1, k_2, d_i, delta_{0,i}, current known, V_c x, V_c y, sway code, (n_i eps_v)²).
LawConstants = tuple[float, float, float, float, bool, float, float, int, float]


def guidance_law(
    qx: float, qy: float, qq: float, Pi: float, zy: float, wfy: float, Fx: float, Fy: float,
    cs: float, sn: float, v: float, gc: LawConstants,
) -> tuple[float, float]:
    """Eq. (G5), paper (16) resolved (R3, R4, R10): (u_id, r_id) = chi_i^{-1} w_i before the clip (G9).

    w = −K_i q/Pi + R^T F_i − d_i R^T V_c (current known) − q d_i v q_y/(||q||² + (n_i eps_v)²)
    (sway "injection"; "direct": −[0, d_i v]; "none": nothing; "paper": −(q/Pi)(z_y d_i v + (R^T z_if)_y v)),
    u_id = w_x/d_i, r_id = w_y/delta_{0,i}.
    """
    k1, k2, d, delta0, cur, vcx, vcy, sway, epsv2 = gc
    wx = -k1 * qx / Pi + (cs * Fx + sn * Fy)
    wy = -k2 * qy / Pi + (-sn * Fx + cs * Fy)
    if cur:
        wx -= d * (cs * vcx + sn * vcy)
        wy -= d * (-sn * vcx + cs * vcy)
    if sway == 0:  # injection
        sc = d * v * qy / (qq + epsv2)
        wx -= qx * sc
        wy -= qy * sc
    elif sway == 1:  # direct
        wy -= d * v
    elif sway == 3:  # paper (16) with ||q|| -> Pi
        sc = (zy * d * v + wfy * v) / Pi
        wx -= qx * sc
        wy -= qy * sc
    return wx / d, wy / delta0


def output_limits(
    u_raw: float, r_raw: float, lim: tuple[float, float, float]
) -> tuple[float, float, bool, bool]:
    """Eq. (G9), R22: u_id ← clip(u_id, u_min, u_max), r_id ← clip(r_id, −r_max, r_max); lim = (u_min, u_max, r_max).

    Returns (u_id, r_id, u clipped, r clipped).
    """
    umin, umax, rmax = lim
    if u_raw > umax:
        u_c = umax
        u_sat = True
    elif u_raw < umin:
        u_c = umin
        u_sat = True
    else:
        u_c = u_raw
        u_sat = False
    if r_raw > rmax:
        r_c = rmax
        r_sat = True
    elif r_raw < -rmax:
        r_c = -rmax
        r_sat = True
    else:
        r_c = r_raw
        r_sat = False
    return u_c, r_c, u_sat, r_sat


def command_filter(x_c: float, x_f: float, alpha: float, T_f: float) -> tuple[float, float]:
    """Eq. (F1), one channel: (x_f[k+1], ẋ_f[k]) = (x_f + alpha (x_c − x_f), (x_c − x_f)/T_f), alpha = 1 − exp(−Δt_g/T_f).

    Δt_g is the guidance period (sim.dt_guid; by default the control step Δt)."""
    e = x_c - x_f
    return x_f + alpha * e, e / T_f


class GuidanceLaw:
    """Eqs. (G1)-(G5), (G9), (F1) for one vessel: the per-vessel constants and the filter state."""

    __slots__ = (
        "params", "_vid", "_dt", "_nbrs", "_own", "_ref", "_a0", "_d", "_eps2", "_delta0", "_gc", "_lim", "_Tf",
        "_alpha", "_vc", "_oc", "_kc", "_ko", "_xf_u", "_xf_r", "_init", "_vortex", "_ec", "_sigma", "_courses",
        "_nbrs_nominal", "_weights",
    )

    def __init__(self, params: GuidanceParams) -> None:
        """Eqs. (G0), (A2), (A4), (A5), (G5), (G9), (F1): precompute the per-vessel constants."""
        if not isinstance(params, GuidanceParams):
            raise ValueError(f"params must be a GuidanceParams (got {type(params).__name__})")
        p = params
        self.params = p
        self._vid = p.vessel_id
        self._dt = float(p.dt_ctrl)
        d = p.degree
        self._d = d
        self._a0 = float(p.a0)
        k1, k2 = p.K_i
        self._eps2 = p.eps_i * p.eps_i
        self._delta0 = p.delta0_i
        self._ref = p.reference.coeffs
        v0x, v0y = self._ref[1], self._ref[3]
        lead = p.lead_comp
        self._own = slot_constants(p.offset, lead=lead, v0x=v0x, v0y=v0y, ell=p.ell)
        self._nbrs: tuple[NeighborConstants, ...] = tuple(
            (n.vessel_id, float(n.weight), slot_constants(n.offset, lead=lead, v0x=v0x, v0y=v0y, ell=n.ell))
            for n in p.neighbors
        )
        n_eps_v = p.n_i * p.eps_v
        self._gc: LawConstants = (
            k1, k2, d, self._delta0, p.current_known, float(p.current_x), float(p.current_y),
            _SWAY_CODE[p.sway_comp], n_eps_v * n_eps_v,
        )
        self._lim = (float(p.u_min), float(p.u_max), float(p.r_max))
        self._Tf = float(p.T_f)
        # (F1) over one guidance period guid_every·Δt (= Δt by default, bit for bit: 1·Δt == Δt)
        self._alpha = 1.0 - math.exp(-(p.guid_every * self._dt) / self._Tf)
        self._vc = vessel_constants(p.apf)
        self._oc = obstacle_constants(p.apf)
        self._kc, self._ko = repulsive_gains(m_u=p.m_u, n_i=p.n_i, apf=p.apf)
        # §15 escape: (E1)-(E5) constants, the latch σ per obstacle (guidance state), the slots of ĉ_j
        self._vortex = p.apf.escape == "vortex"
        self._ec = escape_constants(p.apf, leader=p.a0 > 0.0)
        self._sigma: list[int] = []
        self._courses = tuple(slot_constants(o) for o in p.course_slots)
        self._xf_u = 0.0
        self._xf_r = 0.0
        self._init = False
        self._nbrs_nominal = self._nbrs
        self._weights = (self._a0, tuple(w for _, w, *_ in self._nbrs))

    def set_weights(self, a0: float, weights: Sequence[float]) -> None:
        """§16.2: effective a_i0 and a_ij (nominal neighbour order; 0 = edge dropped); d_i recomputed
        wherever it enters ((G0) K_i, eps_i, delta_{0,i}, (A5) n_i, E_i/d_i, (G5)). ℓ_i, ℓ_j stay nominal.

        The derived constants are computed exactly as in ``__init__``, so the nominal weights give
        the nominal constants bit for bit."""
        cur = self._weights
        if weights is cur[1] and a0 == cur[0]:
            return
        key = (float(a0), tuple(float(w) for w in weights))
        if key == cur:
            if isinstance(weights, tuple):
                self._weights = (cur[0], weights)  # identity check next time
            return
        if len(key[1]) != len(self._nbrs_nominal):
            raise ValueError(f"set_weights: {len(self._nbrs_nominal)} weights expected, got {len(key[1])}")
        p = self.params
        self._weights = (key[0], weights) if isinstance(weights, tuple) and weights == key[1] else key
        a0f, ws = key
        self._nbrs = tuple((n[0], w) + tuple(n[2:]) for n, w in zip(self._nbrs_nominal, ws) if w > 0.0)
        d = float(sum(ws) + a0f)
        if not d > 0.0:
            raise ValueError(f"set_weights: degree d_i must stay > 0 (got {d!r})")
        self._d = d
        self._a0 = a0f
        s = d if p.degree_normalize else 1.0
        k1, k2 = s * p.K[0], s * p.K[1]
        eps_i = d * p.eps if p.degree_normalize else float(p.eps)
        self._eps2 = eps_i * eps_i
        self._delta0 = d * p.delta0 if p.degree_normalize else float(p.delta0)
        n_i = d if p.degree_normalize else 1.0
        n_eps_v = n_i * p.eps_v
        self._gc = (
            k1, k2, d, self._delta0, p.current_known, float(p.current_x), float(p.current_y),
            _SWAY_CODE[p.sway_comp], n_eps_v * n_eps_v,
        )
        self._kc, self._ko = repulsive_gains(m_u=p.m_u, n_i=n_i, apf=p.apf)

    @property
    def weights(self) -> tuple[float, tuple[float, ...]]:
        """§16.2: the effective (a_i0, (a_ij, ...)) in use."""
        return self._weights

    def reset(self) -> None:
        """Eqs. (F1), (E4): make the filter uninitialised again (next step sets x_f = x_c), release every latch."""
        self._xf_u = 0.0
        self._xf_r = 0.0
        self._init = False
        self._sigma = []

    @property
    def sigma(self) -> tuple[int, ...]:
        """Eq. (E4): the latched turning direction σ per obstacle (0 = not latched), in the obstacles' order."""
        return tuple(self._sigma)

    @property
    def filter_state(self) -> tuple[float, float] | None:
        """Eq. (F1): current (x_f,u, x_f,r), or None before the first step after reset."""
        return (self._xf_u, self._xf_r) if self._init else None

    def step(
        self,
        *,
        k: int,
        x: float,
        y: float,
        psi: float,
        v: float,
        neighbors: Mapping[int, Broadcast],
        others: Sequence[tuple[float, float]],
        obstacles: Sequence[tuple[float, float]],
        xdot: float = 0.0,
        ydot: float = 0.0,
        other_ids: Sequence[int] | None = None,
        obstacle_velocities: Sequence[tuple[float, float]] | None = None,
    ) -> GuidanceOutput:
        """Eqs. (G1), (G3), (A2), (A4), (A5), (G4), (G5), (G9), (F1) in the order of spec §8; advances the filter.

        With apf.escape = "vortex", (E5) replaces (A2) and (E1)-(E4) replace (A4); they read the own
        measured ground velocity (xdot, ydot) (the (E3) stall gate) and the ids of ``others``
        (default: every other vessel in id order) for their slot courses ĉ_j, and the obstacles must
        come in the same order at every step (the latch σ is kept per position in that list).

        §17: ``obstacles`` are the contacts' positions at t_k ((A3)/(A4) use them as they are);
        ``obstacle_velocities`` their measured velocities, read only by the vortex (E5 with a moving
        contact's course; None = every obstacle fixed).
        """
        t = k * self._dt
        # (G1) virtual leader and own slot (lead-compensated if C4)
        p0 = path_at(t, self._ref)
        slot = slot_at(t, self._own)
        # (G3) distributed error and feed-forward
        Ex, Ey, Fx, Fy = distributed_error(t, x, y, self._a0, p0, slot, self._nbrs, neighbors)
        d = self._d
        edx = Ex / d
        edy = Ey / d
        # (A2), (A4), (A5) repulsive term
        vortex = self._vortex
        if vortex:
            gcx, gcy, gox, goy, vessel_active, obstacle_active = self._vortex_gradients(
                t, x, y, edx, edy, slot, others, obstacles, xdot, ydot, other_ids, obstacle_velocities)
        else:
            gcx, gcy, vessel_active = vessel_gradient_sum(x, y, others, self._vc)
            gox, goy, obstacle_active = obstacle_gradient_sum(x, y, edx, edy, obstacles, self._oc)
        zifx, zify = repulsive_term(gcx, gcy, gox, goy, self._kc, self._ko)
        # (G4), (G5), (G9)
        cs = math.cos(psi)
        sn = math.sin(psi)
        zx, zy, wfy, qx, qy, qq, Pi = constrained_error(Ex, Ey, zifx, zify, cs, sn, self._delta0, self._eps2)
        u_raw, r_raw = guidance_law(qx, qy, qq, Pi, zy, wfy, Fx, Fy, cs, sn, v, self._gc)
        u_c, r_c, u_sat, r_sat = output_limits(u_raw, r_raw, self._lim)
        # (F1) command filter: output and derivative from the old state, then the exact update
        if not self._init:
            self._xf_u = u_c
            self._xf_r = r_c
            self._init = True
        xf_u = self._xf_u
        xf_r = self._xf_r
        self._xf_u, u_dot = command_filter(u_c, xf_u, self._alpha, self._Tf)
        self._xf_r, r_dot = command_filter(r_c, xf_r, self._alpha, self._Tf)
        return _new(GuidanceOutput, (
            self._vid, k, u_c, r_c, u_raw, r_raw, u_sat, r_sat, xf_u, xf_r, u_dot, r_dot,
            Ex, Ey, zx, zy, qx, qy, zifx, zify, Pi, vessel_active, obstacle_active,
            tuple(self._sigma) if vortex else (),
        ))

    def _vortex_gradients(
        self, t: float, x: float, y: float, edx: float, edy: float, slot: tuple[float, float, float, float],
        others: Sequence[tuple[float, float]], obstacles: Sequence[tuple[float, float]], xdot: float, ydot: float,
        other_ids: Sequence[int] | None, obstacle_velocities: Sequence[tuple[float, float]] | None = None,
    ) -> tuple[float, float, float, float, bool, bool]:
        """Eqs. (E1)-(E5), §15: G^c_i by (E5), G^o_i by (E1) with the latch (E2)/(E4) and the gates (E3)."""
        v0x, v0y = self._ref[1], self._ref[3]
        cx, cy = slot_course(slot[2], slot[3], v0x, v0y)  # ĉ_i (G1), with or without lead_comp
        if len(self._sigma) != len(obstacles):
            if self._sigma:
                raise ValueError(f"escape 'vortex': the obstacle list changed length ({len(self._sigma)} -> "
                                 f"{len(obstacles)}); the latch needs every obstacle at every step")
            self._sigma = [0] * len(obstacles)
        ec = self._ec
        gox, goy, o_act = vortex_obstacle_gradient_sum(x, y, edx, edy, obstacles, self._sigma, self._oc, ec,
                                                       cx, cy, xdot, ydot, obstacle_velocities)
        if ec[6] > 0.0 and others:
            ids = other_ids if other_ids is not None else [j for j in range(1, len(others) + 2) if j != self._vid]
            courses = []
            for j in ids:
                if 1 <= j <= len(self._courses):
                    _, _, wdx, wdy = slot_at(t, self._courses[j - 1])
                    courses.append(slot_course(wdx, wdy, v0x, v0y))
                else:  # no slot known: treat as same course (no head-on rotation)
                    courses.append((cx, cy))
            gcx, gcy, c_act = vortex_vessel_gradient_sum(x, y, others, courses, self._vc, ec[6], ec[7], cx, cy)
        else:
            gcx, gcy, c_act = vessel_gradient_sum(x, y, others, self._vc)
        return gcx, gcy, gox, goy, c_act, o_act
