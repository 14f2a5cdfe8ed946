"""Artificial potential fields: inter-vessel (A1)/(A2), obstacle (A3)/(A4), repulsive term (A5).

Spec ALGORITHM.md §4 with the resolutions R7, R8, R9 and the §8.1 note on (A4). Pure math on
float pairs; :class:`usv_guidance.guidance.GuidanceLaw` inlines the same formulas for speed
(checked against these functions by the tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "ApfParams",
    "INSIDE_MODES",
    "OBSTACLE_SKIP_DIST",
    "vessel_potential",
    "vessel_gradient",
    "obstacle_potential",
    "obstacle_gradient",
    "repulsive_term",
]

#: Allowed values of ApfParams.inside (R8).
INSIDE_MODES: tuple[str, ...] = ("zero", "clamp")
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

    def __post_init__(self) -> None:
        """Eqs. (A1)-(A5): validate ranges; raises ValueError naming the field."""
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

    @property
    def rho0(self) -> float:
        """Eq. (A3): influence depth rho_0 = Ro_hi − Ro_lo."""
        return self.Ro_hi - self.Ro_lo

    @property
    def d_e(self) -> float:
        """Eq. (A2): finite-barrier evaluation distance d_e = R_lo + eps_b."""
        return self.R_lo + self.eps_b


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


def _vessel_coef(d2: float, rl2: float, rh2: float) -> float:
    """Eq. (A2): scalar c(d) with ∂phi^c/∂p_i = c(d) (p_i − p_j), c = 4 (R_hi² − R_lo²)(d² − R_hi²)/(d² − R_lo²)³."""
    den = d2 - rl2
    return 4.0 * (rh2 - rl2) * (d2 - rh2) / (den * den * den)


def vessel_gradient(xi: float, yi: float, xj: float, yj: float, apf: ApfParams) -> tuple[float, float]:
    """Eq. (A2), paper (4): ∂phi^c_ij/∂p_i with the eps_b finite barrier and the inside modes (R8)."""
    dx = xi - xj
    dy = yi - yj
    d2 = dx * dx + dy * dy
    rh2 = apf.R_hi * apf.R_hi
    if d2 >= rh2:
        return (0.0, 0.0)
    d_e = apf.R_lo + apf.eps_b
    rl2 = apf.R_lo * apf.R_lo
    if d2 > d_e * d_e:
        c = _vessel_coef(d2, rl2, rh2)
        return (c * dx, c * dy)
    if d2 <= rl2 and apf.inside == "zero":
        return (0.0, 0.0)
    d = math.sqrt(d2)
    if d == 0.0:  # coincident vessels: no direction (measure-zero case)
        return (0.0, 0.0)
    # value at d_e in the direction (p_i − p_j)/d
    g = _vessel_coef(d_e * d_e, rl2, rh2) * d_e / d
    return (g * dx, g * dy)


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


def obstacle_gradient(
    xi: float, yi: float, xb: float, yb: float, ex: float, ey: float, apf: ApfParams
) -> tuple[float, float]:
    """Eq. (A4): −eta_s R_ts b (d_g²/rho²)(p_i − p_b)/D + eta_s R_ts b² (E_i/d_i), b = 1/rho − 1/rho_0, rho clamped (§8.1)."""
    dx = xi - xb
    dy = yi - yb
    D = math.hypot(dx, dy)
    if D >= apf.Ro_hi or D < OBSTACLE_SKIP_DIST:
        return (0.0, 0.0)
    rho = D - apf.Ro_lo
    if rho < apf.rho_min:
        rho = apf.rho_min
    b = 1.0 / rho - 1.0 / (apf.Ro_hi - apf.Ro_lo)
    g = apf.eta_s * apf.R_ts
    dg2 = ex * ex + ey * ey + apf.dg_floor * apf.dg_floor
    f_io = -g * b * dg2 / (rho * rho * D)  # "F_io": into the obstacle
    f_i1 = g * b * b  # "F_i1": away from the slot
    return (f_io * dx + f_i1 * ex, f_io * dy + f_i1 * ey)


def repulsive_term(
    gcx: float, gcy: float, gox: float, goy: float, *, m_u: float, n_i: float, apf: ApfParams
) -> tuple[float, float]:
    """Eq. (A5), paper (5)/(9)/(15): z_if = n_i [G^c/(m_u T_c) + G^o/(m_u T_o)] (Earth frame)."""
    kc = n_i / (m_u * apf.T_c)
    ko = n_i / (m_u * apf.T_o)
    return (kc * gcx + ko * gox, kc * gcy + ko * goy)
