"""The escape cases of spec §15 (``apf.escape``), run in-process with escape "none" and "vortex".

Each case is a shipped scenario plus overrides (``--set`` syntax); the geometry follows spec
§11.2/§13.4: O1 lies on the leader's path at t = 40 s, O3 on USV4's lane at t = 100 s, both 1 m to
the right of the nominal track in ``default``; "lateral offset" is along the path's left normal.

Run: ``python -m usv_tools.escape_cases --out DIR [--jobs 2]`` writes ``escape.json``, ``escape.md``
and one run directory per case and mode (metrics.json, timeseries.npz, scenario.yaml); a run whose
metrics.json exists is read, not repeated (resume after an interruption).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Sequence

from usv_core.atomic import write_text
from usv_core.scenario import load_scenario

from .results import run_sim

#: Path p_0(t) = [t, 1.12 t − 2.61] of ``default``: unit course and left normal.
_SPEED = math.hypot(1.0, 1.12)
T_HAT = (1.0 / _SPEED, 1.12 / _SPEED)
N_HAT = (-1.12 / _SPEED, 1.0 / _SPEED)
#: The shipped obstacles of ``default`` (O1, O2, O3).
O1 = (40.75, 41.52)
O2 = (69.25, 64.96)
O3 = (79.48, 108.72)
CURRENTS = (30.0, 120.0, 210.0, 300.0)
#: §13.4: lateral offsets of O1 across the leader's path (baseline −1 m).
OFFSETS = (-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0)
MODES = ("none", "vortex")


def _shift(p: tuple[float, float], lateral: float) -> tuple[float, float]:
    """p moved by `lateral` metres along the path's left normal."""
    return (round(p[0] + lateral * N_HAT[0], 4), round(p[1] + lateral * N_HAT[1], 4))


def _obstacles(*obs: tuple[float, float]) -> str:
    return "obstacles=[" + ", ".join(f"[{x}, {y}]" for x, y in obs) + "]"


@dataclass(frozen=True, kw_only=True, slots=True)
class Case:
    """One run of the §15 table: a group, a shipped scenario, its overrides."""

    group: str
    name: str
    scenario: str
    overrides: tuple[str, ...]


def cases() -> list[Case]:
    """Every case of the §15 table (each is run with both escape modes)."""
    out = [Case(group="default", name="default", scenario="default", overrides=())]
    o1_path = _shift(O1, 1.0)  # O1 exactly on the leader's path (the baseline is 1 m to the right)
    for off in OFFSETS:
        for cur in CURRENTS:
            out.append(Case(group="sweep", name=f"O1 {off:+.1f} m, current {cur:.0f} deg", scenario="default",
                            overrides=(_obstacles(_shift(o1_path, off), O2, O3), f"current.phi_c_deg={cur}")))
    course = round(math.degrees(math.atan2(1.12, 1.0)), 2)
    out.append(Case(group="centred", name=f"O1 centred, current along the track ({course} deg)", scenario="default",
                    overrides=(_obstacles(o1_path, O2, O3), f"current.phi_c_deg={course}")))
    out.append(Case(group="centred", name="O1 centred, no current", scenario="default",
                    overrides=(_obstacles(o1_path, O2, O3), "current.u_c=0.0")))
    for cur in CURRENTS:
        out.append(Case(group="gap", name=f"gap +-4.5 m, current {cur:.0f} deg", scenario="default",
                        overrides=(_obstacles(_shift(o1_path, 4.5), _shift(o1_path, -4.5), O2, O3),
                                   f"current.phi_c_deg={cur}")))
    for cur in CURRENTS:
        out.append(Case(group="O3 lane", name=f"O3 centred on USV4's lane, current {cur:.0f} deg", scenario="default",
                        overrides=(_obstacles(O1, O2, _shift(O3, 1.0)), f"current.phi_c_deg={cur}")))
    out.append(Case(group="head-on", name="two vessels head-on (headon)", scenario="headon", overrides=()))
    # §15 known failures (shown, not fixed): a gap whose safety circles touch (±3 m) or overlap (±2.5 m) is
    # squeezed through; a follower (USV3) dragged by the leader's starboard detour round a centred O1 towards
    # an obstacle 3.5 m to starboard of its own lane (where its slot is at t = 48 s)
    for g in (3.0, 2.5):
        out.append(Case(group="known failures", name=f"closed gap +-{g} m, current 30 deg", scenario="default",
                        overrides=(_obstacles(_shift(o1_path, g), _shift(o1_path, -g), O2, O3),)))
    lane3 = (48.0, 1.12 * 48.0 - 2.61 - 10.5)  # p_0(48 s) + USV3's base offset (0, −10.5)
    out.append(Case(group="known failures", name="USV3 dragged: O1 centred, obstacle 3.5 m starboard of USV3's lane, "
                    "no current", scenario="default",
                    overrides=(_obstacles(o1_path, _shift(lane3, -3.5), O2, O3), "current.u_c=0.0")))
    # §17 moving contacts: one ship at 2 m/s on a collision course with the leader at t = 55 s
    out.append(Case(group="moving", name="ship crossing from starboard at 2 m/s (crossing)", scenario="crossing",
                    overrides=()))
    out.append(Case(group="moving", name="ship meeting the leader head-on at 2 m/s (meeting)", scenario="meeting",
                    overrides=()))
    return out


def _slug(text: str) -> str:
    """A directory name for a case (signs kept: "+2.0" and "-2.0" must not share a directory)."""
    text = text.replace("+", "p").replace("-", "m")
    return "".join(c if c.isalnum() else "_" for c in text).strip("_").lower()


def _run_one(args: tuple[str, tuple[str, ...], str]) -> dict:
    """Worker: simulate one case in one mode (or read its metrics.json if that run is complete); its metrics."""
    scenario, overrides, out = args
    done = Path(out) / "metrics.json"
    if done.is_file():
        m = json.loads(done.read_text())
    else:
        sc = load_scenario(scenario, overrides)
        m = run_sim(sc, Path(out), figures=False)
    return {"pass_all": bool(m["pass_all"]), "pass": m["pass"], "formation_rms_ss": m["formation_rms_ss"],
            "min_pair_distance": m["min_pair_distance"], "min_obstacle_distance": m["min_obstacle_distance"],
            "min_obstacle_vessel": m.get("min_obstacle_vessel"), "min_obstacle_time": m.get("min_obstacle_time"),
            "min_pair": m.get("min_pair"), "min_pair_time": m.get("min_pair_time")}


def run_cases(out: Path, *, jobs: int = 2, selection: Sequence[Case] | None = None,
              stream: IO[str] | None = None) -> list[dict]:
    """Run every case in both modes (``jobs`` processes); write escape.json and escape.md; return the rows."""
    stream = stream if stream is not None else sys.stderr
    todo = list(selection if selection is not None else cases())
    order = {g: n for n, g in enumerate(("default", "centred", "gap", "O3 lane", "head-on", "known failures", "moving",
                                         "sweep"))}
    tasks = []
    for c in todo:
        for mode in MODES:
            tasks.append((c, mode, (c.scenario, c.overrides + (f"apf.escape={mode}",),
                                    str(out / "runs" / _slug(f"{c.group}_{c.name}_{mode}")))))
    results: dict[tuple[str, str], dict] = {}
    out.mkdir(parents=True, exist_ok=True)
    # the single cases first, then the sweep with the vortex, then the sweep without
    tasks.sort(key=lambda t: (order.get(t[0].group, len(order)), t[0].group == "sweep" and t[1] == "none"))
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        futs = {pool.submit(_run_one, t[2]): t for t in tasks}
        for n, fut in enumerate(as_completed(futs), 1):
            c, mode, args = futs[fut]
            res = fut.result()
            res["run_dir"] = str(Path(args[2]).relative_to(out))
            results[(c.name, mode)] = res
            stream.write(f"escape case {n}/{len(tasks)}: {c.name} [{mode}] pass={res['pass_all']}\n")
            stream.flush()
    rows = [{"group": c.group, "name": c.name, "scenario": c.scenario, "overrides": list(c.overrides),
             **{mode: results[(c.name, mode)] for mode in MODES}} for c in todo]
    write_text(out / "escape.json", json.dumps(rows, indent=2, allow_nan=False))
    write_text(out / "escape.md", markdown(rows))
    return rows


def _f(x: float | None, nd: int = 2) -> str:
    return "n/a" if x is None else f"{x:.{nd}f}"


def summary(rows: Sequence[dict]) -> list[dict]:
    """Per group and mode: passes, worst obstacle and pair distances, worst follower RMS."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["group"], []).append(r)
    out = []
    for g, rs in groups.items():
        line: dict = {"group": g, "runs": len(rs)}
        for mode in MODES:
            ms = [r[mode] for r in rs]
            obst = [m["min_obstacle_distance"] for m in ms if m["min_obstacle_distance"] is not None]
            line[mode] = {
                "passes": sum(m["pass_all"] for m in ms),
                "worst_obstacle": min(obst) if obst else None,
                "worst_pair": min(m["min_pair_distance"] for m in ms),
                "worst_follower_rms": max(max(m["formation_rms_ss"][1:] or m["formation_rms_ss"]) for m in ms),
            }
        out.append(line)
    return out


def markdown(rows: Sequence[dict]) -> str:
    """Summary per group, then every run."""
    lines = ["| group | runs | passes none / vortex | worst obstacle (m) none / vortex | "
             "worst pair (m) none / vortex | worst follower RMS (m) none / vortex |", "|---|---|---|---|---|---|"]
    for s in summary(rows):
        n, v = s["none"], s["vortex"]
        lines.append(f"| {s['group']} | {s['runs']} | {n['passes']} / {v['passes']} | {_f(n['worst_obstacle'])} / "
                     f"{_f(v['worst_obstacle'])} | {_f(n['worst_pair'])} / {_f(v['worst_pair'])} | "
                     f"{_f(n['worst_follower_rms'])} / {_f(v['worst_follower_rms'])} |")
    lines += ["", "| case | none: pass, RMS per vessel (m), min obstacle, min pair | vortex: pass, RMS per vessel (m), "
              "min obstacle, min pair |", "|---|---|---|"]
    for r in rows:
        cells = []
        for mode in MODES:
            m = r[mode]
            rms = "/".join(f"{x:.3f}" for x in m["formation_rms_ss"])
            cells.append(f"{'pass' if m['pass_all'] else 'FAIL'}, {rms}, {_f(m['min_obstacle_distance'])}, "
                         f"{_f(m['min_pair_distance'], 3)}")
        lines.append(f"| {r['name']} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines) + "\n"


def paths_figure(runs: Sequence[tuple[str, Path]], out_png: Path, *, title: str) -> None:
    """Paths of every vessel (and the obstacles' Ro_lo/Ro_hi circles) side by side, one panel per (label, run dir).

    With escape "vortex" the latched σ of each obstacle is marked where it was first set (↻ = +1,
    starboard turn; ↺ = −1, port turn), at the vessel that set it. A moving contact (§17) is drawn
    with its track (dash-dot), its circles at the moment of the closest approach to any vessel.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Circle


    fig, axes = plt.subplots(1, len(runs), figsize=(6.0 * len(runs), 5.6), squeeze=False)
    for ax, (label, run) in zip(axes[0], runs):
        d = np.load(run / "timeseries.npz")
        sc = load_scenario(run / "scenario.yaml")
        X = d["X"]
        for i in range(X.shape[1]):
            ax.plot(X[:, i, 0], X[:, i, 1], lw=1.2, label=f"USV{i + 1}")
        ax.plot(d["p0"][:, 0], d["p0"][:, 1], "k:", lw=0.8, label="p_0(t)")
        vel = sc.obstacle_velocities()
        for b, (ox, oy) in enumerate(sc.obstacles):
            if vel[b] != (0.0, 0.0):  # §17 moving contact: its track, drawn where it came closest
                t = d["t"]
                tr = np.array([ox, oy]) + t[:, None] * np.array(vel[b])
                ax.plot(tr[:, 0], tr[:, 1], "-.", color="0.3", lw=0.9)
                kc = int(np.argmin(np.linalg.norm(X[:, :, :2] - tr[:, None, :], axis=2).min(axis=1)))
                ox, oy = float(tr[kc, 0]), float(tr[kc, 1])
                ax.annotate(f"t={t[kc]:.1f} s", (ox, oy), textcoords="offset points", xytext=(8, -10), fontsize=7)
                ax.annotate("", xy=(ox + 5.0 * vel[b][0], oy + 5.0 * vel[b][1]), xytext=(ox, oy),
                            arrowprops={"arrowstyle": "->", "color": "0.2"})
            ax.add_patch(Circle((ox, oy), sc.apf.Ro_lo, color="0.3", alpha=0.6))
            ax.add_patch(Circle((ox, oy), sc.apf.Ro_hi, fill=False, ls="--", color="0.5", lw=0.7))
            try:  # escape "none" stores no latch (an empty object entry, not loadable without pickle)
                sig = d["sigma"] if "sigma" in d.files else None
            except ValueError:
                sig = None
            if sig is not None and sig.ndim == 3:
                s = sig[:, :, b]
                for i in range(s.shape[1]):
                    nz = np.flatnonzero(s[:, i])
                    if nz.size:
                        k = int(nz[0])
                        ax.annotate("↻" if s[k, i] > 0 else "↺", (X[k, i, 0], X[k, i, 1]), fontsize=13,
                                    ha="center", va="center", color=f"C{i}")
        m = json.loads((run / "metrics.json").read_text())
        obst = m["min_obstacle_distance"]
        ax.set_title(f"{label}: {'pass' if m['pass_all'] else 'FAIL'}, min pair {m['min_pair_distance']:.2f} m"
                     + ("" if obst is None else f", min obstacle {obst:.2f} m"), fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="upper left")
    fig.suptitle(title)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: run the §15 cases (optionally one group) and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--group", action="append",
                    help="only these groups (default, sweep, centred, gap, 'O3 lane', head-on, 'known failures', moving)")
    args = ap.parse_args(argv)
    sel = [c for c in cases() if not args.group or c.group in args.group]
    rows = run_cases(Path(args.out), jobs=args.jobs, selection=sel)
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
