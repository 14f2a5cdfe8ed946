"""Spec §17 in the tools: metrics (minimum distance to each obstacle at its position at t), Fig. 2 with the
tracks, and bad moving contacts refused by the CLI (exit 2 naming the key and the range)."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from usv_core.scenario import load_scenario
from usv_runtime.install import executable
from usv_sim.batch import simulate
from usv_tools.figures import fig_paths
from usv_tools.metrics import MetricsConfig, compute_metrics, obstacle_distances, obstacle_tracks


@pytest.fixture(scope="module")
def meeting():
    sc = load_scenario("meeting", ["sim.T=60.0", "metrics.ss_window=5.0"])
    return sc, simulate(sc)


def test_metrics_distance_is_to_the_moving_position(meeting) -> None:
    sc, rec = meeting
    t = rec.t
    pb = np.array(sc.obstacles[0]) + t[:, None] * np.array(sc.obstacle_v[0])
    want = np.hypot(*(rec.X[:, :, :2] - pb[:, None, :]).transpose(2, 0, 1))  # (K+1, N)
    got = obstacle_distances(rec, sc.obstacles, sc.obstacle_v)[:, :, 0]
    assert np.allclose(got, want, rtol=0, atol=1e-9)
    m = compute_metrics(rec, MetricsConfig.from_scenario(sc))
    assert m["min_obstacle_distance"] == pytest.approx(float(want.min()), abs=1e-9)
    assert m["obstacle_min_per_obstacle"] == [pytest.approx(float(want.min()), abs=1e-9)]
    assert m["moving_obstacles"] == [1]
    assert m["obstacle_min_vessel_per_obstacle"] == [int(np.unravel_index(np.argmin(want), want.shape)[1]) + 1]
    # the fixed reading (the start position) would be far off: the ship starts > 100 m away
    assert obstacle_distances(rec, sc.obstacles).min() > 50.0


def test_obstacle_tracks_fixed_and_moving() -> None:
    t = np.array([0.0, 0.5, 10.0])
    tr = obstacle_tracks(t, [(1.0, 2.0), (3.0, 4.0)], [(0.0, 0.0), (2.0, -1.0)])
    assert tr.shape == (3, 2, 2)
    assert np.array_equal(tr[:, 0], [[1.0, 2.0]] * 3)
    assert np.array_equal(tr[:, 1], [[3.0, 4.0], [4.0, 3.5], [23.0, -6.0]])
    assert np.array_equal(obstacle_tracks(t, [(1.0, 2.0)]), [[[1.0, 2.0]]] * 3)


def test_fig2_draws_the_contact_track(meeting) -> None:
    sc, rec = meeting
    fig = fig_paths(rec, MetricsConfig.from_scenario(sc))
    ax = fig.axes[0]
    pb = np.array(sc.obstacles[0]) + rec.t[:, None] * np.array(sc.obstacle_v[0])
    tracks = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-."]
    assert len(tracks) == 1
    assert np.allclose(tracks[0].get_xdata(), pb[:, 0]) and np.allclose(tracks[0].get_ydata(), pb[:, 1])
    assert any("closest" in t.get_text() for t in ax.texts)


@pytest.mark.parametrize(("value", "needle"), [
    ("[{p: [100.0, 0.0], v: [25.0, 0.0]}]", "obstacles[0].v: speed 25 m/s is above the limit, allowed 0..20 m/s"),
    ("[{p: [2.0, 6.0], v: [1.0, 0.0]}]", "obstacles[0].p: moving contact 0 starts 3 m from vessel 1"),
    ("[{p: [100.0, 0.0], vel: [1.0, 0.0]}]", "obstacles[0].vel: unknown key"),
])
def test_cli_refuses_bad_moving_contacts_exit_2(tmp_path, value: str, needle: str) -> None:
    out = tmp_path / "run"
    r = subprocess.run([str(executable("usv_tools", "usvf")), "sim", "default", "--set", f"obstacles={value}",
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr
    assert not out.exists()


def test_compare_puts_escape_none_and_vortex_side_by_side(tmp_path) -> None:
    """usvf compare of an escape-cases output: every case's none and vortex runs, adjacent, with their metrics."""
    import io
    import json

    from usv_tools.cli import main
    from usv_tools.escape_cases import Case, run_cases

    short = ("sim.T=0.6", "metrics.ss_window=0.5")
    sel = [Case(group="moving", name="meeting short", scenario="meeting", overrides=short),
           Case(group="moving", name="crossing short", scenario="crossing", overrides=short)]
    esc = tmp_path / "esc"
    rows = run_cases(esc, jobs=1, selection=sel, stream=io.StringIO())
    out = tmp_path / "cmp"
    assert main(["compare", str(esc), "--out", str(out)]) == 0
    table = json.loads((out / "compare.json").read_text())
    labels = [r["label"] for r in table["runs"]]
    assert labels == ["meeting short [none]", "meeting short [vortex]", "crossing short [none]",
                      "crossing short [vortex]"]
    got = {r["key"]: r["values"] for r in table["rows"]}
    want = [r[mode]["min_obstacle_distance"] for r in rows for mode in ("none", "vortex")]
    assert got["min_obstacle_distance"] == want
    md = (out / "compare.md").read_text()
    assert md.splitlines()[0].startswith("| metric | 1. meeting short [none] | 2. meeting short [vortex] |")
