"""Bounds of a scenario beyond its schema: size, start geometry, numerical stability, safe names.

Pure functions over a parsed scenario (duck-typed: the fields of ``usv_core.scenario.Scenario``);
each returns the problems found as ``(dotted key, message)`` pairs, the first of which
``usv_core.scenario`` raises as a ``ScenarioError``. Nothing here imports upward.

* size (:func:`size_problems`): N, obstacles, duration and step counts are capped so that a
  typo cannot start hundreds of processes or a run of months; ``--allow-large`` lifts the caps;
* loading (:data:`MAX_FILE_BYTES`): a scenario file is read only up to this size (a scenario of
  :data:`MAX_N` vessels is a few kB), and a document whose aliases expand to more than
  :data:`MAX_YAML_NODES` values is refused by the loader;
* geometry (:func:`geometry_problems`): two vessels closer than ``apf.R_lo`` at the start, or a
  start point within ``apf.Ro_lo`` of an obstacle, is an error unless ``init.allow_overlap``;
* dynamics (:func:`dynamics_problems`): damping coefficients must be >= 0 (negative damping feeds
  energy in), masses and coefficients within :data:`MASS_RANGE` / :data:`COEFF_MAX`, and the
  fastest damping rate of the hull times ``sim.dt_plant`` must stay inside RK4's stability
  region (:data:`RK4_STABLE`), else the plant diverges to inf/NaN within a few steps;
* names (:func:`name_problem`): ``name`` becomes a file name (``bags/<name>-...``): letters,
  digits, ``_ . -``, starting with a letter or digit, at most 64 characters.
"""

from __future__ import annotations

import math
import re
from typing import Any, Final

__all__ = [
    "MAX_FILE_BYTES", "MAX_FILE_BYTES_LARGE", "MAX_YAML_NODES", "MAX_N", "MAX_OBSTACLES", "MAX_CONTACT_SPEED", "MAX_T_S",
    "MAX_CTRL_STEPS", "MAX_PLANT_STEPS",
    "MASS_RANGE", "COEFF_MAX", "RK4_STABLE", "NAME_PATTERN", "DAMPING_KEYS",
    "name_problem", "size_problems", "geometry_problems", "dynamics_problems",
]

#: Largest scenario file read, bytes (the 200-vessel grid200 is ~0.3 MB).
MAX_FILE_BYTES: Final[int] = 1_000_000
#: Largest scenario file read with --allow-large, bytes.
MAX_FILE_BYTES_LARGE: Final[int] = 16_000_000
#: Most YAML values a scenario document may stand for, aliases expanded (a 500-vessel graph is 250 000).
MAX_YAML_NODES: Final[int] = 2_000_000
#: Largest fleet without --allow-large (the shipped grid200 has 200): a distributed run starts
#: 2N + 1 processes in process isolation (~60 MB each), and the pair terms grow as N^2.
MAX_N: Final[int] = 200
#: Most obstacles without --allow-large (every vessel evaluates every obstacle each step).
MAX_OBSTACLES: Final[int] = 100
#: Longest simulated duration without --allow-large, s (a realtime run lasts as long, the bag grows ~1 MB/s).
MAX_T_S: Final[float] = 3600.0
#: Largest speed of a moving contact (§17 ``obstacles: {p, v}``), m/s (about 39 kn: a fast ferry).
MAX_CONTACT_SPEED: Final[float] = 20.0
#: Most control steps (T / dt_ctrl) without --allow-large.
MAX_CTRL_STEPS: Final[int] = 360_000
#: Most RK4 steps (T / dt_plant) without --allow-large.
MAX_PLANT_STEPS: Final[int] = 3_600_000
#: Allowed masses and inertias (vessels.m_u, m_v, m_r), kg / kg m^2.
MASS_RANGE: Final[tuple[float, float]] = (1e-3, 1e6)
#: Largest magnitude of a hydrodynamic coefficient.
COEFF_MAX: Final[float] = 1e6
#: Largest (damping rate x dt_plant) accepted; RK4's real-axis stability limit is 2.785.
RK4_STABLE: Final[float] = 2.5
#: Pattern of ``name`` (it is part of the default output directory).
NAME_PATTERN: Final[re.Pattern[str]] = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
#: Coefficients that damp (multiply a velocity against itself, Eq. (P3)): a negative value feeds energy in.
DAMPING_KEYS: Final[tuple[str, ...]] = ("X_uuu", "X_uu", "X_u", "N_rr", "N_r", "Y_v", "Y_vv", "Y_rv")

Problem = tuple[str, str]


def name_problem(name: str) -> str | None:
    """Why ``name`` is not a safe file name, None when it is."""
    if NAME_PATTERN.fullmatch(name) and ".." not in name:
        return None
    return (f"must match {NAME_PATTERN.pattern} without '..' (it names the output directory "
            f"bags/<name>-...), got {name!r}")


def size_problems(sc: Any) -> list[Problem]:
    """N, obstacles, T and step counts above the caps (lifted by ``--allow-large``)."""
    hint = " (pass --allow-large to run it anyway)"
    out: list[Problem] = []
    if sc.N > MAX_N:
        out.append(("vessels.m_u", f"N = {sc.N} vessels is more than {MAX_N}: a distributed run starts "
                    f"2N + 1 = {2 * sc.N + 1} processes and the pair terms grow as N^2{hint}"))
    if len(sc.obstacles) > MAX_OBSTACLES:
        out.append(("obstacles", f"{len(sc.obstacles)} obstacles is more than {MAX_OBSTACLES}{hint}"))
    if sc.sim.T > MAX_T_S:
        out.append(("sim.T", f"must be <= {MAX_T_S:g} s (a realtime run lasts T, a bag grows ~1 MB per "
                    f"simulated second), got {sc.sim.T!r}{hint}"))
    K = sc.sim.K
    if K > MAX_CTRL_STEPS:
        out.append(("sim.dt_ctrl", f"T / dt_ctrl = {K} control steps is more than {MAX_CTRL_STEPS}{hint}"))
    plant = K * sc.sim.n_sub
    if plant > MAX_PLANT_STEPS:
        out.append(("sim.dt_plant", f"T / dt_plant = {plant} RK4 steps is more than {MAX_PLANT_STEPS}{hint}"))
    return out


def geometry_problems(sc: Any) -> list[Problem]:
    """Start points closer than ``apf.R_lo`` to each other or within ``apf.Ro_lo`` of an obstacle."""
    if getattr(sc.init, "allow_overlap", False):
        return []
    hint = " (set init.allow_overlap: true if this start is intended)"
    p = sc.init.p
    for i in range(len(p)):
        for j in range(i + 1, len(p)):
            d = math.hypot(p[i][0] - p[j][0], p[i][1] - p[j][1])
            if d < sc.apf.R_lo:
                return [(f"init.p[{j}]", f"vessels {i + 1} and {j + 1} start {d:.6g} m apart, closer than "
                         f"apf.R_lo = {sc.apf.R_lo!r} m (the collision bound){hint}")]
    for i, (x, y) in enumerate(p):
        for b, (ox, oy) in enumerate(sc.obstacles):
            d = math.hypot(x - ox, y - oy)
            if d < sc.apf.Ro_lo:
                return [(f"init.p[{i}]", f"vessel {i + 1} starts {d:.6g} m from obstacle {b} "
                         f"(obstacles[{b}]), inside apf.Ro_lo = {sc.apf.Ro_lo!r} m{hint}")]
    return []


def _speed_bounds(sc: Any) -> tuple[float, float]:
    """Speeds (m/s) and yaw rate (rad/s) the stability check evaluates the damping at: twice the
    guidance limits plus the current (the controller tracks the limited commands)."""
    g = sc.guidance
    U = 2.0 * max(abs(g.u_min), abs(g.u_max)) + sc.current.u_c
    return U, 2.0 * g.r_max


def dynamics_problems(sc: Any) -> list[Problem]:
    """Masses, coefficient signs and magnitudes, and RK4 stability of the hull (Eq. (P3))."""
    v = sc.vessels
    lo, hi = MASS_RANGE
    for key in ("m_u", "m_v", "m_r"):
        for i, m in enumerate(getattr(v, key)):
            if not lo <= m <= hi:
                return [(f"vessels.{key}[{i}]", f"must be in [{lo:g}, {hi:g}], got {m!r}")]
    for key in ("X_uuu", "X_uu", "X_u", "m_23", "N_rr", "N_r", "N_vr", "Y_v", "Y_vv", "Y_rv"):
        c = getattr(v, key)
        if key in DAMPING_KEYS and c < 0.0:
            return [(f"vessels.{key}", f"must be >= 0 (a damping coefficient of Eq. (P3); a negative "
                     f"one feeds energy in and the vessel's speed diverges), got {c!r}")]
        if abs(c) > COEFF_MAX:
            return [(f"vessels.{key}", f"must be in [-{COEFF_MAX:g}, {COEFF_MAX:g}], got {c!r}")]
    U, R = _speed_bounds(sc)
    h = sc.sim.dt_plant
    for i in range(len(v.m_u)):
        rates = (
            ("m_u", (v.X_u + 2.0 * v.X_uu * U + 3.0 * v.X_uuu * U * U) / v.m_u[i]),
            ("m_v", (v.Y_v + 2.0 * v.Y_vv * U + v.Y_rv * R) / v.m_v[i]),
            ("m_r", (v.N_r + 2.0 * v.N_rr * R + abs(v.N_vr) * U) / v.m_r[i]),
        )
        for key, rate in rates:
            if rate * h > RK4_STABLE:
                return [(f"vessels.{key}[{i}]", f"with these damping coefficients vessel {i + 1}'s damping "
                         f"rate at |u| = {U:.3g} m/s, |r| = {R:.3g} rad/s is {rate:.4g} 1/s; times "
                         f"sim.dt_plant = {h!r} s that is {rate * h:.4g} > {RK4_STABLE} (outside RK4's "
                         f"stability region: the plant diverges). Increase vessels.{key}[{i}] to >= "
                         f"{getattr(v, key)[i] * rate * h / RK4_STABLE:.4g} "
                         f"or reduce sim.dt_plant")]
    return _disturbance_problems(sc, U, R, h)


def _largest_root(a: float, b: float, c: float) -> float:
    """The largest real root of a x^2 + b x + c (inf when there is none: the rate never gets there)."""
    if a == 0.0:
        return -c / b if b > 0.0 else math.inf
    disc = b * b - 4.0 * a * c
    return (-b + math.sqrt(disc)) / (2.0 * a) if disc >= 0.0 and math.isfinite(disc) else math.inf


def _disturbance_problems(sc: Any, U: float, R: float, h: float) -> list[Problem]:
    """The waves alone must not drive a hull beyond the speed at which RK4 stays stable: each
    amplitude (tau_rw peaks at sqrt(2) A_r, Eq. (P3)) at most the damping force at the speed where
    the damping rate times dt_plant reaches RK4_STABLE. Beyond it the plant diverges (NaN)."""
    v, d = sc.vessels, sc.disturbance
    lim = RK4_STABLE / h
    for i in range(len(v.m_u)):
        u_s = _largest_root(3.0 * v.X_uuu, 2.0 * v.X_uu, v.X_u - lim * v.m_u[i])
        v_s = _largest_root(0.0, 2.0 * v.Y_vv, v.Y_v + v.Y_rv * R - lim * v.m_v[i])
        r_s = _largest_root(0.0, 2.0 * v.N_rr, v.N_r + abs(v.N_vr) * U - lim * v.m_r[i])
        for key, amp, peak, force, what in (
                # products, not **: a float power overflows with an exception, a product to inf (no cap)
                ("A_u", d.A_u, 1.0, (v.X_u + (v.X_uu + v.X_uuu * u_s) * u_s) * u_s, f"|u| = {u_s:.4g} m/s"),
                ("A_v", d.A_v, 1.0, (v.Y_v + v.Y_vv * v_s) * v_s, f"|v| = {v_s:.4g} m/s"),
                ("A_r", d.A_r, math.sqrt(2.0), (v.N_r + v.N_rr * r_s) * r_s, f"|r| = {r_s:.4g} rad/s")):
            if math.isfinite(force) and peak * amp > force:
                return [(f"disturbance.{key}", f"must be <= {force / peak:.4g} for vessel {i + 1}: a larger wave "
                         f"force drives the hull beyond {what}, where its damping rate times sim.dt_plant = {h!r} s "
                         f"reaches {RK4_STABLE} (RK4's stability limit: the plant diverges), got {amp!r}")]
    return []
