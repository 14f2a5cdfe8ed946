"""(F2) The guidance command between two guidance steps (spec §6, ``sim.dt_guid``), pure.

With ``sim.dt_guid = m·dt_ctrl`` (m >= 1) the guidance law (G1)-(G9) and its command filter (F1) run
at the steps k with ``k % m == 0`` only; the controller runs at every step. In between, the guidance
output x_c = u_id (r_id) is held (zero-order hold at the guidance rate) and the controller uses the
*exact continuation of the filter (F1)* under that held input, j = k − k_g steps after the latest
guidance step k_g (0 <= j < m):

    β_j      = exp(−j Δt / T_f)
    u_dc[k]  = u_dc[k_g] + T_f (1 − β_j) u̇_dc[k_g]        ( = x_c − (x_c − x_f[k_g]) β_j )
    u̇_dc[k] = β_j u̇_dc[k_g]                              ( = (x_c − u_dc[k]) / T_f )

(and the same for r). So u̇_dc stays the derivative of u_dc at every control step (the feed-forward
of (C2) is consistent with the tracked command), u_dc is continuous across guidance steps (at j = m
it equals the filter state that the law's own (F1) update, alpha = 1 − exp(−mΔt/T_f), reaches), and
with m = 1 every step is a guidance step: the command passes through unchanged, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["HoldParams", "GuidanceHold", "continue_command"]

Command = tuple[float, float, float, float]  #: (u_dc, u̇_dc, r_dc, ṙ_dc)


@dataclass(frozen=True, kw_only=True, slots=True)
class HoldParams:
    """(F2): the control step, control steps per guidance step and the (F1) filter constant."""

    dt_ctrl: float  #: Δt, s
    every: int  #: m = dt_guid / dt_ctrl >= 1
    T_f: float  #: (F1) time constant, s

    def __post_init__(self) -> None:
        """(F2): validate (ValueError names the field)."""
        if not (isinstance(self.dt_ctrl, (int, float)) and math.isfinite(self.dt_ctrl) and self.dt_ctrl > 0.0):
            raise ValueError(f"HoldParams.dt_ctrl must be a finite number > 0 (got {self.dt_ctrl!r})")
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 1:
            raise ValueError(f"HoldParams.every must be an int >= 1 (got {self.every!r})")
        if not (isinstance(self.T_f, (int, float)) and math.isfinite(self.T_f) and self.T_f > 0.0):
            raise ValueError(f"HoldParams.T_f must be a finite number > 0 (got {self.T_f!r})")


def continue_command(cmd: Command, beta: float, gain: float) -> Command:
    """Eq. (F2): the filter (F1) continued under a held x_c: (u_dc + gain·u̇_dc, β u̇_dc, r_dc + gain·ṙ_dc, β ṙ_dc),
    β = exp(−jΔt/T_f), gain = T_f (1 − β)."""
    u, ud, r, rd = cmd
    return (u + gain * ud, beta * ud, r + gain * rd, beta * rd)


class GuidanceHold:
    """(F2) state of one controller: the latest guidance command and its step."""

    __slots__ = ("p", "_cmd", "_k", "_beta", "_gain")

    def __init__(self, params: HoldParams) -> None:
        self.p = params
        self._cmd: Command = (0.0, 0.0, 0.0, 0.0)
        self._k: int | None = None
        m, dt, T_f = params.every, float(params.dt_ctrl), float(params.T_f)
        self._beta = tuple(math.exp(-(j * dt) / T_f) for j in range(m))  #: β_j, j = 0..m-1
        self._gain = tuple(T_f * (1.0 - b) for b in self._beta)

    def is_guidance_step(self, k: int) -> bool:
        """(F2): guidance runs at step k (``k % m == 0``)."""
        return k % self.p.every == 0

    @property
    def k_last(self) -> int | None:
        """Step of the latest guidance command (None before the first)."""
        return self._k

    def put(self, k: int, cmd: Command) -> None:
        """The guidance command of step k (its (F1) output u_dc, u̇_dc, r_dc, ṙ_dc)."""
        self._cmd = cmd
        self._k = int(k)

    def at(self, k: int) -> Command | None:
        """(F2): the command the controller uses at step k; None before the first command or when the
        latest one is m or more steps old (the next guidance command is overdue: §16.3 decides)."""
        if self._k is None:
            return None
        j = k - self._k
        if j <= 0:
            return self._cmd
        if j >= self.p.every:
            return None
        return continue_command(self._cmd, self._beta[j], self._gain[j])
