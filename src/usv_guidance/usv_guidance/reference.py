"""Formation reference (G1): virtual-leader path p_0(t), slot offsets p_id(t), lead compensation.

Spec ALGORITHM.md §1 and (G1), with the §8.1 note on the course normalisation. Pure math, no
numpy: every 2-vector is a pair of floats. The module functions :func:`path_at`, :func:`slot_at` (with
the lead compensation) and :func:`slot_course` take their coefficients as plain tuples (built once
per vessel), and are what :class:`usv_guidance.guidance.GuidanceLaw` runs at every step; the
dataclass methods ``at`` call them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "ReferencePath",
    "FormationOffset",
    "path_at",
    "SlotConstants",
    "slot_constants",
    "slot_at",
    "slot_course",
    "COURSE_NORM_FLOOR",
]

#: Floor of ||p0dot + pdot_id|| in the course unit vector c_hat (spec §8.1).
COURSE_NORM_FLOOR: float = 1e-6


def _require_finite(owner: str, **values: float) -> None:
    """Validation helper for (G1) parameters: every value must be a finite real number."""
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{owner}.{name} must be a finite real number (got {value!r})")


@dataclass(frozen=True, kw_only=True, slots=True)
class ReferencePath:
    """Eq. (G1), §1: straight virtual-leader path p_0(t) = [x0 + vx t, y0 + vy t]."""

    x0: float  #: x at t = 0, m
    vx: float  #: x rate, m/s
    y0: float  #: y at t = 0, m
    vy: float  #: y rate, m/s

    def __post_init__(self) -> None:
        """Eq. (G1): validate that all coefficients are finite."""
        _require_finite("ReferencePath", x0=self.x0, vx=self.vx, y0=self.y0, vy=self.vy)

    @property
    def coeffs(self) -> tuple[float, float, float, float]:
        """Eq. (G1): (x0, vx, y0, vy) as floats, the argument of :func:`path_at`."""
        return (float(self.x0), float(self.vx), float(self.y0), float(self.vy))

    def at(self, t: float) -> tuple[float, float, float, float]:
        """Eq. (G1): (p0x, p0y, v0x, v0y) = (p_0(t), p0dot(t)), by :func:`path_at`."""
        return path_at(t, self.coeffs)

    def course(self) -> float:
        """Eq. (G1), R23: course atan2(vy, vx) of the path (rad), the default initial heading."""
        return math.atan2(self.vy, self.vx)


@dataclass(frozen=True, kw_only=True, slots=True)
class FormationOffset:
    """Eq. (G1): p_id(t) = b + a ∘ cos((t + phase)/div), pdot_id = −a ∘ sin((t + phase)/div)/div."""

    bx: float  #: base offset x, m
    by: float  #: base offset y, m
    ax: float  #: amplitude x, m
    ay: float  #: amplitude y, m
    div: float  #: time divisor D_i (> 0), s
    phase: float  #: phase shift, s

    def __post_init__(self) -> None:
        """Eq. (G1): validate finite coefficients and div > 0."""
        _require_finite(
            "FormationOffset", bx=self.bx, by=self.by, ax=self.ax, ay=self.ay, div=self.div, phase=self.phase
        )
        if not self.div > 0.0:
            raise ValueError(f"FormationOffset.div must be > 0 (got {self.div!r})")

    @property
    def coeffs(self) -> tuple[float, float, float, float, float, float]:
        """Eq. (G1): (bx, by, ax, ay, div, phase) as floats, the argument of :func:`slot_at`."""
        return (float(self.bx), float(self.by), float(self.ax), float(self.ay), float(self.div), float(self.phase))

    def at(self, t: float) -> tuple[float, float, float, float]:
        """Eq. (G1): (pdx, pdy, vdx, vdy) = (p_id(t), pdot_id(t)), both analytic, by :func:`slot_at`."""
        return slot_at(t, slot_constants(self))

    @classmethod
    def constant(cls, bx: float, by: float) -> FormationOffset:
        """Eq. (G1) with a = 0: a constant offset p_id = b."""
        return cls(bx=bx, by=by, ax=0.0, ay=0.0, div=1.0, phase=0.0)


def path_at(t: float, c: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """Eq. (G1): p_0(t) = [x0 + vx t, y0 + vy t], p0dot = [vx, vy]; c = (x0, vx, y0, vy)."""
    x0, vx, y0, vy = c
    return (x0 + vx * t, y0 + vy * t, vx, vy)


#: (G1) constants of one slot: (bx, by, ax, ay, D, phase, lead_comp, p0dot_x, p0dot_y, ℓ).
SlotConstants = tuple[float, float, float, float, float, float, bool, float, float, float]


def slot_constants(
    offset: FormationOffset, *, lead: bool = False, v0x: float = 0.0, v0y: float = 0.0, ell: float = 0.0
) -> SlotConstants:
    """Eq. (G1): the constants of :func:`slot_at` for one slot (p0dot is constant: the path is straight)."""
    return offset.coeffs + (bool(lead), float(v0x), float(v0y), float(ell))


def slot_at(t: float, c: SlotConstants) -> tuple[float, float, float, float]:
    """Eq. (G1), §10 C4, §8.1: (p̃_id, ṗ_id) of one slot at t.

    p_id = b + a cos((t+phase)/D), ṗ_id = −a sin((t+phase)/D)/D, and with lead compensation
    p̃_id = p_id + ℓ ĉ, ĉ = (ṗ_0 + ṗ_id)/max(||ṗ_0 + ṗ_id||, 1e-6) (evaluated as p_id + (ℓ/n)(ṗ_0 + ṗ_id)),
    else p̃_id = p_id; ṗ̃_id := ṗ_id (the rate of ĉ is neglected).
    """
    bx, by, ax, ay, div, phase, lead, v0x, v0y, ell = c
    arg = (t + phase) / div
    ca = math.cos(arg)
    sa = math.sin(arg)
    pdx = bx + ax * ca
    pdy = by + ay * ca
    vdx = -ax * sa / div
    vdy = -ay * sa / div
    if lead:
        cx = v0x + vdx
        cy = v0y + vdy
        n = math.hypot(cx, cy)
        if n < COURSE_NORM_FLOOR:
            n = COURSE_NORM_FLOOR
        g = ell / n
        pdx = pdx + g * cx
        pdy = pdy + g * cy
    return (pdx, pdy, vdx, vdy)


def slot_course(vdx: float, vdy: float, v0x: float, v0y: float) -> tuple[float, float]:
    """Eq. (G1), §8.1, §15: desired course of the slot ĉ = (ṗ_0 + ṗ_id)/max(||ṗ_0 + ṗ_id||, 1e-6)."""
    cx = v0x + vdx
    cy = v0y + vdy
    n = math.hypot(cx, cy)
    if n < COURSE_NORM_FLOOR:
        n = COURSE_NORM_FLOOR
    return (cx / n, cy / n)
