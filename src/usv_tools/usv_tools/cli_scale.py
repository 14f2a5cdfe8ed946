"""``usvf scenario new`` and ``usvf sweep``: argument parsing and exit codes.

Exit codes: 0 done; 2 bad input (named option and allowed range), nothing written.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path


def _fail(cmd: str, exc: BaseException) -> int:
    print(f"usvf {cmd}: {exc}", file=sys.stderr)
    return 2


def cmd_scenario_new(args: argparse.Namespace) -> int:
    """Generate a scenario (graph, formation, obstacles), validate it and write it."""
    from .generator import GeneratorError, GeneratorSpec, write_generated
    out = Path(args.out)
    if out.suffix not in (".yaml", ".yml"):
        return _fail("scenario new", ValueError(f"--out: must be a .yaml file, got {args.out!r}"))
    if out.exists() and not args.force:
        return _fail("scenario new", FileExistsError(f"--out: {out} exists (use --force to overwrite)"))
    spec = GeneratorSpec(vessels=args.vessels, graph=args.graph, degree=args.degree, formation=args.formation,
                         spacing=args.spacing, obstacles=args.obstacles, moving=args.moving, seed=args.seed,
                         name=args.name or out.stem, duration=args.duration, jitter=args.jitter,
                         recovery=args.recovery)
    try:
        raw = write_generated(spec, out)
    except GeneratorError as exc:
        return _fail("scenario new", exc)
    n_edges = sum(1 for row in raw["graph"]["A"] for a in row if a > 0)
    print(f"wrote {out}: {spec.vessels} vessels, graph {spec.graph} ({n_edges} edges + the reference), "
          f"formation {spec.formation} (spacing {spec.spacing:g} m), {len(raw['obstacles'])} obstacles, "
          f"T = {raw['sim']['T']:g} s; validated")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """Every combination of the varied keys x seeds as batch runs; pass-rate tables and plots."""
    from .runner import RunnerError, check_jobs, check_scheduler
    from .sweep import SweepError, progress_printer, run_sweep
    out = Path(args.out)
    try:
        check_jobs(args.jobs)
        check_scheduler(args.scheduler)
        if (out / "sweep.json").exists() and not args.force:
            raise SweepError(f"{out}/sweep.json exists (use --force to overwrite)", option="--out")
        t0 = time.perf_counter()
        summary = run_sweep(args.scenario, out, vary=args.vary or (), random=args.random or (), seeds=args.seeds,
                            base_seed=args.seed, seed_key=args.seed_key, overrides=args.set or (), jobs=args.jobs,
                            scheduler=args.scheduler, figures=not args.no_figures,
                            progress=progress_printer(sys.stderr))
    except (SweepError, RunnerError) as exc:
        return _fail("sweep", exc)
    o = summary["overall"]
    rates = ", ".join(f"{k} {100 * v:.0f} %" for k, v in o["pass_rate"].items() if v is not None)
    where = f"on {args.scheduler}" if args.scheduler else f"in {args.jobs} local process(es)"
    print(f"{summary['n_runs']} runs {where} in {time.perf_counter() - t0:.1f} s; pass rates: {rates}"
          + (f"; {o['failed']} runs raised" if o["failed"] else ""))
    print(f"wrote {out}/sweep.md, sweep.json, sweep.html" + ("" if args.no_figures else ", figures/"))
    return 1 if o["failed"] else 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``scenario`` (``scenario new``) and ``sweep`` to the ``usvf`` parser."""
    from .generator import DEGREE_DEFAULT, FORMATIONS, GRAPHS, SPACING_DEFAULT

    sp = sub.add_parser("scenario", help="make scenarios (scenario new)")
    ssub = sp.add_subparsers(dest="scenario_cmd", required=True, metavar="SUBCOMMAND")
    sn = ssub.add_parser("new", help="generate a valid N-vessel scenario (graph, formation, obstacles)")
    sn.add_argument("--vessels", type=int, required=True, help="number of vessels N (1..1000)")
    sn.add_argument("--graph", choices=GRAPHS, default="tree", help="communication graph (default tree)")
    sn.add_argument("--degree", type=int, default=None,
                    help="tree: branching; ring: neighbours per side; random: in-degree (defaults "
                         + ", ".join(f"{k} {v}" for k, v in DEGREE_DEFAULT.items()) + ")")
    sn.add_argument("--formation", choices=FORMATIONS, default="wedge", help="formation shape (default wedge)")
    sn.add_argument("--spacing", type=float, default=SPACING_DEFAULT,
                    help=f"m between neighbouring slots, > apf.R_hi (default {SPACING_DEFAULT:g})")
    sn.add_argument("--obstacles", type=int, default=0, help="fixed obstacles on the fleet's way (default 0)")
    sn.add_argument("--moving", type=int, default=0,
                    help="moving contacts (spec §17; needs a schema that supports them; default 0)")
    sn.add_argument("--seed", type=int, default=0, help="random seed (same seed, same file; default 0)")
    sn.add_argument("--duration", type=float, default=None,
                    help="sim.T in s (default: >= 160 s, long enough for the formation to pass the obstacles)")
    sn.add_argument("--jitter", type=float, default=None,
                    help="max distance of a start from its slot, m (default 0.3 (spacing - R_hi))")
    sn.add_argument("--recovery", type=float, default=40.0,
                    help="s from the last vessel passing the last obstacle to the metrics window (default 40)")
    sn.add_argument("--name", default=None, help="scenario name (default: the file's stem)")
    sn.add_argument("--out", required=True, help="output .yaml file")
    sn.add_argument("--force", action="store_true", help="overwrite --out")
    sn.set_defaults(fn=cmd_scenario_new)

    sw = sub.add_parser("sweep", help="batch runs over every combination of varied keys x seeds; pass-rate tables")
    sw.add_argument("scenario", help="a shipped scenario name or a YAML file")
    sw.add_argument("--set", action="append", metavar="KEY=VALUE", help="override of the base scenario (repeatable)")
    sw.add_argument("--vary", action="append", metavar="KEY=V1,V2,...",
                    help="values of a scenario key (YAML each; repeatable: every combination runs)")
    sw.add_argument("--random", action="append", metavar="KEY=DIST",
                    help="a key drawn per seed: uniform(a,b), loguniform(a,b), normal(mu,sigma), randint(a,b), "
                         "choice(v1,...) (repeatable)")
    sw.add_argument("--seeds", type=int, default=1, help="seeds per combination (default 1)")
    sw.add_argument("--seed", type=int, default=0, help="base seed of the random draws (default 0)")
    sw.add_argument("--seed-key", default=None, help="scenario key that receives the seed number of each run")
    sw.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="local parallel processes (default 2)")
    sw.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                    help="run the tasks on this Dask distributed scheduler's workers instead")
    sw.add_argument("--out", required=True, help="output directory")
    sw.add_argument("--no-figures", action="store_true", help="skip the plots")
    sw.add_argument("--force", action="store_true", help="overwrite an existing sweep in --out")
    sw.set_defaults(fn=cmd_sweep)
