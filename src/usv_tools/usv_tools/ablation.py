"""The scenario-override ablations of spec §13.3, run in-process, with the spec's figures beside ours."""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Sequence

from usv_core.atomic import write_text
from usv_core.scenario import load_scenario

from .results import run_sim
from .runner import Task, run_tasks


@dataclass(frozen=True, kw_only=True, slots=True)
class Ablation:
    """One line of spec §13.3: a base scenario, its overrides and the spec's figures."""

    name: str
    base: str  #: "scenario" (the one given on the command line) or "paper" (the shipped paper scenario)
    overrides: tuple[str, ...]
    spec_rms: float  #: max follower RMS, m
    spec_pair: float  #: min pair distance, m
    spec_obst: float  #: min obstacle distance, m
    spec_tv: float  #: max chattering index u, N/s
    spec_pass: bool


#: Spec §13.3, the lines that are pure scenario overrides.
ABLATIONS: tuple[Ablation, ...] = (
    Ablation(name="baseline", base="scenario", overrides=(), spec_rms=0.17, spec_pair=5.64, spec_obst=4.54, spec_tv=65, spec_pass=True),
    Ablation(name="C1 degree_normalize off", base="scenario", overrides=("guidance.degree_normalize=false",), spec_rms=0.25, spec_pair=4.43, spec_obst=1.36, spec_tv=71, spec_pass=False),
    Ablation(name="C3 neighbor_hand off", base="scenario", overrides=("guidance.neighbor_hand=false",), spec_rms=6.03, spec_pair=6.05, spec_obst=4.59, spec_tv=92, spec_pass=False),
    Ablation(name="C4 lead_comp off", base="scenario", overrides=("guidance.lead_comp=false",), spec_rms=1.52, spec_pair=5.80, spec_obst=4.39, spec_tv=91, spec_pass=False),
    Ablation(name="sway term direct", base="scenario", overrides=("guidance.sway_comp=direct",), spec_rms=0.30, spec_pair=5.96, spec_obst=3.56, spec_tv=182, spec_pass=True),
    Ablation(name="sway term none", base="scenario", overrides=("guidance.sway_comp=none",), spec_rms=0.23, spec_pair=5.52, spec_obst=3.63, spec_tv=125, spec_pass=True),
    Ablation(name="sway term as printed (16)", base="scenario", overrides=("guidance.sway_comp=paper",), spec_rms=195, spec_pair=0.22, spec_obst=2.39, spec_tv=2922, spec_pass=False),
    Ablation(name="sgn instead of sat", base="scenario", overrides=("control.sign=sgn",), spec_rms=0.25, spec_pair=5.63, spec_obst=4.16, spec_tv=107, spec_pass=True),
    Ablation(name="sigma_W = 0", base="scenario", overrides=("control.sigma_W=0.0",), spec_rms=0.28, spec_pair=5.63, spec_obst=4.18, spec_tv=38149, spec_pass=True),
    Ablation(name="dg_floor = 0", base="scenario", overrides=("apf.dg_floor=0.0",), spec_rms=0.18, spec_pair=5.64, spec_obst=2.78, spec_tv=104, spec_pass=False),
    Ablation(name="paper K, eps, delta0", base="scenario", overrides=("guidance.K=[0.1, 0.1]", "guidance.eps=0.01", "guidance.delta0=0.1"), spec_rms=9.01, spec_pair=6.19, spec_obst=1.85, spec_tv=13, spec_pass=False),
    Ablation(name="current unknown", base="scenario", overrides=("current.known=false",), spec_rms=0.53, spec_pair=5.22, spec_obst=4.50, spec_tv=71, spec_pass=False),
    Ablation(name="no actuator limits", base="scenario", overrides=("control.tau_u_max=null", "control.tau_r_max=null"), spec_rms=0.23, spec_pair=5.64, spec_obst=3.39, spec_tv=51, spec_pass=True),
    Ablation(name="paper baseline", base="paper", overrides=(), spec_rms=1.03, spec_pair=1.64, spec_obst=0.06, spec_tv=7936, spec_pass=False),
    Ablation(name="paper, sway term as printed (16)", base="paper", overrides=("guidance.sway_comp=paper",), spec_rms=139, spec_pair=0.10, spec_obst=3.17, spec_tv=4033, spec_pass=False),
    Ablation(name="paper, inside = clamp", base="paper", overrides=("apf.inside=clamp",), spec_rms=10.3, spec_pair=3.00, spec_obst=1.01, spec_tv=11223, spec_pass=False),
)


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name).strip("_").lower()


def _run_one(args: tuple[str, tuple[str, ...], str]) -> dict:
    """Worker: simulate one ablation line and return its row (runs in a child process)."""
    scenario, overrides, out = args
    sc = load_scenario(scenario, overrides)
    m = run_sim(sc, Path(out), figures=False)
    m["thresholds"] = {"formation": sc.metrics.conv_thresh, "R_lo": sc.apf.R_lo, "Ro_lo": sc.apf.Ro_lo}
    return m


def _marginal(spec_value: float, threshold: float) -> bool:
    """The spec's figure lies within 10 % of the threshold it is judged against."""
    return abs(spec_value - threshold) <= 0.1 * threshold


def row_from_metrics(ab: Ablation, m: dict) -> dict:
    """One table row: our figures, the spec's, and whether the verdicts agree."""
    followers = m["formation_rms_ss"][1:] or m["formation_rms_ss"]
    rms = max(followers)
    tv = max(m["chattering_u"])
    ours_pass = bool(m["pass_all"])
    thr = m["thresholds"]
    marginal = (_marginal(ab.spec_rms, thr["formation"]) or _marginal(ab.spec_pair, thr["R_lo"])
                or _marginal(ab.spec_obst, thr["Ro_lo"]))
    return {
        "name": ab.name, "base": ab.base, "overrides": list(ab.overrides),
        "max_follower_rms": rms, "min_pair": m["min_pair_distance"],
        "min_obstacle": m["min_obstacle_distance"], "max_tv_u": tv, "pass": ours_pass,
        "pass_detail": m["pass"],
        "spec": {"max_follower_rms": ab.spec_rms, "min_pair": ab.spec_pair, "min_obstacle": ab.spec_obst,
                 "max_tv_u": ab.spec_tv, "pass": ab.spec_pass},
        "verdict_match": ours_pass == ab.spec_pass, "spec_marginal": marginal,
    }


def _fmt(x: float | None, nd: int = 2) -> str:
    if x is None:
        return "n/a"
    return f"{x:.{nd}f}" if abs(x) < 1000 else f"{x:.0f}"


def markdown_table(rows: Sequence[dict]) -> str:
    """The ablation table, ours vs spec, as markdown."""
    lines = ["| change | max follower RMS (m) ours / spec | min pair (m) ours / spec | "
             "min obstacle (m) ours / spec | max TV_u (N/s) ours / spec | pass ours / spec | verdict |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        s = r["spec"]
        verdict = "match" if r["verdict_match"] else ("differs (spec marginal)" if r["spec_marginal"] else "DIFFERS")
        lines.append(
            f"| {r['base']}: {r['name']} | {_fmt(r['max_follower_rms'])} / {_fmt(s['max_follower_rms'])} | "
            f"{_fmt(r['min_pair'])} / {_fmt(s['min_pair'])} | {_fmt(r['min_obstacle'])} / {_fmt(s['min_obstacle'])} | "
            f"{_fmt(r['max_tv_u'], 0)} / {_fmt(s['max_tv_u'], 0)} | {'yes' if r['pass'] else 'no'} / "
            f"{'yes' if s['pass'] else 'no'} | {verdict} |")
    return "\n".join(lines) + "\n"


def run_ablation(scenario: str, out: Path, *, jobs: int = 2, extra: Sequence[str] = (),
                 stream: IO[str] | None = None, lines: Sequence[Ablation] = ABLATIONS,
                 scheduler: str | None = None) -> list[dict]:
    """Run every line (``jobs`` local processes, or on the Dask ``scheduler``), write ablation.md /
    ablation.json and per-line run dirs."""
    stream = stream if stream is not None else sys.stderr
    out.mkdir(parents=True, exist_ok=True)
    tasks = [(scenario if ab.base == "scenario" else "paper", tuple(extra) + ab.overrides,
              str(out / "runs" / _slug(f"{ab.base}_{ab.name}"))) for ab in lines]

    def progress(done: int, total: int, n: int, _result: Any) -> None:
        stream.write(f"ablation {done}/{total}: {lines[n].name} done\n")
        stream.flush()

    results = run_tasks([Task(_run_one, (t,), name=lines[n].name) for n, t in enumerate(tasks)],
                        jobs=max(1, jobs), scheduler=scheduler, progress=progress)
    table = []
    for n, m in enumerate(results):
        row = row_from_metrics(lines[n], m)
        row["run_dir"] = os.path.relpath(tasks[n][2], out)
        table.append(row)
    write_text(out / "ablation.json", json.dumps(table, indent=2, allow_nan=False))
    write_text(out / "ablation.md", markdown_table(table))
    return table
