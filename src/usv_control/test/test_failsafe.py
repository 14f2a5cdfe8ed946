"""Spec §16.3: controller hold then come-to-rest; plant zero levels for a silent vessel."""

from __future__ import annotations

import pytest

from usv_control.failsafe import CMD_FRESH, CMD_HELD, CMD_REST, CMD_STALE, CommandHold, FailsafeParams
from usv_sim.failsafe import INPUT_FRESH, INPUT_HELD, INPUT_ZERO, InputHold


def test_hold_then_rest_ramp() -> None:
    h = CommandHold(FailsafeParams(dt_ctrl=0.01, stale_steps=20, lost_steps=100, stop_time=5.0))
    cmd = (1.5, 0.1, 0.2, 0.01)
    assert h.command(1000, cmd) == (cmd, CMD_FRESH)
    assert h.command(1001, None) == (cmd, CMD_HELD)
    assert h.command(1020, None) == (cmd, CMD_HELD)
    assert h.command(1021, None) == (cmd, CMD_STALE)
    assert h.command(1100, None) == (cmd, CMD_STALE)  # t_L = t_last + 1 s
    (u, ud, r, rd), s = h.command(1350, None)  # 2.5 s into the 5 s ramp
    assert s == CMD_REST and u == pytest.approx(0.75) and ud == pytest.approx(-0.3) and (r, rd) == (0.0, 0.0)
    assert h.command(1600, None) == ((0.0, 0.0, 0.0, 0.0), CMD_REST)
    assert h.command(1700, None) == ((0.0, 0.0, 0.0, 0.0), CMD_REST)
    new = (1.0, 0.0, 0.0, 0.0)
    assert h.command(1701, new) == (new, CMD_FRESH)  # a fresh command ends the fail-safe at once


def test_plant_input_hold_then_zero() -> None:
    p = InputHold(100)
    assert p.input(0, (30.0, -2.0)) == ((30.0, -2.0), INPUT_FRESH)
    assert p.input(100, None) == ((30.0, -2.0), INPUT_HELD)
    assert p.input(101, None) == ((0.0, 0.0), INPUT_ZERO)
    assert p.zero_steps == 1
    assert p.input(102, (1.0, 1.0)) == ((1.0, 1.0), INPUT_FRESH)
