"""The one writer of a run's results: ``metrics.json``, ``timeseries.npz``, ``figures/``, ``scenario.yaml``.

Used by ``usvf sim`` (:func:`run_sim`), ``usvf run`` (the orchestrator, from the run's bag) and
``usvf analyze`` (from any bag), so the three give the same files with the same keys:

* ``scenario.yaml``   -- the scenario as run (``usv_core.scenario.dump_scenario``);
* ``metrics.json``    -- :func:`usv_tools.metrics.compute_metrics` plus ``wall_time_s`` and
  ``real_time_factor`` (``null`` when unknown, e.g. a bag analysed outside its run directory);
* ``timeseries.npz``  -- every :class:`usv_core.record.RunRecord` field plus the pair and obstacle
  distances and formation errors (:func:`usv_tools.metrics.timeseries_extras`);
* ``figures/``        -- :func:`usv_tools.figures.write_figures` (unless ``figures=False``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable

import numpy as np

from usv_core.atomic import atomic_path
from usv_core.record import RunRecord
from usv_core.scenario import Scenario, dump_scenario
from usv_sim.batch import simulate

from .figures import write_figures
from .metrics import MetricsConfig, compute_metrics, timeseries_extras, write_metrics

#: File names of the results in a run directory.
METRICS_FILE, TIMESERIES_FILE, FIGURES_DIR, SCENARIO_FILE = "metrics.json", "timeseries.npz", "figures", "scenario.yaml"


@dataclass(frozen=True, kw_only=True)
class Results:
    """What :func:`write_results` wrote."""

    out: Path
    metrics: dict
    figures: tuple[Path, ...]


def save_timeseries(rec: RunRecord, cfg: MetricsConfig, path: Path) -> Path:
    """timeseries.npz: every RunRecord field plus pair/obstacle distances and formation errors."""
    data = {f.name: getattr(rec, f.name) for f in fields(rec)}
    data.update(timeseries_extras(rec, cfg))
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **data)
    return path


def write_results(out: Path, rec: RunRecord, sc: Scenario, *, wall_time_s: float | None,
                  real_time_factor: float | None, figures: bool = True) -> Results:
    """Compute the metrics of ``rec`` and write scenario.yaml, metrics.json, timeseries.npz, figures/ to ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dump_scenario(sc, out / SCENARIO_FILE)
    cfg = MetricsConfig.from_scenario(sc)
    metrics = compute_metrics(rec, cfg)
    metrics["wall_time_s"] = wall_time_s
    metrics["real_time_factor"] = real_time_factor
    save_timeseries(rec, cfg, out / TIMESERIES_FILE)
    write_metrics(metrics, out / METRICS_FILE)
    figs = tuple(write_figures(rec, cfg, out / FIGURES_DIR)) if figures else ()
    return Results(out=out, metrics=metrics, figures=figs)


def run_sim(sc: Scenario, out: Path, *, figures: bool = True, progress: Callable[[int, int], None] | None = None,
            steps: int | None = None) -> dict:
    """``usvf sim``: simulate in-process (usv_sim.batch) and write the results to ``out``; the metrics."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dump_scenario(sc, out / SCENARIO_FILE)  # first: a failed simulation still says what was run
    t0 = time.perf_counter()
    rec = simulate(sc, steps=steps, progress=progress)
    wall = time.perf_counter() - t0
    rtf = (rec.K * sc.sim.dt_ctrl) / wall if wall > 0 else None
    return write_results(out, rec, sc, wall_time_s=wall, real_time_factor=rtf, figures=figures).metrics


__all__ = ["FIGURES_DIR", "METRICS_FILE", "Results", "SCENARIO_FILE", "TIMESERIES_FILE", "run_sim",
           "save_timeseries", "write_results"]
