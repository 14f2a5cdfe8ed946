"""Benchmark of the distributed system beside the in-process simulator, in one run.

Run: ``.venv/bin/python benchmarks/bench_run.py [--scenario default] [--T 160] [--out DIR]
[--isolation single vessel process] [--realtime]``, or
``... bench_run.py --scale [--scale-n 5 10 20 40] [--T 5] [--dt-guid 0.05]``.

For each isolation mode it runs ``usvf run SCENARIO --mode lockstep`` (with the recorder, as a
user would) and prints the real-time factor (simulated s per wall s of the stepping phase),
start-up time, CPU per control step (all processes), messages per step and peak total RSS,
next to ``usvf sim`` of the same scenario. With ``--realtime`` it also runs the realtime mode and
prints missed deadlines and the four pass/fail verdicts. Figures, not assertions. Every process
runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and its own ROS_DOMAIN_ID.

``--scale``: per N (ring scenarios from ``usvf scenario new --graph ring --formation circle``) and
isolation, one short lockstep run (recorded: real-time factor, CPU per step without the start-up,
messages per step) and one realtime run (not recorded: missed deadlines, p99 and worst tick
lateness, CPU per step), printed as a markdown table with the machine's load average.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

USVF = str(Path(sys.prefix) / "bin" / "usvf")


def _run(args: list[str], env: dict[str, str], wall_limit: float | None = None) -> tuple[int, float]:
    """Run ``usvf ARGS``; past ``wall_limit`` s it gets SIGINT (it stops its children and writes run.json)."""
    t0 = time.perf_counter()
    p = subprocess.Popen([USVF, *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        rc = p.wait(timeout=wall_limit)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGINT)
        try:
            rc = p.wait(timeout=120)
        except subprocess.TimeoutExpired:
            p.kill()
            rc = p.wait()
    return rc, time.perf_counter() - t0


def _verdicts(out: Path) -> str:
    try:
        m = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        return "no metrics"
    p = m["pass"]
    return " ".join(f"{k}={'PASS' if v else 'FAIL'}" for k, v in p.items())


def _load() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def _summary(out: Path) -> dict | None:
    try:
        return json.loads((out / "run.json").read_text())
    except (OSError, ValueError):
        return None


def _f(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def scale(args: argparse.Namespace, env: dict[str, str], base: Path) -> None:
    """``--scale``: the markdown table of issue 13 item 5."""
    T = args.T if args.T is not None else 5.0
    sets = ["--set", f"sim.T={T}", "--set", f"metrics.ss_window={T}", "--domain-id", str(args.domain_id)]
    if args.dt_guid is not None:
        sets += ["--set", f"sim.dt_guid={args.dt_guid}"]
    print(f"scale benchmark: ring scenarios, T = {T:g} s per run, dt_guid = {args.dt_guid or 'dt_ctrl'}; "
          f"{os.cpu_count()} CPUs, load average at start {_load()}", flush=True)
    print("\n| N | isolation | processes | lockstep x real time | lockstep CPU/step (ms) | messages/step "
          "| realtime missed deadlines | realtime p99 / worst lateness (ms) | realtime CPU/step (ms) | load |")
    print("|---|---|---|---|---|---|---|---|---|---|", flush=True)
    for n in args.scale_n:
        scen = base / f"ring{n}.yaml"
        rc, _ = _run(["scenario", "new", "--vessels", str(n), "--graph", "ring", "--formation", "circle", "--seed", "0",
                      "--name", f"ring{n}", "--out", str(scen), "--force"], env)
        if rc != 0:
            print(f"| {n} | - | scenario generation failed (exit {rc}) |")
            continue
        for iso in args.isolation:
            lk, rt = base / f"ring{n}-{iso}-lockstep", base / f"ring{n}-{iso}-realtime"
            rc1, _ = _run(["run", str(scen), "--out", str(lk), "--isolation", iso, "--no-figures", "--force",
                           "--allow-large", *sets], env, args.wall_limit)
            rc2, _ = _run(["run", str(scen), "--out", str(rt), "--isolation", iso, "--mode", "realtime",
                           "--no-record", "--force", "--allow-large", "--max-missed-fraction", "1", "--stale", "100000",
                           *sets], env, args.wall_limit)
            a, b = _summary(lk), _summary(rt)
            procs = len(a["processes"]) if a else (len(b["processes"]) if b else None)
            h = (b or {}).get("realtime_health") or {}
            missed = (f"{h['missed']}/{h['ticks']} ({100 * h['missed_fraction']:.1f} %)" if h else
                      f"stopped after {args.wall_limit:g} s wall at step {b['steps_done']} of {b['K']}"
                      if b and rc2 == 130 else f"failed (exit {rc2})")
            late = f"{_f(h.get('p99_late_ms'), '.1f')} / {_f(h.get('worst_late_ms'), '.1f')}" if h else "-"
            lock = (f"{_f(a['real_time_factor'], '.2f')}x" if a and a.get("steps_done") == a.get("K")
                    else f"stopped after {args.wall_limit:g} s wall at step {a['steps_done']} of {a['K']}"
                    if a and rc1 == 130 else f"failed (exit {rc1})")
            print(f"| {n} | {iso} | {_f(procs, 'd')} | {lock} | {_f(a and a.get('cpu_steps_per_step_ms'), '.1f')} "
                  f"| {_f(a and a.get('messages_per_step'), '.0f')} | {missed} | {late} "
                  f"| {_f(b and b.get('cpu_steps_per_step_ms'), '.1f')} | {_load()} |", flush=True)
    print(f"\nruns kept in {base}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--T", type=float, default=None, help="override sim.T (s); default: the scenario's")
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temp dir)")
    ap.add_argument("--isolation", nargs="+", default=["single", "vessel", "process"])
    ap.add_argument("--realtime", action="store_true", help="also run realtime mode (process at 100 and 50 Hz)")
    ap.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "42")))
    ap.add_argument("--scale", action="store_true", help="the scale table: ring scenarios of --scale-n vessels")
    ap.add_argument("--scale-n", type=int, nargs="+", default=[5, 10, 20, 40])
    ap.add_argument("--dt-guid", type=float, default=None, help="--scale: sim.dt_guid of every run (default dt_ctrl)")
    ap.add_argument("--wall-limit", type=float, default=None,
                    help="--scale: stop a run (SIGINT) after this many wall seconds (a starved realtime run)")
    args = ap.parse_args()

    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(args.domain_id)
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="usvf-bench-"))
    base.mkdir(parents=True, exist_ok=True)
    if args.scale:
        scale(args, env, base)
        return
    sets: list[str] = []
    if args.T is not None:
        sets = ["--set", f"sim.T={args.T}", "--set", f"metrics.ss_window={min(30.0, args.T)}"]

    rc, wall = _run(["sim", args.scenario, "--out", str(base / "sim"), "--no-figures", *sets], env)
    m = json.loads((base / "sim" / "metrics.json").read_text())
    print(f"usvf sim {args.scenario}: {m['T']:.0f} s simulated, loop {m['wall_time_s']:.2f} s "
          f"= {m['real_time_factor']:.1f}x real time; whole command {wall:.1f} s")

    runs = [(iso, "lockstep", []) for iso in args.isolation]
    if args.realtime:
        runs += [("single", "realtime", []), ("vessel", "realtime", []), ("process", "realtime", []),
                 ("process", "realtime", ["--set", "sim.dt_ctrl=0.02"])]
    print(f"{'mode':>9} {'isolation':>9} {'rate':>6} {'x real time':>11} {'start-up':>9} {'CPU/step':>9} "
          f"{'msgs/step':>9} {'RSS total':>10} {'missed':>7}  verdicts")
    for iso, mode, extra in runs:
        tag = f"{mode}-{iso}" + ("-50hz" if extra else "")
        out = base / tag
        rc, wall = _run(["run", args.scenario, "--out", str(out), "--mode", mode, "--isolation", iso,
                         "--no-figures", *sets, *extra], env)
        try:
            r = json.loads((out / "run.json").read_text())
        except (OSError, ValueError):
            print(f"{mode:>9} {iso:>9}: failed (exit {rc}), see {out}/logs")
            continue
        infos = [t for t in (r.get("realtime_info") or []) if "deadlines missed" in t]
        missed = infos[-1].split(" deadlines")[0].replace("realtime: ", "") if infos else None
        hz = "50 Hz" if extra else "100 Hz"
        print(f"{mode:>9} {iso:>9} {hz:>6} {(r['real_time_factor'] or 0):>10.2f}x {r['startup_s']:>8.1f}s "
              f"{r['cpu_per_step_ms']:>7.2f}ms {(r['messages_per_step'] or 0):>9.1f} {r['sum_peak_rss_mb']:>7.0f} MB "
              f"{'' if missed is None else missed:>7}  {_verdicts(out)} (exit {rc})")
    print(f"runs kept in {base}")


if __name__ == "__main__":
    main()
