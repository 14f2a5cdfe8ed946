"""Plant fail-safe of spec §16.3 (pure): zero levels for a vessel whose controller fell silent."""

from __future__ import annotations

__all__ = ["INPUT_FRESH", "INPUT_HELD", "INPUT_ZERO", "InputHold"]

INPUT_FRESH, INPUT_HELD, INPUT_ZERO = 0, 1, 2


class InputHold:
    """§16.3: the plant holds vessel i's last quantized input (zero-order hold) for up to
    ``lost_steps`` control steps without a new one, then applies zero levels (thrusters off)."""

    __slots__ = ("lost_steps", "_last", "_k_last", "zero_steps")

    def __init__(self, lost_steps: int) -> None:
        self.lost_steps = int(lost_steps)
        self._last = (0.0, 0.0)
        self._k_last: int | None = None
        self.zero_steps = 0  #: steps with zero levels applied (reported)

    def input(self, k: int, q: tuple[float, float] | None) -> tuple[tuple[float, float], int]:
        """§16.3: the (Q_u, Q_r) the plant applies over [t_k, t_k+1) and its state."""
        if q is not None:
            self._last = q
            self._k_last = k
            return q, INPUT_FRESH
        if self._k_last is not None and k - self._k_last <= self.lost_steps:
            return self._last, INPUT_HELD
        self.zero_steps += 1
        return (0.0, 0.0), INPUT_ZERO
