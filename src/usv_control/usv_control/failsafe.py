"""Controller fail-safe of spec §16.3 (pure): hold the last guidance command, then come to rest.

:class:`CommandHold` sits between the guidance command and (C1)-(C4): with a command at step k it
passes it through unchanged (bit for bit); without one it holds the last command for up to
``cmd_lost_after`` (reported stale after ``cmd_stale_after``), then ramps the surge command to 0
over ``T_stop`` with ``r_dc = ṙ_dc = 0``. A fresh command ends the fail-safe at once.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CMD_FRESH", "CMD_HELD", "CMD_STALE", "CMD_REST", "CMD_STATE_NAMES", "FailsafeParams", "CommandHold",
           "rest_command"]

CMD_FRESH, CMD_HELD, CMD_STALE, CMD_REST = 0, 1, 2, 3
CMD_STATE_NAMES: tuple[str, ...] = ("fresh", "held", "stale", "rest")

Command = tuple[float, float, float, float]  #: (u_dc, u̇_dc, r_dc, ṙ_dc)


@dataclass(frozen=True, kw_only=True, slots=True)
class FailsafeParams:
    """§16.3: thresholds in control steps and the stop ramp."""

    dt_ctrl: float  #: s
    stale_steps: int  #: floor(cmd_stale_after/dt + 1e-9)
    lost_steps: int  #: floor(cmd_lost_after/dt + 1e-9)
    stop_time: float  #: T_stop, s

    def __post_init__(self) -> None:
        """§16.3: validate (ValueError names the field)."""
        if not self.dt_ctrl > 0.0:
            raise ValueError(f"FailsafeParams.dt_ctrl must be > 0 (got {self.dt_ctrl!r})")
        if not 0 <= self.stale_steps <= self.lost_steps:
            raise ValueError(f"FailsafeParams: need 0 <= stale_steps <= lost_steps (got {self.stale_steps}, "
                             f"{self.lost_steps})")
        if not self.stop_time > 0.0:
            raise ValueError(f"FailsafeParams.stop_time must be > 0 (got {self.stop_time!r})")


def rest_command(u_last: float, t: float, t_L: float, T_stop: float) -> Command:
    """§16.3: u_dc = u_last·max(0, 1 − (t − t_L)/T_stop), u̇_dc = −u_last/T_stop during the ramp (0 after), r = ṙ = 0."""
    f = 1.0 - (t - t_L) / T_stop
    if f > 0.0:
        return (u_last * f, -u_last / T_stop, 0.0, 0.0)
    return (0.0, 0.0, 0.0, 0.0)


class CommandHold:
    """§16.3 state of one controller: the last command and its step."""

    __slots__ = ("p", "_last", "_k_last")

    def __init__(self, params: FailsafeParams) -> None:
        self.p = params
        self._last: Command = (0.0, 0.0, 0.0, 0.0)
        self._k_last: int | None = None

    def command(self, k: int, cmd: Command | None) -> tuple[Command, int]:
        """§16.3: the command (C1)-(C4) use at step k and its state (CMD_FRESH/HELD/STALE/REST)."""
        if cmd is not None:
            self._last = cmd
            self._k_last = k
            return cmd, CMD_FRESH
        p = self.p
        if self._k_last is None:  # never heard: at rest from the start
            return (0.0, 0.0, 0.0, 0.0), CMD_REST
        age = k - self._k_last
        if age <= p.lost_steps:
            return self._last, (CMD_HELD if age <= p.stale_steps else CMD_STALE)
        dt = p.dt_ctrl
        t_L = self._k_last * dt + p.lost_steps * dt
        return rest_command(self._last[0], k * dt, t_L, p.stop_time), CMD_REST
