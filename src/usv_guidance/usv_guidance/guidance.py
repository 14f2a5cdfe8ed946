"""Distributed kinematic guidance law of one vessel: (G0)-(G5), (G9) and the command filter (F1).

Spec ALGORITHM.md §3, §5, §6 and the execution order of §8 (steps 2-7 and the filter part of 11).
Pure math on float pairs (no numpy, no rclpy): :meth:`GuidanceLaw.step` is called 80 000 times
per simulated run, so it inlines (G1), (A2), (A4), (A5) with per-vessel constants precomputed in
:meth:`GuidanceLaw.__init__`. The reference functions in :mod:`usv_guidance.reference` and
:mod:`usv_guidance.apf` compute the same values and are what the tests compare against.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from .apf import OBSTACLE_SKIP_DIST, ApfParams
from .reference import COURSE_NORM_FLOOR, FormationOffset, ReferencePath

__all__ = [
    "SWAY_MODES",
    "Broadcast",
    "broadcast",
    "NeighborSpec",
    "GuidanceParams",
    "vessel_ell",
    "GuidanceOutput",
    "GuidanceLaw",
]

#: Allowed values of GuidanceParams.sway_comp (G5).
SWAY_MODES: tuple[str, ...] = ("injection", "direct", "none", "paper")
_SWAY_CODE: dict[str, int] = {"injection": 0, "direct": 1, "none": 2, "paper": 3}


def _is_real(value: object) -> bool:
    """Validation helper for (G0)-(G5) parameters: a finite int/float that is not a bool."""
    return (not isinstance(value, bool)) and isinstance(value, (int, float)) and math.isfinite(value)


@dataclass(frozen=True, kw_only=True, slots=True)
class Broadcast:
    """Eq. (G2): what vessel j sends at step k, its hand point (or position) h_j and its rate ḣ_j."""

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
        return Broadcast(
            vessel_id=vessel_id, k=k, hx=x + ell * c, hy=y + ell * s, hdx=xdot - lr * s, hdy=ydot + lr * c
        )
    return Broadcast(vessel_id=vessel_id, k=k, hx=x, hy=y, hdx=xdot, hdy=ydot)


@dataclass(frozen=True, kw_only=True, slots=True)
class NeighborSpec:
    """Eq. (G3): one communication neighbour j of vessel i (a_ij > 0), its slot and its ℓ_j."""

    vessel_id: int  #: j
    weight: float  #: a_ij > 0
    offset: FormationOffset  #: p_jd(t)
    ell: float  #: ℓ_j = delta_{0,j}/d_j of vessel j (see vessel_ell), m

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


@dataclass(frozen=True, kw_only=True, slots=True)
class GuidanceOutput:
    """Eqs. (G3)-(G5), (G9), (F1), (A5): everything one guidance step produces for vessel i."""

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


def _make_output_constructor() -> Callable[..., GuidanceOutput]:
    """(G5)/(F1) output: positional constructor of the frozen GuidanceOutput that skips its kw __init__."""
    cls = GuidanceOutput
    s = tuple(getattr(cls, name).__set__ for name in cls.__slots__)  # type: ignore[attr-defined]
    if tuple(cls.__slots__) != (  # type: ignore[attr-defined]
        "vessel_id", "k", "u_d", "r_d", "u_d_raw", "r_d_raw", "u_sat", "r_sat", "u_dc", "r_dc",
        "u_dc_dot", "r_dc_dot", "ex", "ey", "zx", "zy", "qx", "qy", "zifx", "zify", "Pi",
        "vessel_active", "obstacle_active",
    ):  # pragma: no cover - guards the hand-written argument order below
        raise RuntimeError("GuidanceOutput fields changed; update _make_output_constructor")

    def make(
        vessel_id: int, k: int, u_d: float, r_d: float, u_d_raw: float, r_d_raw: float, u_sat: bool,
        r_sat: bool, u_dc: float, r_dc: float, u_dc_dot: float, r_dc_dot: float, ex: float, ey: float,
        zx: float, zy: float, qx: float, qy: float, zifx: float, zify: float, Pi: float,
        vessel_active: bool, obstacle_active: bool,
        _new=object.__new__, _cls=cls,
        _s0=s[0], _s1=s[1], _s2=s[2], _s3=s[3], _s4=s[4], _s5=s[5], _s6=s[6], _s7=s[7], _s8=s[8],
        _s9=s[9], _s10=s[10], _s11=s[11], _s12=s[12], _s13=s[13], _s14=s[14], _s15=s[15], _s16=s[16],
        _s17=s[17], _s18=s[18], _s19=s[19], _s20=s[20], _s21=s[21], _s22=s[22],
    ) -> GuidanceOutput:
        """(G5)/(F1) output: build a GuidanceOutput from positional values (same result as its __init__)."""
        o = _new(_cls)
        _s0(o, vessel_id)
        _s1(o, k)
        _s2(o, u_d)
        _s3(o, r_d)
        _s4(o, u_d_raw)
        _s5(o, r_d_raw)
        _s6(o, u_sat)
        _s7(o, r_sat)
        _s8(o, u_dc)
        _s9(o, r_dc)
        _s10(o, u_dc_dot)
        _s11(o, r_dc_dot)
        _s12(o, ex)
        _s13(o, ey)
        _s14(o, zx)
        _s15(o, zy)
        _s16(o, qx)
        _s17(o, qy)
        _s18(o, zifx)
        _s19(o, zify)
        _s20(o, Pi)
        _s21(o, vessel_active)
        _s22(o, obstacle_active)
        return o

    return make


_new_output = _make_output_constructor()


class GuidanceLaw:
    """Eqs. (G1)-(G5), (G9), (F1) for one vessel."""

    __slots__ = (
        "params", "_vid", "_dt", "_nbrs", "_own", "_ref", "_a0", "_d", "_k1", "_k2", "_eps2", "_delta0",
        "_ell", "_lead", "_vc", "_cur", "_sway", "_epsv2", "_umin", "_umax", "_rmax", "_Tf", "_alpha",
        "_rl2", "_rh2", "_de2", "_c4", "_ce", "_clamp", "_Ro_lo", "_Ro_hi", "_rho_min", "_inv_rho0",
        "_g_o", "_d02", "_kc", "_ko", "_xf_u", "_xf_r", "_init",
    )

    def __init__(self, params: GuidanceParams) -> None:
        """Eqs. (G0), (A5), (F1): precompute the per-vessel constants."""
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
        self._k1 = k1
        self._k2 = k2
        self._eps2 = p.eps_i * p.eps_i
        self._delta0 = p.delta0_i
        self._ell = p.ell
        self._lead = p.lead_comp
        o = p.offset
        self._own = (float(o.bx), float(o.by), float(o.ax), float(o.ay), float(o.div), float(o.phase))
        self._nbrs = tuple(
            (n.vessel_id, float(n.weight), float(n.offset.bx), float(n.offset.by), float(n.offset.ax),
             float(n.offset.ay), float(n.offset.div), float(n.offset.phase), float(n.ell))
            for n in p.neighbors
        )
        r = p.reference
        self._ref = (float(r.x0), float(r.vx), float(r.y0), float(r.vy))
        self._vc = (float(p.current_x), float(p.current_y))
        self._cur = p.current_known
        self._sway = _SWAY_CODE[p.sway_comp]
        n_eps_v = p.n_i * p.eps_v
        self._epsv2 = n_eps_v * n_eps_v
        self._umin = float(p.u_min)
        self._umax = float(p.u_max)
        self._rmax = float(p.r_max)
        self._Tf = float(p.T_f)
        self._alpha = 1.0 - math.exp(-self._dt / self._Tf)
        a = p.apf
        rl2 = a.R_lo * a.R_lo
        rh2 = a.R_hi * a.R_hi
        d_e = a.R_lo + a.eps_b
        de2 = d_e * d_e
        self._rl2 = rl2
        self._rh2 = rh2
        self._de2 = de2
        self._c4 = 4.0 * (rh2 - rl2)
        den = de2 - rl2
        # (A2) coefficient at d_e, times d_e (unused when the band is empty, eps_b = 0, inside = "zero")
        self._ce = self._c4 * (de2 - rh2) / (den * den * den) * d_e if den > 0.0 else 0.0
        self._clamp = a.inside == "clamp"
        self._Ro_lo = float(a.Ro_lo)
        self._Ro_hi = float(a.Ro_hi)
        self._rho_min = float(a.rho_min)
        self._inv_rho0 = 1.0 / (a.Ro_hi - a.Ro_lo)
        self._g_o = a.eta_s * a.R_ts
        self._d02 = a.dg_floor * a.dg_floor
        self._kc = p.n_i / (p.m_u * a.T_c)
        self._ko = p.n_i / (p.m_u * a.T_o)
        self._xf_u = 0.0
        self._xf_r = 0.0
        self._init = False

    def reset(self) -> None:
        """Eq. (F1): make the filter uninitialised again (next step sets x_f = x_c)."""
        self._xf_u = 0.0
        self._xf_r = 0.0
        self._init = False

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
    ) -> GuidanceOutput:
        """Eqs. (G1), (G3), (A2), (A4), (A5), (G4), (G5), (G9), (F1) in the order of spec §8; advances the filter."""
        cos = math.cos
        sin = math.sin
        hypot = math.hypot
        t = k * self._dt

        # (G1) virtual leader and own slot (lead-compensated if C4)
        rx0, rvx, ry0, rvy = self._ref
        p0x = rx0 + rvx * t
        p0y = ry0 + rvy * t
        bx, by, ax, ay, div, phase = self._own
        arg = (t + phase) / div
        ca = cos(arg)
        sa = sin(arg)
        pdx = bx + ax * ca
        pdy = by + ay * ca
        vdx = -ax * sa / div
        vdy = -ay * sa / div
        lead = self._lead
        if lead:
            cx = rvx + vdx
            cy = rvy + vdy
            cn = hypot(cx, cy)
            if cn < COURSE_NORM_FLOOR:
                cn = COURSE_NORM_FLOOR
            g = self._ell / cn
            pdx = pdx + g * cx
            pdy = pdy + g * cy

        # (G3) distributed error and feed-forward
        a0 = self._a0
        Ex = a0 * (x - p0x - pdx)
        Ey = a0 * (y - p0y - pdy)
        Fx = a0 * (rvx + vdx)
        Fy = a0 * (rvy + vdy)
        for jid, w, jbx, jby, jax, jay, jdiv, jphase, jell in self._nbrs:
            b = neighbors[jid]
            if b.vessel_id != jid:
                raise ValueError(f"neighbors[{jid}] holds the broadcast of vessel {b.vessel_id}")
            arg = (t + jphase) / jdiv
            ca = cos(arg)
            sa = sin(arg)
            qdx = jbx + jax * ca
            qdy = jby + jay * ca
            wdx = -jax * sa / jdiv
            wdy = -jay * sa / jdiv
            if lead:
                cx = rvx + wdx
                cy = rvy + wdy
                cn = hypot(cx, cy)
                if cn < COURSE_NORM_FLOOR:
                    cn = COURSE_NORM_FLOOR
                g = jell / cn
                qdx = qdx + g * cx
                qdy = qdy + g * cy
            Ex += w * (x - b.hx - (pdx - qdx))
            Ey += w * (y - b.hy - (pdy - qdy))
            Fx += w * (b.hdx + vdx - wdx)
            Fy += w * (b.hdy + vdy - wdy)
        d = self._d
        edx = Ex / d
        edy = Ey / d

        # (A2) inter-vessel gradient over N_i^c (R27)
        gcx = 0.0
        gcy = 0.0
        vessel_active = False
        rh2 = self._rh2
        for ox, oy in others:
            dx = x - ox
            dy = y - oy
            d2 = dx * dx + dy * dy
            if d2 >= rh2:
                continue
            if d2 > self._de2:
                den = d2 - self._rl2
                c = self._c4 * (d2 - rh2) / (den * den * den)
            elif d2 <= self._rl2 and not self._clamp:
                continue
            else:
                dd = math.sqrt(d2)
                if dd == 0.0:
                    continue
                c = self._ce / dd
            gcx += c * dx
            gcy += c * dy
            vessel_active = True

        # (A4) obstacle gradient, d_g² = ||E_i/d_i||² + d_0²
        gox = 0.0
        goy = 0.0
        obstacle_active = False
        Ro_hi = self._Ro_hi
        dg2 = edx * edx + edy * edy + self._d02
        for ox, oy in obstacles:
            dx = x - ox
            dy = y - oy
            D = hypot(dx, dy)
            if D >= Ro_hi:
                continue
            obstacle_active = True
            if D < OBSTACLE_SKIP_DIST:
                continue
            rho = D - self._Ro_lo
            if rho < self._rho_min:
                rho = self._rho_min
            bb = 1.0 / rho - self._inv_rho0
            g = self._g_o
            f_io = -g * bb * dg2 / (rho * rho * D)
            f_i1 = g * bb * bb
            gox += f_io * dx + f_i1 * edx
            goy += f_io * dy + f_i1 * edy

        # (A5) repulsive term, Earth frame
        kc = self._kc
        ko = self._ko
        zifx = kc * gcx + ko * gox
        zify = kc * gcy + ko * goy

        # (G4) body-frame error, hand position, constrained error
        cs = cos(psi)
        sn = sin(psi)
        zx = cs * Ex + sn * Ey
        zy = -sn * Ex + cs * Ey
        wfx = cs * zifx + sn * zify  # R^T z_if
        wfy = -sn * zifx + cs * zify
        qx = zx + self._delta0 + wfx
        qy = zy + wfy
        qq = qx * qx + qy * qy
        Pi = math.sqrt(qq + self._eps2)

        # (G5) the law
        wx = -self._k1 * qx / Pi + (cs * Fx + sn * Fy)
        wy = -self._k2 * qy / Pi + (-sn * Fx + cs * Fy)
        if self._cur:
            vcx, vcy = self._vc
            wx -= d * (cs * vcx + sn * vcy)
            wy -= d * (-sn * vcx + cs * vcy)
        sway = self._sway
        if sway == 0:  # injection
            sc = d * v * qy / (qq + self._epsv2)
            wx -= qx * sc
            wy -= qy * sc
        elif sway == 1:  # direct
            wy -= d * v
        elif sway == 3:  # paper (16) with ||q|| -> Pi
            sc = (zy * d * v + wfy * v) / Pi
            wx -= qx * sc
            wy -= qy * sc
        u_raw = wx / d
        r_raw = wy / self._delta0

        # (G9) output limits
        u_sat = True
        if u_raw > self._umax:
            u_c = self._umax
        elif u_raw < self._umin:
            u_c = self._umin
        else:
            u_c = u_raw
            u_sat = False
        rmax = self._rmax
        r_sat = True
        if r_raw > rmax:
            r_c = rmax
        elif r_raw < -rmax:
            r_c = -rmax
        else:
            r_c = r_raw
            r_sat = False

        # (F1) command filter: output and derivative from the old state, then the exact update
        if not self._init:
            self._xf_u = u_c
            self._xf_r = r_c
            self._init = True
        xf_u = self._xf_u
        xf_r = self._xf_r
        eu = u_c - xf_u
        er = r_c - xf_r
        Tf = self._Tf
        alpha = self._alpha
        self._xf_u = xf_u + alpha * eu
        self._xf_r = xf_r + alpha * er

        return _new_output(
            self._vid, k, u_c, r_c, u_raw, r_raw, u_sat, r_sat, xf_u, xf_r, eu / Tf, er / Tf,
            Ex, Ey, zx, zy, qx, qy, zifx, zify, Pi, vessel_active, obstacle_active,
        )
