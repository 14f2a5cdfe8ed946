"""usv_tools.cli.Progress: the progress line of `usvf sim` / `usvf run` (every 10 %, a note at once)."""

from __future__ import annotations

import io

from usv_tools.cli import Progress


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_every_decile_and_a_changed_note_at_once() -> None:
    out = io.StringIO()
    p = Progress("run default", stream=out)
    for k in range(0, 101):
        note = "stalled: /usv3/controller_node" if 42 <= k < 47 else ""
        p(k, 100, note=note)
    lines = out.getvalue().splitlines()
    plain = [ln for ln in lines if "[" not in ln]
    assert [ln.split()[2] for ln in plain[:3]] == ["0.0", "10.0", "20.0"]
    noted = [ln for ln in lines if "[stalled: /usv3/controller_node]" in ln]
    assert len(noted) == 1 and " 42/100 " in noted[0]  # shown when it starts, not on every call
    assert any(" 47/100 " in ln and "[" not in ln for ln in lines)  # and when it ends
    assert lines[-1].startswith("run default: 100.0 %")


def test_progress_on_a_terminal_redraws_one_line() -> None:
    out = _Tty()
    p = Progress("sim default", stream=out)
    p(1, 4, note="stalled: /usv1/guidance_node")
    p(2, 4)
    p(4, 4)
    text = out.getvalue()
    assert text.count("\r") == 3 and text.endswith("\n") and text.count("\n") == 1
    assert "\x1b[K" in text  # a shorter line erases the end of the longer one before it
