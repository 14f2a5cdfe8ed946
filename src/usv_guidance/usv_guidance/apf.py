"""Artificial potential fields: inter-vessel (A1)/(A2), obstacle (A3)/(A4), repulsive term (A5).

Spec ALGORITHM.md §4 with the resolutions R7, R8, R9 and the §8.1 note on (A4). Pure math on
float pairs. The gradient functions take their constants as plain tuples built once per vessel
(:func:`vessel_constants`, :func:`obstacle_constants`); they are what
:class:`usv_guidance.guidance.GuidanceLaw` runs at every step (and the per-pair wrappers
:func:`vessel_gradient`, :func:`obstacle_gradient` call them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = [
    "ApfParams",
    "INSIDE_MODES",
    "ESCAPE_MODES",
    "ESCAPE_GATES",
    "PAIR_GATES",
    "OBSTACLE_SKIP_DIST",
    "VesselConstants",
    "ObstacleConstants",
    "vessel_constants",
    "obstacle_constants",
    "vessel_potential",
    "pair_gradient_coef",
    "vessel_gradient_sum",
    "vessel_gradient",
    "obstacle_potential",
    "obstacle_coefs",
    "obstacle_gradient_sum",
    "obstacle_gradient",
    "repulsive_gains",
    "repulsive_term",
]

#: Allowed values of ApfParams.inside (R8).
INSIDE_MODES: tuple[str, ...] = ("zero", "clamp")
#: Allowed values of ApfParams.escape (§15).
ESCAPE_MODES: tuple[str, ...] = ("none", "vortex")
#: Allowed values of ApfParams.esc_gate / esc_gate_follower (§15 (E3)).
ESCAPE_GATES: tuple[str, ...] = ("course", "goal", "stall")
#: Allowed values of ApfParams.esc_pair_gate (§15 (E5)).
PAIR_GATES: tuple[str, ...] = ("headon", "ahead")
#: Obstacle terms with D below this distance are skipped (spec §8.1).
OBSTACLE_SKIP_DIST: float = 1e-9


@dataclass(frozen=True, kw_only=True, slots=True)
class ApfParams:
    """Eqs. (A1)-(A5): parameters of both potential fields (spec §11 key `apf`)."""

    R_lo: float  #: inter-vessel lower bound R_ (m)
    R_hi: float  #: inter-vessel upper bound R̄ (m)
    inside: str  #: d <= R_lo: "zero" (paper (3) literally) or "clamp" (value at R_lo + eps_b)
    eps_b: float  #: finite-barrier band above R_lo (m)
    Ro_lo: float  #: obstacle safety radius R_o (m)
    Ro_hi: float  #: obstacle influence radius R̄_o (m)
    R_ts: float  #: "inflated radius", used as a gain (m)
    eta_s: float  #: obstacle field coefficient
    rho_min: float  #: clamp of the clearance rho (m)
    dg_floor: float  #: d_0 in d_g² = ||E_i/d_i||² + d_0² (m)
    T_c: float  #: constant "t" of 1/(m_i t) for vessels (s), R6
    T_o: float  #: constant "t" of 1/(m_i t) for obstacles (s), R6
    escape: str = "none"  #: §15: "none" (the paper's fields) or "vortex" ((E1)-(E5))
    esc_kappa_o: float = 1.0  #: (E1) tangential/radial ratio, obstacles (>= 0)
    esc_ell_b: float = 0.5  #: (E2) starboard bias, m (>= 0)
    esc_hyst: float = 1.0  #: (E4) release band beyond Ro_hi, m (> 0)
    esc_gate: str = "course"  #: (E3) leader gate (a_i0 > 0): "course", "goal" or "stall"
    esc_gate_follower: str = "stall"  #: (E3) follower gate (the scenario's null = esc_gate)
    esc_v_stall: float = 0.5  #: (E3) closing speed at which the stall gate is off, m/s (> 0)
    esc_ahead_pow: float = 1.0  #: (E3) exponent p (> 0)
    esc_kappa_c: float = 2.0  #: (E5) pair ratio (0 = pairs unchanged)
    esc_pair_gate: str = "headon"  #: (E5) "headon" or "ahead" (ungated; for experiments)

    def __post_init__(self) -> None:
        """Eqs. (A1)-(A5), (E1)-(E5): validate ranges; raises ValueError naming the field."""
        for name in ("R_lo", "R_hi", "eps_b", "Ro_lo", "Ro_hi", "R_ts", "eta_s", "rho_min",
                     "dg_floor", "T_c", "T_o"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"ApfParams.{name} must be a finite real number (got {value!r})")
        if self.inside not in INSIDE_MODES:
            raise ValueError(f"ApfParams.inside must be one of {INSIDE_MODES} (got {self.inside!r})")
        if not self.R_lo >= 0.0:
            raise ValueError(f"ApfParams.R_lo must be >= 0 (got {self.R_lo!r})")
        if not self.eps_b >= 0.0:
            raise ValueError(f"ApfParams.eps_b must be >= 0 (got {self.eps_b!r})")
        if not self.R_hi > self.R_lo + self.eps_b:
            raise ValueError(
                f"ApfParams.R_hi must be > R_lo + eps_b = {self.R_lo + self.eps_b!r} (got {self.R_hi!r})"
            )
        if self.inside == "clamp" and not (self.R_lo + self.eps_b) ** 2 - self.R_lo**2 > 0.0:
            raise ValueError(
                f"ApfParams.eps_b must be > 0 when inside = 'clamp' (the clamp value is taken at R_lo + eps_b; "
                f"got {self.eps_b!r})"
            )
        if not self.Ro_lo >= 0.0:
            raise ValueError(f"ApfParams.Ro_lo must be >= 0 (got {self.Ro_lo!r})")
        if not self.rho_min > 0.0:
            raise ValueError(f"ApfParams.rho_min must be > 0 (got {self.rho_min!r})")
        if not self.Ro_hi > self.Ro_lo + self.rho_min:
            raise ValueError(
                f"ApfParams.Ro_hi must be > Ro_lo + rho_min = {self.Ro_lo + self.rho_min!r} (got {self.Ro_hi!r})"
            )
        for name in ("R_ts", "eta_s", "dg_floor"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"ApfParams.{name} must be >= 0 (got {getattr(self, name)!r})")
        for name in ("T_c", "T_o"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"ApfParams.{name} must be > 0 (got {getattr(self, name)!r})")
        for name, allowed in (("escape", ESCAPE_MODES), ("esc_gate", ESCAPE_GATES),
                              ("esc_gate_follower", ESCAPE_GATES), ("esc_pair_gate", PAIR_GATES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"ApfParams.{name} must be one of {allowed} (got {getattr(self, name)!r})")
        for name, lo_open in (("esc_kappa_o", False), ("esc_ell_b", False), ("esc_hyst", True),
                              ("esc_v_stall", True), ("esc_ahead_pow", True), ("esc_kappa_c", False)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or not (
                value > 0.0 if lo_open else value >= 0.0
            ):
                raise ValueError(f"ApfParams.{name} must be a finite number {'>' if lo_open else '>='} 0 (got {value!r})")

    @property
    def rho0(self) -> float:
        """Eq. (A3): influence depth rho_0 = Ro_hi − Ro_lo."""
        return self.Ro_hi - self.Ro_lo

    @property
    def d_e(self) -> float:
        """Eq. (A2): finite-barrier evaluation distance d_e = R_lo + eps_b."""
        return self.R_lo + self.eps_b


#: (A2) constants (R_lo², R_hi², d_e², 4 (R_hi² − R_lo²), c(d_e) d_e, inside == "clamp").
VesselConstants = tuple[float, float, float, float, float, bool]
#: (A3)/(A4) constants (Ro_lo, Ro_hi, rho_min, 1/rho_0, eta_s R_ts, d_0²).
ObstacleConstants = tuple[float, float, float, float, float, float]


def vessel_constants(apf: ApfParams) -> VesselConstants:
    """Eq. (A2): the per-vessel constants of :func:`pair_gradient_coef` (computed once)."""
    rl2 = apf.R_lo * apf.R_lo
    rh2 = apf.R_hi * apf.R_hi
    d_e = apf.R_lo + apf.eps_b
    de2 = d_e * d_e
    c4 = 4.0 * (rh2 - rl2)
    den = de2 - rl2
    # coefficient at d_e, times d_e (unused when the band is empty: eps_b = 0 with inside = "zero")
    ce = c4 * (de2 - rh2) / (den * den * den) * d_e if den > 0.0 else 0.0
    return (rl2, rh2, de2, c4, ce, apf.inside == "clamp")


def obstacle_constants(apf: ApfParams) -> ObstacleConstants:
    """Eqs. (A3), (A4): the per-vessel constants of :func:`obstacle_coefs` (computed once)."""
    return (float(apf.Ro_lo), float(apf.Ro_hi), float(apf.rho_min), 1.0 / (apf.Ro_hi - apf.Ro_lo),
            apf.eta_s * apf.R_ts, apf.dg_floor * apf.dg_floor)


def vessel_potential(xi: float, yi: float, xj: float, yj: float, apf: ApfParams) -> float:
    """Eq. (A1), paper (3): phi^c_ij = (min{0, (d² − R_hi²)/(d² − R_lo²)})², 0 for d <= R_lo or d >= R_hi."""
    dx = xi - xj
    dy = yi - yj
    d2 = dx * dx + dy * dy
    rh2 = apf.R_hi * apf.R_hi
    rl2 = apf.R_lo * apf.R_lo
    if d2 >= rh2 or d2 <= rl2:
        return 0.0
    f = (d2 - rh2) / (d2 - rl2)
    return f * f


def pair_gradient_coef(d2: float, vc: VesselConstants) -> float | None:
    """Eq. (A2), paper (4), R8: c with ∂phi^c_ij/∂p_i = c (p_i − p_j), d² = ||p_i − p_j||²; None where it is 0.

    c = 4 (R_hi² − R_lo²)(d² − R_hi²)/(d² − R_lo²)³ for d_e < d < R_hi; in the finite-barrier band
    (and inside R_lo with inside = "clamp") the value at d_e in the same direction, c = c(d_e) d_e/d;
    None for d >= R_hi, inside R_lo with inside = "zero", and for coincident vessels (no direction).
    """
    rl2, rh2, de2, c4, ce, clamp = vc
    if d2 >= rh2:
        return None
    if d2 > de2:
        den = d2 - rl2
        return c4 * (d2 - rh2) / (den * den * den)
    if d2 <= rl2 and not clamp:
        return None
    dd = math.sqrt(d2)
    if dd == 0.0:
        return None
    return ce / dd


def vessel_gradient_sum(
    x: float, y: float, others: Sequence[tuple[float, float]], vc: VesselConstants
) -> tuple[float, float, bool]:
    """Eq. (A2): G^c_i = sum_{j≠i} ∂phi^c_ij/∂p_i over the sensed others (R27); (G^c_x, G^c_y, some term active)."""
    gcx = 0.0
    gcy = 0.0
    active = False
    rh2 = vc[1]
    for ox, oy in others:
        dx = x - ox
        dy = y - oy
        d2 = dx * dx + dy * dy
        if d2 >= rh2:  # the common case, decided before the call (pair_gradient_coef gives None too)
            continue
        c = pair_gradient_coef(d2, vc)
        if c is None:
            continue
        gcx += c * dx
        gcy += c * dy
        active = True
    return gcx, gcy, active


def vessel_gradient(xi: float, yi: float, xj: float, yj: float, apf: ApfParams) -> tuple[float, float]:
    """Eq. (A2), paper (4): ∂phi^c_ij/∂p_i of one pair, by :func:`vessel_gradient_sum` (the code the law runs)."""
    gx, gy, _ = vessel_gradient_sum(xi, yi, ((xj, yj),), vessel_constants(apf))
    return (gx, gy)


def obstacle_potential(
    xi: float, yi: float, xb: float, yb: float, ex: float, ey: float, apf: ApfParams
) -> float:
    """Eq. (A3): phi^o_ib = ½ eta_s R_ts (1/rho − 1/rho_0)² d_g² for D < Ro_hi, else 0; (ex, ey) = E_i/d_i."""
    dx = xi - xb
    dy = yi - yb
    D = math.hypot(dx, dy)
    if D >= apf.Ro_hi:
        return 0.0
    rho = D - apf.Ro_lo
    if rho < apf.rho_min:
        rho = apf.rho_min
    b = 1.0 / rho - 1.0 / (apf.Ro_hi - apf.Ro_lo)
    dg2 = ex * ex + ey * ey + apf.dg_floor * apf.dg_floor
    return 0.5 * apf.eta_s * apf.R_ts * b * b * dg2


def obstacle_coefs(D: float, dg2: float, oc: ObstacleConstants) -> tuple[float, float]:
    """Eq. (A4), §8.1: (f_io, f_i1) with ∂phi^o_ib/∂p_i = f_io (p_i − p_b) + f_i1 (E_i/d_i), for 1e-9 <= D < Ro_hi.

    f_io = −eta_s R_ts b d_g²/(rho² D) ("F_io", into the obstacle), f_i1 = eta_s R_ts b² ("F_i1", away
    from the slot), b = 1/rho − 1/rho_0, rho = max(D − Ro_lo, rho_min) (both terms with the clamped rho).
    """
    Ro_lo, _, rho_min, inv_rho0, g, _ = oc
    rho = D - Ro_lo
    if rho < rho_min:
        rho = rho_min
    bb = 1.0 / rho - inv_rho0
    return (-g * bb * dg2 / (rho * rho * D), g * bb * bb)


def obstacle_gradient_sum(
    x: float, y: float, edx: float, edy: float, obstacles: Sequence[tuple[float, float]], oc: ObstacleConstants
) -> tuple[float, float, bool]:
    """Eq. (A4): G^o_i = sum_b ∂phi^o_ib/∂p_i, d_g² = ||E_i/d_i||² + d_0²; (G^o_x, G^o_y, some D < Ro_hi)."""
    gox = 0.0
    goy = 0.0
    active = False
    Ro_hi = oc[1]
    dg2 = edx * edx + edy * edy + oc[5]
    for ox, oy in obstacles:
        dx = x - ox
        dy = y - oy
        D = math.hypot(dx, dy)
        if D >= Ro_hi:
            continue
        active = True
        if D < OBSTACLE_SKIP_DIST:
            continue
        f_io, f_i1 = obstacle_coefs(D, dg2, oc)
        gox += f_io * dx + f_i1 * edx
        goy += f_io * dy + f_i1 * edy
    return gox, goy, active


def obstacle_gradient(
    xi: float, yi: float, xb: float, yb: float, ex: float, ey: float, apf: ApfParams
) -> tuple[float, float]:
    """Eq. (A4) of one obstacle, by :func:`obstacle_gradient_sum` (the code the law runs); (ex, ey) = E_i/d_i."""
    gx, gy, _ = obstacle_gradient_sum(xi, yi, ex, ey, ((xb, yb),), obstacle_constants(apf))
    return (gx, gy)


def repulsive_gains(*, m_u: float, n_i: float, apf: ApfParams) -> tuple[float, float]:
    """Eq. (A5): the constants (n_i/(m_u T_c), n_i/(m_u T_o)) of :func:`repulsive_term` (computed once)."""
    return (n_i / (m_u * apf.T_c), n_i / (m_u * apf.T_o))


def repulsive_term(gcx: float, gcy: float, gox: float, goy: float, kc: float, ko: float) -> tuple[float, float]:
    """Eq. (A5), paper (5)/(9)/(15): z_if = n_i [G^c/(m_u T_c) + G^o/(m_u T_o)] = kc G^c + ko G^o (Earth frame)."""
    return (kc * gcx + ko * gox, kc * gcy + ko * goy)
