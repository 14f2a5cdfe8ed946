"""``usvf`` subcommands that work on recorded bags and run directories (replay, analyze, export, compare)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    """Add the bag subcommands to the ``usvf`` parser (each module adds its own)."""
    from . import replay
    replay.register(sub)
    from . import cli_analysis
    cli_analysis.register(sub)
