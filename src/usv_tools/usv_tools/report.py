"""Self-contained HTML pages: the ``usvf analyze`` report and the helpers ``usvf compare`` shares.

A page opens from disk with no network: one file, inline CSS, images as ``data:image/png;base64``
URIs, system fonts only, no JavaScript. Written atomically (:func:`usv_core.atomic.write_text`).
"""

from __future__ import annotations

import base64
import html
import math
import time
from pathlib import Path
from typing import Any, Iterable, Sequence

from usv_core.atomic import write_text

CSS = """
:root { --fg: #1b1f24; --muted: #57606a; --line: #d0d7de; --bg-alt: #f6f8fa;
        --pass: #1a7f37; --pass-bg: #dafbe1; --fail: #cf222e; --fail-bg: #ffebe9;
        --warn-bg: #fff8c5; --warn-line: #d4a72c; --best-bg: #ddf4ff; }
* { box-sizing: border-box; }
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", Arial, sans-serif;
       color: var(--fg); margin: 0 auto; padding: 1.2rem 1.6rem 3rem; max-width: 1180px;
       line-height: 1.45; font-size: 15px; background: #fff; }
h1 { font-size: 1.55rem; margin: 0.2rem 0 0.3rem; }
h2 { font-size: 1.2rem; margin: 2rem 0 0.6rem; padding-bottom: 0.25rem; border-bottom: 1px solid var(--line); }
h3 { font-size: 1.02rem; margin: 1.2rem 0 0.4rem; }
p.sub { color: var(--muted); margin: 0 0 0.8rem; font-size: 0.92rem; word-break: break-all; }
table { border-collapse: collapse; margin: 0.4rem 0 0.8rem; font-size: 0.9rem; }
th, td { border: 1px solid var(--line); padding: 0.28rem 0.6rem; vertical-align: top; }
th { background: var(--bg-alt); text-align: left; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tbody tr:nth-child(even) td { background: #fbfcfd; }
.scroll { overflow-x: auto; max-width: 100%; }
.badge { display: inline-block; padding: 0.1rem 0.55rem; border-radius: 1rem; font-weight: 700;
         font-size: 0.85rem; letter-spacing: 0.02em; }
.badge.pass { color: var(--pass); background: var(--pass-bg); border: 1px solid var(--pass); }
.badge.fail { color: var(--fail); background: var(--fail-bg); border: 1px solid var(--fail); }
.badge.na { color: var(--muted); background: var(--bg-alt); border: 1px solid var(--line); }
.verdict { font-size: 1.05rem; margin: 0.3rem 0 0.6rem; }
.notice { border: 1px solid var(--warn-line); background: var(--warn-bg); border-radius: 6px;
          padding: 0.7rem 1rem; margin: 0.8rem 0 1rem; }
.notice.severe { border-color: var(--fail); background: var(--fail-bg); }
.notice h2 { border: 0; margin: 0 0 0.3rem; padding: 0; font-size: 1.08rem; }
.notice ul { margin: 0.3rem 0 0; padding-left: 1.3rem; }
.grid { display: grid; grid-template-columns: repeat(auto-fit, minmax(330px, 1fr)); gap: 0 1.6rem; }
.kv th { width: 14rem; }
figure { margin: 1rem 0 1.6rem; }
figure img { display: block; max-width: 100%; height: auto; border: 1px solid var(--line); }
figcaption { color: var(--muted); font-size: 0.88rem; margin-top: 0.3rem; }
code { font-family: ui-monospace, "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 0.86em;
       background: var(--bg-alt); padding: 0 0.2rem; border-radius: 3px; }
td.best { background: var(--best-bg) !important; font-weight: 700; }
table.compare th.run { min-width: 7rem; }
td.unit { white-space: nowrap; color: var(--muted); }
table.compare td.metric, table.compare th.metric { position: sticky; left: 0; background: #fff; z-index: 1;
  white-space: nowrap; box-shadow: 1px 0 0 var(--line); }
body.wide { max-width: none; }
table.compare tbody tr:nth-child(even) td.metric { background: #fbfcfd; }
.muted { color: var(--muted); }
footer { color: var(--muted); font-size: 0.82rem; margin-top: 2.5rem; border-top: 1px solid var(--line);
         padding-top: 0.5rem; }
"""


# ---- building blocks ----------------------------------------------------------------------------
def esc(x: Any) -> str:
    """HTML-escaped text of a value."""
    return html.escape(str(x), quote=True)


def fmt(x: Any, *, digits: int = 4, none: str = "—") -> str:
    """A number for a table: 4 significant digits, integers as such, None as a dash."""
    if x is None:
        return none
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            return str(x)
        if x == 0:
            return "0"
        if 1e-3 <= abs(x) < 1e6:
            return f"{x:.{digits}g}"
        return f"{x:.{max(digits - 1, 1)}e}"
    return str(x)


def badge(ok: bool | None, *, yes: str = "PASS", no: str = "FAIL", na: str = "n/a") -> str:
    """A PASS/FAIL pill."""
    if ok is None:
        return f'<span class="badge na">{esc(na)}</span>'
    return f'<span class="badge {"pass" if ok else "fail"}">{esc(yes if ok else no)}</span>'


def data_uri(png: Path | bytes) -> str:
    """``data:image/png;base64,...`` of a PNG file or its bytes."""
    data = png if isinstance(png, bytes) else Path(png).read_bytes()
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def figure(png: Path | bytes, *, alt: str, caption: str = "") -> str:
    """An embedded figure with a caption."""
    cap = f"<figcaption>{esc(caption)}</figcaption>" if caption else ""
    return f'<figure><img src="{data_uri(png)}" alt="{esc(alt)}">{cap}</figure>'


def table(headers: Sequence[str] | None, rows: Iterable[Sequence[Any]], *, id: str | None = None,
          cls: str | None = None, raw: bool = True) -> str:
    """A table (no header row when ``headers`` is None); cells are HTML (already escaped) when
    ``raw``, else escaped here. A cell may be a ``(html, css_class)`` pair.
    """
    attrs = (f' id="{esc(id)}"' if id else "") + (f' class="{esc(cls)}"' if cls else "")
    head = "".join(f"<th>{h if raw else esc(h)}</th>" for h in headers or ())
    body = []
    for r in rows:
        cells = []
        for c in r:
            if isinstance(c, tuple):
                text, klass = c
                cells.append(f'<td class="{esc(klass)}">{text if raw else esc(text)}</td>')
            else:
                cells.append(f"<td>{c if raw else esc(c)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    thead = f"<thead><tr>{head}</tr></thead>" if headers is not None else ""
    return f"<table{attrs}>{thead}<tbody>{''.join(body)}</tbody></table>"


def num(x: Any, **kw: Any) -> tuple[str, str]:
    """A right-aligned number cell."""
    return esc(fmt(x, **kw)), "num"


def page(title: str, body: str, *, wide: bool = False) -> str:
    """A complete HTML5 document: inline CSS, no scripts, no external resources (``wide``: full window width)."""
    body_cls = ' class="wide"' if wide else ""
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; "
            "img-src data:; style-src 'unsafe-inline'\">"
            f"<title>{esc(title)}</title><style>{CSS}</style></head>\n<body{body_cls}>\n{body}\n"
            f"<footer>generated by usv-formation <code>usvf</code> on "
            f"{time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}</footer>\n</body></html>\n")


# ---- the analyze report -------------------------------------------------------------------------
#: (file name, caption) of the figures of usv_tools.figures, in report order.
FIGURE_CAPTIONS: dict[str, str] = {
    "fig2_paths.png": "Paths, virtual leader, obstacles and formation snapshots with the communication graph.",
    "formation_error.png": "Formation error norm ‖e_i‖ per vessel (log scale; shaded: steady-state window).",
    "fig3_lateral_error.png": "Cross-track component of e_i (whole run and steady-state window).",
    "fig4_longitudinal_error.png": "Along-track component of e_i (whole run and steady-state window).",
    "pair_distances.png": "Inter-vessel distances with the collision bound R_lo and influence bound R_hi.",
    "obstacle_distances.png": "Distance of each vessel to its nearest obstacle with R_o,lo and R_o,hi.",
    "fig5_surge_force.png": "Applied (quantized) surge force per vessel.",
    "fig6_yaw_moment.png": "Applied (quantized) yaw moment per vessel.",
    "speeds.png": "Surge speed u and the filtered command u_dc per vessel.",
}


def _loss_notice(summary: Any, metrics: dict) -> str:
    """The notice of an incomplete bag (empty for an intact one)."""
    if summary.intact:
        return ""
    items = []
    rec, exp = summary.steps_recovered, summary.steps_expected
    severe = bool(summary.truncated or summary.lost)
    if summary.truncated:
        pct = 100.0 * rec / exp if exp else 0.0
        items.append(f"<b>{rec} of {exp} control steps recovered ({pct:.1f} %)</b>: the metrics, "
                     f"pass/fail verdicts and figures below cover t = 0 … {esc(fmt(metrics.get('T')))} s "
                     f"only ({exp - rec} steps lost)")
    else:
        items.append(f"all {rec} of {exp} control steps are complete")
    for loss in summary.lost:
        items.append(f"<code>{esc(loss.file.name)}</code>: {loss.bytes_unread} bytes unreadable from offset "
                     f"{loss.offset} ({esc(loss.reason)}); {loss.messages_recovered} messages recovered "
                     "from a torn chunk")
    if not summary.has_metadata:
        items.append("no <code>metadata.yaml</code>: the .mcap files were read directly "
                     "(the recorder did not close the bag)")
    if not summary.done:
        items.append("no DONE event from the plant: the run did not end normally")
    lost_topics = [t for t in summary.topics if t.recorded is not None and t.readable is not None
                   and t.readable < t.recorded]
    if lost_topics:
        n = sum(t.recorded - t.readable for t in lost_topics)
        items.append(f"{n} messages listed in metadata.yaml are missing from the data "
                     f"({len(lost_topics)} topics)")
    readable = sum(t.readable for t in summary.topics if t.readable is not None)
    if any(t.readable is not None for t in summary.topics):
        items.append(f"{readable} messages readable in total")
    title = "Incomplete bag" if severe else "Bag not closed normally"
    return (f'<div class="notice{" severe" if severe else ""}" id="bag-notice"><h2>{title}</h2><ul>'
            + "".join(f"<li>{i}</li>" for i in items) + "</ul></div>")


def _limit(v: float | None, unit: str) -> str:
    return "none" if v is None else f"{fmt(float(v))} {unit}"


def _scenario_section(sc: Any, metrics: dict, summary: Any) -> str:
    N = sc.N
    rec_T = metrics.get("T")
    kv = [
        ("name", esc(sc.name)),
        ("vessels N", str(N)),
        ("duration T", f"{fmt(float(sc.sim.T))} s (scenario); {fmt(rec_T)} s recorded"),
        ("control step dt", f"{fmt(float(sc.sim.dt_ctrl))} s (K = {sc.sim.K} steps; plant RK4 step "
                            f"{fmt(float(sc.sim.dt_plant))} s, {sc.sim.n_sub} sub-steps)"),
        ("steps in the record", f"{summary.steps_recovered} of {summary.steps_expected}"),
        ("reference", f"v = ({fmt(float(sc.reference.vx))}, {fmt(float(sc.reference.vy))}) m/s"),
        ("current", f"{fmt(float(sc.current.u_c))} m/s towards {fmt(float(sc.current.phi_c_deg))}°"
                    f" ({'known' if sc.current.known else 'unknown'} to the guidance)"),
        ("quantization steps", f"o_u = {fmt(float(sc.quant.o_u))} N, o_r = {fmt(float(sc.quant.o_r))} N m"),
        ("actuator limits", f"τ_u: {_limit(sc.control.tau_u_max, 'N')}, τ_r: {_limit(sc.control.tau_r_max, 'N m')}"),
        ("safety bounds", f"R_lo = {fmt(float(sc.apf.R_lo))} m, R_hi = {fmt(float(sc.apf.R_hi))} m, "
                          f"R_o,lo = {fmt(float(sc.apf.Ro_lo))} m, R_o,hi = {fmt(float(sc.apf.Ro_hi))} m"),
        ("metrics window", f"last {fmt(float(sc.metrics.ss_window))} s "
                           f"[{fmt(metrics['window'][0])}, {fmt(metrics['window'][1])}] s; convergence "
                           f"‖e‖ ≤ {fmt(float(sc.metrics.conv_thresh))} m held {fmt(float(sc.metrics.conv_hold))} s"),
    ]
    kv_html = table(None, ([f"<b>{esc(k)}</b>", v] for k, v in kv), cls="kv", id="scenario-summary")
    if sc.obstacles and sc.moving:  # §17: the positions at t = 0 and the velocities
        obs = table(["obstacle", "x (m)", "y (m)", "v<sub>x</sub> (m/s)", "v<sub>y</sub> (m/s)"],
                    ([f"O{b + 1}", num(float(o[0])), num(float(o[1])), num(float(v[0])), num(float(v[1]))]
                     for b, (o, v) in enumerate(zip(sc.obstacles, sc.obstacle_velocities()))),
                    id="obstacles")
    elif sc.obstacles:
        obs = table(["obstacle", "x (m)", "y (m)"],
                    ([f"O{b + 1}", num(float(o[0])), num(float(o[1]))] for b, o in enumerate(sc.obstacles)),
                    id="obstacles")
    else:
        obs = '<p class="muted">no obstacles</p>'
    A = sc.graph.A
    graph = table(["i \\ j"] + [f"USV{j + 1}" for j in range(N)] + ["a<sub>i0</sub> (leader)"],
                  ([f"<b>USV{i + 1}</b>"] + [num(float(a)) if a else ("·", "num muted") for a in A[i]]
                   + [num(float(sc.graph.a0[i])) if sc.graph.a0[i] else ("·", "num muted")]
                   for i in range(N)), id="graph")
    return (f'<h2 id="scenario">Scenario</h2><div class="grid"><div>{kv_html}</div><div>'
            f'<h3>Obstacles ({len(sc.obstacles)})</h3>{obs}'
            f'<h3>Communication graph</h3><p class="muted" style="margin:0">row i: whom vessel i listens to '
            f'(a<sub>ij</sub>); last column: weight on the virtual leader</p>{graph}</div></div>')


def pass_fail_rows(metrics: dict) -> list[tuple[str, str, str, str, bool | None]]:
    """(criterion, measured, bound, detail, ok) of each pass criterion and the overall verdict."""
    p = metrics["pass"]
    rms = metrics["formation_rms_ss"]
    worst = max(range(1, len(rms)), key=lambda i: rms[i] if rms[i] is not None else math.inf, default=None)
    rows = [("formation", f"max follower RMS ‖e‖ = {fmt(metrics.get('formation_rms_ss_max_follower'))} m",
             f"< {fmt(metrics['conv_thresh'])} m",
             f"steady-state window, worst USV{worst + 1}" if worst is not None else "no followers",
             p["formation"])]
    if metrics.get("min_pair_distance") is not None:
        mp = metrics["min_pair"]
        rows.append(("pairs", f"min pair distance = {fmt(metrics['min_pair_distance'])} m",
                     f"≥ R_lo = {fmt(metrics['R_lo'])} m",
                     f"USV{mp[0]}–USV{mp[1]} at t = {fmt(metrics['min_pair_time'])} s", p["pairs"]))
    else:
        rows.append(("pairs", "fewer than two vessels", "—", "", p["pairs"]))
    if metrics.get("min_obstacle_distance") is not None:
        rows.append(("obstacles", f"min obstacle distance = {fmt(metrics['min_obstacle_distance'])} m",
                     f"≥ R_o,lo = {fmt(metrics['Ro_lo'])} m",
                     f"USV{metrics['min_obstacle_vessel']} to O{metrics['min_obstacle_index']} at "
                     f"t = {fmt(metrics['min_obstacle_time'])} s", p["obstacles"]))
    else:
        rows.append(("obstacles", "no obstacles", "—", "", p["obstacles"]))
    rows.append(("quantized", f"max grid fraction = {fmt(metrics['quantization_max_fraction'])}, "
                              f"max |Q − τ| (unsaturated) = {fmt(metrics['quantization_max_error_unsat'])}",
                 "< 1e-9 and ≤ o/2", "applied inputs on the grid n·o; error within half a step",
                 p["quantized"]))
    rows.append(("all", "", "", "every criterion above", metrics["pass_all"]))
    return rows


def _pass_fail_section(metrics: dict) -> str:
    rows = pass_fail_rows(metrics)
    body = table(["criterion", "measured", "bound", "detail", "result"],
                 ([f"<b>{esc(c)}</b>", esc(m), esc(b), esc(d), badge(ok)] for c, m, b, d, ok in rows),
                 id="pass-fail")
    return f'<h2 id="criteria">Pass / fail</h2>{body}'


#: (metrics key, label, unit) of the rows of the per-vessel table.
PER_VESSEL: tuple[tuple[str, str, str], ...] = (
    ("formation_rms_ss", "RMS ‖e_i‖ (window)", "m"),
    ("formation_max_ss", "max ‖e_i‖ (window)", "m"),
    ("formation_along_ss", "mean along-track e (window)", "m"),
    ("formation_cross_ss", "mean cross-track e (window)", "m"),
    ("formation_rms_ss_rel_leader", "RMS error relative to USV1 (window)", "m"),
    ("t_first_entry", "first time ‖e_i‖ ≤ threshold", "s"),
    ("t_conv", "convergence time t_conv", "s"),
    ("obstacle_min_per_vessel", "min obstacle distance", "m"),
    ("rms_Q_u", "RMS surge force Q(τ_u)", "N"),
    ("rms_Q_r", "RMS yaw moment Q(τ_r)", "N m"),
    ("max_Q_u", "max |Q(τ_u)|", "N"),
    ("max_Q_r", "max |Q(τ_r)|", "N m"),
    ("chattering_u", "chattering TV_u", "N/s"),
    ("chattering_r", "chattering TV_r", "N m/s"),
    ("quantization_levels_u", "distinct levels n_u", ""),
    ("quantization_levels_r", "distinct levels n_r", ""),
    ("frac_at_limit_u", "fraction at the limit, u", ""),
    ("frac_at_limit_r", "fraction at the limit, r", ""),
    ("rms_track_u_ss", "RMS u − u_dc (window)", "m/s"),
    ("rms_track_r_ss", "RMS r − r_dc (window)", "rad/s"),
    ("alpha_u_final", "final α̂_u", ""),
    ("alpha_r_final", "final α̂_r", ""),
    ("frac_ud_sat", "fraction u_d clipped", ""),
    ("frac_rd_sat", "fraction r_d clipped", ""),
)


def _per_vessel_section(metrics: dict) -> str:
    N = int(metrics["N"])
    rows = []
    for key, label, unit in PER_VESSEL:
        vals = metrics.get(key)
        if not isinstance(vals, list) or len(vals) != N:
            continue
        none = "never" if key in ("t_conv", "t_first_entry") else "—"
        rows.append([esc(label), esc(unit)] + [num(v, none=none) for v in vals])
    heads = ["metric", "unit"] + [("USV1 (leader)" if i == 1 else f"USV{i}") for i in range(1, N + 1)]
    tbl = table(heads, rows, id="per-vessel")
    pairs = metrics.get("pair_min") or {}
    ptimes = metrics.get("pair_min_time") or {}
    ptbl = ""
    if pairs:
        ptbl = ("<h3>Closest approach per pair</h3>"
                + table(["pair", "min distance (m)", "at t (s)"],
                        ([esc(k.replace("-", "–")), num(v), num(ptimes.get(k))] for k, v in pairs.items()),
                        id="pairs"))
    return f'<h2 id="vessels">Per-vessel metrics</h2><div class="scroll">{tbl}</div>{ptbl}'


def _topics_section(summary: Any) -> str:
    counted = any(t.readable is not None for t in summary.topics)
    heads = ["topic", "type", "messages (metadata.yaml)"] + (["readable"] if counted else [])
    rows = []
    for t in summary.topics:
        r = [f"<code>{esc(t.name)}</code>", esc(t.type), num(t.recorded, none="n/a")]
        if counted:
            r.append(num(t.readable))
        rows.append(r)
    files = ", ".join(f"<code>{esc(f.name)}</code>" for f in summary.files)
    return (f'<h2 id="bag">Bag contents</h2><p class="sub">{esc(summary.bag)} — files {files}</p>'
            f'<div class="scroll">{table(heads, rows, id="topics")}</div>')


def render_report(*, metrics: dict, scenario: Any, summary: Any, figures: Sequence[Path]) -> str:
    """The HTML text of the analyze report."""
    sc = scenario
    order = {n: i for i, n in enumerate(FIGURE_CAPTIONS)}
    figs = sorted(figures, key=lambda f: order.get(f.name, len(order)))
    fig_html = "".join(figure(f, alt=f.stem.replace("_", " "), caption=FIGURE_CAPTIONS.get(f.name, f.stem))
                       for f in figs) or '<p class="muted">no figures</p>'
    verdict = (f'<p class="verdict">Overall: {badge(metrics["pass_all"])} '
               f'<span class="muted">({sum(bool(v) for v in metrics["pass"].values())} of '
               f'{len(metrics["pass"])} criteria pass; {summary.steps_recovered} steps, '
               f'T = {fmt(metrics["T"])} s)</span></p>')
    body = (f"<h1>Run report — scenario <code>{esc(sc.name)}</code></h1>"
            f'<p class="sub">from the bag {esc(summary.bag)}</p>'
            + verdict + _loss_notice(summary, metrics) + _pass_fail_section(metrics) + _scenario_section(sc, metrics, summary)
            + _per_vessel_section(metrics) + f'<h2 id="figures">Figures</h2>{fig_html}' + _topics_section(summary))
    return page(f"usvf analyze: {sc.name}", body)


def write_report(path: Path, *, metrics: dict, scenario: Any, summary: Any, figures: Sequence[Path]) -> Path:
    """Write the analyze report atomically."""
    return write_text(Path(path), render_report(metrics=metrics, scenario=scenario, summary=summary,
                                                figures=figures))


__all__ = ["CSS", "FIGURE_CAPTIONS", "PER_VESSEL", "badge", "data_uri", "esc", "figure", "fmt", "num", "page",
           "pass_fail_rows", "render_report", "table", "write_report"]
