"""``usvf compare``: several runs side by side (metrics table in markdown and HTML, overlaid plots).

Inputs: run directories with ``metrics.json`` and a time series (``timeseries.npz`` of
``usvf sim``/``usvf run``, else ``bag/`` decoded with :func:`usv_tools.rundecode.decode_run`; for an
``usvf analyze`` output the bag named in its ``analysis.json``), or an
``usvf ablation`` output directory (``ablation.json`` + ``runs/<line>/``), which expands to its
lines in table order, labelled by the line names, or an escape-cases output directory
(``python -m usv_tools.escape_cases``: ``escape.json`` + ``runs/``), which expands to every case with
``apf.escape`` none and vortex side by side (``"<case> [none]"``, ``"<case> [vortex]"``). A run
without a time series is still in the table (its plots are left out, and the page says so).

Outputs in ``DIR`` (built beside it and renamed at the end): ``compare.md``, ``compare.html``
(self-contained: inline CSS, plots as data URIs), ``compare.json`` (the table's numbers), and the
plots ``formation_error.png``, ``min_pair_distance.png``, ``min_obstacle_distance.png``.

Rows and what is best (marked bold in markdown, ``class="best"`` in HTML; ties all marked; no mark
when every run has the same value or fewer than two runs have one): see :data:`ROWS` -- lower is
better for errors, chattering, quantization fraction and convergence time (a run that never
converges counts as worst), higher for the distances, ``yes`` for the pass flags.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .analysis import atomic_dir
from .metrics import formation_error, obstacle_distances, pair_distances
from .rundecode import decode_run
from usv_core.atomic import write_text


class CompareError(ValueError):
    """An input that is neither a run directory nor an ablation directory."""


# ---- inputs -------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Series:
    """Time series of one run for the overlaid plots (each (K+1,), None when not applicable)."""

    t: np.ndarray
    e_max: np.ndarray  #: max over followers of ||e_i|| (the leader's for N = 1)
    min_pair: np.ndarray | None
    min_obstacle: np.ndarray | None


@dataclass(frozen=True, kw_only=True)
class RunInput:
    """One column of the comparison."""

    label: str
    path: Path
    metrics: dict
    series: Series | None
    source: str  #: "timeseries.npz", "bag" or "" (no time series)


def _series_from_arrays(t: np.ndarray, e_norm: np.ndarray, pair_dist: np.ndarray | None,
                        obst_dist: np.ndarray | None) -> Series:
    N = e_norm.shape[1]
    e_max = e_norm[:, 1:].max(axis=1) if N > 1 else e_norm[:, 0]
    mp = pair_dist.min(axis=1) if pair_dist is not None and pair_dist.ndim == 2 and pair_dist.shape[1] else None
    mo = (obst_dist.reshape(obst_dist.shape[0], -1).min(axis=1)
          if obst_dist is not None and obst_dist.ndim == 3 and obst_dist.shape[2] and obst_dist.shape[1] else None)
    return Series(t=np.asarray(t, float), e_max=e_max, min_pair=mp, min_obstacle=mo)


def load_series(run_dir: Path) -> tuple[Series | None, str]:
    """The plotted series of a run directory: from timeseries.npz, else from bag/, else None."""
    npz = run_dir / "timeseries.npz"
    if npz.is_file():
        with np.load(npz) as d:
            if {"t", "e_norm"} <= set(d.files):
                return _series_from_arrays(d["t"], d["e_norm"], d["pair_dist"] if "pair_dist" in d.files else None,
                                           d["obst_dist"] if "obst_dist" in d.files else None), "timeseries.npz"
    bag = run_dir / "bag"
    if not bag.is_dir() and (run_dir / "analysis.json").is_file():  # an usvf analyze output: its bag
        try:
            bag = Path(json.loads((run_dir / "analysis.json").read_text(encoding="utf-8"))["bag"])
        except (OSError, ValueError, KeyError, TypeError):
            bag = run_dir / "bag"
    if bag.exists():
        run = decode_run(bag)
        rec = run.record
        return _series_from_arrays(rec.t, np.linalg.norm(formation_error(rec), axis=2), pair_distances(rec)[0],
                                   obstacle_distances(rec, run.scenario.obstacles, run.scenario.obstacle_v)), f"bag {bag}"
    return None, ""


def _read_metrics(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise CompareError(f"{run_dir}: unreadable metrics.json ({exc})") from exc


def expand_inputs(paths: Sequence[Path]) -> list[tuple[str, Path]]:
    """(label, run dir) of every run: plain run dirs, and ablation dirs expanded in table order."""
    out: list[tuple[str, Path]] = []
    for p in paths:
        p = Path(p)
        if not p.is_dir():
            raise CompareError(f"{p}: not a directory (want a run directory or an usvf ablation output)")
        if (p / "ablation.json").is_file():
            try:
                rows = json.loads((p / "ablation.json").read_text(encoding="utf-8"))
            except (OSError, ValueError) as exc:
                raise CompareError(f"{p}: unreadable ablation.json ({exc})") from exc
            for r in rows:
                d = p / r.get("run_dir", "")
                if not (d / "metrics.json").is_file():
                    raise CompareError(f"{p}: ablation line {r.get('name')!r} has no {d}/metrics.json")
                out.append((str(r.get("name") or d.name), d))
        elif (p / "escape.json").is_file():
            out.extend(_escape_inputs(p))
        elif (p / "metrics.json").is_file():
            out.append((p.resolve().name, p))
        else:
            raise CompareError(f"{p}: no metrics.json and no ablation.json or escape.json (not a run, ablation "
                               "or escape-cases directory)")
    labels = [lab for lab, _ in out]
    return [(f"{lab} ({_origin(d)})" if labels.count(lab) > 1 else lab, d) for lab, d in out]


def _escape_inputs(p: Path) -> list[tuple[str, Path]]:
    """(label, run dir) of an escape-cases output (``usv_tools.escape_cases``: ``escape.json`` + ``runs/``), case
    by case with its modes side by side: ``"<case> [none]"``, ``"<case> [vortex]"``."""
    try:
        rows = json.loads((p / "escape.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise CompareError(f"{p}: unreadable escape.json ({exc})") from exc
    out: list[tuple[str, Path]] = []
    for r in rows:
        for mode in ("none", "vortex"):
            d = p / ((r.get(mode) or {}).get("run_dir") or "")
            if not (d / "metrics.json").is_file():
                raise CompareError(f"{p}: escape case {r.get('name')!r} [{mode}] has no {d}/metrics.json")
            out.append((f"{r.get('name')} [{mode}]", d))
    return out


def _origin(run_dir: Path) -> str:
    """What tells two runs of one label apart: the ablation directory (of runs/<line>/), else the parent."""
    d = run_dir.resolve()
    return d.parent.parent.name if d.parent.name == "runs" else d.parent.name


def load_runs(paths: Sequence[Path]) -> list[RunInput]:
    """Every run's metrics and series."""
    runs = []
    for label, d in expand_inputs(paths):
        m = _read_metrics(d)
        s, src = load_series(d)
        runs.append(RunInput(label=label, path=d, metrics=m, series=s, source=src))
    return runs


# ---- rows ---------------------------------------------------------------------------------------
def _max(xs: Any, *, none_is_inf: bool = False) -> float | None:
    """Max of a list (None entries skipped, or +inf when ``none_is_inf``); None if empty."""
    if not isinstance(xs, list):
        return None
    vals = []
    for x in xs:
        if x is None:
            if none_is_inf:
                return math.inf
            continue
        vals.append(float(x))
    return max(vals) if vals else None


def _followers(m: dict, key: str) -> list:
    v = m.get(key)
    return v[1:] if isinstance(v, list) and len(v) > 1 else (v or [])


@dataclass(frozen=True, kw_only=True)
class Row:
    """One table row: what it shows and which value is best."""

    key: str
    label: str
    unit: str
    get: Callable[[dict], Any]
    better: str | None  #: "lower", "higher", "true" or None (informational)
    none: str = "n/a"  #: text of a missing value ("never" for convergence)


def _t_conv_max(m: dict) -> float | None:
    tc = _followers(m, "t_conv")
    return _max(tc, none_is_inf=True) if tc else None


ROWS: tuple[Row, ...] = (
    Row(key="scenario", label="scenario", unit="", get=lambda m: m.get("scenario"), better=None),
    Row(key="N", label="vessels N", unit="", get=lambda m: m.get("N"), better=None),
    Row(key="T", label="duration T", unit="s", get=lambda m: m.get("T"), better=None),
    Row(key="max_follower_rms", label="max follower RMS ‖e‖", unit="m",
        get=lambda m: m.get("formation_rms_ss_max_follower"), better="lower"),
    Row(key="min_pair_distance", label="min pair distance", unit="m",
        get=lambda m: m.get("min_pair_distance"), better="higher"),
    Row(key="min_obstacle_distance", label="min obstacle distance", unit="m",
        get=lambda m: m.get("min_obstacle_distance"), better="higher"),
    Row(key="max_chattering_u", label="max chattering TV_u", unit="N/s",
        get=lambda m: _max(m.get("chattering_u")), better="lower"),
    Row(key="max_chattering_r", label="max chattering TV_r", unit="N m/s",
        get=lambda m: _max(m.get("chattering_r")), better="lower"),
    Row(key="quantization_max_fraction", label="quantization max grid fraction", unit="",
        get=lambda m: m.get("quantization_max_fraction"), better="lower"),
    Row(key="t_conv_max", label="t_conv, slowest follower", unit="s", get=_t_conv_max, better="lower",
        none="never"),
    Row(key="pass.formation", label="pass: formation", unit="", get=lambda m: (m.get("pass") or {}).get("formation"),
        better="true"),
    Row(key="pass.pairs", label="pass: pairs", unit="", get=lambda m: (m.get("pass") or {}).get("pairs"),
        better="true"),
    Row(key="pass.obstacles", label="pass: obstacles", unit="", get=lambda m: (m.get("pass") or {}).get("obstacles"),
        better="true"),
    Row(key="pass.quantized", label="pass: quantized", unit="", get=lambda m: (m.get("pass") or {}).get("quantized"),
        better="true"),
    Row(key="pass_all", label="pass: all", unit="", get=lambda m: m.get("pass_all"), better="true"),
)


def _vessel_rows(n_max: int) -> list[Row]:
    """RMS ‖e_i‖ per vessel (inserted after the max follower RMS)."""
    def get(i: int) -> Callable[[dict], Any]:
        def f(m: dict) -> Any:
            v = m.get("formation_rms_ss")
            return v[i] if isinstance(v, list) and i < len(v) else None
        return f
    return [Row(key=f"rms_usv{i + 1}", label=f"RMS ‖e‖ USV{i + 1}" + (" (leader)" if i == 0 else ""), unit="m",
                get=get(i), better="lower") for i in range(n_max)]


def table_rows(runs: Sequence[RunInput]) -> list[Row]:
    """The rows for these runs (per-vessel RMS for as many vessels as the largest fleet)."""
    n_max = max((int(r.metrics.get("N") or 0) for r in runs), default=0)
    rows = list(ROWS)
    at = next(i for i, r in enumerate(rows) if r.key == "max_follower_rms") + 1
    return rows[:at] + _vessel_rows(n_max) + rows[at:]


def best_columns(row: Row, values: Sequence[Any]) -> set[int]:
    """Indices of the best values of a row (empty: informational, < 2 values, or all equal)."""
    if row.better is None:
        return set()
    if row.better == "true":
        keyed = [(j, 1.0 if v else 0.0) for j, v in enumerate(values) if isinstance(v, bool)]
    else:
        keyed = []
        for j, v in enumerate(values):
            if v is None:
                if row.none == "never":  # never converged: worst
                    keyed.append((j, math.inf if row.better == "lower" else -math.inf))
                continue
            if isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isnan(float(v)):
                keyed.append((j, float(v)))
    if len(keyed) < 2 or len({k for _, k in keyed}) == 1:
        return set()
    pick = max if row.better in ("higher", "true") else min
    b = pick(k for _, k in keyed)
    return {j for j, k in keyed if k == b and math.isfinite(k)} if math.isfinite(b) else set()


def _cell(v: Any, row: Row) -> str:
    from .report import fmt
    if v is None or (isinstance(v, float) and math.isinf(v) and row.none == "never"):
        return row.none
    if isinstance(v, bool):
        return "yes" if v else "no"
    return fmt(v)


# ---- outputs ------------------------------------------------------------------------------------
def markdown(runs: Sequence[RunInput], rows: Sequence[Row]) -> str:
    """compare.md: one column per run, best values bold, run list below."""
    head = "| metric | " + " | ".join(f"{j + 1}. {r.label}" for j, r in enumerate(runs)) + " |"
    lines = [head, "|---|" + "---:|" * len(runs)]
    for row in rows:
        vals = [row.get(r.metrics) for r in runs]
        best = best_columns(row, vals)
        cells = [f"**{_cell(v, row)}**" if j in best else _cell(v, row) for j, v in enumerate(vals)]
        unit = f" ({row.unit})" if row.unit else ""
        lines.append(f"| {row.label}{unit} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Best value per row in bold (lower is better for errors, chattering, grid fraction and "
                 "t_conv; higher for distances; yes for pass flags).")
    lines.append("")
    for j, r in enumerate(runs):
        lines.append(f"{j + 1}. {r.label}: `{r.path}`" + ("" if r.source else " (no time series: not plotted)"))
    return "\n".join(lines) + "\n"


def _colors(n: int) -> list[Any]:
    import matplotlib.pyplot as plt
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(j % cmap.N) for j in range(n)]


def _thin(t: np.ndarray, y: np.ndarray, *, keep: str, max_points: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` points: per bin the max (``keep="max"``, errors) or min (distances),
    so that peaks and closest approaches survive the thinning (plotting only)."""
    s = max(1, int(math.ceil(len(t) / max_points)))
    if s == 1:
        return t, y
    n = (len(t) // s) * s
    red = np.max if keep == "max" else np.min
    tb = t[:n:s]
    yb = red(y[:n].reshape(-1, s), axis=1)
    if n < len(t):
        tb = np.append(tb, t[n])
        yb = np.append(yb, red(y[n:]))
    return tb, yb


def write_plots(runs: Sequence[RunInput], out: Path) -> list[Path]:
    """The overlaid plots (PNG): formation error, min pair distance, min obstacle distance."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from usv_core.atomic import atomic_path

    cols = _colors(len(runs))
    styles = ["-", "--", "-.", ":"]
    m0 = runs[0].metrics if runs else {}
    specs = (
        ("formation_error.png", "e_max", "max over followers of ‖e_i‖ (m)", "Formation error (max over followers)",
         True, ("conv_thresh", "threshold")),
        ("min_pair_distance.png", "min_pair", "min over pairs of ‖p_i − p_j‖ (m)", "Minimum inter-vessel distance",
         False, ("R_lo", "R_lo")),
        ("min_obstacle_distance.png", "min_obstacle", "min over vessels and obstacles (m)",
         "Minimum obstacle distance", False, ("Ro_lo", "R_o,lo")),
    )
    paths = []
    for name, attr, ylabel, title, logy, (bound_key, bound_label) in specs:
        fig, ax = plt.subplots(figsize=(10, 5.2))
        drawn = 0
        for j, r in enumerate(runs):
            y = None if r.series is None else getattr(r.series, attr)
            if y is None:
                continue
            t, yy = _thin(r.series.t, y, keep="max" if logy else "min")
            if logy:
                yy = np.maximum(yy, 1e-4)
            ax.plot(t, yy, color=cols[j], ls=styles[(j // 10) % len(styles)] if len(runs) > 10 else "-",
                    lw=1.3, label=f"{j + 1}. {r.label}")
            drawn += 1
        bounds = {float(r.metrics[bound_key]) for r in runs if r.metrics.get(bound_key) is not None}
        for b in sorted(bounds):
            ax.axhline(b, color="tab:red", ls="--", lw=1.0,
                       label=f"{bound_label} = {b:g} m" if len(bounds) == 1 else None)
        if not drawn:
            ax.text(0.5, 0.5, "no run has this series (no obstacles / pairs / time series)",
                    transform=ax.transAxes, ha="center", va="center")
        if logy and drawn:
            ax.set_yscale("log")
        elif drawn:
            ax.set_ylim(bottom=0.0)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        ax.set_title(title + (f" — {m0.get('scenario')}" if len({r.metrics.get('scenario') for r in runs}) == 1
                              and m0.get("scenario") else ""))
        ax.grid(True, which="both", alpha=0.3)
        if drawn:
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
        fig.tight_layout()
        try:
            with atomic_path(out / name, suffix=".png") as tmp:
                fig.savefig(tmp, dpi=100, format="png")
        finally:
            plt.close(fig)
        paths.append(out / name)
    return paths


def html_page(runs: Sequence[RunInput], rows: Sequence[Row], plots: Sequence[Path]) -> str:
    """compare.html: the table (best cells class "best") and the plots embedded."""
    from .report import esc, figure, page
    heads = ['<th class="metric">metric</th>', "<th>unit</th>"] + [
        f'<th class="run" title="{esc(r.path)}">{j + 1}. {esc(r.label)}</th>' for j, r in enumerate(runs)]
    body_rows = []
    for row in rows:
        vals = [row.get(r.metrics) for r in runs]
        best = best_columns(row, vals)
        cells = [f'<td class="metric">{esc(row.label)}</td>', f'<td class="unit">{esc(row.unit)}</td>']
        for j, v in enumerate(vals):
            klass = "num best" if j in best else "num"
            text = esc(_cell(v, row))
            if isinstance(v, bool):
                text = f'<span class="badge {"pass" if v else "fail"}">{text}</span>'
            cells.append(f'<td class="{klass}" data-row="{esc(row.key)}">{text}</td>')
        body_rows.append(f'<tr data-key="{esc(row.key)}">' + "".join(cells) + "</tr>")
    tbl = (f'<table id="compare-table" class="compare"><thead><tr>{"".join(heads)}</tr></thead>'
           f'<tbody>{"".join(body_rows)}</tbody></table>')
    run_list = "".join(f"<li><b>{j + 1}. {esc(r.label)}</b> — <code>{esc(r.path)}</code>"
                       + (f' <span class="muted">(series from {esc(r.source)})</span>' if r.source
                          else ' <span class="muted">(no time series: not plotted)</span>') + "</li>"
                       for j, r in enumerate(runs))
    captions = {"formation_error.png": "Formation error norm, max over the followers, vs time (log scale).",
                "min_pair_distance.png": "Smallest distance between any two vessels vs time.",
                "min_obstacle_distance.png": "Smallest distance of any vessel to any obstacle centre vs time."}
    figs = "".join(figure(p, alt=p.stem.replace("_", " "), caption=captions.get(p.name, "")) for p in plots)
    body = (f"<h1>Comparison of {len(runs)} runs</h1>"
            '<p class="sub">best value per row highlighted: lower is better for errors, chattering, grid '
            "fraction and convergence time (never = worst); higher for distances; yes for pass flags</p>"
            f'<div class="scroll">{tbl}</div><h2>Runs</h2><ol style="list-style:none;padding-left:0">{run_list}</ol>'
            f"<h2>Time series</h2>{figs}")
    return page(f"usvf compare: {len(runs)} runs", body, wide=len(runs) > 6)


def table_json(runs: Sequence[RunInput], rows: Sequence[Row]) -> dict[str, Any]:
    """compare.json: labels, paths, and per row the values and best columns."""
    def clean(v: Any) -> Any:
        return None if isinstance(v, float) and not math.isfinite(v) else v
    return {
        "runs": [{"label": r.label, "path": str(r.path), "series": r.source or None} for r in runs],
        "rows": [{"key": row.key, "label": row.label, "unit": row.unit, "better": row.better,
                  "values": [clean(row.get(r.metrics)) for r in runs],
                  "best": sorted(best_columns(row, [row.get(r.metrics) for r in runs]))} for row in rows],
    }


@dataclass(frozen=True, kw_only=True)
class CompareResult:
    """Outputs of one ``usvf compare``."""

    out: Path
    runs: tuple[RunInput, ...]
    markdown: str
    plots: tuple[Path, ...]


def compare_runs(paths: Sequence[Path], out: Path, *, force: bool = False) -> CompareResult:
    """Compare run / ablation directories; write compare.md, compare.html, compare.json and plots to ``out``."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not force)):
        raise FileExistsError(f"{out} exists and is not empty (use --force to replace it)")
    if not paths:
        raise CompareError("no run directory given")
    runs = load_runs(paths)
    rows = table_rows(runs)
    md = markdown(runs, rows)
    with atomic_dir(out, force=force) as tmp:
        plots = write_plots(runs, tmp)
        write_text(tmp / "compare.md", md)
        write_text(tmp / "compare.json", json.dumps(table_json(runs, rows), indent=2, allow_nan=False) + "\n")
        write_text(tmp / "compare.html", html_page(runs, rows, plots))
    return CompareResult(out=out, runs=tuple(runs), markdown=md, plots=tuple(out / p.name for p in plots))


__all__ = ["CompareError", "CompareResult", "ROWS", "Row", "RunInput", "Series", "best_columns", "compare_runs",
           "expand_inputs", "html_page", "load_runs", "load_series", "markdown", "table_json", "table_rows",
           "write_plots"]
