"""The multi-process DDS tests under load: busy processes keep every core at 100 % meanwhile.

``./test.sh --under-load [OPTIONS]`` (or ``.venv/bin/python benchmarks/load_harness.py``):

1. starts ``--busy`` spinning processes (default: one per core) at the harness's own priority;
2. runs the tests that start processes or use DDS (``DDS_TESTS``) once, slow ones included;
3. repeats the load-sensitive ones (``SENSITIVE``: those of issue 11 and of a busy CI run) ``--repeat`` times;
4. runs ``usvf run default --mode realtime --isolation single --no-record --set sim.T=2``
   ``--repeat`` times and checks each exits 0 with every step done;

then stops the busy processes and prints (and writes with ``--json FILE``) what passed, what
failed, and how long each part took. Exit 0 only when everything passed. Timing belongs here,
never in the tests: the tests stay load-tolerant (lockstep, or generous bounds).

Network rule: every process inherits ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the
``ROS_DOMAIN_ID`` / ``USVF_TEST_DOMAIN_SPAN`` of the caller (test.sh sets them).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = ROOT / ".venv" / "bin" / "python"
USVF = ROOT / ".venv" / "bin" / "usvf"

#: Test files that start processes or use DDS.
DDS_TESTS = (
    "tests/test_run_lockstep.py", "tests/test_run_bad_data.py", "tests/test_plant_node.py",
    "tests/test_readme_claims.py", "tests/test_cli.py", "tests/test_msgs.py", "tests/test_bad_input.py",
    "tests/test_run_faults.py", "tests/test_run_netns.py", "tests/test_runs_apart.py", "tests/test_namespaces.py",
    "tests/test_ros2cli.py", "tests/test_foxglove_live.py",
    "src/usv_tools/test/test_recorder.py", "src/usv_tools/test/test_replay.py",
    "src/usv_tools/test/test_analysis.py", "src/usv_tools/test/test_bag.py", "src/usv_tools/test/test_bag_torn.py",
    "src/usv_tools/test/test_export.py", "src/usv_tools/test/test_faults.py", "src/usv_tools/test/test_sweep.py",
    "src/usv_guidance/test/test_guidance_node.py", "src/usv_control/test/test_controller_node.py",
    "src/usv_runtime/test/test_node_runtime.py", "src/usv_core/test/test_auth.py",
)
#: The tests that failed under load (issue 11; then a busy CI machine, 2026-12-17), repeated.
SENSITIVE = (
    "tests/test_run_lockstep.py::test_usvf_run_hosts_match_sim_and_realtime_runs",
    "tests/test_run_lockstep.py::test_sigint_gives_130_and_a_complete_bag",
    "tests/test_run_bad_data.py::test_lockstep_bad_broadcast_ends_the_run_naming_sender_and_step",
    "tests/test_run_lockstep.py::test_usvf_run_process_isolation_matches_sim",
    "tests/test_run_netns.py::test_killed_guidance_is_respawned_with_events",
    "tests/test_run_netns.py::test_realtime_over_network_and_child_death_cleans_up",
    "tests/test_run_faults.py::test_usvf_faults_realtime_outage_meets_the_criteria",
    "src/usv_guidance/test/test_guidance_node.py::test_executable_bad_broadcast_is_fatal_exit_3",
)
#: (metrics.ss_window must be <= sim.T: scenario validation refuses the default 30 s at T = 2)
#: The false "ended early" failure is the point, not the timing: deadlines and stalls are reported in
#: the detail, not judged (a machine kept at 100 % misses deadlines by design).
REALTIME_CMD = ("run", "default", "--mode", "realtime", "--isolation", "single", "--no-record",
                "--set", "sim.T=2", "--set", "metrics.ss_window=1", "--max-missed-fraction", "1", "--stale", "100000")


def _busy() -> None:  # pragma: no cover - runs in the busy processes
    while True:
        pass


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 1))
    env.setdefault("USVF_TEST_DOMAIN_SPAN", "9")
    return env


def _pytest(args: list[str], env: dict[str, str], log: Path) -> tuple[int, float, str]:
    """pytest of ``args``: (exit code, seconds, the failures and the summary line); its whole output in ``log``."""
    t0 = time.monotonic()
    r = subprocess.run([str(PY), "-m", "pytest", "-q", "-rf", *args], cwd=ROOT, env=env,
                       capture_output=True, text=True)
    log.parent.mkdir(parents=True, exist_ok=True)
    log.write_text(r.stdout + r.stderr)
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    failed = [ln for ln in lines if ln.startswith(("FAILED", "ERROR"))]
    detail = "; ".join(failed + lines[-1:]) if lines else r.stderr[-500:]
    return r.returncode, time.monotonic() - t0, detail + (f" (output: {log})" if r.returncode else "")


def _realtime(env: dict[str, str], out: Path) -> tuple[int, float, dict]:
    t0 = time.monotonic()
    r = subprocess.run([str(USVF), *REALTIME_CMD, "--out", str(out)], cwd=ROOT, env=env, capture_output=True,
                       text=True)
    info: dict = {}
    try:
        info = json.loads((out / "run.json").read_text())
    except (OSError, ValueError):
        pass
    return r.returncode, time.monotonic() - t0, info


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--busy", type=int, default=os.cpu_count() or 2, help="busy processes (default: cores)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions of the sensitive tests")
    ap.add_argument("--realtime-repeat", type=int, default=10, help="repetitions of the realtime command")
    ap.add_argument("--only-sensitive", action="store_true", help="skip the single pass over DDS_TESTS")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--logs", type=Path, default=Path(tempfile.gettempdir()) / "usvf-load-harness",
                    help="each pytest part's full output goes here (default: %(default)s)")
    a = ap.parse_args(argv)
    env = _env()
    busy = [multiprocessing.Process(target=_busy, daemon=True) for _ in range(max(0, a.busy))]
    for b in busy:
        b.start()
    t_all = time.monotonic()
    res: dict = {"busy": a.busy, "repeat": a.repeat, "realtime_repeat": a.realtime_repeat, "domain": env["ROS_DOMAIN_ID"], "parts": []}  # noqa: E501

    def report(part: dict) -> None:
        res["parts"].append(part)
        print(f"load harness: {part['what']}: {'ok' if part['ok'] else 'FAILED'} ({part['seconds']:.0f} s) "
              f"{part.get('detail', '')}", flush=True)

    try:
        if not a.only_sensitive:
            files = [f for f in DDS_TESTS if (ROOT / f.split('::')[0]).exists()]
            # (the 16-line ablation and the setup.sh re-run start no DDS process: not here)
            rc, dt, last = _pytest([*files, "-k", "not ablation_verdicts and not setup_sh"], env, a.logs / "dds.log")
            report({"what": "DDS tests (one pass, slow included)", "ok": rc == 0, "seconds": dt, "detail": last})
        for n in range(a.repeat):
            rc, dt, last = _pytest(list(SENSITIVE), env, a.logs / f"sensitive-{n + 1}.log")
            report({"what": f"sensitive tests, repetition {n + 1}", "ok": rc == 0, "seconds": dt, "detail": last})
        with tempfile.TemporaryDirectory(prefix="usvf-load-") as tmp:
            for n in range(a.realtime_repeat):
                rc, dt, info = _realtime(env, Path(tmp) / f"rt{n}")
                ok = rc == 0 and info.get("steps_done") == info.get("K") == 200
                report({"what": f"realtime single --no-record T=2, run {n + 1}", "ok": ok, "seconds": dt,
                        "detail": f"exit {rc}, steps {info.get('steps_done')}, real-time factor "
                                  f"{info.get('real_time_factor')}, clock {info.get('wall_steps_clock')}"})
    finally:
        for b in busy:
            b.terminate()
        for b in busy:
            b.join(timeout=5)
    res["seconds"] = time.monotonic() - t_all
    res["ok"] = all(p["ok"] for p in res["parts"])
    print(f"load harness: {'all passed' if res['ok'] else 'FAILURES'} in {res['seconds'] / 60:.1f} min "
          f"with {a.busy} busy processes", flush=True)
    if a.json:
        a.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
