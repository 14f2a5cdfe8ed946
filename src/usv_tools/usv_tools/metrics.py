"""Run metrics M1-M8 and pass criteria (spec §12), computed from a :class:`RunRecord`.

Pure numpy; no ROS. Everything is vectorised over time, vessels and pairs.

Conventions (spec §0, §8.1, §12):

* vessel ids in the output are 1-based (vessel 1 is the leader USV, 2..N the followers);
* ``e_i = p_i - p_0 - p_id`` with the *original* offsets ``rec.pd`` (never lead-compensated);
* steady-state window ``W = [T - ss_window, T]``; state-rate arrays use the rows with ``t_k`` in
  W (k = 0..K), input-rate arrays the rows ``k < K`` with ``t_k`` in W;
* integrals and durations use the zero-order-hold sample ``dt`` per row ``k = 0..K-1``;
* "never" / "absent" is ``None`` in the output; no NaN or inf is ever written.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from usv_core.atomic import write_text
from usv_core.record import RunRecord

#: tolerance used when selecting window rows by time (absorbs t_k = k dt rounding).
_T_EPS = 1e-9
#: tolerance of the quantization-grid and o/2 checks (spec §12 M5).
QUANT_TOL = 1e-9


@dataclass(frozen=True)
class MetricsConfig:
    """The scenario parameters the metrics need (independent of the scenario schema)."""

    R_lo: float = 5.0
    R_hi: float = 8.0
    Ro_lo: float = 2.0
    Ro_hi: float = 4.5
    o_u: float = 0.1
    o_r: float = 0.1
    tau_u_max: float | None = None  #: None = unlimited
    tau_r_max: float | None = None  #: None = unlimited
    ss_window: float = 30.0
    conv_thresh: float = 0.5
    conv_hold: float = 5.0
    obstacles: tuple[tuple[float, float], ...] = ()
    #: §17 velocity of every obstacle (m/s); () = every obstacle fixed.
    obstacle_v: tuple[tuple[float, float], ...] = ()
    name: str = ""
    #: optional adjacency matrix (row i lists whom i listens to), used to draw graph edges only.
    A: tuple[tuple[float, ...], ...] | None = None
    #: optional hand-point distance ahead of the CG per vessel (l_i of G0/G1), for the hand error.
    hand_dist: tuple[float, ...] | None = None
    #: whether the slots of the hand points are lead-compensated (G1 ``lead_comp``).
    lead_comp: bool = False
    #: §16 thresholds (s) of the neighbour classes; None without a ``comms:`` section.
    stale_after: float | None = None
    lost_after: float | None = None
    #: §16 outages and node faults as (t0, t1, label), for the recovery times.
    faults: tuple[tuple[float, float, str], ...] = ()

    @classmethod
    def from_scenario(cls, sc: Any) -> MetricsConfig:
        """Read the fields from a scenario object by attribute name (duck-typed)."""
        def opt_float(x: Any) -> float | None:
            return None if x is None else float(x)

        obstacles = tuple((float(o[0]), float(o[1])) for o in (getattr(sc, "obstacles", None) or ()))
        ov = tuple((float(v[0]), float(v[1])) for v in (getattr(sc, "obstacle_v", None) or ()))
        graph = getattr(sc, "graph", None)
        A = getattr(graph, "A", None) if graph is not None else None
        A_t = None if A is None else tuple(tuple(float(a) for a in row) for row in A)
        return cls(
            R_lo=float(sc.apf.R_lo), R_hi=float(sc.apf.R_hi),
            Ro_lo=float(sc.apf.Ro_lo), Ro_hi=float(sc.apf.Ro_hi),
            o_u=float(sc.quant.o_u), o_r=float(sc.quant.o_r),
            tau_u_max=opt_float(getattr(sc.control, "tau_u_max", None)),
            tau_r_max=opt_float(getattr(sc.control, "tau_r_max", None)),
            ss_window=float(sc.metrics.ss_window), conv_thresh=float(sc.metrics.conv_thresh),
            conv_hold=float(sc.metrics.conv_hold),
            obstacles=obstacles, obstacle_v=ov, name=str(getattr(sc, "name", "")),
            A=A_t, hand_dist=_hand_dist_from_scenario(sc),
            lead_comp=bool(getattr(getattr(sc, "guidance", None), "lead_comp", False)),
            **_comms_config(sc),
        )


def _comms_config(sc: Any) -> dict[str, Any]:
    """§16: thresholds and fault intervals of a scenario's ``comms`` section (empty without one)."""
    c = getattr(sc, "comms", None)
    if c is None:
        return {}
    faults = []
    for o in c.outages:
        what = ", ".join([f"vessel {v}" for v in o.vessels] + [f"{a}->{b}" for a, b in o.links])
        faults.append((float(o.t0), float(o.t1), f"outage {what}"))
    for f in c.node_faults:
        faults.append((float(f.t0), float(f.t1), f"{f.node} node of vessel {f.vessel} stopped"))
    return {"stale_after": float(c.stale_after), "lost_after": float(c.lost_after), "faults": tuple(faults)}


def _hand_dist_from_scenario(sc: Any) -> tuple[float, ...] | None:
    """l_i = delta_{0,i}/d_i (G0): delta0 if degree_normalize else delta0/d_i; None if unknown."""
    try:
        delta0 = float(sc.guidance.delta0)
        A = np.asarray(sc.graph.A, float)
        a0 = np.asarray(sc.graph.a0, float)
        d = A.sum(axis=1) + a0
        if bool(getattr(sc.guidance, "degree_normalize", False)):
            return tuple(float(delta0) for _ in d)
        return tuple(float(delta0 / di) if di > 0 else float(delta0) for di in d)
    except (AttributeError, TypeError, ValueError):
        return None


# ------------------------------------------------------------------------------------------
# derived time series
# ------------------------------------------------------------------------------------------

def positions(rec: RunRecord) -> np.ndarray:
    """(K+1, N, 2) vessel positions."""
    return np.asarray(rec.X[:, :, 0:2], float)


def formation_error(rec: RunRecord) -> np.ndarray:
    """(K+1, N, 2) e_i = p_i - p_0 - p_id (original offsets), Earth frame."""
    return positions(rec) - rec.p0[:, None, :] - rec.pd


def path_frame(rec: RunRecord) -> tuple[np.ndarray, np.ndarray]:
    """Unit path tangent t̂ = p0dot/||p0dot|| and left normal n̂ = [-t̂_y, t̂_x], each (K+1, 2).

    Where the reference does not move (||p0dot|| < 1e-12) t̂ = [1, 0] is used.
    """
    v = np.asarray(rec.p0dot, float)
    nrm = np.linalg.norm(v, axis=1)
    ok = nrm > 1e-12
    t_hat = np.tile(np.array([1.0, 0.0]), (v.shape[0], 1))
    t_hat[ok] = v[ok] / nrm[ok, None]
    n_hat = np.stack([-t_hat[:, 1], t_hat[:, 0]], axis=1)
    return t_hat, n_hat


def along_cross(rec: RunRecord, e: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Along-track e·t̂ and cross-track e·n̂ components of the formation error, each (K+1, N)."""
    if e is None:
        e = formation_error(rec)
    t_hat, n_hat = path_frame(rec)
    along = np.einsum("kij,kj->ki", e, t_hat)
    cross = np.einsum("kij,kj->ki", e, n_hat)
    return along, cross


def pair_distances(rec: RunRecord) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """(K+1, P) distances ||p_i - p_j|| for the pairs i < j (0-based pairs, row-major order)."""
    p = positions(rec)
    ii, jj = np.triu_indices(rec.N, k=1)
    d = np.linalg.norm(p[:, ii, :] - p[:, jj, :], axis=2)
    return d, [(int(i), int(j)) for i, j in zip(ii, jj)]


def obstacle_tracks(t: Any, obstacles: Any, velocities: Any = ()) -> np.ndarray:
    """§17: (K+1, B, 2) obstacle centres at the times t, p_b(0) + v_b t (the plant's formula; fixed
    obstacles, or ``velocities`` empty: p_b(0) at every step)."""
    obs = np.asarray(obstacles, float).reshape(-1, 2)
    t = np.asarray(t, float).reshape(-1)
    out = np.broadcast_to(obs[None, :, :], (len(t), len(obs), 2)).copy()
    vel = np.asarray(velocities, float).reshape(-1, 2)
    if len(vel):
        out += t[:, None, None] * vel[None, :, :]
    return out


def obstacle_distances(rec: RunRecord, obstacles: Any, velocities: Any = ()) -> np.ndarray:
    """(K+1, N, B) distances from every vessel to every obstacle centre (B may be 0); §17: a moving
    obstacle (``velocities``) at its position at t_k."""
    p = positions(rec)
    if len(velocities) and np.any(np.asarray(velocities, float) != 0.0):
        ob = obstacle_tracks(rec.t, obstacles, velocities)  # (K+1, B, 2)
        return np.linalg.norm(p[:, :, None, :] - ob[:, None, :, :], axis=3)
    obs = np.asarray(obstacles, float).reshape(-1, 2)
    return np.linalg.norm(p[:, :, None, :] - obs[None, None, :, :], axis=3)


def timeseries_extras(rec: RunRecord, cfg: MetricsConfig) -> dict[str, np.ndarray]:
    """Derived arrays for ``timeseries.npz``: pair_dist (K+1,P), pairs (P,2) 1-based,
    obst_dist (K+1,N,B), e (K+1,N,2), e_norm (K+1,N), e_along, e_cross (K+1,N)."""
    d, pairs = pair_distances(rec)
    e = formation_error(rec)
    along, cross = along_cross(rec, e)
    return {
        "pair_dist": d,
        "pairs": np.asarray(pairs, np.int64).reshape(-1, 2) + 1,
        "obst_dist": obstacle_distances(rec, cfg.obstacles, cfg.obstacle_v),
        "e": e,
        "e_norm": np.linalg.norm(e, axis=2),
        "e_along": along,
        "e_cross": cross,
    }


# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------

def _f(x: Any) -> float | None:
    """Python float, or None for NaN/inf/None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _fl(a: Any) -> list[float | None]:
    return [_f(x) for x in np.asarray(a, float).ravel()]


def _rms(a: np.ndarray, axis: int = 0) -> np.ndarray:
    if a.shape[axis] == 0:
        return np.full(np.delete(a.shape, axis), np.nan)
    return np.sqrt(np.mean(np.square(a), axis=axis))


def _max0(a: np.ndarray, axis: int = 0) -> np.ndarray:
    if a.shape[axis] == 0:
        return np.full(np.delete(a.shape, axis), np.nan)
    return np.max(a, axis=axis)


def _mean0(a: np.ndarray, axis: int = 0) -> np.ndarray:
    if a.shape[axis] == 0:
        return np.full(np.delete(a.shape, axis), np.nan)
    return np.mean(a, axis=axis)


def _n_max(tau_max: float | None, o: float) -> int | None:
    """Largest admissible level floor(tau_max/o) (Q1); None when unlimited."""
    if tau_max is None:
        return None
    return int(math.floor(tau_max / o + 1e-9))


def convergence_times(t: np.ndarray, err: np.ndarray, thresh: float, hold: float
                      ) -> tuple[list[float | None], list[float | None], list[float | None]]:
    """M7 per column of err (K+1, N): (t_first_entry, t_conv, t_settle_final).

    * t_first_entry: first t_k with err <= thresh;
    * t_conv: first t_k with err <= thresh on every sample of [t_k, t_k + hold] (the whole
      interval must lie inside the record, otherwise it is not confirmed);
    * t_settle_final: the t_k after which err stays <= thresh until T (None if above at T).
    """
    n_rows, n = err.shape
    below = err <= thresh  # NaN counts as above
    dt = (t[-1] - t[0]) / (n_rows - 1) if n_rows > 1 else 0.0
    H = int(math.ceil(hold / dt - 1e-6)) if dt > 0 else 0  # samples after k in the hold interval
    first: list[float | None] = [None] * n
    conv: list[float | None] = [None] * n
    settle: list[float | None] = [None] * n
    any_below = below.any(axis=0)
    k_first = np.argmax(below, axis=0)
    # violations cumulative sum: viol[k..k+H] == 0  <=>  cs[k+H+1] - cs[k] == 0
    cs = np.concatenate([np.zeros((1, n), np.int64), np.cumsum(~below, axis=0)])
    n_start = n_rows - H  # k = 0..n_rows-H-1 have a full hold interval
    if n_start > 0:
        ok = (cs[H + 1:H + 1 + n_start] - cs[:n_start]) == 0  # (n_start, n)
        has_conv = ok.any(axis=0)
        k_conv = np.argmax(ok, axis=0)
    else:
        has_conv = np.zeros(n, bool)
        k_conv = np.zeros(n, np.int64)
    above = ~below
    last_above = n_rows - 1 - np.argmax(above[::-1], axis=0)
    for i in range(n):
        if any_below[i]:
            first[i] = float(t[k_first[i]])
        if has_conv[i]:
            conv[i] = float(t[k_conv[i]])
        if below[-1, i]:
            settle[i] = float(t[0]) if not above[:, i].any() else float(t[last_above[i] + 1])
    return first, conv, settle


# ------------------------------------------------------------------------------------------
# metrics
# ------------------------------------------------------------------------------------------

def hold_start(t: np.ndarray, ok: np.ndarray, t_from: float, hold: float) -> float | None:
    """First t_k >= t_from from which ``ok`` holds on every sample of [t_k, t_k + hold] (None if never)."""
    k0 = int(np.searchsorted(t, t_from - 1e-9))
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    H = int(math.ceil(hold / dt - 1e-6))
    bad = np.concatenate([[0], np.cumsum(~ok[k0:])])
    n = len(t) - k0 - H
    if n <= 0:
        return None
    good = (bad[H + 1:H + 1 + n] - bad[:n]) == 0
    if not good.any():
        return None
    return float(t[k0 + int(np.argmax(good))])


def compute_metrics(rec: RunRecord, cfg: MetricsConfig) -> dict:
    """All metrics of spec §12 (M1-M8) and the pass criteria as a JSON-serialisable dict."""
    t = np.asarray(rec.t, float)
    K, N = rec.K, rec.N
    T = float(t[-1])
    t_start = float(t[0])
    dur = T - t_start
    dt = dur / K if K > 0 else 0.0
    w_state = t >= T - cfg.ss_window - _T_EPS  # (K+1,)
    w_input = w_state[:K]  # rows k < K with t_k in W
    vessels = list(range(1, N + 1))

    out: dict[str, Any] = {
        "scenario": cfg.name, "T": _f(T), "K": int(K), "N": int(N), "dt": _f(dt),
        "ss_window": _f(cfg.ss_window), "window": [_f(max(T - cfg.ss_window, t_start)), _f(T)],
        "vessels": vessels,
    }

    # ---- M1 formation error --------------------------------------------------------------
    e = formation_error(rec)
    en = np.linalg.norm(e, axis=2)  # (K+1, N)
    along, cross = along_cross(rec, e)
    enw = en[w_state]
    out["formation_rms_ss"] = _fl(_rms(enw))
    out["formation_max_ss"] = _fl(_max0(enw))
    out["formation_along_ss"] = _fl(_mean0(along[w_state]))
    out["formation_cross_ss"] = _fl(_mean0(cross[w_state]))
    out["formation_along_rms_ss"] = _fl(_rms(along[w_state]))
    out["formation_cross_rms_ss"] = _fl(_rms(cross[w_state]))
    p = positions(rec)
    e_rel = (p - p[:, :1, :]) - (rec.pd - rec.pd[:, :1, :])
    en_rel = np.linalg.norm(e_rel, axis=2)
    out["formation_rms_ss_rel_leader"] = _fl(_rms(en_rel[w_state]))
    out["formation_max_ss_rel_leader"] = _fl(_max0(en_rel[w_state]))
    if cfg.hand_dist is not None and len(cfg.hand_dist) == N:
        # hand point h_i = p_i + l_i [cos psi, sin psi] against its slot p_0 + p~_id (G1), with
        # p~_id = p_id + l_i c_i if lead_comp; c_i uses a finite-difference p_id rate (the record
        # holds p_id only), which is exact up to O(dt^2) for the analytic offsets.
        ell = np.asarray(cfg.hand_dist, float)
        psi = rec.X[:, :, 2]
        h = p + ell[None, :, None] * np.stack([np.cos(psi), np.sin(psi)], axis=2)
        slot = rec.p0[:, None, :] + rec.pd
        if cfg.lead_comp and K > 0:
            vd = rec.p0dot[:, None, :] + np.gradient(rec.pd, t, axis=0)
            c_hat = vd / np.maximum(np.linalg.norm(vd, axis=2, keepdims=True), 1e-6)
            slot = slot + ell[None, :, None] * c_hat
        en_h = np.linalg.norm(h - slot, axis=2)
        out["formation_rms_ss_hand"] = _fl(_rms(en_h[w_state]))
    else:
        out["formation_rms_ss_hand"] = None
    out["formation_rms_ss_max_follower"] = _f(np.max(_rms(enw)[1:])) if N > 1 else None

    # ---- M7 convergence ------------------------------------------------------------------
    first, conv, settle = convergence_times(t, en, cfg.conv_thresh, cfg.conv_hold)
    out["conv_thresh"] = _f(cfg.conv_thresh)
    out["conv_hold"] = _f(cfg.conv_hold)
    out["t_first_entry"] = first
    out["t_conv"] = conv
    out["t_settle_final"] = settle

    # ---- M2 inter-vessel distance --------------------------------------------------------
    dpair, pairs = pair_distances(rec)
    out["R_lo"] = _f(cfg.R_lo)
    out["R_hi"] = _f(cfg.R_hi)
    if pairs:
        dmin_t = dpair.min(axis=1)  # (K+1,)
        k_min = int(np.argmin(dmin_t))
        p_min = int(np.argmin(dpair[k_min]))
        out["min_pair_distance"] = _f(dmin_t[k_min])
        out["min_pair"] = [pairs[p_min][0] + 1, pairs[p_min][1] + 1]
        out["min_pair_time"] = _f(t[k_min])
        pm = dpair.min(axis=0)
        km = np.argmin(dpair, axis=0)
        out["pair_min"] = {f"{i + 1}-{j + 1}": _f(pm[q]) for q, (i, j) in enumerate(pairs)}
        out["pair_min_time"] = {f"{i + 1}-{j + 1}": _f(t[km[q]]) for q, (i, j) in enumerate(pairs)}
        out["time_below_R_lo"] = _f(np.count_nonzero(dmin_t[:K] < cfg.R_lo) * dt)
        out["time_pair_active"] = _f(np.count_nonzero(dmin_t[:K] < cfg.R_hi) * dt)
    else:
        out.update(min_pair_distance=None, min_pair=None, min_pair_time=None, pair_min={},
                   pair_min_time={}, time_below_R_lo=0.0, time_pair_active=0.0)

    # ---- M3 obstacle distance ------------------------------------------------------------
    dobs = obstacle_distances(rec, cfg.obstacles, cfg.obstacle_v)  # (K+1, N, B)
    B = dobs.shape[2]
    out["Ro_lo"] = _f(cfg.Ro_lo)
    out["Ro_hi"] = _f(cfg.Ro_hi)
    out["n_obstacles"] = int(B)
    if B > 0 and N > 0:
        flat = dobs.reshape(dobs.shape[0], -1)
        k_o, q_o = np.unravel_index(int(np.argmin(flat)), flat.shape)
        i_o, b_o = divmod(int(q_o), B)
        out["min_obstacle_distance"] = _f(flat[k_o, q_o])
        out["min_obstacle_vessel"] = i_o + 1
        out["min_obstacle_index"] = b_o + 1
        out["min_obstacle_time"] = _f(t[k_o])
        per_v = dobs.min(axis=(0, 2))
        out["obstacle_min_per_vessel"] = _fl(per_v)
        out["obstacle_min_per_obstacle"] = _fl(dobs.min(axis=(0, 1)))
        if any(v != (0.0, 0.0) for v in cfg.obstacle_v):  # §17: when and who, per (moving) obstacle
            per_b = dobs.min(axis=1)  # (K+1, B)
            kb = np.argmin(per_b, axis=0)
            out["moving_obstacles"] = [b + 1 for b, v in enumerate(cfg.obstacle_v) if v != (0.0, 0.0)]
            out["obstacle_min_time_per_obstacle"] = [_f(t[k]) for k in kb]
            out["obstacle_min_vessel_per_obstacle"] = [int(np.argmin(dobs[k, :, b])) + 1 for b, k in enumerate(kb)]
        dmin_o = flat.min(axis=1)
        out["time_below_Ro_lo"] = _f(np.count_nonzero(dmin_o[:K] < cfg.Ro_lo) * dt)
        out["vessels_entered_Ro_hi"] = [i + 1 for i in range(N) if per_v[i] < cfg.Ro_hi]
    else:
        out.update(min_obstacle_distance=None, min_obstacle_vessel=None, min_obstacle_index=None,
                   min_obstacle_time=None, obstacle_min_per_vessel=[None] * N,
                   obstacle_min_per_obstacle=[], time_below_Ro_lo=0.0, vessels_entered_Ro_hi=[])

    # ---- M4 control effort, M5 quantization, M6 levels -----------------------------------
    quant_ok = True
    qfrac_all = 0.0
    qerr_all = 0.0
    for c, o, tau_max in (("u", cfg.o_u, cfg.tau_u_max), ("r", cfg.o_r, cfg.tau_r_max)):
        Q = np.asarray(getattr(rec, f"Q_{c}"), float)  # (K, N)
        tau = np.asarray(getattr(rec, f"tau_{c}"), float)
        n = np.asarray(getattr(rec, f"n_{c}"))
        out[f"rms_Q_{c}"] = _fl(_rms(Q))
        out[f"max_Q_{c}"] = _fl(_max0(np.abs(Q)))
        out[f"energy_Q_{c}"] = _fl(np.sum(Q * Q, axis=0) * dt)
        tv = np.sum(np.abs(np.diff(Q, axis=0)), axis=0)
        out[f"chattering_{c}"] = _fl(tv / dur if dur > 0 else np.full(N, np.nan))
        nmax = _n_max(tau_max, o)
        if nmax is None:
            at_lim = np.zeros_like(n, bool)
        else:
            at_lim = np.abs(n) >= nmax
        out[f"n_max_{c}"] = nmax
        out[f"frac_at_limit_{c}"] = _fl(_mean0(at_lim.astype(float)))
        # M5: grid check on the applied inputs and |Q - tau| <= o/2 where not saturated
        x = Q / o
        frac = np.abs(x - np.round(x))
        qf = float(np.max(frac)) if frac.size else 0.0
        unsat = ~at_lim
        err = np.abs(Q - tau)[unsat]
        qe = float(np.max(err)) if err.size else 0.0
        lvl_mismatch = float(np.max(np.abs(Q - n * o))) if Q.size else 0.0
        out[f"quantization_max_fraction_{c}"] = _f(qf)
        out[f"quantization_max_error_unsat_{c}"] = _f(qe)
        out[f"quantization_level_mismatch_{c}"] = _f(lvl_mismatch)
        ok_c = bool(np.isfinite(qf) and np.isfinite(qe) and qf < QUANT_TOL and qe <= o / 2 + QUANT_TOL)
        out[f"quantized_{c}"] = ok_c
        quant_ok = quant_ok and ok_c
        qfrac_all = max(qfrac_all, qf) if np.isfinite(qf) else math.nan
        qerr_all = max(qerr_all, qe) if np.isfinite(qe) else math.nan
        # M6: distinct integer levels per vessel
        if n.shape[0] > 0:
            ns = np.sort(n, axis=0)
            levels = 1 + np.count_nonzero(np.diff(ns, axis=0), axis=0)
        else:
            levels = np.zeros(N, np.int64)
        out[f"quantization_levels_{c}"] = [int(v) for v in levels]
    out["quantization_max_fraction"] = _f(qfrac_all)
    out["quantization_max_error_unsat"] = _f(qerr_all)

    # ---- M8 inner loop / adaptation ------------------------------------------------------
    u = rec.X[:K, :, 3]
    r = rec.X[:K, :, 5]
    out["rms_track_u_ss"] = _fl(_rms((u - rec.u_dc)[w_input]))
    out["rms_track_r_ss"] = _fl(_rms((r - rec.r_dc)[w_input]))
    out["alpha_u_final"] = _fl(rec.alpha_u[-1]) if K > 0 else [None] * N
    out["alpha_r_final"] = _fl(rec.alpha_r[-1]) if K > 0 else [None] * N
    out["rms_Fhat_err_u_ss"] = _fl(_rms((rec.Fhat_u - rec.F_u)[w_input]))
    out["rms_Fhat_err_r_ss"] = _fl(_rms((rec.Fhat_r - rec.F_r)[w_input]))
    out["rms_F_u_ss"] = _fl(_rms(np.asarray(rec.F_u, float)[w_input]))
    out["rms_F_r_ss"] = _fl(_rms(np.asarray(rec.F_r, float)[w_input]))
    out["frac_ud_sat"] = _fl(_mean0(np.asarray(rec.ud_sat, float)))
    out["frac_rd_sat"] = _fl(_mean0(np.asarray(rec.rd_sat, float)))

    # ---- pass criteria -------------------------------------------------------------------
    rms = out["formation_rms_ss"]
    followers = rms[1:]
    pass_formation = all(v is not None and v < cfg.conv_thresh for v in followers)
    mpd = out["min_pair_distance"]
    pass_pairs = True if not pairs else (mpd is not None and mpd >= cfg.R_lo)
    mod = out["min_obstacle_distance"]
    pass_obs = True if B == 0 else (mod is not None and mod >= cfg.Ro_lo)
    out["pass"] = {"formation": bool(pass_formation), "pairs": bool(pass_pairs),
                   "obstacles": bool(pass_obs), "quantized": bool(quant_ok)}
    out["pass_all"] = all(out["pass"].values())
    if rec.link_counts is not None:
        out["comms"] = comms_metrics(rec, cfg, en)
    return out


#: §16.2 class names (usv_guidance.degradation order), for the transition list.
_CLASS_NAMES = ("fresh", "stale", "lost")


def comms_metrics(rec: RunRecord, cfg: MetricsConfig, en: np.ndarray | None = None) -> dict:
    """§16 metrics: per vessel the time with a stale / lost neighbour and the largest neighbour age;
    every neighbour-class transition with its detection latency (for a degradation fresh -> stale or
    -> lost: the time past the threshold at which it was reported, within one control step by
    construction; None for a neighbour heard again or for the first time); the recovery time after each outage or
    node fault (first time after t1 from which ``‖e_i‖ <= conv_thresh`` holds for ``conv_hold``, per
    vessel, and the largest over the vessels); time with zero plant input (§16.3)."""
    t = np.asarray(rec.t, float)
    K, N = rec.K, rec.N
    dt = float(t[1] - t[0]) if K > 0 else 0.0
    if en is None:
        en = np.linalg.norm(formation_error(rec), axis=2)
    counts = np.asarray(rec.link_counts)
    age = np.asarray(rec.link_max_age)
    out: dict[str, Any] = {
        "stale_after": _f(cfg.stale_after), "lost_after": _f(cfg.lost_after),
        "time_with_stale_neighbor": _fl(np.count_nonzero(counts[:, :, 1] > 0, axis=0) * dt),
        "time_with_lost_neighbor": _fl(np.count_nonzero(counts[:, :, 2] > 0, axis=0) * dt),
        "max_neighbor_age": [(_f(int(a) * dt) if a >= 0 else None)
                             for a in (age.max(axis=0) if K > 0 else np.full(N, -1))],
    }
    trans = []
    lat: dict[str, list[float]] = {"stale": [], "lost": []}
    for k, i, j, old, new, a in np.asarray(rec.link_events, np.int64).reshape(-1, 6).tolist():
        latency = None
        to = _CLASS_NAMES[new]
        if a >= 0 and to in lat and new > old:  # a degradation (fresh -> stale -> lost) crossed its threshold
            thr = cfg.stale_after if to == "stale" else cfg.lost_after
            if thr is not None:
                latency = a * dt - thr
                lat[to].append(latency)
        trans.append({"t": _f(k * dt), "vessel": i, "neighbor": j, "from": _CLASS_NAMES[old], "to": to,
                      "age": _f(a * dt) if a >= 0 else None, "detection_latency": _f(latency)})
    out["transitions"] = trans
    out["n_transitions"] = len(trans)
    out["detection_latency_max"] = {k: (_f(max(v)) if v else None) for k, v in lat.items()}
    rec_list = []
    for t0, t1, label in cfg.faults:
        k1 = int(np.searchsorted(t, t1 - 1e-9))
        if k1 >= len(t):
            rec_list.append({"label": label, "t0": _f(t0), "t1": _f(t1), "recovery": [None] * N, "recovery_max": None})
            continue
        _, conv, _ = convergence_times(t[k1:], en[k1:], cfg.conv_thresh, cfg.conv_hold)
        per = [None if c is None else _f(c - t1) for c in conv]
        worst = None if any(c is None for c in per) else _f(max(per))
        rec_list.append({"label": label, "t0": _f(t0), "t1": _f(t1), "recovery": per, "recovery_max": worst})
    out["recovery"] = rec_list
    if rec.fail_state is not None:
        fs = np.asarray(rec.fail_state)
        out["time_guidance_stopped"] = _fl(np.count_nonzero(fs[:, :, 0] == 1, axis=0) * dt)
        out["time_command_rest"] = _fl(np.count_nonzero(fs[:, :, 1] == 3, axis=0) * dt)
        out["time_zero_input"] = _fl(np.count_nonzero(fs[:, :, 2] == 2, axis=0) * dt)
    return out


def write_metrics(metrics: dict, path: Path | str) -> None:
    """Write ``metrics`` as JSON (indent 2, no NaN) atomically."""
    write_text(Path(path), json.dumps(metrics, indent=2, allow_nan=False) + "\n")
