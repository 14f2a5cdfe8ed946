"""Figure content, read from the figures' own data (the Figure objects write_figures saves).

A run of the batch simulator (default scenario, short) is drawn: the paths figure holds every
vessel's path with the extent of its positions, the virtual leader's path, and two circles per
obstacle (Ro_lo filled, Ro_hi dashed) at the obstacle's centre; the pair-distance figure's
"min over pairs" curve has the minimum of the metrics; the obstacle-distance figure's minimum is
the metrics' min obstacle distance.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.patches import Circle

from usv_core.scenario import load_scenario
from usv_sim.batch import simulate
from usv_tools.figures import FIGURE_NAMES, build_figure, write_figures
from usv_tools.metrics import MetricsConfig, compute_metrics


@pytest.fixture(scope="module")
def run():
    sc = load_scenario("default", ["sim.T=8.0", "metrics.ss_window=2.0"])
    rec = simulate(sc)
    cfg = MetricsConfig.from_scenario(sc)
    return sc, rec, cfg, compute_metrics(rec, cfg)


def _lines(fig, prefix: str):
    return {ln.get_label(): ln for ax in fig.axes for ln in ax.get_lines() if ln.get_label().startswith(prefix)}


def test_paths_figure_shows_each_path_and_the_obstacles(run):
    sc, rec, cfg, _ = run
    fig = build_figure("fig2_paths.png", rec, cfg)
    try:
        paths = _lines(fig, "USV")
        assert sorted(paths) == sorted(["USV1 (leader)"] + [f"USV{i}" for i in range(2, sc.N + 1)])
        for i in range(sc.N):
            ln = paths["USV1 (leader)" if i == 0 else f"USV{i + 1}"]
            x, y = np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata())
            assert (x.min(), x.max(), y.min(), y.max()) == (
                rec.X[:, i, 0].min(), rec.X[:, i, 0].max(), rec.X[:, i, 1].min(), rec.X[:, i, 1].max()), i
            assert (x[0], y[0], x[-1], y[-1]) == (rec.X[0, i, 0], rec.X[0, i, 1], rec.X[-1, i, 0], rec.X[-1, i, 1])
        leader = _lines(fig, "virtual leader")
        (p0,) = leader.values()
        assert np.array_equal(np.asarray(p0.get_xdata()), rec.p0[:, 0])
        circles = [p for ax in fig.axes for p in ax.patches if isinstance(p, Circle)]
        got = sorted((round(c.center[0], 9), round(c.center[1], 9), c.radius, c.get_fill()) for c in circles)
        want = sorted([(float(ox), float(oy), cfg.Ro_lo, True) for ox, oy in sc.obstacles]
                      + [(float(ox), float(oy), cfg.Ro_hi, False) for ox, oy in sc.obstacles])
        assert got == want and len(sc.obstacles) > 0
        # the plotted region holds every path and every obstacle
        ax = fig.axes[0]
        fig.canvas.draw()
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert x0 <= rec.X[:, :, 0].min() and x1 >= rec.X[:, :, 0].max()
        assert y0 <= rec.X[:, :, 1].min() and y1 >= rec.X[:, :, 1].max()
    finally:
        plt.close(fig)


def test_distance_figures_show_the_metrics_minima(run):
    sc, rec, cfg, m = run
    fig = build_figure("pair_distances.png", rec, cfg)
    try:
        (mn,) = _lines(fig, "min over pairs").values()
        assert min(mn.get_ydata()) == pytest.approx(m["min_pair_distance"], abs=1e-12)
        assert len(_lines(fig, "")) >= sc.N * (sc.N - 1) // 2
    finally:
        plt.close(fig)
    fig = build_figure("obstacle_distances.png", rec, cfg)
    try:
        ys = [min(ln.get_ydata()) for ax in fig.axes for ln in ax.get_lines() if len(ln.get_ydata()) > 2]
        assert min(ys) == pytest.approx(m["min_obstacle_distance"], abs=1e-12)
    finally:
        plt.close(fig)


def test_write_figures_saves_the_built_figures(run, tmp_path):
    _, rec, cfg, _ = run
    paths = write_figures(rec, cfg, tmp_path)
    assert [p.name for p in paths] == list(FIGURE_NAMES)
    assert plt.get_fignums() == []
    with pytest.raises(KeyError, match="fig2_paths.png"):
        build_figure("nope.png", rec, cfg)
