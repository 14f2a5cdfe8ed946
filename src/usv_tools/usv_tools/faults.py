"""``usvf faults``: the fault campaign of spec §16.4 (lossy links, outages, node faults).

Every case is the scenario with the case's ``comms:`` section, run in its own process (``--jobs``)
with the ideal-link run beside it; each run directory (``scenario.yaml``, ``metrics.json``,
``timeseries.npz``) is kept for ``usvf analyze`` / ``compare``. The checks are the targets of §16.4
(:func:`evaluate_case`), computed from the run's metrics and time series. Writes ``faults.md``,
``faults.json`` and a self-contained ``faults.html`` (one row per case, per-case plots of the error
norms and distances with the fault intervals shaded).
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import IO, Any, Sequence

import numpy as np
import yaml

from usv_core.atomic import write_text
from usv_core.protocol import ExitCode
from usv_core.scenario import ScenarioError, load_raw, resolve_scenario, scenario_from_dict

from . import netns
from .checks import OptionError
from .metrics import hold_start

__all__ = ["DEFAULT_CASES", "load_cases", "case_scenarios", "evaluate_case", "run_faults",
           "CHECK_KEYS", "REST_U_TOL", "REST_GRACE", "MODES", "check_options"]

#: The shipped case file (§16.4).
DEFAULT_CASES = Path(__file__).resolve().parent / "data" / "faults_cases.yaml"
CHECK_KEYS = ("criteria", "formation_rms_max", "own_slot_rms_max", "rejoin_ideal", "rest", "rejoin")
CRITERIA = ("formation", "pairs", "obstacles", "quantized")
#: §16.4: "at rest" is |u| <= 0.05 m/s, reached by t0 + cmd_lost_after + 10 s.
REST_U_TOL = 0.05
REST_GRACE = 10.0
IDEAL = "ideal"
MODES = ("sim", "lockstep", "realtime")
ISOLATIONS = ("process", "vessel", "single")


# ------------------------------------------------------------------------------------------------
# cases
# ------------------------------------------------------------------------------------------------

def load_cases(path: Path) -> list[dict]:
    """Read and check a case file (unknown keys, missing names, duplicate names: ScenarioError, exit 2)."""
    src = str(path)
    try:
        raw = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ScenarioError(f"cannot read the case file: {exc}", source=src) from exc
    if not isinstance(raw, dict) or not isinstance(raw.get("cases"), list) or not raw["cases"]:
        raise ScenarioError("must be a mapping with a non-empty list `cases`", key="cases", source=src)
    names: set[str] = set()
    out = []
    for q, c in enumerate(raw["cases"]):
        key = f"cases[{q}]"
        if not isinstance(c, dict) or set(c) - {"name", "comms", "check"} or "name" not in c:
            raise ScenarioError("must be a mapping with keys name, comms, check", key=key, source=src)
        name = c["name"]
        if not isinstance(name, str) or not name or name == IDEAL or name in names or "/" in name:
            raise ScenarioError(f"name must be a unique non-empty string other than {IDEAL!r} without '/', "
                                f"got {name!r}", key=f"{key}.name", source=src)
        names.add(name)
        check = c.get("check") or {}
        if not isinstance(check, dict):
            raise ScenarioError("must be a mapping", key=f"{key}.check", source=src)
        for k in check:
            if k not in CHECK_KEYS:
                raise ScenarioError(f"unknown check (allowed: {', '.join(CHECK_KEYS)})", key=f"{key}.check.{k}",
                                    source=src)
        for crit in check.get("criteria", []):
            if crit not in CRITERIA:
                raise ScenarioError(f"must be one of {', '.join(CRITERIA)}, got {crit!r}",
                                    key=f"{key}.check.criteria", source=src)
        out.append({"name": name, "comms": c.get("comms") or {}, "check": check})
    return out


def _expand_comms(comms: dict, n: int) -> dict:
    """A case's comms with every outage ``from: v`` turned into links [[v, j]] for every other j."""
    comms = json.loads(json.dumps(comms))
    for o in comms.get("outages", []) or []:
        if isinstance(o, dict) and "from" in o:
            v = o.pop("from")
            o["links"] = list(o.get("links", [])) + [[v, j] for j in range(1, n + 1) if j != v]
    return comms


def case_scenarios(scenario: str, cases: Sequence[dict], overrides: Sequence[str] = ()) -> dict[str, Any]:
    """The validated scenario of every case (name -> Scenario) plus the ideal-link run (``ideal``).

    Raises ScenarioError (exit 2) before anything runs, naming the case in the source."""
    from usv_core.scenario import apply_overrides

    path = resolve_scenario(scenario)
    base = apply_overrides(load_raw(path), overrides)
    base.pop("comms", None)
    n = len(base.get("vessels", {}).get("m_u", []) or [])
    out = {IDEAL: scenario_from_dict(base, source=path.name)}
    for c in cases:
        raw = dict(base)
        raw["comms"] = _expand_comms(c["comms"], n)
        out[c["name"]] = scenario_from_dict(raw, source=f"{path.name} (case {c['name']})")
    return out


# ------------------------------------------------------------------------------------------------
# checks (pure functions of the metrics and the time series)
# ------------------------------------------------------------------------------------------------

def evaluate_case(case: dict, sc: Any, metrics: dict, ts: dict, ideal_X: np.ndarray | None) -> dict:
    """§16.4: every check of one case -> {"pass": bool, "checks": {name: {"pass", "value", "target"}}}."""
    chk = case["check"]
    t = np.asarray(ts["t"], float)
    X = np.asarray(ts["X"], float)
    N = X.shape[1]
    thr = float(sc.metrics.conv_thresh)
    hold = float(sc.metrics.conv_hold)
    res: dict[str, dict] = {}
    for crit in chk.get("criteria", []):
        res[crit] = {"pass": bool(metrics["pass"][crit]), "value": _crit_value(crit, metrics),
                     "target": _crit_target(crit, sc)}
    if "formation_rms_max" in chk:
        v = max(metrics["formation_rms_ss"][1:]) if N > 1 else 0.0
        res["formation_rms_max"] = {"pass": v < chk["formation_rms_max"], "value": v, "target": f"< {chk['formation_rms_max']}"}
    if "own_slot_rms_max" in chk:
        v = max(metrics["formation_rms_ss"])
        res["own_slot_rms_max"] = {"pass": v < chk["own_slot_rms_max"], "value": v, "target": f"< {chk['own_slot_rms_max']}"}
    if "rejoin_ideal" in chk:
        r = chk["rejoin_ideal"]
        t1, within = float(r["t1"]), float(r["within"])
        per = []
        if ideal_X is not None:
            # a record that ends early (an incomplete bag) is compared over the steps it has: a vessel
            # not back in time before it ends counts as not rejoined
            n = min(len(X), len(ideal_X))
            d = np.linalg.norm(X[:n, :, :2] - ideal_X[:n, :, :2], axis=2)
            for i in range(1, N):
                s = hold_start(t[:n], d[:, i] <= thr, t1, hold)
                per.append(None if s is None else s - t1)
        worst = None if (not per or any(p is None for p in per)) else max(per)
        res["rejoin_ideal"] = {"pass": worst is not None and worst <= within, "value": worst,
                               "target": f"<= {within} s after {t1} s", "per_vessel": per}
    if "rest" in chk:
        r = chk["rest"]
        i, t0, t1 = int(r["vessel"]) - 1, float(r["t0"]), float(r["t1"])
        by = min(t0 + float(sc.comms.cmd_lost_after) + REST_GRACE, t1)
        k0, k1 = int(np.searchsorted(t, t0 - 1e-9)), int(np.searchsorted(t, t1 - 1e-9))
        u = np.abs(X[k0:k1, i, 3])
        above = np.nonzero(u > REST_U_TOL)[0]
        t_rest = float(t[k0]) if len(above) == 0 else (float(t[k0 + above[-1] + 1]) if above[-1] + 1 < k1 - k0 else None)
        res["rest"] = {"pass": t_rest is not None and t_rest <= by + 1e-9,
                       "value": None if t_rest is None else t_rest - t0, "target": f"<= {by - t0:g} s after {t0} s"}
    if "rejoin" in chk:
        r = chk["rejoin"]
        i, t1, within = int(r["vessel"]) - 1, float(r["t1"]), float(r["within"])
        P = X[:, :, :2]
        e = np.linalg.norm(P - np.asarray(ts["p0"])[:, None, :] - np.asarray(ts["pd"]), axis=2)
        s = hold_start(t, e[:, i] <= thr, t1, hold)
        v = None if s is None else s - t1
        res["rejoin"] = {"pass": v is not None and v <= within, "value": v, "target": f"<= {within} s after {t1} s"}
    return {"pass": all(c["pass"] for c in res.values()), "checks": res}


def _crit_value(crit: str, m: dict) -> float | None:
    if crit == "formation":
        return max(m["formation_rms_ss"][1:]) if len(m["formation_rms_ss"]) > 1 else None
    if crit == "pairs":
        return m["min_pair_distance"]
    if crit == "obstacles":
        return m["min_obstacle_distance"]
    return m["quantization_max_fraction"]


def _crit_target(crit: str, sc: Any) -> str:
    return {"formation": f"< {sc.metrics.conv_thresh}", "pairs": f">= {sc.apf.R_lo}",
            "obstacles": f">= {sc.apf.Ro_lo}", "quantized": "< 1e-9"}[crit]


# ------------------------------------------------------------------------------------------------
# running
# ------------------------------------------------------------------------------------------------

def _run_one(task: tuple[Any, str]) -> dict:
    """Worker: simulate one case in this process, write its run directory, return its metrics."""
    from .results import run_sim
    sc, out = task
    return run_sim(sc, Path(out), figures=False)


def _load_ts(run_dir: Path) -> dict:
    with np.load(run_dir / "timeseries.npz") as d:
        return {k: np.array(d[k]) for k in ("t", "X", "p0", "pd")}


def _row(name: str, sc: Any, m: dict, ev: dict | None, run_dir: str) -> dict:
    c = m.get("comms") or {}
    rec = [r["recovery_max"] for r in c.get("recovery", [])]
    lat = c.get("detection_latency_max") or {}
    lats = [v for v in lat.values() if v is not None]
    # a realtime case whose run was degraded (exit 5: a node stalled or too many missed deadlines, e.g.
    # on a busy machine) measured the machine, not the fault handling: its checks are shown, not judged
    degraded = ev is not None and m.get("run_code") == ExitCode.DEGRADED
    return {
        "name": name, "run_dir": run_dir,
        "min_pair": m["min_pair_distance"], "min_obstacle": m["min_obstacle_distance"],
        "follower_rms_max": max(m["formation_rms_ss"][1:]) if len(m["formation_rms_ss"]) > 1 else None,
        "rms_all_max": max(m["formation_rms_ss"]),
        "recovery": rec, "detection_latency_max": max(lats) if lats else None,
        "n_transitions": c.get("n_transitions"),
        "pass_criteria": m["pass"],
        "pass": None if ev is None or degraded else ev["pass"], "checks": None if ev is None else ev["checks"],
        **({"not_judged": f"realtime run degraded: {m['run_message']}"} if degraded else {}),
        "faults": [] if sc.comms is None else [list(f) for f in _fault_intervals(sc)],
        **({"run_code": m["run_code"], "run_message": m["run_message"]} if "run_code" in m else {}),
    }


def _fault_intervals(sc: Any) -> list[tuple[float, float, str]]:
    from usv_core.comms import LinkModel
    return LinkModel(sc.comms, n=sc.N, dt=sc.sim.dt_ctrl).fault_intervals()


class RunFailed(RuntimeError):
    """A distributed case's ``usvf run`` did not complete (its exit code and message)."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


def _failed_row(name: str, exc: RunFailed, run_dir: str) -> dict:
    """The row of a case whose distributed run failed: no figures, verdict FAIL (run)."""
    return {"name": name, "run_dir": run_dir, "min_pair": None, "min_obstacle": None, "follower_rms_max": None,
            "rms_all_max": None, "recovery": [], "detection_latency_max": None, "n_transitions": None,
            "pass_criteria": None, "pass": False, "faults": [], "run_code": exc.code, "run_message": str(exc),
            "checks": {"run": {"pass": False, "value": f"exit {exc.code}", "target": "(must be 0)"}}}


class _CaseProgress:
    """Progress of one distributed case on ``stream``: a line at every 10 % of its steps."""

    def __init__(self, label: str, stream: IO[str]) -> None:
        self.label, self.stream, self.decile = label, stream, -1

    def __call__(self, done: int, total: int, note: str = "") -> None:
        d = int(10 * done / total) if total else 10
        if d != self.decile:
            self.decile = d
            self.stream.write(f"  {self.label}: {10 * d:3d} % ({done}/{total})" + (f" [{note}]" if note else "") + "\n")
            self.stream.flush()


def _run_distributed(sc: Any, out: Path, *, mode: str, isolation: str, hosts: str, label: str,
                     stream: IO[str], step_timeout: float | None = None) -> dict:
    """One case as a real ``usvf run`` (usv_tools.orchestrator) on a domain of its own (the domain lock):
    its run directory (bag, metrics.json, timeseries.npz), its metrics plus ``run_code`` / ``run_message``."""
    # rclpy and the node stack are imported only here: `usvf faults --mode sim` does not need them
    from .orchestrator import EXIT_DEGRADED, EXIT_INTERRUPTED, EXIT_OK, Orchestrator
    net = None
    if hosts == "netns":
        net, problem = netns.hosts_for_run(sc, out, isolation=isolation, net_loss=None, mode=mode)
        if problem:
            raise OptionError(problem)
    orch = Orchestrator(sc, out, mode=mode, isolation=isolation, figures=False, hosts=net,
                        step_timeout=step_timeout, progress=_CaseProgress(label, stream), stream=stream)
    res = orch.run()
    if res.code == EXIT_INTERRUPTED:  # Ctrl-C / SIGTERM stops the campaign, not only this case
        raise KeyboardInterrupt(res.message)
    if res.code not in (EXIT_OK, EXIT_DEGRADED) or res.metrics is None:
        raise RunFailed(res.code, f"usvf run failed (exit {res.code}): {res.message}; logs in {out / 'logs'}")
    m = dict(res.metrics)
    m["run_code"], m["run_message"] = res.code, res.message
    return m


def check_options(mode: str, isolation: str, hosts: str, jobs: int) -> None:
    """The options of ``usvf faults`` (OptionError naming the option, exit 2), before anything runs."""
    if mode not in MODES:
        raise OptionError(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
    if isolation not in ISOLATIONS:
        raise OptionError(f"--isolation must be one of {', '.join(ISOLATIONS)}, got {isolation!r}")
    if hosts not in ("local", "netns"):
        raise OptionError(f"--hosts must be local or netns, got {hosts!r}")
    if not 1 <= jobs <= 64:
        raise OptionError(f"--jobs must be in 1..64, got {jobs}")
    if mode == "sim" and (hosts != "local" or isolation != "process"):
        raise OptionError("--hosts and --isolation need --mode lockstep or realtime (--mode sim runs in-process)")
    if hosts == "netns":
        if isolation == "single":
            raise OptionError("--hosts netns needs one process per host: --isolation vessel or process "
                              "(single puts the plant and every vessel in one process)")
        missing = netns.requirements_missing(need_nft=True)
        if missing:
            raise OptionError("--hosts netns needs " + "; ".join(missing))


def run_faults(scenario: str, out: Path, *, cases_file: Path | None = None, mode: str = "sim", jobs: int = 2,
               overrides: Sequence[str] = (), stream: IO[str] | None = None, isolation: str = "process",
               hosts: str = "local", step_timeout: float | None = None) -> list[dict]:
    """Run every case (and the ideal run), evaluate §16.4, write faults.md / .json / .html.

    ``mode`` sim: in-process batch simulations, ``jobs`` in parallel. lockstep / realtime: each case one
    after the other as a real distributed ``usvf run`` (``isolation``, ``hosts`` local or netns), each on
    its own DDS domain (usv_tools.domains); lockstep gives the sim results bit for bit. In realtime the
    ``rejoin_ideal`` reference is the batch simulation of the ideal run (deterministic), not the
    realtime ideal run (whose own timing noise would enter the check twice)."""
    stream = stream if stream is not None else sys.stderr
    check_options(mode, isolation, hosts, jobs)
    cases = load_cases(Path(cases_file) if cases_file else DEFAULT_CASES)
    scs = case_scenarios(scenario, cases, overrides)  # every problem before anything runs
    names = [IDEAL] + [c["name"] for c in cases]
    dirs = {n: out / "runs" / n for n in names}
    if mode != "sim":
        old = [str(dirs[n] / "bag") for n in names if (dirs[n] / "bag").exists()]
        if old:
            raise OptionError(f"--out: {old[0]} exists (a run never overwrites a bag): choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    metrics: dict[str, dict] = {}
    failed: dict[str, RunFailed] = {}  # distributed cases whose run failed: a failed row, the campaign goes on
    if mode == "sim":
        with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
            futs = {pool.submit(_run_one, (scs[n], str(dirs[n]))): n for n in names}
            for done, fut in enumerate(as_completed(futs), 1):
                n = futs[fut]
                metrics[n] = fut.result()
                stream.write(f"faults {done}/{len(names)}: {n} done ({metrics[n]['wall_time_s']:.1f} s)\n")
                stream.flush()
    else:
        for done, n in enumerate(names, 1):
            stream.write(f"faults {done}/{len(names)}: {n} ({mode}, {isolation}, {hosts}) ...\n")
            stream.flush()
            try:
                metrics[n] = _run_distributed(scs[n], dirs[n], mode=mode, isolation=isolation, hosts=hosts,
                                              label=n, stream=stream, step_timeout=step_timeout)
            except RunFailed as exc:
                if n == IDEAL:  # every case is judged against it
                    raise
                failed[n] = exc
                stream.write(f"faults {done}/{len(names)}: {n} FAILED: {exc}\n")
                continue
            stream.write(f"faults {done}/{len(names)}: {n} done ({metrics[n]['wall_time_s']:.1f} s"
                         + (f"; {metrics[n]['run_message']}" if metrics[n]["run_message"] else "") + ")\n")
            stream.flush()
    ideal_ts = _load_ts(dirs[IDEAL])
    ref_X = ideal_ts["X"]
    if mode == "realtime":
        from usv_sim.batch import simulate
        ref_X = simulate(scs[IDEAL]).X
    rows = [_row(IDEAL, scs[IDEAL], metrics[IDEAL], None, os.path.relpath(dirs[IDEAL], out))]
    plots: dict[str, str] = {}
    for c in cases:
        n = c["name"]
        if n in failed:
            rows.append(_failed_row(n, failed[n], os.path.relpath(dirs[n], out)))
            continue
        ts = _load_ts(dirs[n])
        ev = evaluate_case(c, scs[n], metrics[n], ts, ref_X)
        rows.append(_row(n, scs[n], metrics[n], ev, os.path.relpath(dirs[n], out)))
        plots[n] = plot_case(n, scs[n], ts, ideal_ts, rows[-1]["faults"], dirs[n] / "faults.png")
    how = "" if mode == "sim" else f" ({mode}, {isolation} isolation, {hosts} hosts)"
    write_text(out / "faults.json", json.dumps({"scenario": scs[IDEAL].name, "mode": mode, "isolation": isolation,
                                                "hosts": hosts, "cases": rows}, indent=2, allow_nan=False) + "\n")
    write_text(out / "faults.md", markdown(rows, scs[IDEAL].name, how))
    write_text(out / "faults.html", html_report(rows, plots, scs[IDEAL].name + how))
    return rows


# ------------------------------------------------------------------------------------------------
# reports
# ------------------------------------------------------------------------------------------------

def _fmt(x: Any, nd: int = 2) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, list):
        return ", ".join(_fmt(v, nd) for v in x) or "-"
    return f"{x:.{nd}f}"


def _verdict(r: dict) -> str:
    if r.get("not_judged"):
        return "NOT JUDGED (realtime run degraded)"
    if r["pass"] is None:
        return "(reference)"
    if r["pass"]:
        return "PASS"
    bad = [k for k, v in (r["checks"] or {}).items() if not v["pass"]]
    return "FAIL (" + ", ".join(bad) + ")"


def _check_text(r: dict) -> str:
    parts = []
    for k, v in (r["checks"] or {}).items():
        val = v["value"]
        parts.append(f"{k} {_fmt(val, 3) if isinstance(val, (int, float)) or val is None else val} {v['target']}")
    return "; ".join(parts)


def markdown(rows: Sequence[dict], name: str, how: str = "") -> str:
    """The campaign table (one row per case) as markdown (``how``: e.g. " (realtime, ...)" after the name)."""
    lines = [f"# Fault campaign (spec §16.4) on `{name}`{how}", "",
             "| case | min pair (m) | min obstacle (m) | max follower RMS (m) | recovery after t1 (s) | "
             "max detection latency (s) | checks | verdict |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['name']} | {_fmt(r['min_pair'])} | {_fmt(r['min_obstacle'])} | "
                     f"{_fmt(r['follower_rms_max'], 3)} | {_fmt(r['recovery'], 1)} | {_fmt(r['detection_latency_max'], 3)} | "
                     f"{_check_text(r)} | {_verdict(r)} |")
    cs = [r for r in rows if r["pass"] is not None]
    nj = [r["name"] for r in rows if r.get("not_judged")]
    pairs = [r["min_pair"] for r in cs if r["min_pair"] is not None]
    obst = [r["min_obstacle"] for r in cs if r["min_obstacle"] is not None]
    lines += ["", f"Over all cases: min pair {_fmt(min(pairs) if pairs else None)} m, min obstacle "
              f"{_fmt(min(obst) if obst else None)} m; "
              f"{sum(1 for r in cs if r['pass'])}/{len(cs)} cases pass"
              + (f"; not judged (realtime run degraded): {', '.join(nj)}." if nj else ".")]
    return "\n".join(lines) + "\n"


def plot_case(name: str, sc: Any, ts: dict, ideal: dict, faults: list, path: Path) -> str:
    """Error norms, min pair and obstacle distance vs time (ideal run dashed), fault intervals shaded: PNG, base64."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 3.4))
    for run, style in ((ideal, ":"), (ts, "-")):
        t = run["t"][:len(run["X"])]  # each run on its own time axis (an incomplete record is shorter)
        P = run["X"][:, :, :2]
        e = np.linalg.norm(P - run["p0"][:, None, :] - run["pd"], axis=2)
        for i in range(e.shape[1]):
            ax[0].plot(t[::10], e[::10, i], style, lw=0.9, color=f"C{i}",
                       label=f"USV{i + 1}" if style == "-" else None)
        N = P.shape[1]
        dmin = np.full(len(t), np.inf)
        for i in range(N):
            for j in range(i + 1, N):
                dmin = np.minimum(dmin, np.linalg.norm(P[:, i] - P[:, j], axis=1))
        ax[1].plot(t[::10], dmin[::10], style, color="k", lw=0.9, label="min pair" if style == "-" else None)
        if sc.obstacles:
            ob = np.asarray(sc.obstacles, float)
            do = np.linalg.norm(P[:, :, None, :] - ob[None, None, :, :], axis=3).min(axis=(1, 2))
            ax[1].plot(t[::10], do[::10], style, color="C3", lw=0.9, label="min obstacle" if style == "-" else None)
    for a in ax:
        for t0, t1, _ in faults:
            a.axvspan(t0, t1, color="orange", alpha=0.25)
        a.set_xlabel("t (s)")
        a.grid(alpha=0.3)
    ax[0].set_ylabel("||e_i|| (m)")
    ax[0].set_yscale("log")
    ax[0].axhline(sc.metrics.conv_thresh, color="gray", lw=0.7)
    ax[1].axhline(sc.apf.R_lo, color="k", lw=0.7, ls="--")
    ax[1].axhline(sc.apf.Ro_lo, color="C3", lw=0.7, ls="--")
    ax[1].set_ylabel("distance (m)")
    ax[1].set_ylim(0, 30)
    ax[0].legend(fontsize=7, ncol=2)
    ax[1].legend(fontsize=7)
    fig.suptitle(f"{name} (dotted: ideal links; shaded: faults)", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    data = buf.getvalue()
    path.write_bytes(data)
    return base64.b64encode(data).decode("ascii")


def html_report(rows: Sequence[dict], plots: dict[str, str], name: str) -> str:
    """A self-contained page: the table and one plot per case (PNG as data URIs)."""
    e = html.escape
    head = ("<tr><th>case</th><th>min pair (m)</th><th>min obstacle (m)</th><th>max follower RMS (m)</th>"
            "<th>recovery after t1 (s)</th><th>max detection latency (s)</th><th>checks</th><th>verdict</th></tr>")
    body = []
    for r in rows:
        v = _verdict(r)
        color = "#cfc" if v == "PASS" else ("#fcc" if v.startswith("FAIL") else "#eee")
        body.append(f"<tr style='background:{color}'><td><a href='#{e(r['name'])}'>{e(r['name'])}</a></td>"
                    f"<td>{_fmt(r['min_pair'])}</td><td>{_fmt(r['min_obstacle'])}</td>"
                    f"<td>{_fmt(r['follower_rms_max'], 3)}</td><td>{_fmt(r['recovery'], 1)}</td>"
                    f"<td>{_fmt(r['detection_latency_max'], 3)}</td><td>{e(_check_text(r))}</td><td>{e(v)}</td></tr>")
    figs = "".join(f"<h3 id='{e(n)}'>{e(n)}</h3><img alt='{e(n)}' src='data:image/png;base64,{b}'>"
                   for n, b in plots.items())
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>faults: {e(name)}</title>"
            "<style>body{font-family:sans-serif;margin:1em}table{border-collapse:collapse}"
            "td,th{border:1px solid #999;padding:3px 6px;font-size:13px}</style></head><body>"
            f"<h1>Fault campaign (spec §16.4) on {e(name)}</h1><table>{head}{''.join(body)}</table>{figs}"
            "</body></html>\n")
