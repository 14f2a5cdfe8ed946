"""usvf sweep and the task runner: the plan (combinations x seeds, draws), the tables against the runs'
own metrics.json, bad input (exit 2, nothing run), results in task order, and the same outputs in
local processes and on a Dask LocalCluster (127.0.0.1); usvf ablation through the same runner."""

from __future__ import annotations

import importlib
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from usv_core.scenario import ScenarioError
from usv_tools.ablation import ABLATIONS, run_ablation
from usv_tools.runner import RunnerError, Task, TaskFailure, run_tasks
from usv_tools.sweep import SweepError, parse_random, parse_vary, plan_sweep

ROOT = Path(__file__).resolve().parents[3]
USVF = shutil.which("usvf") or str(Path(sys.executable).with_name("usvf"))
#: 10 s of `default` (1000 control steps): a run takes about a second.
SHORT = ["sim.T=10.0", "metrics.ss_window=5.0"]


def usvf(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([USVF, *args], capture_output=True, text=True, timeout=timeout)


def _sleep_then(x: float, value: int) -> int:
    time.sleep(x)
    return value


def _boom(msg: str) -> None:
    raise RuntimeError(msg)


@pytest.fixture(scope="module")
def cluster():
    """A Dask LocalCluster of two single-threaded worker processes on 127.0.0.1.

    Workers unpickle a task's function by its module name; this module's (``_sleep_then``, ``_boom``)
    is named after the rootdir under pytest's importlib mode (``src.usv_tools.test.test_sweep``), so
    the workers get the repository root on their path: under ``colcon test`` the working directory is
    the package's build directory, where a worker could not import it and would die unpickling the
    task (as a user's workers must have the project installed, README "Runner"). Spawned workers take
    this process's ``sys.path`` (multiprocessing's spawn), so it is appended here while they start."""
    distributed = pytest.importorskip("distributed")
    added = str(ROOT) not in sys.path
    if added:
        sys.path.append(str(ROOT))
    try:
        lc = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      dashboard_address=None, memory_limit="1GiB")
    finally:
        if added:
            sys.path.remove(str(ROOT))
    try:
        yield lc.scheduler_address
    finally:
        lc.close()


# ---- plan ----------------------------------------------------------------------------------------

def test_parse_vary_yaml_values():
    assert parse_vary(["apf.R_hi=7,8.5", "guidance.K=[1,1],[2, 2]", "guidance.sway_comp=none,direct"]) == [
        ("apf.R_hi", [7, 8.5]), ("guidance.K", [[1, 1], [2, 2]]), ("guidance.sway_comp", ["none", "direct"])]
    for bad in ("apf.R_hi", "apf.R_hi=", "=1,2"):
        with pytest.raises(SweepError, match="--vary"):
            parse_vary([bad])
    with pytest.raises(SweepError, match="given twice"):
        parse_vary(["apf.R_hi=7", "apf.R_hi=8"])


def test_parse_random_checks_arguments():
    r = parse_random(["current.u_c=uniform(0, 0.2)", "guidance.sway_comp=choice(none, direct)"])
    assert [(x.key, x.dist, x.args) for x in r] == [("current.u_c", "uniform", (0, 0.2)),
                                                   ("guidance.sway_comp", "choice", ("none", "direct"))]
    for bad in ("current.u_c=uniform(1, 0)", "current.u_c=gauss(0, 1)", "current.u_c=normal(0, -1)",
                "current.u_c=loguniform(0, 1)", "current.u_c=randint(0.5, 2)", "current.u_c=uniform(0)"):
        with pytest.raises(SweepError, match="--random"):
            parse_random([bad])


def test_plan_combinations_seeds_and_common_draws():
    plans = plan_sweep("default", vary=["apf.R_hi=7,8,9", "guidance.lead_comp=true,false"],
                       random=["current.u_c=uniform(0, 0.2)"], seeds=3, base_seed=5, overrides=SHORT)
    assert len(plans) == 3 * 2 * 3
    assert len({p.id for p in plans}) == len(plans)
    combos = {(p.values["apf.R_hi"], p.values["guidance.lead_comp"]) for p in plans}
    assert combos == {(r, b) for r in (7, 8, 9) for b in (True, False)}
    draws = {}
    for p in plans:  # the same draw for seed s in every combination (common random numbers)
        draws.setdefault(p.seed, set()).add(p.draws["current.u_c"])
        assert p.raw["current"]["u_c"] == p.draws["current.u_c"]
        assert p.raw["apf"]["R_hi"] == p.values["apf.R_hi"] and p.raw["sim"]["T"] == 10.0
    assert all(len(v) == 1 for v in draws.values()) and len({next(iter(v)) for v in draws.values()}) == 3
    again = plan_sweep("default", vary=["apf.R_hi=7,8,9", "guidance.lead_comp=true,false"],
                       random=["current.u_c=uniform(0, 0.2)"], seeds=3, base_seed=5, overrides=SHORT)
    assert [p.draws for p in again] == [p.draws for p in plans]
    other = plan_sweep("default", random=["current.u_c=uniform(0, 0.2)"], seeds=3, base_seed=6, overrides=SHORT)
    assert [p.draws for p in other] != [p.draws for p in plans[:3]]


def test_plan_rejects_bad_input_before_running():
    with pytest.raises(ScenarioError, match="apf.R_hy"):
        plan_sweep("default", vary=["apf.R_hy=7,8"])
    with pytest.raises(ScenarioError, match="R_lo") as err:  # R_hi = 4 < R_lo = 5 in one run: named
        plan_sweep("default", vary=["apf.R_hi=9,4"])
    assert "apf.R_hi=4" in str(err.value) and "c1-s0" in str(err.value)
    with pytest.raises(SweepError, match="--seeds"):
        plan_sweep("default", vary=["apf.R_hi=7,8"], seeds=2)  # identical runs
    with pytest.raises(SweepError, match="both varied and random"):
        plan_sweep("default", vary=["current.u_c=0,0.1"], random=["current.u_c=uniform(0, 1)"])


def test_cli_bad_input_exit_2_nothing_written(tmp_path):
    out = tmp_path / "sw"
    r = usvf("sweep", "default", "--vary", "apf.R_hi=9,4", "--out", str(out))
    assert r.returncode == 2 and "apf.R_hi=4" in r.stderr
    assert not out.exists()
    r = usvf("sweep", "default", "--vary", "apf.R_hi=9", "--scheduler", "localhost:8786", "--out", str(out))
    assert r.returncode == 2 and "--scheduler" in r.stderr and "tcp://HOST:PORT" in r.stderr
    r = usvf("sweep", "default", "--vary", "apf.R_hi=9", "--jobs", "0", "--out", str(out))
    assert r.returncode == 2 and "--jobs" in r.stderr
    assert not out.exists()


# ---- runner --------------------------------------------------------------------------------------

def test_run_tasks_keeps_task_order_and_reports_failures():
    tasks = [Task(_sleep_then, (0.6 - 0.1 * i, i)) for i in range(5)]  # the first finishes last
    seen = []
    assert run_tasks(tasks, jobs=2, progress=lambda d, t, n, r: seen.append((d, t, n, r))) == [0, 1, 2, 3, 4]
    assert [d for d, *_ in seen] == [1, 2, 3, 4, 5] and sorted(n for _, _, n, _ in seen) == [0, 1, 2, 3, 4]
    assert all(r == n for _, _, n, r in seen)
    assert run_tasks(tasks[:2], jobs=1) == [0, 1]
    res = run_tasks([Task(_sleep_then, (0, 1)), Task(_boom, ("bad value",), name="b")], jobs=2, errors="return")
    assert res[0] == 1 and isinstance(res[1], TaskFailure)
    assert res[1].error == "RuntimeError" and res[1].message == "bad value" and res[1].name == "b"
    with pytest.raises(RuntimeError, match="bad value"):
        run_tasks([Task(_boom, ("bad value",))], jobs=1)
    with pytest.raises(RunnerError, match="--jobs"):
        run_tasks(tasks, jobs=0)
    with pytest.raises(RunnerError, match="--scheduler"):
        run_tasks(tasks, scheduler="http://127.0.0.1:8786")


def test_run_tasks_on_local_cluster(cluster):
    tasks = [Task(_sleep_then, (0.4 - 0.1 * i, i)) for i in range(4)]
    assert run_tasks(tasks, scheduler=cluster) == [0, 1, 2, 3]
    res = run_tasks([Task(_boom, ("on a worker",), name="w")], scheduler=cluster, errors="return")
    assert isinstance(res[0], TaskFailure) and res[0].message == "on a worker"


def test_run_tasks_fails_when_the_cluster_loses_every_worker(tmp_path):
    """A task whose module the workers cannot import kills them (they die unpickling it): the runner
    fails naming the scheduler instead of waiting forever."""
    distributed = pytest.importorskip("distributed")
    lc = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, memory_limit="1GiB")
    mod = tmp_path / "usvf_only_here.py"
    mod.write_text("def one():\n    return 1\n")
    sys.path.insert(0, str(tmp_path))  # after the workers started: they do not have it
    try:
        one = importlib.import_module("usvf_only_here").one
        with pytest.raises(RunnerError, match="has had no workers for 3 s with 1 of 1 tasks pending"):
            run_tasks([Task(one)], scheduler=lc.scheduler_address, no_workers_timeout=3.0)
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("usvf_only_here", None)
        lc.close()


# ---- sweep end to end ----------------------------------------------------------------------------

def _sweep_args(out: Path) -> list[str]:
    return ["sweep", "default", *[a for s in SHORT for a in ("--set", s)], "--vary", "apf.R_hi=7,9",
            "--vary", "guidance.lead_comp=true,false", "--random", "current.u_c=uniform(0, 0.2)", "--seeds", "2",
            "--out", str(out)]


def test_sweep_local_and_on_cluster_give_the_same_outputs(tmp_path, cluster):
    loc, dsk = tmp_path / "local", tmp_path / "dask"
    r = usvf(*_sweep_args(loc), "--jobs", "2")
    assert r.returncode == 0, r.stderr
    r = usvf(*_sweep_args(dsk), "--scheduler", cluster, "--no-figures")
    assert r.returncode == 0, r.stderr
    assert f"on {cluster}" in r.stdout
    a = json.loads((loc / "sweep.json").read_text())
    b = json.loads((dsk / "sweep.json").read_text())
    assert a == b
    assert (loc / "sweep.md").read_text() == (dsk / "sweep.md").read_text()
    assert (loc / "sweep.html").read_text() == (dsk / "sweep.html").read_text()
    for key in ("apf_R_hi", "guidance_lead_comp"):
        assert (loc / "figures" / f"pass_rate_{key}.png").stat().st_size > 1000
        assert (loc / "figures" / f"margins_{key}.png").stat().st_size > 1000
    assert (loc / "figures" / "margins_current_u_c.png").is_file()

    # the table agrees with the runs' own metrics.json, per run and per value
    assert a["n_runs"] == 8 and len(a["runs"]) == 8
    metrics = {}
    for row in a["runs"]:
        m = json.loads((loc / row["dir"] / "metrics.json").read_text())
        metrics[row["id"]] = m
        assert row["pass"] == m["pass"] and row["pass_all"] == m["pass_all"]
        assert row["min_pair"] == m["min_pair_distance"]
        assert row["margins"]["pairs"] == pytest.approx(m["min_pair_distance"] - 5.0)
        assert row["margins"]["formation"] == pytest.approx(0.5 - max(m["formation_rms_ss"][1:]))
        assert json.loads((dsk / row["dir"] / "metrics.json").read_text())["pass"] == m["pass"]
    for entry in a["by_value"]["apf.R_hi"]:
        ids = [r["id"] for r in a["runs"] if r["values"]["apf.R_hi"] == entry["value"]]
        assert entry["runs"] == len(ids) == 4
        for c in ("formation", "pairs", "obstacles", "quantized"):
            assert entry["pass_rate"][c] == sum(metrics[i]["pass"][c] for i in ids) / 4
        assert entry["margin_min"]["pairs"] == pytest.approx(min(metrics[i]["min_pair_distance"] for i in ids) - 5.0)
    # a larger R_hi repels earlier: the pairs stay farther apart (a property of the law, not of the table)
    lo, hi = (e["margin_min"]["pairs"] for e in a["by_value"]["apf.R_hi"])
    assert hi > lo


def test_ablation_through_the_runner_same_rows_on_cluster(tmp_path, cluster):
    lines = ABLATIONS[:2]
    loc = run_ablation("default", tmp_path / "a", jobs=2, extra=SHORT, lines=lines)
    dsk = run_ablation("default", tmp_path / "b", extra=SHORT, lines=lines, scheduler=cluster)
    assert [r["name"] for r in loc] == [ab.name for ab in lines]
    assert loc == dsk
    assert (tmp_path / "b" / "ablation.md").read_text() == (tmp_path / "a" / "ablation.md").read_text()
