"""``usvf`` subcommands that work on recorded bags and run directories (replay, analyze, export, compare, reindex)."""

from __future__ import annotations

import argparse
import sys

from usv_core.protocol import ExitCode


def cmd_reindex(args: argparse.Namespace) -> int:
    """Rewrite a torn bag into a closed rosbag2 MCAP bag (summary, footer, metadata.yaml), as ``ros2 bag reindex``."""
    from .analysis import NotABagError, resolve_bag
    from .bag import reindex_bag
    try:
        bag = resolve_bag(args.bag)
        res = reindex_bag(bag)
    except (FileNotFoundError, NotABagError, ValueError) as exc:
        print(f"usvf reindex: {exc}", file=sys.stderr)
        return int(ExitCode.PARAMS)
    print(res.summary())
    for loss in res.lost:
        print(f"  lost: {loss}")
    return int(ExitCode.OK)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the bag subcommands to the ``usvf`` parser (each module adds its own)."""
    from . import cli_analysis, replay
    replay.register(sub)
    cli_analysis.register(sub)
    sp = sub.add_parser("reindex", help="repair a torn bag (killed recorder): summary, footer and metadata.yaml, "
                                        "reporting what was lost (as ros2 bag reindex)")
    sp.add_argument("bag", help="a bag directory, a .mcap file, or a run directory with bag/")
    sp.set_defaults(fn=cmd_reindex)
