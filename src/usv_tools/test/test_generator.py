"""usvf scenario new: graphs reach every vessel from the reference, slots and starts outside R_hi,
obstacles clear of the starts and of the early paths, reproducible by seed, validated files; a small
generated scenario passes the §12 criteria in the batch simulator."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_core.scenario import load_raw, load_scenario, scenario_from_dict, shipped_scenarios
from usv_tools.generator import (FORMATIONS, GRAPHS, TRACK_OFFSET, GeneratorError, GeneratorSpec, generate,
                                 moving_supported, write_generated)

USVF = shutil.which("usvf") or str(Path(sys.executable).with_name("usvf"))


def usvf(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([USVF, *args], capture_output=True, text=True, timeout=timeout)


def bfs_reached(A: list[list[float]], a0: list[float]) -> set[int]:
    """Vessels reachable from the reference (0 -> i if a0[i] > 0; j -> i if A[i][j] > 0), independent of the loader."""
    n = len(a0)
    reached = {i for i in range(n) if a0[i] > 0}
    queue = list(reached)
    while queue:
        j = queue.pop()
        for i in range(n):
            if A[i][j] > 0 and i not in reached:
                reached.add(i)
                queue.append(i)
    return reached


def pair_min(p: np.ndarray) -> float:
    d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
    d[np.diag_indices(len(p))] = np.inf
    return float(d.min())


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 40), graph=st.sampled_from(GRAPHS), seed=st.integers(0, 2 ** 32))
def test_graph_spanning_tree_from_reference(n, graph, seed):
    raw = generate(GeneratorSpec(vessels=n, graph=graph, formation="line", seed=seed))
    A, a0 = raw["graph"]["A"], raw["graph"]["a0"]
    assert a0 == [1.0] + [0.0] * (n - 1)  # only the leader hears the reference
    assert not any(A[0])  # the leader listens to nobody
    assert all(A[i][i] == 0 for i in range(n))
    assert bfs_reached(A, a0) == set(range(n))
    assert all(sum(1 for a in A[i] if a > 0) >= 1 for i in range(1, n))


def test_graph_shapes():
    def rows(graph, n=7, degree=None):
        return generate(GeneratorSpec(vessels=n, graph=graph, degree=degree, formation="line"))["graph"]["A"]
    A = rows("chain")
    assert all([j for j, a in enumerate(A[i]) if a] == [i - 1] for i in range(1, 7))
    A = rows("star")
    assert all([j for j, a in enumerate(A[i]) if a] == [0] for i in range(1, 7))
    A = rows("tree", degree=3)  # breadth-first, branching 3: parents 0,0,0,1,1,1
    assert [[j for j, a in enumerate(A[i]) if a] for i in range(1, 7)] == [[0], [0], [0], [1], [1], [1]]
    A = rows("ring")
    assert [j for j, a in enumerate(A[1]) if a] == [0, 2] and [j for j, a in enumerate(A[6]) if a] == [0, 5]
    A = rows("random", n=12, degree=3)
    assert all(sum(1 for a in A[i] if a) == 3 for i in range(1, 12))


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 60), formation=st.sampled_from(FORMATIONS), spacing=st.floats(8.5, 20.0),
       seed=st.integers(0, 2 ** 32))
def test_slots_and_starts_outside_R_hi(n, formation, spacing, seed):
    raw = generate(GeneratorSpec(vessels=n, formation=formation, spacing=spacing, seed=seed))
    sc = scenario_from_dict(raw)
    base = np.array(sc.formation.base)
    assert np.allclose(base[0], 0.0)  # the leader's slot is the reference point
    if n > 1:
        assert pair_min(base) >= spacing - 1e-5
        assert pair_min(np.array(sc.init.p)) > sc.apf.R_hi
    p0 = np.array([sc.reference.x0, sc.reference.y0])
    jitter = 0.3 * (spacing - sc.apf.R_hi)
    assert np.all(np.hypot(*(np.array(sc.init.p) - p0 - base).T) <= jitter + 1e-5)


def _along_cross(sc, q):
    v = np.array([sc.reference.vx, sc.reference.vy])
    U = float(np.hypot(*v))
    fwd, left = v / U, np.array([-v[1], v[0]]) / U
    d = np.asarray(q) - np.array([sc.reference.x0, sc.reference.y0])
    return d @ fwd, d @ left, U


@pytest.mark.parametrize("formation,n,k", [("wedge", 9, 4), ("grid", 16, 3), ("line", 5, 3), ("column", 4, 2),
                                           ("circle", 8, 3)])
def test_obstacles_clear_of_starts_and_early_paths(formation, n, k):
    spec = GeneratorSpec(vessels=n, formation=formation, obstacles=k, seed=7)
    sc = scenario_from_dict(generate(spec))
    assert sc.B == k
    obst = np.array(sc.obstacles)
    starts = np.array(sc.init.p)
    Ro_hi = sc.apf.Ro_hi
    for q in obst:
        assert np.min(np.hypot(*(starts - q).T)) >= Ro_hi + 2.0
        a_q, c_q, U = _along_cross(sc, q)
        # every slot's path over the first clear_time seconds keeps Ro_hi away (dense time samples)
        for b in np.array(sc.formation.base):
            a_b, c_b, _ = _along_cross(sc, np.array([sc.reference.x0, sc.reference.y0]) + b)
            for t in np.linspace(0.0, spec.clear_time, 201):
                assert math.hypot(a_q - (a_b + U * t), c_q - c_b) > Ro_hi - 1e-9
            assert abs(c_q - c_b) >= TRACK_OFFSET - 1e-6  # never centred on a slot's track
    if k > 1:
        assert pair_min(obst) >= 2 * Ro_hi - 1e-3
    # the whole formation has passed the last obstacle 40 s before the metrics window
    depth = -min(_along_cross(sc, np.array([sc.reference.x0, sc.reference.y0]) + b)[0] for b in sc.formation.base)
    t_last = max(_along_cross(sc, q)[0] for q in obst) / _along_cross(sc, obst[0])[2]
    assert t_last + depth / _along_cross(sc, obst[0])[2] + 40.0 <= sc.sim.T - sc.metrics.ss_window + 1e-6


def test_reproducible_by_seed(tmp_path):
    spec = GeneratorSpec(vessels=12, graph="random", formation="grid", obstacles=3, seed=42)
    (tmp_path / "1").mkdir()
    (tmp_path / "2").mkdir()
    a, b = tmp_path / "1" / "s.yaml", tmp_path / "2" / "s.yaml"
    write_generated(spec, a)
    write_generated(spec, b)
    assert a.read_bytes() == b.read_bytes()
    c = tmp_path / "c.yaml"
    write_generated(GeneratorSpec(vessels=12, graph="random", formation="grid", obstacles=3, seed=43), c)
    assert load_raw(c)["graph"] != load_raw(a)["graph"] and load_raw(c)["obstacles"] != load_raw(a)["obstacles"]


def test_bad_input_is_named():
    with pytest.raises(GeneratorError, match="--spacing.*R_hi"):
        generate(GeneratorSpec(vessels=5, spacing=8.0))
    with pytest.raises(GeneratorError, match="--degree"):
        generate(GeneratorSpec(vessels=5, graph="chain", degree=2))
    with pytest.raises(GeneratorError, match="--vessels"):
        generate(GeneratorSpec(vessels=0))
    with pytest.raises(GeneratorError, match="--duration"):
        generate(GeneratorSpec(vessels=5, obstacles=1, duration=60.0))


def test_moving_contacts_need_schema_support(tmp_path):
    out = tmp_path / "m.yaml"
    r = usvf("scenario", "new", "--vessels", "4", "--obstacles", "1", "--moving", "2", "--seed", "1", "--out", str(out))
    if moving_supported(load_raw("default")):
        assert r.returncode == 0, r.stderr
        raw = load_raw(out)
        assert sum(isinstance(o, dict) for o in raw["obstacles"]) == 2
        load_scenario(out)
    else:
        assert r.returncode == 2
        assert "--moving" in r.stderr and "§17" in r.stderr and "not supported" in r.stderr
        assert not out.exists()


def test_cli_bad_spacing_exit_2_nothing_written(tmp_path):
    out = tmp_path / "x.yaml"
    r = usvf("scenario", "new", "--vessels", "5", "--spacing", "7.5", "--out", str(out))
    assert r.returncode == 2 and "--spacing" in r.stderr and "R_hi" in r.stderr
    assert not out.exists()


@pytest.mark.parametrize("name,n", [("ring20", 20), ("wedge50", 50), ("grid200", 200)])
def test_shipped_scale_scenarios_validate_and_regenerate(name, n, tmp_path):
    path = shipped_scenarios()[name]
    sc = load_scenario(name)
    assert sc.N == n and sc.name == name
    header = path.read_text().splitlines()[0]
    assert header.startswith("# usvf scenario new ")
    argv = header[2:].split()[1:]  # "scenario new ... --out NAME.yaml"
    out = tmp_path / f"{name}.yaml"
    argv[argv.index("--out") + 1] = str(out)
    r = usvf(*argv)
    assert r.returncode == 0, r.stderr
    assert out.read_text().splitlines()[1:] == path.read_text().splitlines()[1:]


def test_generated_scenario_passes_in_sim(tmp_path):
    """A 7-vessel wedge on a tree with 3 obstacles: every §12 criterion passes (usvf sim)."""
    scen = tmp_path / "wedge7.yaml"
    r = usvf("scenario", "new", "--vessels", "7", "--graph", "tree", "--formation", "wedge", "--obstacles", "3",
             "--seed", "3", "--out", str(scen))
    assert r.returncode == 0, r.stderr
    sc = load_scenario(scen)
    assert sc.B == 3
    r = usvf("sim", str(scen), "--out", str(tmp_path / "run"), "--no-figures")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["pass"] == {"formation": True, "pairs": True, "obstacles": True, "quantized": True}, m["pass"]
    assert m["min_obstacle_distance"] < sc.apf.Ro_hi  # the obstacles were in the way
