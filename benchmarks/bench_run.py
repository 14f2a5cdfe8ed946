"""Benchmark of the distributed system beside the in-process simulator, in one run.

Run: ``.venv/bin/python benchmarks/bench_run.py [--scenario default] [--T 160] [--out DIR]
[--isolation single vessel process] [--realtime]``.

For each isolation mode it runs ``usvf run SCENARIO --mode lockstep`` (with the recorder, as a
user would) and prints the real-time factor (simulated s per wall s of the stepping phase),
start-up time, CPU per control step (all processes), messages per step and peak total RSS,
next to ``usvf sim`` of the same scenario. With ``--realtime`` it also runs the realtime mode and
prints missed deadlines and the four pass/fail verdicts. Figures, not assertions. Every process
runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and its own ROS_DOMAIN_ID.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

USVF = str(Path(sys.prefix) / "bin" / "usvf")


def _run(args: list[str], env: dict[str, str]) -> tuple[int, float]:
    t0 = time.perf_counter()
    rc = subprocess.run([USVF, *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
    return rc, time.perf_counter() - t0


def _verdicts(out: Path) -> str:
    try:
        m = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        return "no metrics"
    p = m["pass"]
    return " ".join(f"{k}={'PASS' if v else 'FAIL'}" for k, v in p.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--T", type=float, default=None, help="override sim.T (s); default: the scenario's")
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temp dir)")
    ap.add_argument("--isolation", nargs="+", default=["single", "vessel", "process"])
    ap.add_argument("--realtime", action="store_true", help="also run realtime mode (process at 100 and 50 Hz)")
    ap.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "42")))
    args = ap.parse_args()

    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(args.domain_id)
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="usvf-bench-"))
    base.mkdir(parents=True, exist_ok=True)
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
