"""``usvf``: the project's command line (one-line help per subcommand: ``usvf --help``)."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

log = logging.getLogger("usvf")


class Progress:
    """A progress line on stderr: redrawn in place on a terminal, every 10 % otherwise."""

    def __init__(self, label: str, *, stream=None) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self._last_decile = -1

    def __call__(self, done: int, total: int) -> None:
        frac = done / total if total else 1.0
        el = time.monotonic() - self.t0
        eta = el / frac - el if frac > 0 else float("nan")
        line = f"{self.label}: {100 * frac:5.1f} %  {done}/{total}  elapsed {el:5.1f} s  eta {eta:5.1f} s"
        if self.tty:
            width = 30
            bar = "#" * int(width * frac) + "-" * (width - int(width * frac))
            self.stream.write(f"\r[{bar}] {line}")
            if done >= total:
                self.stream.write("\n")
            self.stream.flush()
        else:
            decile = int(10 * frac)
            if decile != self._last_decile:
                self._last_decile = decile
                self.stream.write(line + "\n")
                self.stream.flush()


def _load(args: argparse.Namespace):
    from .scenario import load_scenario
    return load_scenario(args.scenario, getattr(args, "set", None) or ())


def cmd_validate(args: argparse.Namespace) -> int:
    """Validate a scenario file (and overrides) and print a summary."""
    sc = _load(args)
    print(f"{args.scenario}: OK  (name {sc.name!r}, N = {sc.N} vessels, {sc.B} obstacles, "
          f"T = {sc.sim.T} s, K = {sc.sim.K} control steps, {sc.sim.n_sub} RK4 sub-steps each)")
    return 0


def run_sim(sc, out: Path, *, figures: bool = True, progress: Callable[[int, int], None] | None = None,
            steps: int | None = None) -> dict:
    """Simulate in-process and write metrics.json, timeseries.npz, scenario.yaml and figures/ to ``out``."""
    from .batch import simulate
    from .metrics import MetricsConfig, compute_metrics, write_metrics
    from .scenario import dump_scenario

    out.mkdir(parents=True, exist_ok=True)
    dump_scenario(sc, out / "scenario.yaml")
    t0 = time.perf_counter()
    rec = simulate(sc, steps=steps, progress=progress)
    wall = time.perf_counter() - t0
    cfg = MetricsConfig.from_scenario(sc)
    metrics = compute_metrics(rec, cfg)
    metrics["wall_time_s"] = wall
    metrics["real_time_factor"] = (rec.K * sc.sim.dt_ctrl) / wall if wall > 0 else None
    _save_timeseries(rec, cfg, out / "timeseries.npz")
    write_metrics(metrics, out / "metrics.json")
    if figures:
        from .figures import write_figures
        write_figures(rec, cfg, out / "figures")
    return metrics


def _save_timeseries(rec, cfg, path: Path) -> None:
    """timeseries.npz: every RunRecord field plus pair/obstacle distances and formation errors."""
    from dataclasses import fields

    import numpy as np

    from .atomic import atomic_path
    from .metrics import timeseries_extras
    data = {f.name: getattr(rec, f.name) for f in fields(rec)}
    data.update(timeseries_extras(rec, cfg))
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **data)


def _summary(metrics: dict) -> str:
    p = metrics["pass"]
    rms = ", ".join(f"{x:.3f}" for x in metrics["formation_rms_ss"])
    mo = metrics.get("min_obstacle_distance")
    return (f"formation RMS (last window) [{rms}] m -> {'PASS' if p['formation'] else 'FAIL'}\n"
            f"min pair distance {metrics['min_pair_distance']:.3f} m (pair {metrics['min_pair']}) -> "
            f"{'PASS' if p['pairs'] else 'FAIL'}\n"
            f"min obstacle distance {('%.3f m' % mo) if mo is not None else 'n/a'} -> "
            f"{'PASS' if p['obstacles'] else 'FAIL'}\n"
            f"quantization max fraction {metrics['quantization_max_fraction']:.2e} -> "
            f"{'PASS' if p['quantized'] else 'FAIL'}")


def cmd_sim(args: argparse.Namespace) -> int:
    """Run a scenario in one process (spec §8) and write metrics, time series and figures."""
    sc = _load(args)
    out = Path(args.out) if args.out else _default_out(sc.name, "sim")
    metrics = run_sim(sc, out, figures=not args.no_figures, progress=Progress(f"sim {sc.name}"))
    print(_summary(metrics))
    print(f"simulated {metrics['T']:.1f} s in {metrics['wall_time_s']:.2f} s wall "
          f"({metrics['real_time_factor']:.1f}x real time); results in {out}")
    return 0


def _default_out(name: str, kind: str) -> Path:
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return Path("bags") / f"{name}-{kind}-{stamp}" if kind != "run" else Path("bags") / f"{name}-{stamp}"


def cmd_run(args: argparse.Namespace) -> int:
    """Run a scenario as the distributed ROS 2 system, record it to DIR/bag, compute its metrics."""
    from .orchestrator import Orchestrator
    sc = _load(args)
    out = Path(args.out) if args.out else _default_out(sc.name, "run")
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        print(f"usvf run: --domain-id must be in 0..232, got {args.domain_id}", file=sys.stderr)
        return 2
    orch = Orchestrator(sc, out, mode=args.mode, isolation=args.isolation, domain_id=args.domain_id,
                        step_timeout=args.step_timeout, record=not args.no_record,
                        figures=not args.no_figures, executor=args.executor,
                        graph_timeout=args.graph_timeout, drain_timeout=args.drain_timeout,
                        progress=Progress(f"run {sc.name} ({args.isolation}, {args.mode})"))
    try:
        res = orch.run()
    except FileExistsError as exc:
        print(f"usvf run: {exc}", file=sys.stderr)
        return 2
    s = res.summary
    if res.code != 0:
        print(f"usvf run: {res.message}", file=sys.stderr)
        print(f"usvf run: failed (exit {res.code}); logs in {out / 'logs'}" +
              (f", bag in {out / 'bag'}" if not args.no_record else ""), file=sys.stderr)
        return res.code
    if res.metrics is not None:
        print(_summary(res.metrics))
    rtf = s.get("real_time_factor")
    print(f"ran {s['sim_time_s']:.1f} s of {sc.name} ({args.isolation}, {args.mode}) in {s['wall_steps_s']:.2f} s "
          f"wall after {s['startup_s'] or 0:.1f} s start-up ({(rtf or 0):.2f}x real time); results in {out}")
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    """Write one ROS 2 params YAML per node (``--ros-args --params-file``) for a scenario."""
    from .params import write_params
    sc = _load(args)
    paths = write_params(sc, Path(args.out))
    for p in paths:
        print(p)
    return 0


def cmd_ablation(args: argparse.Namespace) -> int:
    """Run the scenario-override ablations of spec §13.3 in-process and tabulate them."""
    from .ablation import run_ablation
    out = Path(args.out) if args.out else _default_out("ablation", "sim")
    table = run_ablation(args.scenario, out, jobs=args.jobs, extra=args.set or (),
                         stream=sys.stderr)
    print((out / "ablation.md").read_text())
    bad = [r["name"] for r in table if r.get("verdict_match") is False]
    if bad:
        print(f"verdicts differing from spec §13.3: {', '.join(bad)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``usvf``."""
    p = argparse.ArgumentParser(prog="usvf", description=__doc__)
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    def scen(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("scenario", help="a shipped scenario name (default, paper) or a YAML file")
        sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override a scenario value, e.g. --set guidance.lead_comp=false (repeatable)")

    sp = sub.add_parser("validate", help="check a scenario file and print a summary")
    scen(sp)
    sp.set_defaults(fn=cmd_validate)

    sp = sub.add_parser("sim", help="run a scenario in one process; write metrics, time series, figures")
    scen(sp)
    sp.add_argument("--out", help="output directory (default bags/<scenario>-sim-<UTC time>)")
    sp.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    sp.set_defaults(fn=cmd_sim)

    sp = sub.add_parser("run", help="run a scenario as the distributed ROS 2 system and record a bag")
    scen(sp)
    sp.add_argument("--out", help="output directory (default bags/<scenario>-<UTC time>)")
    sp.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                    help="lockstep (default): bit-identical to usvf sim; realtime: wall-clock timers")
    sp.add_argument("--isolation", choices=("process", "vessel", "single"), default="process",
                    help="one process per node (default), per vessel (+ plant), or all in one")
    sp.add_argument("--domain-id", type=int, default=None,
                    help="ROS_DOMAIN_ID of every process (default: the environment's)")
    sp.add_argument("--step-timeout", type=float, default=None,
                    help="s a lockstep node waits for an input before FATAL (default: the nodes' 30 s)")
    sp.add_argument("--graph-timeout", type=float, default=None,
                    help="s the plant waits for every node to appear (default 60)")
    sp.add_argument("--drain-timeout", type=float, default=60.0,
                    help="s to wait after DONE for the recorder to hold every message (default 60)")
    sp.add_argument("--executor", choices=("events", "single"), default="events",
                    help="executor of the host processes and the recorder (default events)")
    sp.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    sp.add_argument("--no-record", action="store_true", help="no recorder, no bag, no metrics (timing runs)")
    sp.set_defaults(fn=cmd_run)

    sp = sub.add_parser("params", help="write the ROS 2 params YAML of every node for a scenario")
    scen(sp)
    sp.add_argument("--out", required=True, help="output directory")
    sp.set_defaults(fn=cmd_params)

    sp = sub.add_parser("ablation", help="run the ablations of spec §13.3 and write a table")
    scen(sp)
    sp.add_argument("--out", help="output directory (default bags/ablation-sim-<UTC time>)")
    sp.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="parallel simulations (default: 2)")
    sp.set_defaults(fn=cmd_ablation)
    # bag tools (replay, analyze, export, compare) register their own subcommands
    from . import cli_bags
    cli_bags.register(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``usvf``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    from .scenario import ScenarioError
    try:
        return int(args.fn(args) or 0)
    except ScenarioError as exc:
        print(f"usvf: invalid scenario: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("usvf: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
