"""PNG figures of one run (spec §13.1 "figures worth drawing"), from a :class:`RunRecord`.

Headless (Agg backend). Every file is written atomically (temp name in the same directory, then
``os.replace``) and every figure is closed after saving. Works for any N and any number of
obstacles (including none). Long time series are thinned for plotting only (see ``_stride``).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from usv_tools.metrics import (  # noqa: E402
    MetricsConfig,
    along_cross,
    formation_error,
    obstacle_distances,
    obstacle_tracks,
    pair_distances,
)
from usv_core.record import RunRecord  # noqa: E402
from usv_core.atomic import atomic_path  # noqa: E402

DPI = 110
#: at most about this many points per plotted line (thinning for speed only).
MAX_POINTS = 4000
N_SNAPSHOTS = 6

FIGURE_NAMES: tuple[str, ...] = (
    "fig2_paths.png",
    "fig3_lateral_error.png",
    "fig4_longitudinal_error.png",
    "fig5_surge_force.png",
    "fig6_yaw_moment.png",
    "pair_distances.png",
    "obstacle_distances.png",
    "formation_error.png",
    "speeds.png",
)


# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------

def _stride(n: int) -> int:
    return max(1, int(np.ceil(n / MAX_POINTS)))


def _thin(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every s-th sample (plus the last one) of t and y along axis 0."""
    s = _stride(len(t))
    if s == 1:
        return t, y
    idx = np.arange(0, len(t), s)
    if idx[-1] != len(t) - 1:
        idx = np.append(idx, len(t) - 1)
    return t[idx], y[idx]


def _envelope(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-bin min and max of y (1-D) so that sample-rate chattering stays visible when thinned."""
    s = _stride(len(t))
    n = (len(t) // s) * s
    if s == 1 or n == 0:
        return t, y, y
    tb = t[:n].reshape(-1, s)[:, 0]
    yb = y[:n].reshape(-1, s)
    lo, hi = yb.min(axis=1), yb.max(axis=1)
    if n < len(t):
        tb = np.append(tb, t[n])
        lo = np.append(lo, y[n:].min())
        hi = np.append(hi, y[n:].max())
    return tb, lo, hi


def vessel_colors(N: int) -> list:
    """USV1 (leader) black, followers from tab10 (or a continuous map for large N)."""
    if N - 1 <= 10:
        cyc = [plt.get_cmap("tab10")(k) for k in range(10)]
        return ["black"] + cyc[: max(N - 1, 0)]
    cmap = plt.get_cmap("viridis")
    return ["black"] + [cmap(k / max(N - 2, 1)) for k in range(N - 1)]


def _lw(i: int) -> float:
    return 2.0 if i == 0 else 1.2


def _label(i: int) -> str:
    return "USV1 (leader)" if i == 0 else f"USV{i + 1}"


def _save(fig, path: Path) -> Path:
    """Save atomically as PNG and close the figure."""
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=DPI, format="png")
    finally:
        plt.close(fig)
    return path


def _title(cfg: MetricsConfig, what: str) -> str:
    return f"{what} — scenario '{cfg.name}'" if cfg.name else what


def _edges(cfg: MetricsConfig, N: int) -> list[tuple[int, int]]:
    """Undirected communication edges (i, j), i < j, 0-based, from cfg.A (empty if absent)."""
    if cfg.A is None:
        return []
    A = np.asarray(cfg.A, float)
    if A.shape != (N, N):
        return []
    M = (A != 0) | (A.T != 0)
    ii, jj = np.nonzero(np.triu(M, k=1))
    return list(zip(ii.tolist(), jj.tolist()))


def _shade_window(ax, cfg: MetricsConfig, T: float) -> None:
    ax.axvspan(max(T - cfg.ss_window, 0.0), T, color="0.9", zorder=0, lw=0)


# ------------------------------------------------------------------------------------------
# figures
# ------------------------------------------------------------------------------------------

def fig_paths(rec: RunRecord, cfg: MetricsConfig) -> Figure:
    """Fig. 2: paths, virtual leader (dashed), obstacles, formation snapshots with graph edges."""
    N, K = rec.N, rec.K
    t = rec.t
    p = rec.X[:, :, 0:2]
    psi = rec.X[:, :, 2]
    col = vessel_colors(N)
    fig, ax = plt.subplots(figsize=(8.5, 7.5))
    tt, p0 = _thin(t, rec.p0)
    ax.plot(p0[:, 0], p0[:, 1], "--", color="0.45", lw=1.2, label="virtual leader $p_0$", zorder=2)
    _, pt = _thin(t, p)
    for i in range(N):
        ax.plot(pt[:, i, 0], pt[:, i, 1], color=col[i], lw=_lw(i), label=_label(i), zorder=3)
        ax.plot(p[0, i, 0], p[0, i, 1], "o", color=col[i], ms=5, mfc="white", zorder=4)
    ks = np.unique(np.linspace(0, K, N_SNAPSHOTS).round().astype(int))
    ov = cfg.obstacle_v if any(v != (0.0, 0.0) for v in cfg.obstacle_v) else ()
    tracks = obstacle_tracks(t, cfg.obstacles, ov) if ov else None  # §17 (K+1, B, 2)
    for b, (ox, oy) in enumerate(cfg.obstacles):
        if tracks is not None and ov[b] != (0.0, 0.0):  # §17 moving contact: its track, snapshots, closest approach
            tr = tracks[:, b]
            kc = int(np.argmin(np.linalg.norm(p - tr[:, None, :], axis=2).min(axis=1)))
            ax.plot(tr[:, 0], tr[:, 1], "-.", color="tab:red", lw=1.0, zorder=1,
                    label="moving contact: track, position at the snapshots (t in s)"
                    if not any(v != (0.0, 0.0) for v in ov[:b]) else None)
            for k in ks:
                ax.add_patch(Circle(tuple(tr[k]), cfg.Ro_lo, color="tab:red", alpha=0.18, zorder=1))
                ax.annotate(f"{t[k]:.0f}", tuple(tr[k]), ha="center", va="center", fontsize=7, color="tab:red",
                            zorder=5)
            ox, oy = float(tr[kc, 0]), float(tr[kc, 1])
            vx, vy = ov[b]
            ax.annotate("", xy=(ox + 4.0 * vx, oy + 4.0 * vy), xytext=(ox, oy), zorder=5,
                        arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 1.2})
            ax.annotate(f"O{b + 1} at t={t[kc]:.0f} s (closest)", (ox, oy), textcoords="offset points",
                        xytext=(8, -12), fontsize=8, color="tab:red", zorder=7)
        ax.add_patch(Circle((ox, oy), cfg.Ro_lo, color="tab:red", alpha=0.55, zorder=1,
                            label=f"obstacle, $R_{{o,lo}}$ = {cfg.Ro_lo:g} m" if b == 0 else None))
        ax.add_patch(Circle((ox, oy), cfg.Ro_hi, fill=False, ls="--", color="tab:red", lw=1.0,
                            zorder=1, label=f"$R_{{o,hi}}$ = {cfg.Ro_hi:g} m" if b == 0 else None))
        ax.annotate(f"O{b + 1}", (ox, oy), ha="center", va="center", fontsize=9, color="white",
                    weight="bold", zorder=5)
    edges = _edges(cfg, N)
    for k in ks:
        for i, j in edges:
            ax.plot(p[k, [i, j], 0], p[k, [i, j], 1], "-", color="0.3", lw=0.6, zorder=4)
        for i in range(N):
            ang = np.degrees(psi[k, i]) - 90.0  # the triangle marker points up at angle 0
            ax.plot(p[k, i, 0], p[k, i, 1], marker=(3, 0, ang), ms=9 if i == 0 else 7,
                    color=col[i], mec="black", mew=0.5, ls="none", zorder=6)
        ax.annotate(f"t={t[k]:.0f} s", p[k, 0], textcoords="offset points", xytext=(6, 6),
                    fontsize=8, color="0.2", zorder=7)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(_title(cfg, "Paths and formation snapshots"))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8, framealpha=0.85)
    fig.tight_layout()
    return fig


def _fig_component(rec: RunRecord, cfg: MetricsConfig, comp: np.ndarray, what: str) -> Figure:
    """Two panels: the whole run and a zoom on the steady-state window."""
    N = rec.N
    t = rec.t
    T = float(t[-1])
    col = vessel_colors(N)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6.5))
    tt, ct = _thin(t, comp)
    w = t >= T - cfg.ss_window - 1e-9
    for ax, (ts, cs) in zip(axes, ((tt, ct), (t[w], comp[w]))):
        for i in range(N):
            ax.plot(ts, cs[:, i], color=col[i], lw=_lw(i) * 0.8, label=_label(i))
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set_ylabel(f"{what} (m)")
        ax.grid(True, alpha=0.3)
    _shade_window(axes[0], cfg, T)
    axes[0].set_title(_title(cfg, f"{what} of $e_i = p_i - p_0 - p_{{id}}$"))
    axes[0].legend(loc="best", fontsize=8, ncol=min(N, 5))
    axes[1].set_title(f"steady-state window, last {cfg.ss_window:g} s", fontsize=10)
    axes[1].set_xlabel("t (s)")
    fig.tight_layout()
    return fig


def _fig_inputs(rec: RunRecord, cfg: MetricsConfig, c: str) -> Figure:
    """Q(tau_c) per vessel (one subplot each), with the actuator limits if any."""
    N, K = rec.N, rec.K
    t = rec.t[:K]
    Q = np.asarray(getattr(rec, f"Q_{c}"), float)
    lim = cfg.tau_u_max if c == "u" else cfg.tau_r_max
    unit = "N" if c == "u" else "N m"
    name = "surge force $Q(\\tau_{iu})$" if c == "u" else "yaw moment $Q(\\tau_{ir})$"
    col = vessel_colors(N)
    fig, axes = plt.subplots(N, 1, figsize=(9, 1.5 * N + 1.2), sharex=True, squeeze=False)
    for i in range(N):
        ax = axes[i, 0]
        if K > 0:
            tb, lo, hi = _envelope(t, Q[:, i])
            if tb is t:
                ax.plot(t, Q[:, i], color=col[i], lw=0.8)
            else:
                ax.fill_between(tb, lo, hi, color=col[i], lw=0.4, step="post", alpha=0.9,
                                edgecolor=col[i])
        if lim is not None:
            for s in (1, -1):
                ax.axhline(s * lim, color="tab:red", ls="--", lw=0.8)
        ax.set_ylabel(f"USV{i + 1}\n({unit})", fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_title(_title(cfg, f"Applied (quantized) {name}"))
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    return fig


def fig_pair_distances(rec: RunRecord, cfg: MetricsConfig) -> Figure:
    d, pairs = pair_distances(rec)
    fig, ax = plt.subplots(figsize=(9, 5))
    if pairs:
        tt, dt_ = _thin(rec.t, d)
        show_labels = len(pairs) <= 12
        for q, (i, j) in enumerate(pairs):
            ax.plot(tt, dt_[:, q], lw=0.8, alpha=0.8, label=f"{i + 1}-{j + 1}" if show_labels else None)
        ax.plot(tt, dt_.min(axis=1), color="black", lw=2.0, label="min over pairs")
    else:
        ax.text(0.5, 0.5, "fewer than two vessels: no pairs", transform=ax.transAxes, ha="center")
    ax.axhline(cfg.R_lo, color="tab:red", ls="--", lw=1.2, label=f"$R_{{lo}}$ = {cfg.R_lo:g} m")
    ax.axhline(cfg.R_hi, color="tab:orange", ls="--", lw=1.2, label=f"$R_{{hi}}$ = {cfg.R_hi:g} m")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance $\\|p_i - p_j\\|$ (m)")
    ax.set_title(_title(cfg, "Inter-vessel distances"))
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    fig.tight_layout()
    return fig


def fig_obstacle_distances(rec: RunRecord, cfg: MetricsConfig) -> Figure:
    N = rec.N
    fig, ax = plt.subplots(figsize=(9, 5))
    if len(cfg.obstacles) == 0:
        ax.text(0.5, 0.5, "no obstacles in this scenario", transform=ax.transAxes,
                ha="center", va="center", fontsize=14)
        ax.set_axis_off()
    else:
        dmin = obstacle_distances(rec, cfg.obstacles, cfg.obstacle_v).min(axis=2)  # (K+1, N)
        tt, dt_ = _thin(rec.t, dmin)
        col = vessel_colors(N)
        for i in range(N):
            ax.plot(tt, dt_[:, i], color=col[i], lw=_lw(i), label=_label(i))
        ax.axhline(cfg.Ro_lo, color="tab:red", ls="--", lw=1.2,
                   label=f"$R_{{o,lo}}$ = {cfg.Ro_lo:g} m")
        ax.axhline(cfg.Ro_hi, color="tab:orange", ls="--", lw=1.2,
                   label=f"$R_{{o,hi}}$ = {cfg.Ro_hi:g} m")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("distance to the nearest obstacle (m)")
        # zoom on the approaches, but keep every vessel's closest approach visible
        closest = float(np.nanmax(np.nanmin(dmin, axis=0))) if dmin.size else 0.0
        top = max(3.0 * cfg.Ro_hi, 1.2 * closest, 1.0)
        ax.set_ylim(0.0, top if np.isfinite(top) else None)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=2)
    ax.set_title(_title(cfg, "Obstacle distances"))
    fig.tight_layout()
    return fig


def fig_formation_error(rec: RunRecord, cfg: MetricsConfig) -> Figure:
    N = rec.N
    en = np.linalg.norm(formation_error(rec), axis=2)
    tt, et = _thin(rec.t, en)
    col = vessel_colors(N)
    fig, ax = plt.subplots(figsize=(9, 5))
    _shade_window(ax, cfg, float(rec.t[-1]))
    for i in range(N):
        ax.plot(tt, np.maximum(et[:, i], 1e-4), color=col[i], lw=_lw(i), label=_label(i))
    ax.axhline(cfg.conv_thresh, color="tab:red", ls="--", lw=1.2,
               label=f"threshold {cfg.conv_thresh:g} m")
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("$\\|e_i\\|$ (m)")
    ax.set_title(_title(cfg, "Formation error norm (shaded: steady-state window)"))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    fig.tight_layout()
    return fig


def fig_speeds(rec: RunRecord, cfg: MetricsConfig) -> Figure:
    N, K = rec.N, rec.K
    col = vessel_colors(N)
    fig, axes = plt.subplots(N, 1, figsize=(9, 1.5 * N + 1.2), sharex=True, squeeze=False)
    tu, u = _thin(rec.t, rec.X[:, :, 3])
    tc, udc = _thin(rec.t[:K], rec.u_dc) if K > 0 else (rec.t[:0], rec.u_dc)
    for i in range(N):
        ax = axes[i, 0]
        ax.plot(tu, u[:, i], color=col[i], lw=1.2, label="u")
        ax.plot(tc, udc[:, i], color="0.4", ls="--", lw=0.9, label="$u_{dc}$")
        ax.set_ylabel(f"USV{i + 1}\n(m/s)", fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=2)
    axes[0, 0].set_title(_title(cfg, "Surge speed u and filtered command $u_{dc}$"))
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    return fig


def build_figure(name: str, rec: RunRecord, cfg: MetricsConfig) -> Figure:
    """The open matplotlib Figure of one of :data:`FIGURE_NAMES` (its data can be inspected; close it)."""
    if name in ("fig3_lateral_error.png", "fig4_longitudinal_error.png"):
        along, cross = along_cross(rec)
        if name == "fig3_lateral_error.png":
            return _fig_component(rec, cfg, cross, "lateral (cross-track) error")
        return _fig_component(rec, cfg, along, "longitudinal (along-track) error")
    builders = {"fig2_paths.png": fig_paths, "fig5_surge_force.png": lambda r, c: _fig_inputs(r, c, "u"),
                "fig6_yaw_moment.png": lambda r, c: _fig_inputs(r, c, "r"),
                "pair_distances.png": fig_pair_distances, "obstacle_distances.png": fig_obstacle_distances,
                "formation_error.png": fig_formation_error, "speeds.png": fig_speeds}
    if name not in builders:
        raise KeyError(f"figure: one of {', '.join(FIGURE_NAMES)}, got {name!r}")
    return builders[name](rec, cfg)


def write_figures(rec: RunRecord, cfg: MetricsConfig, outdir: Path) -> list[Path]:
    """Write all PNGs (names in :data:`FIGURE_NAMES`) into ``outdir``; returns their paths."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    return [_save(build_figure(name, rec, cfg), outdir / name) for name in FIGURE_NAMES]
