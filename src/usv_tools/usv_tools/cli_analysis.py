"""``usvf analyze``, ``usvf export`` and ``usvf compare``: argument parsing and exit codes.

Imports nothing heavy at module level (``usvf`` builds every parser on each call). Exit codes:
0 done; 2 bad input (not a bag, no run in the bag, output directory not empty, unknown run dir),
nothing written.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def _fail(cmd: str, exc: BaseException) -> int:
    print(f"usvf {cmd}: {exc}", file=sys.stderr)
    return 2


def cmd_analyze(args: argparse.Namespace) -> int:
    """Metrics, figures and an HTML report of a recorded run, from its bag alone."""
    from .analysis import NotABagError, NotARunBagError, analyze
    t0 = time.perf_counter()
    try:
        res = analyze(args.bag, Path(args.out), force=args.force, figures=not args.no_figures)
    except (FileNotFoundError, FileExistsError, NotABagError, NotARunBagError) as exc:
        return _fail("analyze", exc)
    s = res.summary
    m = res.metrics
    state = ("intact" if s.intact else
             f"INCOMPLETE: {s.steps_recovered} of {s.steps_expected} steps"
             + "".join(f"; {x}" for x in s.lost) + ("" if s.has_metadata else "; no metadata.yaml")
             + ("" if s.closed else "; the bag was not closed (killed recorder?): read to its last complete "
                f"chunk; `usvf reindex {s.bag}` repairs it"))
    print(f"{s.bag}: {state}")
    print(f"scenario {m['scenario']!r}: N = {m['N']}, T = {m['T']:.2f} s, K = {m['K']}; "
          + ", ".join(f"{k} {'PASS' if v else 'FAIL'}" for k, v in m["pass"].items())
          + f" -> {'PASS' if m['pass_all'] else 'FAIL'}")
    print(f"wrote {res.out}/metrics.json, analysis.json, figures/ ({len(res.figures)} PNG), report.html "
          f"in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """One CSV per topic of a bag, every message type decoded with the bag's own schemas."""
    from .analysis import NotABagError
    from .export import export_bag
    t0 = time.perf_counter()
    try:
        res = export_bag(args.bag, Path(args.out), force=args.force, topics=args.topic or None)
    except (FileNotFoundError, FileExistsError, NotABagError, KeyError) as exc:
        return _fail("export", exc)
    n = sum(t.messages for t in res.topics)
    print(f"wrote {len(res.topics)} CSV files ({n} messages) and topics.json to {res.out} "
          f"in {time.perf_counter() - t0:.1f} s")
    for loss in res.lost:
        print(f"warning: {loss}", file=sys.stderr)
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    """Several runs side by side: a metrics table (markdown and HTML) and overlaid plots."""
    from .compare import CompareError, compare_runs
    t0 = time.perf_counter()
    try:
        res = compare_runs([Path(p) for p in args.runs], Path(args.out), force=args.force)
    except (FileNotFoundError, FileExistsError, CompareError) as exc:
        return _fail("compare", exc)
    print(res.markdown, end="")
    print(f"compared {len(res.runs)} runs: wrote {res.out}/compare.md, compare.html, compare.json and "
          f"{len(res.plots)} plots in {time.perf_counter() - t0:.1f} s")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add analyze, export and compare to the ``usvf`` parser."""
    sp = sub.add_parser("analyze", help="metrics, figures and a self-contained HTML report of a recorded bag")
    sp.add_argument("bag", help="a bag directory, a .mcap file, or a run directory with bag/")
    sp.add_argument("--out", required=True, help="output directory (must not exist or be empty)")
    sp.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    sp.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    sp.set_defaults(fn=cmd_analyze)

    sp = sub.add_parser("export", help="one CSV per topic of a bag (flattened fields, exact values)")
    sp.add_argument("bag", help="a bag directory, a .mcap file, or a run directory with bag/")
    sp.add_argument("--out", required=True, help="output directory (must not exist or be empty)")
    sp.add_argument("--topic", action="append", metavar="TOPIC", help="export only this topic (repeatable)")
    sp.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    sp.set_defaults(fn=cmd_export)

    sp = sub.add_parser("compare", help="runs side by side: metrics table (md, html) and overlaid plots")
    sp.add_argument("runs", nargs="+", metavar="RUN_DIR",
                    help="run directories (metrics.json with timeseries.npz or bag/) or usvf ablation outputs")
    sp.add_argument("--out", required=True, help="output directory (must not exist or be empty)")
    sp.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    sp.set_defaults(fn=cmd_compare)
