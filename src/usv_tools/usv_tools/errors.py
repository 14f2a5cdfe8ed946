"""The error type of bad command-line input shared by the tools (generator, runner, sweep)."""

from __future__ import annotations

__all__ = ["OptionError"]


class OptionError(ValueError):
    """Bad input; ``option`` names the command-line option it came from ("" when none)."""

    def __init__(self, message: str, *, option: str = "") -> None:
        super().__init__(message)
        self.option = option
        self.message = message

    def __str__(self) -> str:
        return f"{self.option}: {self.message}" if self.option else self.message
