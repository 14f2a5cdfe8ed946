"""Formation reference: virtual-leader path p_0(t), slot offsets p_id(t), lead compensation.

Spec ALGORITHM.md §1 and (G1), with the §8.1 note on the course normalisation. Pure math, no
numpy: every 2-vector is a pair of floats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["ReferencePath", "FormationOffset", "lead_compensated", "COURSE_NORM_FLOOR"]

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

    def at(self, t: float) -> tuple[float, float, float, float]:
        """Eq. (G1): (p0x, p0y, v0x, v0y) = (p_0(t), p0dot(t))."""
        return (self.x0 + self.vx * t, self.y0 + self.vy * t, float(self.vx), float(self.vy))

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

    def at(self, t: float) -> tuple[float, float, float, float]:
        """Eq. (G1): (pdx, pdy, vdx, vdy) = (p_id(t), pdot_id(t)), both analytic."""
        arg = (t + self.phase) / self.div
        c = math.cos(arg)
        s = math.sin(arg)
        return (
            self.bx + self.ax * c,
            self.by + self.ay * c,
            -self.ax * s / self.div,
            -self.ay * s / self.div,
        )

    @classmethod
    def constant(cls, bx: float, by: float) -> FormationOffset:
        """Eq. (G1) with a = 0: a constant offset p_id = b."""
        return cls(bx=bx, by=by, ax=0.0, ay=0.0, div=1.0, phase=0.0)


def lead_compensated(
    pdx: float, pdy: float, vdx: float, vdy: float, v0x: float, v0y: float, ell: float
) -> tuple[float, float]:
    """Eq. (G1), §10 C4, §8.1: p~_id = p_id + ell c_hat, c_hat = (p0dot + pdot_id)/max(||.||, 1e-6)."""
    cx = v0x + vdx
    cy = v0y + vdy
    n = math.hypot(cx, cy)
    if n < COURSE_NORM_FLOOR:
        n = COURSE_NORM_FLOOR
    g = ell / n
    return (pdx + g * cx, pdy + g * cy)
