"""Issue 8 item 5: every bad input gets exit 2 naming the file/key/option and the allowed range,
checked before anything is written; never a traceback (a table of cases + a hypothesis test)."""

from __future__ import annotations

import copy
import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleets import default_raw
from usv_tools import cli

USVF = Path(sys.prefix) / "bin" / "usvf"


def run_cli(argv: list[str], capsys) -> tuple[int, str]:
    """usvf in-process: (exit code, stdout + stderr). A traceback fails the test (it propagates)."""
    try:
        code = cli.main(argv)
    except SystemExit as exc:  # argparse errors
        code = int(exc.code or 0)
    cap = capsys.readouterr()
    return code, cap.out + cap.err


def write(tmp_path: Path, raw: dict, name: str = "s.yaml", flow: bool = False) -> str:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(raw, sort_keys=False, default_flow_style=flow or None))
    return str(p)


def n_vessels(n: int) -> dict:
    """default resized to n vessels on a line 10 m apart, a chain graph, no obstacles."""
    raw = copy.deepcopy(default_raw())
    raw["vessels"].update(m_u=[12.9] * n, m_r=[1.38] * n, m_v=[16.9] * n)
    raw["formation"] = {"base": [[-10.0 * i, 0.0] for i in range(n)], "amp": [[0.0, 0.0]] * n,
                        "div": [1.0] * n, "phase": 30.0}
    raw["init"]["p"] = [[-10.0 * i, 3.0] for i in range(n)]
    raw["graph"] = {"A": [[1 if j == i - 1 else 0 for j in range(n)] for i in range(n)],
                    "a0": [1] + [0] * (n - 1)}
    raw["obstacles"] = []
    return raw


def mutate(path: list, value) -> dict:
    raw = copy.deepcopy(default_raw())
    node = raw
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return raw


# (id, raw scenario or None for "default", extra argv, expected exit, fragments of the message)
CASES = [
    ("m_u tiny", mutate(["vessels", "m_u"], [1e-300, 25.8, 38.7, 51.6, 64.5]), [], 2,
     ["vessels.m_u[0]", "[0.001, 1e+06]"]),
    ("X_uuu huge", mutate(["vessels", "X_uuu"], 1e300), [], 2, ["vessels.X_uuu", "1e+06"]),
    ("X_uuu stiff", mutate(["vessels", "X_uuu"], 5e4), [], 2, ["vessels.m_u[0]", "RK4", "dt_plant"]),
    # found by the mutation test below: waves of 1e6 N m spun the hull up until RK4 diverged (NaN)
    ("A_r huge", mutate(["disturbance", "A_r"], 1e6), [], 2, ["disturbance.A_r", "must be <= 1.121e+05", "RK4"]),
    # found by the mutation test: a tiny N_rr overflowed the bound's own arithmetic (OverflowError)
    ("N_rr tiny", mutate(["vessels", "N_rr"], 1.5e-187), [], 0, []),
    ("negative damping", mutate(["vessels", "X_u"], -0.72), [], 2, ["vessels.X_u", ">= 0", "damping"]),
    ("negative sway damping", mutate(["vessels", "Y_vv"], -1.0), [], 2, ["vessels.Y_vv", ">= 0"]),
    ("T months", mutate(["sim", "T"], 1e9), [], 2, ["sim.T", "3600", "--allow-large"]),
    ("vessels on top", mutate(["init", "p"], [[2.0, 3.0], [2.0, 3.0], [-8.5, 3.0], [-19.0, 3.0], [9.0, -18.0]]),
     [], 2, ["init.p[1]", "apf.R_lo", "allow_overlap"]),
    ("vessels on top allowed", {**mutate(["init", "p"], [[2.0, 3.0], [2.0, 3.0], [-8.5, 3.0], [-19.0, 3.0],
                                                         [9.0, -18.0]])}, ["--set", "init.allow_overlap=true"], 0, ["OK"]),
    ("obstacle on start", mutate(["obstacles"], [[2.0, 4.0]]), [], 2, ["init.p[0]", "obstacles[0]", "Ro_lo"]),
    ("name escapes bags", mutate(["name"], "../../.."), [], 2, ["name", "[A-Za-z0-9]"]),
    ("name with slash", mutate(["name"], "a/b"), [], 2, ["name"]),
    ("N = 1", n_vessels(1), [], 0, ["N = 1"]),
    ("N = 201", n_vessels(201), [], 2, ["vessels.m_u", "N = 201", "--allow-large"]),
    ("N = 201 allowed", n_vessels(201), ["--allow-large"], 0, ["N = 201"]),
    ("obstacles 101", {**n_vessels(2), "obstacles": [[1000.0 + 20 * b, 1000.0] for b in range(101)]}, [], 2,
     ["obstacles", "101", "--allow-large"]),
    ("dt_guid not a multiple", mutate(["sim", "dt_guid"], 0.015), [], 2,
     ["sim.dt_guid", "whole multiple (>= 1) of sim.dt_ctrl (0.01)", "0.015"]),
    ("allow_overlap not bool", mutate(["init", "allow_overlap"], "yes"), [], 2, ["init.allow_overlap", "boolean"]),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_scenario_table(case, tmp_path, capsys):
    _, raw, extra, want, frags = case
    path = write(tmp_path, raw)
    code, text = run_cli(["validate", path, *extra], capsys)
    assert code == want, text
    for f in frags:
        assert f in text, (f, text)
    if want == 2:
        assert path in text  # names the file


def test_n500_rejected_then_allowed(tmp_path, capsys):
    path = write(tmp_path, n_vessels(500), flow=True)
    code, text = run_cli(["validate", path], capsys)
    assert code == 2 and "N = 500" in text and "--allow-large" in text
    code, text = run_cli(["validate", path, "--allow-large"], capsys)
    assert code == 0 and "N = 500" in text


def test_alias_bomb_fails_fast(tmp_path, capsys):
    lines = ["a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for i in range(1, 9):
        prev, cur = chr(ord("a") + i - 1), chr(ord("a") + i)
        lines.append(f"{cur}: &{cur} [" + ", ".join(f"*{prev}" for _ in range(9)) + "]")
    p = tmp_path / "bomb.yaml"
    p.write_text("\n".join(lines) + "\n")
    assert p.stat().st_size < 1024
    t0 = time.process_time()
    code, text = run_cli(["validate", str(p)], capsys)
    assert code == 2 and "expands to more than" in text and str(p) in text
    assert time.process_time() - t0 < 30.0  # load-tolerant: fails at the first anchor, not after expansion


def test_50mb_file_fails_fast(tmp_path, capsys):
    raw = default_raw()
    p = tmp_path / "big.yaml"
    text = yaml.safe_dump(raw, sort_keys=False)
    with open(p, "w") as fh:
        fh.write(text)
        pad = "#" + " " * 1022 + "\n"
        for _ in range(50 * 1024):
            fh.write(pad)
    assert p.stat().st_size > 50e6
    code, out = run_cli(["validate", str(p)], capsys)
    assert code == 2 and "larger than 1000000 bytes" in out and str(p) in out


def test_deep_nesting_is_an_error(tmp_path, capsys):
    p = tmp_path / "deep.yaml"
    p.write_text("name: " + "[" * 50000 + "]" * 50000 + "\n")
    code, out = run_cli(["validate", str(p)], capsys)
    assert code == 2 and "invalid YAML" in out


@pytest.mark.parametrize("argv,frag", [
    (["--step-timeout", "0"], "--step-timeout"),
    (["--step-timeout", "nan"], "--step-timeout"),
    (["--step-timeout", "inf"], "--step-timeout"),
    (["--graph-timeout", "-5"], "--graph-timeout"),
    (["--drain-timeout", "-1"], "--drain-timeout"),
    (["--drain-timeout", "abc"], "--drain-timeout"),
])
def test_run_timeouts_checked_before_start(argv, frag, tmp_path, capsys):
    out = tmp_path / "out"
    code, text = run_cli(["run", "default", "--out", str(out), *argv], capsys)
    assert code == 2 and frag in text and "seconds in" in text
    assert not out.exists()  # nothing started, nothing written


def test_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    for cmd in ("sim", "run"):
        code, text = run_cli([cmd, "default", "--out", str(f)], capsys)
        assert code == 2 and "not a directory" in text and str(f) in text
    code, text = run_cli(["sim", "default", "--out", str(f / "sub")], capsys)
    assert code == 2 and "not a directory" in text


def test_out_on_read_only_fs(tmp_path):
    """A read-only tmpfs in a private mount namespace (skipped where unshare -m is not allowed)."""
    if shutil.which("unshare") is None:
        pytest.skip("no unshare")
    mnt = tmp_path / "ro"
    mnt.mkdir()
    script = (f"mount -t tmpfs -o ro tmpfs {mnt} || exit 77; "
              f"{USVF} sim default --out {mnt}/out --set sim.T=1.0 --set metrics.ss_window=1.0")
    r = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, timeout=120)
    if r.returncode == 77 or "unshare failed" in r.stderr or "Operation not permitted" in r.stderr:
        pytest.skip(f"cannot mount a read-only tmpfs here: {r.stderr.strip()[:200]}")
    assert r.returncode == 2, r.stderr
    assert "read-only file system" in r.stderr and "Traceback" not in r.stderr


def test_sim_and_run_refuse_an_existing_result_unless_force(tmp_path, capsys):
    out = tmp_path / "res"
    short = ["--set", "sim.T=0.5", "--set", "metrics.ss_window=0.5", "--no-figures"]
    code, text = run_cli(["sim", "default", "--out", str(out), *short], capsys)
    assert code == 0, text
    first = (out / "metrics.json").stat().st_mtime_ns
    for cmd in ("sim", "run"):
        code, text = run_cli([cmd, "default", "--out", str(out), *short], capsys)
        assert code == 2 and "--force" in text and "already holds a result" in text
    assert (out / "metrics.json").stat().st_mtime_ns == first
    code, text = run_cli(["sim", "default", "--out", str(out), "--force", *short], capsys)
    assert code == 0, text
    assert (out / "metrics.json").stat().st_mtime_ns != first


def test_n1_sim_end_to_end(tmp_path, capsys):
    path = write(tmp_path, {**n_vessels(1), "name": "solo"})
    out = tmp_path / "solo"
    code, text = run_cli(["sim", path, "--out", str(out), "--set", "sim.T=2.0", "--set",
                          "metrics.ss_window=2.0", "--no-figures"], capsys)
    assert code == 0, text
    assert "min pair distance n/a" in text
    m = json.loads((out / "metrics.json").read_text())
    assert m["min_pair_distance"] is None and len(m["formation_rms_ss"]) == 1


# ---- random mutations of default never give a traceback -------------------------------------------
_LEAVES = []


def _collect(node, path):
    if isinstance(node, dict):
        for k, v in node.items():
            _collect(v, path + [k])
    elif isinstance(node, list) and node and not isinstance(node[0], list):
        _LEAVES.append(path)
        for i in range(len(node)):
            _LEAVES.append(path + [i])
    else:
        _LEAVES.append(path)


_collect(default_raw(), [])

_values = st.one_of(
    st.none(), st.booleans(), st.text(max_size=8),
    st.integers(min_value=-10**400, max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1e-300, 1e300, -1e300, 1e6, 1e-6]),
    st.lists(st.floats(-1e3, 1e3), max_size=7),
    st.lists(st.lists(st.floats(-1e3, 1e3), max_size=3), max_size=6),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


# derandomize: every run (CI included) draws the same 150 mutations, so a new find is a bug fixed on
# purpose, not one CI run's flake; to explore new mutations, run it with derandomize=False
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
          derandomize=True)
@given(data=st.data())
def test_random_mutations_never_traceback(data, tmp_path_factory):
    raw = copy.deepcopy(default_raw())
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(_LEAVES))
        node = raw
        try:
            for p in path[:-1]:
                node = node[p]
            if data.draw(st.booleans(), label="delete") and isinstance(node, dict) and len(path) > 1:
                node.pop(path[-1], None)
            else:
                node[path[-1]] = data.draw(_values)
        except (KeyError, IndexError, TypeError):
            pass
    from usv_core.scenario import ScenarioError, scenario_from_dict
    try:
        sc = scenario_from_dict(raw, source="<mutated>")
    except ScenarioError as exc:
        assert exc.key or exc.message
        return
    # accepted: the pure simulator runs a few steps without an exception and with finite states
    from usv_sim.batch import simulate
    rec = simulate(sc, steps=20)
    assert all(math.isfinite(float(x)) for x in rec.X[-1].ravel())


@pytest.mark.slow
def test_n1_distributed_run_end_to_end(tmp_path, ros_env):
    path = write(tmp_path, {**n_vessels(1), "name": "solo"})
    out = tmp_path / "run"
    r = subprocess.run([str(USVF), "run", path, "--out", str(out), "--set", "sim.T=2.0", "--set",
                        "metrics.ss_window=2.0", "--no-figures", "--isolation", "process"], env=ros_env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "min pair distance n/a (one vessel)" in r.stdout and "Traceback" not in r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["min_pair_distance"] is None and len(m["formation_rms_ss"]) == 1
