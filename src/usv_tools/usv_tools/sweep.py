"""Parameter sweeps (``usvf sweep``): every combination of the varied keys, times N seeds, as batch runs.

Plan (all in this process, before anything runs): the base scenario with its ``--set`` overrides;
``--vary KEY=v1,v2,...`` gives the values of a key (each a YAML value, the list read as a YAML
flow sequence, so ``guidance.K=[1,1],[2,2]`` is two values); ``--random KEY=DIST`` draws one value
per seed from ``uniform(a,b)``, ``loguniform(a,b)``, ``normal(mu,sigma)``, ``randint(a,b)``
(inclusive) or ``choice(v1,v2,...)``; seed ``s`` draws with ``numpy.random.default_rng([base_seed, s])``,
keys in command-line order, the same draws for every combination (common random numbers).
``--seed-key KEY`` also writes the seed number into a scenario key. Every run's scenario is
validated before the first run starts.

Runs are :class:`usv_tools.runner.Task` s (local processes or a Dask cluster); each writes
``DIR/runs/<id>/scenario.yaml`` and ``metrics.json`` where it runs and returns its row.

Outputs (identical wherever the runs ran: no wall times in them): ``sweep.json`` (plan, one row per
run, aggregates per combination and per value of each varied key), ``sweep.md``, ``sweep.html`` and
``figures/pass_rate_<key>.png``, ``figures/margins_<key>.png`` (one pair per varied key; a random
key gets a scatter of the margins against the drawn values). Margins (positive = criterion met):
formation ``conv_thresh - max follower RMS``, pairs ``min pair distance - R_lo``, obstacles
``min obstacle distance - Ro_lo``.
"""

from __future__ import annotations

import html
import itertools
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Final, Mapping, Sequence

import numpy as np
import yaml

from usv_core.atomic import write_text
from usv_core.scenario import (ScenarioError, apply_overrides, dump_scenario, load_raw, parse_override,
                               scenario_from_dict)
from usv_sim.batch import simulate

from .metrics import MetricsConfig, compute_metrics, write_metrics
from .runner import ProgressFn, Task, TaskFailure, run_tasks
from .errors import OptionError

CRITERIA: Final[tuple[str, ...]] = ("formation", "pairs", "obstacles", "quantized")
MARGINS: Final[tuple[str, ...]] = ("formation", "pairs", "obstacles")
DISTS: Final[tuple[str, ...]] = ("uniform", "loguniform", "normal", "randint", "choice")
_DIST_RE: Final[re.Pattern[str]] = re.compile(r"^\s*([a-z]+)\s*\((.*)\)\s*$", re.S)


class SweepError(OptionError):
    """Bad sweep input; ``option`` names the command-line option."""


@dataclass(frozen=True, slots=True)
class RandomSpec:
    """``--random KEY=DIST(args)``."""

    key: str
    dist: str
    args: tuple[Any, ...]

    def draw(self, rng: np.random.Generator) -> Any:
        """One value."""
        a = self.args
        if self.dist == "uniform":
            return float(rng.uniform(a[0], a[1]))
        if self.dist == "loguniform":
            return float(math.exp(rng.uniform(math.log(a[0]), math.log(a[1]))))
        if self.dist == "normal":
            return float(rng.normal(a[0], a[1]))
        if self.dist == "randint":
            return int(rng.integers(a[0], a[1], endpoint=True))
        return a[int(rng.integers(0, len(a)))]  # choice

    def text(self) -> str:
        """As written on the command line."""
        return f"{self.dist}({', '.join(_show(v) for v in self.args)})"


@dataclass(frozen=True, slots=True)
class RunPlan:
    """One run of the sweep."""

    id: str
    combo: int  #: index of the combination of varied values
    seed: int
    values: Mapping[str, Any]  #: varied key -> value
    draws: Mapping[str, Any]  #: random key -> drawn value
    overrides: tuple[str, ...]  #: what was applied on top of the base (--set, then these)
    raw: Mapping[str, Any]  #: the validated scenario mapping


def _show(v: Any) -> str:
    """A value as compact YAML flow text (``true``, ``[1, 1]``, ``0.5``, ``clamp``)."""
    if isinstance(v, float):
        return repr(v)
    return yaml.safe_dump(v, default_flow_style=True, width=10 ** 6).strip().removesuffix("...").strip()


def _yaml_list(text: str, option: str) -> list[Any]:
    try:
        vals = yaml.safe_load(f"[{text}]")
    except yaml.YAMLError as exc:
        raise SweepError(f"values are not a valid YAML list ({exc}), got {text!r}", option=option) from exc
    return vals


def parse_vary(texts: Sequence[str]) -> list[tuple[str, list[Any]]]:
    """``["KEY=v1,v2", ...]`` -> ``[(KEY, [v1, v2]), ...]``."""
    out: list[tuple[str, list[Any]]] = []
    for text in texts:
        key, sep, rhs = text.partition("=")
        key = key.strip()
        if not sep or not key or not rhs.strip():
            raise SweepError(f"must be KEY=v1,v2,... (e.g. apf.R_hi=7,8,9), got {text!r}", option="--vary")
        vals = _yaml_list(rhs, "--vary")
        if not vals:
            raise SweepError(f"{key}: needs at least one value, got {text!r}", option="--vary")
        if any(k == key for k, _ in out):
            raise SweepError(f"{key}: given twice", option="--vary")
        out.append((key, vals))
    return out


def parse_random(texts: Sequence[str]) -> list[RandomSpec]:
    """``["KEY=uniform(0, 1)", ...]`` -> RandomSpecs (arguments checked)."""
    out: list[RandomSpec] = []
    for text in texts:
        key, sep, rhs = text.partition("=")
        key = key.strip()
        m = _DIST_RE.match(rhs)
        if not sep or not key or m is None:
            raise SweepError(f"must be KEY=DIST(args) with DIST one of {', '.join(DISTS)} "
                             f"(e.g. current.u_c=uniform(0, 0.2)), got {text!r}", option="--random")
        dist, args = m.group(1), _yaml_list(m.group(2), "--random")
        where = f"{key}={rhs.strip()}"
        if dist not in DISTS:
            raise SweepError(f"{where}: unknown distribution {dist!r} (one of {', '.join(DISTS)})", option="--random")
        if dist == "choice":
            if not args:
                raise SweepError(f"{where}: choice needs at least one value", option="--random")
        else:
            if len(args) != 2 or not all(isinstance(a, int | float) and not isinstance(a, bool)
                                         and math.isfinite(a) for a in args):
                raise SweepError(f"{where}: {dist} takes two finite numbers", option="--random")
            lo, hi = args
            if dist in ("uniform", "randint") and not lo <= hi:
                raise SweepError(f"{where}: needs a <= b", option="--random")
            if dist == "randint" and not all(isinstance(a, int) for a in args):
                raise SweepError(f"{where}: randint takes two integers", option="--random")
            if dist == "loguniform" and not 0 < lo <= hi:
                raise SweepError(f"{where}: needs 0 < a <= b", option="--random")
            if dist == "normal" and not hi >= 0:
                raise SweepError(f"{where}: needs sigma >= 0", option="--random")
        if any(r.key == key for r in out):
            raise SweepError(f"{key}: given twice", option="--random")
        out.append(RandomSpec(key=key, dist=dist, args=tuple(args)))
    return out


def _override(key: str, value: Any) -> str:
    return f"{key}={_show(value)}"


def plan_sweep(scenario: str, *, vary: Sequence[str] = (), random: Sequence[str] = (), seeds: int = 1,
               base_seed: int = 0, seed_key: str | None = None, overrides: Sequence[str] = ()) -> list[RunPlan]:
    """Every run of the sweep with its validated scenario (see the module docstring).

    Raises:
        SweepError: bad options. ScenarioError: a run's scenario does not validate (names the run).
    """
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= 100000:
        raise SweepError(f"must be an integer in 1..100000, got {seeds!r}", option="--seeds")
    varied = parse_vary(vary)
    rnd = parse_random(random)
    both = {k for k, _ in varied} & {r.key for r in rnd}
    if both:
        raise SweepError(f"{', '.join(sorted(both))}: both varied and random", option="--random")
    if seed_key is not None and (seed_key in {k for k, _ in varied} or seed_key in {r.key for r in rnd}):
        raise SweepError(f"{seed_key}: also varied or random", option="--seed-key")
    if seeds > 1 and not rnd and seed_key is None:
        raise SweepError(f"{seeds} seeds without --random or --seed-key would repeat identical runs "
                         "(the batch simulator is deterministic)", option="--seeds")
    if not 0 <= base_seed < 2 ** 63:
        raise SweepError(f"must be an integer in 0..2^63-1, got {base_seed}", option="--seed")
    base = apply_overrides(load_raw(scenario), overrides)
    for k, _ in varied:  # unknown keys: one clear message before anything else
        parse_override(f"{k}=0")
        apply_overrides(base, [f"{k}=0"])
    for r in rnd:
        apply_overrides(base, [f"{r.key}=0"])
    if seed_key is not None:
        apply_overrides(base, [f"{seed_key}=0"])
    draws_by_seed: list[dict[str, Any]] = []
    for s in range(seeds):
        rng = np.random.default_rng([base_seed, s])
        draws_by_seed.append({r.key: r.draw(rng) for r in rnd})
    combos = list(itertools.product(*[vals for _, vals in varied])) if varied else [()]
    plans: list[RunPlan] = []
    width = len(str(len(combos) - 1))
    for c, combo in enumerate(combos):
        values = {k: v for (k, _), v in zip(varied, combo)}
        for s in range(seeds):
            ov = [_override(k, v) for k, v in values.items()]
            ov += [_override(k, v) for k, v in draws_by_seed[s].items()]
            if seed_key is not None:
                ov.append(f"{seed_key}={s}")
            run_id = f"c{c:0{width}d}-s{s}"
            raw = apply_overrides(base, ov)
            try:
                scenario_from_dict(raw, source=f"run {run_id}")
            except ScenarioError as exc:
                where = ", ".join(ov) or "(no override)"
                raise ScenarioError(f"{exc.message} (run {run_id}: {where})", key=exc.key,
                                    source=f"sweep of {scenario}") from exc
            plans.append(RunPlan(id=run_id, combo=c, seed=s, values=values, draws=draws_by_seed[s],
                                 overrides=tuple(overrides) + tuple(ov), raw=raw))
    return plans


# ----------------------------------------------------------------------------------------------
# One run (in a worker)
# ----------------------------------------------------------------------------------------------

def run_one(raw: Mapping[str, Any], out: str | None) -> dict[str, Any]:
    """Simulate one validated scenario mapping; write ``out/scenario.yaml`` and ``out/metrics.json``
    (if ``out``); return the figures the sweep table needs (no wall times)."""
    sc = scenario_from_dict(raw, source="<sweep run>")
    rec = simulate(sc)
    m = compute_metrics(rec, MetricsConfig.from_scenario(sc))
    if out is not None:
        d = Path(out)
        d.mkdir(parents=True, exist_ok=True)
        dump_scenario(sc, d / "scenario.yaml")
        write_metrics(m, d / "metrics.json")
    rms = [x for x in (m["formation_rms_ss"][1:] or m["formation_rms_ss"]) if x is not None]
    max_rms = max(rms) if rms else None
    mp, mo = m.get("min_pair_distance"), m.get("min_obstacle_distance")
    margins = {"formation": None if max_rms is None else sc.metrics.conv_thresh - max_rms,
               "pairs": None if mp is None else mp - sc.apf.R_lo,
               "obstacles": None if mo is None else mo - sc.apf.Ro_lo}
    return {"pass": {k: bool(m["pass"][k]) for k in CRITERIA}, "pass_all": bool(m["pass_all"]),
            "margins": margins, "max_follower_rms": max_rms, "min_pair": mp, "min_obstacle": mo,
            "max_tv_u": max(m["chattering_u"]) if m.get("chattering_u") else None}


# ----------------------------------------------------------------------------------------------
# Aggregation and outputs
# ----------------------------------------------------------------------------------------------

def _agg(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if r.get("error") is None]
    out: dict[str, Any] = {"runs": len(rows), "failed": len(rows) - len(ok)}
    n = len(ok)
    out["pass_rate"] = {c: (sum(r["pass"][c] for r in ok) / n if n else None) for c in CRITERIA}
    out["pass_rate"]["all"] = sum(r["pass_all"] for r in ok) / n if n else None
    mins: dict[str, Any] = {}
    means: dict[str, Any] = {}
    for c in MARGINS:
        vals = [r["margins"][c] for r in ok if r["margins"][c] is not None]
        mins[c] = min(vals) if vals else None
        means[c] = sum(vals) / len(vals) if vals else None
    out["margin_min"], out["margin_mean"] = mins, means
    return out


def summarize(scenario: str, plans: Sequence[RunPlan], results: Sequence[Any], *, vary: Sequence[str],
              random: Sequence[str], seeds: int, base_seed: int, seed_key: str | None,
              overrides: Sequence[str]) -> dict[str, Any]:
    """The content of sweep.json."""
    varied = parse_vary(vary)
    rnd = parse_random(random)
    rows: list[dict[str, Any]] = []
    for p, res in zip(plans, results):
        row: dict[str, Any] = {"id": p.id, "combo": p.combo, "seed": p.seed, "values": dict(p.values),
                               "draws": dict(p.draws), "overrides": list(p.overrides), "dir": f"runs/{p.id}"}
        if isinstance(res, TaskFailure):
            row.update(error=f"{res.error}: {res.message}", **{"pass": None, "pass_all": None, "margins": None})
        else:
            row.update(error=None, **res)
        rows.append(row)
    combos = []
    for c in sorted({p.combo for p in plans}):
        sel = [r for r in rows if r["combo"] == c]
        combos.append({"combo": c, "values": sel[0]["values"], **_agg(sel)})
    by_value: dict[str, list[dict[str, Any]]] = {}
    for key, vals in varied:
        by_value[key] = []
        for v in vals:
            sel = [r for r in rows if r["values"][key] == v]
            by_value[key].append({"value": v, **_agg(sel)})
    return {"scenario": scenario, "overrides": list(overrides),
            "vary": {k: v for k, v in varied}, "random": {r.key: r.text() for r in rnd},
            "seeds": seeds, "base_seed": base_seed, "seed_key": seed_key, "n_runs": len(rows),
            "overall": _agg(rows), "combos": combos, "by_value": by_value, "runs": rows}


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.0f} %"


def _num(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def _agg_cells(a: Mapping[str, Any]) -> list[str]:
    cells = [str(a["runs"]), str(a["failed"])]
    cells += [_pct(a["pass_rate"][c]) for c in (*CRITERIA, "all")]
    cells += [f"{_num(a['margin_min'][c])} / {_num(a['margin_mean'][c])}" for c in MARGINS]
    return cells


_AGG_HEAD = (["runs", "failed"] + [f"pass {c}" for c in (*CRITERIA, "all")]
             + [f"margin {c} min / mean (m)" for c in MARGINS])


def _md_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def markdown(summary: Mapping[str, Any]) -> str:
    """sweep.md."""
    s = summary
    out = [f"# Sweep of `{s['scenario']}`\n\n",
           f"{s['n_runs']} runs: " + (" x ".join(f"`{k}` ({len(v)} values)" for k, v in s["vary"].items()) or "no varied key")
           + f", {s['seeds']} seed(s)" + (f" (base seed {s['base_seed']})" if s["random"] else "")
           + ("; random: " + ", ".join(f"`{k}` ~ {v}" for k, v in s["random"].items()) if s["random"] else "")
           + (f"; seed key `{s['seed_key']}`" if s["seed_key"] else "")
           + ("; overrides: " + ", ".join(f"`{o}`" for o in s["overrides"]) if s["overrides"] else "") + ".\n\n",
           "Margins: positive = criterion met (formation: conv_thresh - max follower RMS; pairs: min pair "
           "distance - R_lo; obstacles: min obstacle distance - Ro_lo).\n\n",
           "## Overall\n\n", _md_table(_AGG_HEAD, [_agg_cells(s["overall"])])]
    for key, entries in s["by_value"].items():
        out += [f"\n## By `{key}`\n\n", _md_table(["value", *_AGG_HEAD], [[_show(e["value"]), *_agg_cells(e)] for e in entries]),
                f"\n![pass rate vs {key}](figures/pass_rate_{_slug(key)}.png) "
                f"![margins vs {key}](figures/margins_{_slug(key)}.png)\n"]
    for key in s["random"]:
        out.append(f"\n![margins vs {key}](figures/margins_{_slug(key)}.png)\n")
    if s["vary"]:
        keys = list(s["vary"])
        out += ["\n## By combination\n\n",
                _md_table([f"`{k}`" for k in keys] + _AGG_HEAD,
                          [[_show(c["values"][k]) for k in keys] + _agg_cells(c) for c in s["combos"]])]
    head = ["run", *[f"`{k}`" for k in s["vary"]], *[f"`{k}`" for k in s["random"]], "formation", "pairs",
            "obstacles", "quantized", "max follower RMS (m)", "min pair (m)", "min obstacle (m)", "error"]
    body = []
    for r in s["runs"]:
        ok = r["error"] is None
        body.append([r["id"], *[_show(r["values"][k]) for k in s["vary"]],
                     *[_show(r["draws"][k]) for k in s["random"]],
                     *[("yes" if r["pass"][c] else "NO") if ok else "-" for c in CRITERIA],
                     _num(r.get("max_follower_rms")) if ok else "-", _num(r.get("min_pair")) if ok else "-",
                     _num(r.get("min_obstacle")) if ok else "-", r["error"] or ""])
    out += ["\n## Runs\n\n", _md_table(head, body)]
    return "".join(out)


def _html_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>"


def html_page(summary: Mapping[str, Any]) -> str:
    """sweep.html (self-contained except for the figures/ PNGs beside it)."""
    s = summary
    parts = [f"<h1>Sweep of {html.escape(s['scenario'])}</h1>",
             f"<p>{s['n_runs']} runs; varied: {html.escape(', '.join(s['vary']) or 'none')}; random: "
             f"{html.escape(', '.join(f'{k} ~ {v}' for k, v in s['random'].items()) or 'none')}; "
             f"seeds {s['seeds']}. Margins: positive = criterion met.</p>",
             "<h2>Overall</h2>", _html_table(_AGG_HEAD, [_agg_cells(s["overall"])])]
    for key, entries in s["by_value"].items():
        slug = _slug(key)
        parts += [f"<h2>By {html.escape(key)}</h2>",
                  _html_table(["value", *_AGG_HEAD], [[_show(e["value"]), *_agg_cells(e)] for e in entries]),
                  f'<p><img src="figures/pass_rate_{slug}.png" alt="pass rate vs {html.escape(key)}">'
                  f'<img src="figures/margins_{slug}.png" alt="margins vs {html.escape(key)}"></p>']
    for key in s["random"]:
        parts.append(f'<h2>Random {html.escape(key)}</h2><p><img src="figures/margins_{_slug(key)}.png" '
                     f'alt="margins vs {html.escape(key)}"></p>')
    rows = [[r["id"], json.dumps(r["values"]), json.dumps(r["draws"]),
             ("PASS" if r["pass_all"] else "FAIL") if r["error"] is None else "ERROR",
             ", ".join(c for c in CRITERIA if r["error"] is None and not r["pass"][c]), r["error"] or ""]
            for r in s["runs"]]
    parts += ["<h2>Runs</h2>", _html_table(["run", "values", "draws", "verdict", "failed criteria", "error"], rows)]
    style = ("body{font-family:sans-serif;margin:1.5em}table{border-collapse:collapse;margin:.5em 0}"
             "td,th{border:1px solid #bbb;padding:2px 6px;font-size:90%}img{max-width:48%;margin:4px}")
    return (f"<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>sweep {html.escape(s['scenario'])}</title>"
            f"<style>{style}</style></head><body>{''.join(parts)}</body></html>\n")


def _slug(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", key).strip("_")



def _finish(plt: Any, fig: Any, ax: Any, key: str, x: Sequence[float], labels: Sequence[str] | None, ylabel: str,
            title: str, path: Path, *, legend_size: int) -> Path:
    """Label, save and close one plot against a varied key (``labels``: tick labels of a non-numeric key)."""
    ax.set_ylabel(ylabel)
    ax.set_xlabel(key)
    if labels is not None:
        ax.set_xticks(x, labels)
    ax.legend(fontsize=legend_size)
    ax.grid(alpha=.3)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path

def write_figures(summary: Mapping[str, Any], fig_dir: Path) -> list[Path]:
    """Pass rate and margins vs each varied key; margins vs each random key (scatter)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    ok_runs = [r for r in summary["runs"] if r["error"] is None]
    for key, entries in summary["by_value"].items():
        labels = [_show(e["value"]) for e in entries]
        numeric = all(isinstance(e["value"], int | float) and not isinstance(e["value"], bool) for e in entries)
        x = [float(e["value"]) for e in entries] if numeric else list(range(len(entries)))
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for c in (*CRITERIA, "all"):
            y = [np.nan if e["pass_rate"][c] is None else 100 * e["pass_rate"][c] for e in entries]
            ax.plot(x, y, marker="o", lw=2.2 if c == "all" else 1.2, label=c)
        ax.set_ylim(-5, 105)
        ax.margins(x=0.1)
        paths.append(_finish(plt, fig, ax, key, x, None if numeric else labels, "pass rate (%)",
                             f"pass rate vs {key}", fig_dir / f"pass_rate_{_slug(key)}.png", legend_size=8))
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for c in MARGINS:
            mean = [np.nan if e["margin_mean"][c] is None else e["margin_mean"][c] for e in entries]
            lo = [np.nan if e["margin_min"][c] is None else e["margin_min"][c] for e in entries]
            line, = ax.plot(x, mean, marker="o", label=f"{c} (mean)")
            ax.plot(x, lo, ls="--", color=line.get_color(), lw=1, label=f"{c} (min)")
        ax.axhline(0.0, color="k", lw=0.8)
        paths.append(_finish(plt, fig, ax, key, x, None if numeric else labels, "margin (m)",
                             f"margins vs {key} (> 0: met)", fig_dir / f"margins_{_slug(key)}.png", legend_size=7))
    for key in summary["random"]:
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for c in MARGINS:
            pts = [(r["draws"][key], r["margins"][c]) for r in ok_runs
                   if r["margins"][c] is not None and isinstance(r["draws"][key], int | float)]
            if pts:
                ax.scatter([a for a, _ in pts], [b for _, b in pts], s=14, label=c)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel(f"{key} ({summary['random'][key]})")
        ax.set_ylabel("margin (m)")
        ax.legend(fontsize=8)
        ax.grid(alpha=.3)
        ax.set_title(f"margins vs {key} (> 0: met)")
        p = fig_dir / f"margins_{_slug(key)}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


def run_sweep(scenario: str, out: Path, *, vary: Sequence[str] = (), random: Sequence[str] = (), seeds: int = 1,
              base_seed: int = 0, seed_key: str | None = None, overrides: Sequence[str] = (), jobs: int = 1,
              scheduler: str | None = None, figures: bool = True,
              progress: ProgressFn | None = None) -> dict[str, Any]:
    """Plan, run every task, write sweep.json / sweep.md / sweep.html / figures; return the summary."""
    plans = plan_sweep(scenario, vary=vary, random=random, seeds=seeds, base_seed=base_seed,
                       seed_key=seed_key, overrides=overrides)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [Task(run_one, (dict(p.raw), str((out / "runs" / p.id).resolve())), name=p.id) for p in plans]
    results = run_tasks(tasks, jobs=jobs, scheduler=scheduler, progress=progress, errors="return")
    summary = summarize(scenario, plans, results, vary=vary, random=random, seeds=seeds, base_seed=base_seed,
                        seed_key=seed_key, overrides=overrides)
    write_text(out / "sweep.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")
    write_text(out / "sweep.md", markdown(summary))
    write_text(out / "sweep.html", html_page(summary))
    if figures:
        write_figures(summary, out / "figures")
    return summary


def progress_printer(stream: Any, label: str = "sweep") -> Callable[[int, int, int, Any], None]:
    """A runner progress callback that prints one line per finished run."""
    def cb(done: int, total: int, _index: int, result: Any) -> None:
        verdict = ("ERROR " + str(result)) if isinstance(result, TaskFailure) else (
            "PASS" if result["pass_all"] else "FAIL " + ",".join(c for c in CRITERIA if not result["pass"][c]))
        stream.write(f"{label} {done}/{total}: {verdict}\n")
        stream.flush()
    return cb
