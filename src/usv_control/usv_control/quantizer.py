"""Uniform input quantizer of Eq. (Q1) (paper, below (2); spec R14) and its level limit.

Pure scalar ``math``: the controller calls it twice per vessel step, so no numpy here.
"""

from __future__ import annotations

import math

_INF = math.inf
#: Beyond this quotient |tau|/o every float is an integer: no rounding decision is left.
_BIG = 2.0**52
#: Relative tolerance for "tau_max is a multiple of o" in :func:`level_limit`.
_LIMIT_RTOL = 1e-9


def _round_half_away(x: float) -> int:
    """MATLAB round of a finite x >= 0 (half away from zero), exact on the float x."""
    n = math.floor(x)
    # x - n is exact for 0 <= x < 2**52, so ties and near-ties are decided exactly; the literal
    # floor(x + 1/2) differs only where the addition itself rounds up (x = 0.49999999999999994).
    if x - n >= 0.5:
        n += 1
    return n


def quantize_sat(tau: float, o: float, n_max: int | None = None) -> tuple[int, float, bool]:
    """Eq. (Q1) with the saturation flag: (n, n*o, level clipped by n_max)."""
    if not 0.0 < o < _INF:
        raise ValueError(f"quantize: o = {o!r} must be a finite number > 0")
    if tau > 0.0:
        x = tau / o
        if n_max is not None and x >= n_max + 0.5:
            return n_max, n_max * o, True
        n = _round_half_away(x) if x < _BIG else _huge_level(x)
        return n, n * o, False
    if tau < 0.0:
        x = -tau / o
        if n_max is not None and x >= n_max + 0.5:
            return -n_max, -n_max * o, True
        n = -(_round_half_away(x) if x < _BIG else _huge_level(x))
        return n, n * o, False
    if tau == 0.0:
        return 0, 0.0, False
    raise ValueError(f"quantize: tau = {tau!r} is not a number")


def _huge_level(x: float) -> int:
    """Level of an integer-valued float quotient; infinity cannot be quantized without a limit."""
    if x == _INF:
        raise ValueError("quantize: infinite input needs a level limit n_max")
    return int(x)


def quantize(tau: float, o: float, n_max: int | None = None) -> tuple[int, float]:
    """Eq. (Q1): n = sgn(tau) floor(|tau|/o + 1/2), clipped to +-n_max; returns (n, n*o)."""
    if n_max is not None and n_max < 0:
        raise ValueError(f"quantize: n_max = {n_max!r} must be >= 0 or None")
    n, q, _ = quantize_sat(tau, o, n_max)
    return n, q


def level_limit(tau_max: float | None, o: float) -> int | None:
    """Eq. (Q1): n_max = floor(tau_max/o), robust to float error (300/0.1 -> 3000); None = no limit."""
    if not 0.0 < o < _INF:
        raise ValueError(f"level_limit: o = {o!r} must be a finite number > 0")
    if tau_max is None:
        return None
    if not 0.0 < tau_max < _INF:
        raise ValueError(f"level_limit: tau_max = {tau_max!r} must be a finite number > 0 or None")
    x = tau_max / o
    n = round(x)
    if abs(x - n) <= _LIMIT_RTOL * max(1.0, x):
        return int(n)
    return int(math.floor(x))
