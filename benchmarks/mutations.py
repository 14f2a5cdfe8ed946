"""Mutation check: each guarding test of issue 11 fails against a deliberately broken copy of its code.

``.venv/bin/python benchmarks/mutations.py [--only NAME ...] [--out docs/results/mutations.md]``

For each entry of ``MUTATIONS``:

1. the repository's tracked files (``git ls-files``, as they are in this work tree) are copied into
   ``TMP/repo``, next to a ``TMP/shared`` link to this checkout's ``../shared`` (the spec copies)
   and a ``TMP/repo/.venv`` link to this work tree's venv;
2. one exact string of one source file is replaced (the script stops with an error if the string is
   not there exactly once);
3. the entry's test(s) run with pytest from the copy, with ``PYTHONPATH`` = the copy's ``src/<pkg>``
   directories: they come before the venv's editable installs (of this work tree), in the test
   process and in every child it starts (``usvf run``, node hosts). Before the first test the
   script checks that the copy's packages are the ones imported, and the ``sanity`` entry (an
   import that raises) shows it again through a test.

Each test also runs once on the unmutated copy: it must pass there (a skip is not a pass). The
result is a markdown table (``--out``, default docs/results/mutations.md) with the first assertion
line of each failure; progress goes to stderr. Exit 0 only when every test passes on the original
and fails on its mutant.

Network rule: every process inherits ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the caller's
``ROS_DOMAIN_ID`` / ``USVF_TEST_DOMAIN_SPAN`` (set them before running this).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEST_TIMEOUT_S = 900


@dataclass(frozen=True)
class Mutation:
    """One deliberate break: ``old`` -> ``new`` in ``file``; ``tests`` must fail on it."""

    name: str
    file: str
    old: str
    new: str
    what: str
    tests: tuple[str, ...]


_READMEC = "tests/test_readme_claims.py::"
_USVF_RUN = _READMEC + "test_usvf_run_writes_results_params_and_run_json_in_its_domain"

MUTATIONS: tuple[Mutation, ...] = (
    Mutation("sanity-copy-imported", "src/usv_core/usv_core/scenario.py",
             "from __future__ import annotations\n",
             "from __future__ import annotations\nraise RuntimeError('mutant copy imported')\n",
             "usv_core.scenario raises on import (shows the copy is what the tests import)",
             ("src/usv_core/test/test_scenario.py::test_shipped_scenarios_listed",)),
    Mutation("plant-ignores-sensing-range", "src/usv_sim/usv_sim/plant_node.py",
             "        rng = self.rng\n", "        rng = None\n",
             "the plant publishes every contact whatever sensing.range",
             ("tests/test_plant_node.py::test_plant_filters_contacts_by_sensing_range",)),
    Mutation("contact-filter-radius", "src/usv_sim/usv_sim/fleet.py",
             "return [p for p in points if (p[0] - xi) ** 2 + (p[1] - yi) ** 2 <= r2]",
             "return [p for p in points if (p[0] - xi) ** 2 + (p[1] - yi) ** 2 <= 0.25 * r2]",
             "fleet.in_range keeps contacts within half the range (plant and batch alike)",
             ("tests/test_plant_node.py::test_plant_filters_contacts_by_sensing_range",)),
    Mutation("validate-eps_b-clamp", "src/usv_core/usv_core/scenario.py",
             "if inside == \"clamp\" and not (R_lo + eps_b) ** 2 - R_lo ** 2 > 0.0:",
             "if False:",
             "validation accepts apf.eps_b = 0 with apf.inside = 'clamp'",
             ("src/usv_core/test/test_scenario.py::test_malformed[eps_b-zero-clamp]",)),
    Mutation("validate-Ro_lo-rho_min", "src/usv_core/usv_core/scenario.py",
             "if not Ro_hi > Ro_lo + rho_min:", "if not Ro_hi > Ro_lo:",
             "validation drops Ro_hi > Ro_lo + rho_min",
             ("src/usv_core/test/test_scenario.py::test_malformed[Ro_lo-within-rho_min]",)),
    Mutation("replay-no-grid-ticks", "src/usv_tools/usv_tools/replay.py",
             "            ticks_before(t, inclusive=False)\n", "            pass\n",
             "replay publishes no /clock grid tick between messages",
             ("src/usv_tools/test/test_replay.py::test_publish_order",)),
    Mutation("recorder-deserializes", "src/usv_tools/usv_tools/recorder.py",
             "            if topic not in registered:\n",
             "            from rclpy.serialization import deserialize_message as _de\n"
             "            _de(data, message_class(type_name))\n"
             "            if topic not in registered:\n",
             "the recorder's callback decodes each message before writing its bytes",
             ("src/usv_tools/test/test_recorder.py::test_recorder_throughput",)),
    Mutation("shipped-default-differs", "src/usv_core/usv_core/scenarios/default.yaml",
             "  X_uuu: 5.87\n", "  X_uuu: 5.88\n",
             "shipped default.yaml differs from the spec copy in one coefficient",
             ("src/usv_core/test/test_scenario.py::test_shipped_files_match_spec_copies[default]",)),
    Mutation("figure-Ro_hi-circle", "src/usv_tools/usv_tools/figures.py",
             "ax.add_patch(Circle((ox, oy), cfg.Ro_hi, fill=False",
             "ax.add_patch(Circle((ox, oy), cfg.Ro_lo, fill=False",
             "paths figure draws the dashed obstacle circle with Ro_lo instead of Ro_hi",
             ("src/usv_tools/test/test_figures.py::test_paths_figure_shows_each_path_and_the_obstacles",)),
    Mutation("figure-path-cut", "src/usv_tools/usv_tools/figures.py",
             "ax.plot(pt[:, i, 0], pt[:, i, 1], color=col[i]",
             "ax.plot(pt[:-20, i, 0], pt[:-20, i, 1], color=col[i]",
             "paths figure leaves out the end of every vessel's path",
             ("src/usv_tools/test/test_figures.py::test_paths_figure_shows_each_path_and_the_obstacles",)),
    Mutation("recorder-loses-late-states", "src/usv_tools/usv_tools/recorder.py",
             "            write(topic, data, t, t)\n",
             "            if not (topic.endswith('/state') and t >= 1_500_000_000):\n"
             "                write(topic, data, t, t)\n",
             "the recorder of a real `usvf run` drops the states after t = 1.5 s",
             (_USVF_RUN,)),
    Mutation("timeseries-no-distances", "src/usv_tools/usv_tools/results.py",
             "    data.update(timeseries_extras(rec, cfg))\n", "    pass\n",
             "timeseries.npz without pair/obstacle distances",
             (_USVF_RUN,)),
    Mutation("domain-id-ignored", "src/usv_tools/usv_tools/orchestrator.py",
             "self.lease = acquire_domain(self.domain_id,", "self.lease = acquire_domain(None,",
             "usvf run ignores --domain-id (runs in the environment's ROS_DOMAIN_ID)",
             (_USVF_RUN,)),
    Mutation("params-dir-rewritten", "src/usv_tools/usv_tools/orchestrator.py",
             "        if self.radio != \"reliable\":\n", "        if True:\n",
             "usvf run rewrites DIR/params/usv<i>_guidance.yaml (adds radio) so it differs from `usvf params`",
             (_USVF_RUN,)),
    Mutation("odom-every-20", "src/usv_sim/usv_sim/plant_node.py",
             "odom = k % self.odom_every == 0", "odom = k % (2 * self.odom_every) == 0",
             "odometry at 5 Hz instead of 10 Hz",
             (_READMEC + "test_odometry_10_hz_and_viz_rate[2.0]",)),
    Mutation("viz-rate-0-not-off", "src/usv_sim/usv_sim/plant_node.py",
             "        return 0\n    return max(1, round(1.0 / (viz_rate * dt_ctrl)))",
             "        return 50\n    return max(1, round(1.0 / (viz_rate * dt_ctrl)))",
             "viz_rate = 0 still publishes the display topics (every 50 steps)",
             (_READMEC + "test_odometry_10_hz_and_viz_rate[0.0]",)),
    Mutation("step-timeout-dropped", "src/usv_tools/usv_tools/cli.py",
             "step_timeout=args.step_timeout, record=not args.no_record,",
             "step_timeout=None, record=not args.no_record,",
             "usvf run drops --step-timeout (every node keeps its 30 s)",
             (_READMEC + "test_step_timeout_reaches_the_nodes",)),
    Mutation("test-sh-no-tests-ok", "test.sh",
             "if [[ $rc -eq 5 ]]; then", "if [[ $rc -eq 55 ]]; then",
             "test.sh passes pytest's exit code 5 (no test collected) through",
             (_READMEC + "test_test_sh_fails_when_no_test_is_collected",)),
)


#: What the table does not show (written below it).
NOTES = """\
Limits found while building this table:

* `test_step_timeout_reaches_the_nodes` cannot tell whether the vessel hosts got `--step-timeout`:
  a mutant that drops it only from the hosts' command line (`orchestrator.plan_children`, `tail_args`)
  survives, because the plant's own 2 s watchdog reports first; the mutant above drops it for every
  node. Stopping the plant instead (so that only a vessel node can report) leaves `usvf run` running
  (more than 120 s observed): a lockstep node times out only on a step it has begun, and with the
  plant stopped no step begins. The per-node part of the README claim is not tested.
* Not in the table: the 16 ablation verdicts (minutes of runs) and the `setup.sh` re-run (from a copy
  it would re-point the shared venv's editable installs at the copy).
* Seen once each while building it (full output not kept), not reproduced since: the mutant
  `recorder-loses-late-states` failed with `assert (0 > 0)` instead of at the time-series comparison
  (likely the test's late-created run-domain probe hearing no /clock, a discovery race); and
  `test_step_timeout_reaches_the_nodes` failed on the original with `steps_done` = 170000000201 in
  run.json: the monitor's k is the largest /clock time heard on the domain (round(ns / dt)), from any
  publisher (/clock is not authenticated), and 1.7e9 s is the bag start of test_replay.py (T0): a
  /clock from another test process on the same domain.
"""


def log(msg: str) -> None:
    print(f"[mutations {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def make_copy(base: Path) -> Path:
    """The tracked files of this work tree (their current contents) in ``base/repo``, with links."""
    repo = base / "repo"
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, check=True, capture_output=True).stdout
    for rel in files.decode().split("\0"):
        if not rel:
            continue
        src = ROOT / rel
        if not src.exists() and not src.is_symlink():  # deleted in the work tree, not committed yet
            continue
        dst = repo / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst, follow_symlinks=False)
    (repo / ".venv").symlink_to(ROOT / ".venv")
    shared = (ROOT.parent / "shared").resolve()
    if shared.is_dir():
        (base / "shared").symlink_to(shared)
    return repo


def env_for(repo: Path) -> dict[str, str]:
    """The caller's environment with the copy's packages first on PYTHONPATH."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    pkgs = sorted(str(p) for p in (repo / "src").iterdir() if (p / "setup.py").is_file())
    env["PYTHONPATH"] = os.pathsep.join(pkgs + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def check_imports(repo: Path) -> None:
    """The copy's packages are the ones a process of the copy imports (SystemExit otherwise)."""
    code = ("import usv_core, usv_sim, usv_tools, usv_guidance, usv_control, usv_runtime\n"
            "for m in (usv_core, usv_sim, usv_tools, usv_guidance, usv_control, usv_runtime): print(m.__file__)")
    r = subprocess.run([str(repo / ".venv" / "bin" / "python"), "-c", code], cwd=repo, env=env_for(repo),
                       capture_output=True, text=True, check=True)
    paths = r.stdout.split()
    bad = [p for p in paths if not Path(p).resolve().is_relative_to(repo.resolve())]
    if bad or len(paths) != 6:
        raise SystemExit(f"mutations: the copy's packages are not the ones imported: {bad or r.stdout}")


def check_original(repo: Path, m: Mutation) -> str:
    """The text of ``m.file`` in the copy (SystemExit unless ``m.old`` occurs there exactly once)."""
    f = repo / m.file
    text = f.read_text() if f.is_file() else ""
    n = text.count(m.old)
    if n != 1:
        raise SystemExit(f"mutations: {m.name}: the original string occurs {n} times in {m.file} "
                         f"(expected once): {m.old!r}")
    return text


def apply(repo: Path, m: Mutation) -> None:
    """Replace ``m.old`` by ``m.new`` in the copy (SystemExit unless ``m.old`` occurs exactly once)."""
    text = check_original(repo, m)
    (repo / m.file).write_text(text.replace(m.old, m.new))


@dataclass
class Outcome:
    result: str  # passed, FAILED, skipped, error
    seconds: float
    detail: str = ""


def run_test(repo: Path, test: str, tag: str, logs: Path) -> Outcome:
    """``test`` with pytest from the copy: passed / FAILED (with its first ``E`` line) / skipped / error."""
    xml = repo.parent / f"junit-{tag}.xml"
    t0 = time.monotonic()
    try:
        r = subprocess.run([str(repo / ".venv" / "bin" / "python"), "-m", "pytest", "-q", "-p", "no:cacheprovider",
                            f"--junitxml={xml}", test], cwd=repo, env=env_for(repo), capture_output=True,
                           text=True, timeout=TEST_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return Outcome("error", time.monotonic() - t0, f"no result after {TEST_TIMEOUT_S} s")
    dt = time.monotonic() - t0
    out = r.stdout + r.stderr
    logs.mkdir(parents=True, exist_ok=True)
    (logs / (re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{tag}--{test}")[:200] + ".log")).write_text(out)
    if not xml.is_file():
        return Outcome("error", dt, f"pytest exit {r.returncode}: {out.strip().splitlines()[-1:]}")
    suite = ET.parse(xml).getroot()
    suite = suite if suite.tag == "testsuite" else suite[0]
    n, fail, err, skip = (int(suite.get(k, "0")) for k in ("tests", "failures", "errors", "skipped"))
    xml.unlink()
    e_lines = [ln[1:].strip() for ln in out.splitlines() if ln.startswith("E ")]
    # the assertion itself ("assert ..."), else the first message line of the failure
    detail = next((ln for ln in e_lines if ln.startswith("assert ")), next((ln for ln in e_lines if ln), ""))
    detail = re.sub(r"\s+", " ", detail)[:140]
    if n == 0:
        return Outcome("error", dt, f"no test collected (pytest exit {r.returncode})")
    if fail or err:
        return Outcome("FAILED", dt, detail or f"pytest exit {r.returncode}")
    if skip:
        return Outcome("skipped", dt, detail)
    return Outcome("passed", dt)


def _cell(s: str) -> str:
    return s.replace("|", "\\|").replace("\n", " ")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="*", default=None, help="names of the mutations to run (default: all)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "mutations.md")
    ap.add_argument("--logs", type=Path, default=Path(tempfile.gettempdir()) / "usvf-mutations-logs",
                    help="directory for the full pytest output of every run")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTATIONS if args.only is None or m.name in args.only]
    if args.only is not None and len(chosen) != len(set(args.only)):
        raise SystemExit(f"mutations: unknown names in {args.only}; known: {[m.name for m in MUTATIONS]}")
    t_start = time.monotonic()
    original: dict[str, Outcome] = {}
    rows: list[tuple[Mutation, str, Outcome, Outcome]] = []
    with tempfile.TemporaryDirectory(prefix="usvf-mut-") as tmp:
        base = Path(tmp) / "original"
        repo = make_copy(base)
        check_imports(repo)
        for m in chosen:  # every original string is there before anything runs
            check_original(repo, m)
        for test in dict.fromkeys(t for m in chosen for t in m.tests):
            log(f"original: {test} ...")
            original[test] = o = run_test(repo, test, "original", args.logs)
            log(f"original: {test}: {o.result} ({o.seconds:.0f} s) {o.detail}")
        for m in chosen:
            mbase = Path(tmp) / m.name
            mrepo = make_copy(mbase)
            apply(mrepo, m)
            for test in m.tests:
                log(f"{m.name}: {test} ...")
                o = run_test(mrepo, test, m.name, args.logs)
                log(f"{m.name}: {test}: {o.result} ({o.seconds:.0f} s) {o.detail}")
                rows.append((m, test, original[test], o))
            shutil.rmtree(mbase)
    total = time.monotonic() - t_start
    ok = [r for r in rows if r[2].result == "passed" and r[3].result == "FAILED"]
    lines = [
        "# Mutation check of the guarding tests (issue 11)",
        "",
        "Written by `benchmarks/mutations.py`: each row is one deliberate break of a copy of the tracked files,",
        "its test run with pytest from that copy (the copy's packages first on `PYTHONPATH`), and the same test",
        "on the unmutated copy. A mutant is *killed* when its test passes on the original and fails on it.",
        "",
        f"{len(chosen)} mutants, {len({r[0].name for r in ok})} killed ({len(ok)} of {len(rows)} test runs on "
        f"mutants failed as expected); total {total / 60:.1f} min on {os.cpu_count()} cores.",
        "",
        "| mutation | file | what was broken | test | original | mutant | how the mutant failed |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, test, o, mu in rows:
        lines.append(f"| {m.name} | `{m.file}` | {_cell(m.what)} | `{_cell(test)}` | {o.result} ({o.seconds:.0f} s) "
                     f"| {mu.result} ({mu.seconds:.0f} s) | {_cell(mu.detail) if mu.result == 'FAILED' else ''} |")
    lines += ["", NOTES]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    log(f"{len(ok)} of {len(rows)} mutant runs killed, {total:.0f} s; table: {args.out}")
    return 0 if len(ok) == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
