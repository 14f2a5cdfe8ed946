"""``usvf``: the project's command line (one-line help per subcommand: ``usvf --help``)."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path
from typing import Sequence

from usv_core.scenario import ScenarioError, load_scenario

from . import cli_bags

# The commands' own modules are imported when the command runs: `usvf --help` / `usvf validate`
# take 0.23 s, and importing usv_tools.orchestrator (rclpy, every node class) at the top would add
# 2.0 s, usv_tools.results (matplotlib, the batch simulator) 2.1 s (measured: `python -c "import X"`,
# load average 14 on 2 cores, 2026-12-17).

from .checks import OptionError, check_out_dir, clear_out_dir, fraction, positive_int, seconds

log = logging.getLogger("usvf")


class Progress:
    """A progress line on stderr: redrawn in place on a terminal, every 10 % otherwise."""

    def __init__(self, label: str, *, stream=None) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self._last_decile = -1
        self._note = ""

    def __call__(self, done: int, total: int, note: str = "") -> None:
        """Show ``done`` of ``total``; ``note`` (e.g. the nodes stalled now) ends the line, and a
        change of it is shown at once also where the line is not redrawn."""
        frac = done / total if total else 1.0
        el = time.monotonic() - self.t0
        eta = el / frac - el if frac > 0 else float("nan")
        line = f"{self.label}: {100 * frac:5.1f} %  {done}/{total}  elapsed {el:5.1f} s  eta {eta:5.1f} s"
        if note:
            line += f"  [{note}]"
        changed = note != self._note
        self._note = note
        if self.tty:
            width = 30
            bar = "#" * int(width * frac) + "-" * (width - int(width * frac))
            self.stream.write(f"\r[{bar}] {line}\x1b[K")  # the rest of a longer earlier line erased
            if done >= total:
                self.stream.write("\n")
            self.stream.flush()
        else:
            decile = int(10 * frac)
            if decile != self._last_decile or changed:
                self._last_decile = decile
                self.stream.write(line + "\n")
                self.stream.flush()


def _load(args: argparse.Namespace):
    return load_scenario(args.scenario, getattr(args, "set", None) or (),
                         allow_large=bool(getattr(args, "allow_large", False)))


def _out_dir(args: argparse.Namespace, default: Path) -> Path:
    """The checked output directory (``--out`` or ``default``); with --force its old result is removed."""
    out = Path(args.out) if args.out else default
    check_out_dir(out, force=bool(getattr(args, "force", False)), option="--out" if args.out else "output directory")
    if getattr(args, "force", False) and out.is_dir():
        clear_out_dir(out)
    return out


def cmd_validate(args: argparse.Namespace) -> int:
    """Validate a scenario file (and overrides) and print a summary."""
    sc = _load(args)
    print(f"{args.scenario}: OK  (name {sc.name!r}, N = {sc.N} vessels, {sc.B} obstacles, "
          f"T = {sc.sim.T} s, K = {sc.sim.K} control steps, {sc.sim.n_sub} RK4 sub-steps each)")
    return 0


def _summary(metrics: dict) -> str:
    p = metrics["pass"]
    rms = ", ".join(f"{x:.3f}" for x in metrics["formation_rms_ss"])
    mo = metrics.get("min_obstacle_distance")
    mp = metrics.get("min_pair_distance")
    return (f"formation RMS (last window) [{rms}] m -> {'PASS' if p['formation'] else 'FAIL'}\n"
            + (f"min pair distance {mp:.3f} m (pair {metrics['min_pair']})" if mp is not None
               else "min pair distance n/a (one vessel)")
            + f" -> {'PASS' if p['pairs'] else 'FAIL'}\n"
            f"min obstacle distance {('%.3f m' % mo) if mo is not None else 'n/a'} -> "
            f"{'PASS' if p['obstacles'] else 'FAIL'}\n"
            f"quantization max fraction {metrics['quantization_max_fraction']:.2e} -> "
            f"{'PASS' if p['quantized'] else 'FAIL'}")


def cmd_sim(args: argparse.Namespace) -> int:
    """Run a scenario in one process (spec §8) and write metrics, time series and figures."""
    from .results import run_sim  # measured start-up cost: see the top of this module
    sc = _load(args)
    out = _out_dir(args, _default_out(sc.name, "sim"))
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
    from .domains import DomainBusy  # measured start-up cost: see the top of this module
    from .orchestrator import Orchestrator  # measured start-up cost: see the top of this module
    sc = _load(args)
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        print(f"usvf run: --domain-id must be in 0..232, got {args.domain_id}", file=sys.stderr)
        return 2
    if args.hosts == "netns":  # what the machine lacks is named before the output directory is looked at
        from . import netns
        missing = netns.requirements_missing(need_nft=True)
        if missing:
            print("usvf run: --hosts netns needs " + "; ".join(missing), file=sys.stderr)
            return 2
    out = _out_dir(args, _default_out(sc.name, "run"))
    hosts = None
    if args.hosts == "netns":
        from . import netns
        hosts, problem = netns.hosts_for_run(sc, out, isolation=args.isolation, net_loss=args.net_loss,
                                             mode=args.mode)
        if problem:
            print(f"usvf run: {problem}", file=sys.stderr)
            return 2
    elif args.net_loss is not None:
        print("usvf run: --net-loss needs --hosts netns (loss is applied on the virtual network)", file=sys.stderr)
        return 2
    if args.radio != "reliable" and args.mode != "realtime":
        print("usvf run: --radio best-effort needs --mode realtime (lockstep needs every message)", file=sys.stderr)
        return 2
    supervisor, problem = _supervisor(args, sc)
    if problem:
        print(f"usvf run: {problem}", file=sys.stderr)
        return 2
    if args.foxglove is not None and args.hosts == "netns":
        print("usvf run: --foxglove with --hosts netns: the live view would listen inside the run's shore "
              "namespace, out of reach; record the run and open the bag instead", file=sys.stderr)
        return 2
    extra = None
    if args.foxglove is not None:
        from .foxglove_live import check_address, live_factory
        try:
            check_address(args.foxglove_host, args.foxglove)
        except ValueError as exc:
            print(f"usvf run: {exc}", file=sys.stderr)
            return 2
        extra = live_factory(sc, host=args.foxglove_host, port=args.foxglove)
    orch = Orchestrator(sc, out, mode=args.mode, isolation=args.isolation, domain_id=args.domain_id,
                        step_timeout=args.step_timeout, record=not args.no_record,
                        figures=not args.no_figures, executor=args.executor,
                        graph_timeout=args.graph_timeout, drain_timeout=args.drain_timeout,
                        progress=Progress(f"run {sc.name} ({args.isolation}, {args.mode})"), extra_nodes=extra,
                        hosts=hosts, supervisor=supervisor, radio=args.radio.replace("-", "_"),
                        insecure=args.insecure, max_missed_fraction=args.max_missed_fraction,
                        stale_periods=args.stale, discovery_wait=args.discovery_wait)
    try:
        res = orch.run()
    except (FileExistsError, DomainBusy) as exc:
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


def _supervisor(args: argparse.Namespace, sc):
    """The respawn.Supervisor of --respawn / --kill (None if neither), or the problem with them."""
    from . import respawn
    if not args.respawn and not args.kill:
        return None, None
    if args.mode != "realtime":
        return None, ("--respawn and --kill need --mode realtime (a lockstep run cannot lose a node's "
                      "state: the batch simulator's node_faults freeze it instead)")
    if args.respawn_delay < 0 or args.respawn_limit < 1:
        return None, (f"--respawn-delay must be >= 0 s and --respawn-limit >= 1, got {args.respawn_delay!r} "
                      f"and {args.respawn_limit!r}")
    kinds = {"process": ("guidance", "controller"), "vessel": ("host",)}.get(args.isolation, ())
    names = {f"usv{i}_{k}" for i in range(1, sc.N + 1) for k in kinds}
    kills = []
    for text in args.kill or ():
        try:
            kill = respawn.parse_kill(text)
        except ValueError as exc:
            return None, str(exc)
        if kill.name not in names:
            return None, (f"--kill: no process {kill.name!r} in --isolation {args.isolation} (there: "
                          f"{', '.join(sorted(names)) or 'none: single puts every node in one process'})")
        kills.append(kill)
    policy = respawn.RespawnPolicy(args.respawn_delay, args.respawn_limit) if args.respawn else None
    return respawn.Supervisor(policy, kills), None


def cmd_clean(args: argparse.Namespace) -> int:
    """Remove the network namespaces (with their veths, bridge, rules and processes) of dead netns runs."""
    from . import netns
    missing = netns.requirements_missing(need_nft=False)
    if missing:
        print("usvf clean: needs " + "; ".join(missing), file=sys.stderr)
        return 2
    removed = netns.clean(everything=args.all)
    for name in removed:
        print(f"removed network namespace {name}")
    left = netns.list_namespaces()
    print(f"usvf clean: removed {len(removed)} namespace(s)" + (f"; still in use: {', '.join(left)}" if left else ""))
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    """Write one ROS 2 params YAML per node (``--ros-args --params-file``) for a scenario."""
    from .params import write_params  # imports the batch simulator's fleet module (0.9 s)
    sc = _load(args)
    paths = write_params(sc, Path(args.out))
    for p in paths:
        print(p)
    return 0


def cmd_ablation(args: argparse.Namespace) -> int:
    """Run the scenario-override ablations of spec §13.3 in-process and tabulate them."""
    from .ablation import run_ablation  # measured start-up cost: see the top of this module
    out = Path(args.out) if args.out else _default_out("ablation", "sim")
    from .runner import RunnerError, check_scheduler
    try:
        check_scheduler(args.scheduler)
    except RunnerError as exc:
        print(f"usvf ablation: {exc}", file=sys.stderr)
        return 2
    table = run_ablation(args.scenario, out, jobs=args.jobs, extra=args.set or (),
                         stream=sys.stderr, scheduler=args.scheduler)
    print((out / "ablation.md").read_text())
    bad = [r["name"] for r in table if r.get("verdict_match") is False]
    if bad:
        print(f"verdicts differing from spec §13.3: {', '.join(bad)}")
    return 0


def cmd_faults(args: argparse.Namespace) -> int:
    """Run the fault cases of spec §16.4 (lossy links, outages, node faults) and write faults.md/.json/.html."""
    from .faults import run_faults
    out = Path(args.out)
    rows = run_faults(args.scenario, out, cases_file=Path(args.cases) if args.cases else None, mode=args.mode,
                      jobs=args.jobs, overrides=args.set or (), stream=sys.stderr, isolation=args.isolation,
                      hosts=args.hosts, step_timeout=args.step_timeout)
    print((out / "faults.md").read_text())
    failed = [r["name"] for r in rows if r["pass"] is False]
    if failed:
        print(f"cases failing their §16.4 targets: {', '.join(failed)}")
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
        sp.add_argument("--allow-large", action="store_true",
                        help="accept a scenario above the size caps (N, obstacles, T, steps; usv_core.limits)")

    sp = sub.add_parser("validate", help="check a scenario file and print a summary")
    scen(sp)
    sp.set_defaults(fn=cmd_validate)

    sp = sub.add_parser("sim", help="run a scenario in one process; write metrics, time series, figures")
    scen(sp)
    sp.add_argument("--out", help="output directory (default bags/<scenario>-sim-<UTC time>)")
    sp.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    sp.add_argument("--force", action="store_true", help="replace an earlier result in --out")
    sp.set_defaults(fn=cmd_sim)

    sp = sub.add_parser("run", help="run a scenario as the distributed ROS 2 system and record a bag")
    scen(sp)
    sp.add_argument("--out", help="output directory (default bags/<scenario>-<UTC time>)")
    sp.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                    help="lockstep (default): bit-identical to usvf sim; realtime: wall-clock timers")
    sp.add_argument("--isolation", choices=("process", "vessel", "single"), default="process",
                    help="one process per node (default), per vessel (+ plant), or all in one")
    sp.add_argument("--domain-id", type=int, default=None,
                    help="ROS_DOMAIN_ID of every process (default: the first domain from $ROS_DOMAIN_ID on "
                         "that no other run of this machine uses, see usv_tools.domains)")
    sp.add_argument("--force", action="store_true", help="replace an earlier result in --out")
    sp.add_argument("--step-timeout", type=seconds(1e-3, 1e6, lo_open=False), default=None,
                    help="s a lockstep node waits for an input before FATAL (default: the nodes' 30 s)")
    sp.add_argument("--graph-timeout", type=seconds(0.0, 1e6), default=None,
                    help="s the plant waits for every node to appear (default 60)")
    sp.add_argument("--drain-timeout", type=seconds(0.0, 1e6), default=60.0,
                    help="s to wait after DONE for the recorder to hold every message (default 60)")
    sp.add_argument("--discovery-wait", type=seconds(0.0, 600.0), default=None,
                    help="s of DDS discovery before the domain is taken as free of other runs' nodes "
                         "(default 2; longer on a busy machine)")
    sp.add_argument("--executor", choices=("events", "single"), default="events",
                    help="executor of the host processes and the recorder (default events)")
    sp.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    sp.add_argument("--no-record", action="store_true", help="no recorder, no bag, no metrics (timing runs)")
    sp.add_argument("--hosts", choices=("local", "netns"), default="local",
                    help="local (default): every process on this host; netns: one network namespace per "
                         "vessel, the plant and the shore station on a virtual bridge (root; spec §16.5)")
    sp.add_argument("--net-loss", type=float, default=None, metavar="PCT",
                    help="--hosts netns: drop PCT %% of the vessel-to-vessel frames on the bridge "
                         "(replaces comms.loss on the wire; default: the scenario's comms.loss)")
    sp.add_argument("--radio", choices=("reliable", "best-effort"), default="reliable",
                    help="QoS of the vessels' broadcasts: reliable (default; DDS repairs loss) or best-effort "
                         "(realtime: as a radio link is configured, a lost frame is a lost broadcast, spec §16.5)")
    sp.add_argument("--respawn", action="store_true",
                    help="realtime: restart a vessel process that died (after --respawn-delay, at most "
                         "--respawn-limit times each), with RunEvents for the death and the restart")
    sp.add_argument("--respawn-delay", type=float, default=1.0, metavar="S", help="s before a restart (default 1)")
    sp.add_argument("--respawn-limit", type=int, default=3, metavar="N", help="restarts per process (default 3)")
    sp.add_argument("--kill", action="append", metavar="CHILD@T",
                    help="realtime: SIGKILL process CHILD (e.g. usv4_guidance, usv4_host) at sim time T s (repeatable)")
    sp.add_argument("--max-missed-fraction", type=fraction, default=0.01,
                    help="realtime: exit 5 when more than this fraction of ticks missed their deadline "
                         "(or a node stalled); default 0.01")
    sp.add_argument("--stale", type=positive_int(10**6), default=None, metavar="PERIODS",
                    help="realtime: a vessel node silent for this many control periods is stalled (exit 5); "
                         "default 50")
    sp.add_argument("--insecure", action="store_true",
                    help="no message authentication (run id only); the bag and run.json say so")
    sp.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                    help="serve the run live over the Foxglove WebSocket protocol (default port 8765)")
    sp.add_argument("--foxglove-host", default="127.0.0.1", metavar="ADDRESS",
                    help="address the live view binds to (default 127.0.0.1; 0.0.0.0 for every interface)")
    sp.set_defaults(fn=cmd_run)

    sp = sub.add_parser("clean", help="remove network namespaces left by killed `usvf run --hosts netns` runs")
    sp.add_argument("--all", action="store_true", help="also those of runs still going on")
    sp.set_defaults(fn=cmd_clean)

    sp = sub.add_parser("params", help="write the ROS 2 params YAML of every node for a scenario")
    scen(sp)
    sp.add_argument("--out", required=True, help="output directory")
    sp.set_defaults(fn=cmd_params)

    sp = sub.add_parser("ablation", help="run the ablations of spec §13.3 and write a table")
    scen(sp)
    sp.add_argument("--out", help="output directory (default bags/ablation-sim-<UTC time>)")
    sp.add_argument("--jobs", type=positive_int(64), default=min(2, os.cpu_count() or 1),
                    help="parallel simulations (default: 2)")
    sp.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                    help="run the lines on this Dask distributed scheduler's workers instead")
    sp.set_defaults(fn=cmd_ablation)
    sp = sub.add_parser("faults", help="run the fault cases of spec §16.4; write faults.md, .json, .html")
    scen(sp)
    sp.add_argument("--cases", help="case file (default: the shipped §16.4 cases)")
    sp.add_argument("--mode", choices=("sim", "lockstep", "realtime"), default="sim",
                    help="sim (default: in-process batch simulations in parallel); lockstep / realtime: each case "
                         "a real distributed `usvf run`, one after the other, each on its own DDS domain")
    sp.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="parallel simulations of --mode sim (default: 2)")
    sp.add_argument("--isolation", choices=("process", "vessel", "single"), default="process",
                    help="processes of each distributed run (lockstep / realtime; as usvf run)")
    sp.add_argument("--hosts", choices=("local", "netns"), default="local",
                    help="netns: each distributed run on the virtual network of usvf run --hosts netns (root)")
    sp.add_argument("--step-timeout", type=seconds(1e-3, 1e6, lo_open=False), default=None,
                    help="lockstep: s a node waits for a step's inputs (as usvf run)")
    sp.add_argument("--out", required=True, help="output directory (one run directory per case under runs/)")
    sp.set_defaults(fn=cmd_faults)
    # bag tools (replay, analyze, export, compare) register their own subcommands
    cli_bags.register(sub)
    # scenario generator and sweeps
    from . import cli_scale
    cli_scale.register(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``usvf``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.fn(args) or 0)
    except ScenarioError as exc:
        print(f"usvf: invalid scenario: {exc}", file=sys.stderr)
        return 2
    except OptionError as exc:
        print(f"usvf {args.cmd}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("usvf: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
