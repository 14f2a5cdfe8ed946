"""Scenario generator (``usvf scenario new``): N vessels, a communication graph, a formation, obstacles.

Everything not named on the command line comes from the shipped ``default`` scenario (vessel
coefficients, disturbance, current, reference, guidance, APF, controller, NN, quantizer, metrics);
the masses of ``default`` repeat over the vessels (vessel i gets those of default's vessel i mod 5).

What the generator guarantees (and the tests check):

* **Graph.** Vessel 1 (index 0) is the only one that hears the reference (``a0 = [1, 0, ...]``) and
  listens to no vessel; every other vessel listens to at least one vessel, and the edges contain a
  spanning tree rooted at the reference (the loader's reachability check of §3 passes by
  construction). ``chain``: i listens to i-1; ``star``: every follower listens to vessel 1;
  ``tree``: a breadth-first tree of branching ``degree`` (default 2); ``ring``: followers on a ring,
  each listening to its ``degree`` (default 1) ring neighbours on each side, the leader on the ring
  (heard, never listening); ``random``: a random spanning tree (each vessel's parent one of the
  earlier vessels, the leader included) plus random extra follower-to-follower edges up to an
  in-degree of ``degree`` (default 2). All weights 1.
* **Formation.** Static slots (``amp = 0``) laid out in the frame of the reference course and
  rotated into the Earth frame; the leader's slot is the origin. Every pair of slots is at least
  ``spacing`` apart, and ``spacing`` must exceed ``apf.R_hi`` (so the repulsion is off in
  formation). ``line`` (abreast), ``column`` (in file), ``wedge`` (a V, arms at 45 deg behind the
  leader, ``spacing`` between neighbours on an arm), ``circle`` (the leader at the front of a circle
  whose neighbouring slots are ``spacing`` apart), ``grid`` (rows of ceil(sqrt N) slots, the leader
  in the middle of the front row).
* **Initial positions.** Each vessel starts at its slot plus a random offset of at most
  ``jitter`` (default ``0.3 (spacing - R_hi)``), so every initial pair distance exceeds ``R_hi``.
* **Obstacles.** ``K`` fixed obstacles on the fleet's way, each at a random time of the leader's
  path and a random cross-track position inside the formation's width, at least 1 m to the side
  of every slot's track (a centred obstacle is an APF saddle), at least ``Ro_hi + 2 m`` from every
  start, never within ``Ro_hi`` of any slot's path during the first ``clear_time`` seconds, at
  least ``2 Ro_hi`` from each other, and early enough that the whole formation has passed every
  obstacle ``recovery`` s (default 40) before the steady-state window of §12 begins. ``T`` (when not given) is long
  enough for that: ``max(160 s, ...)`` rounded up to 10 s.
* **Moving contacts** (spec §17, ``moving``): only if the scenario schema accepts them
  (``{p: [x, y], v: [vx, vy]}`` entries of ``obstacles``); otherwise :class:`GeneratorError` says so.

The result is validated by the scenario loader before it is returned or written.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from usv_core.atomic import write_text
from usv_core.scenario import ScenarioError, dump_scenario, load_raw, scenario_from_dict
from .errors import OptionError

GRAPHS: Final[tuple[str, ...]] = ("chain", "ring", "star", "tree", "random")
FORMATIONS: Final[tuple[str, ...]] = ("line", "wedge", "column", "circle", "grid")
#: Graphs that take ``degree`` (and its default).
DEGREE_DEFAULT: Final[dict[str, int]] = {"ring": 1, "tree": 2, "random": 2}
#: Default slot spacing, m (that of ``default``: 1.5 x the paper's 7 m).
SPACING_DEFAULT: Final[float] = 10.5
#: Minimum lateral distance between an obstacle and any slot's track, m (§11.2: a centred obstacle is a saddle).
TRACK_OFFSET: Final[float] = 1.0
#: Default seconds the fleet gets after the last vessel passed the last obstacle, before the metrics window.
RECOVERY_S: Final[float] = 40.0
#: Moving contacts: speed range, m/s.
MOVING_SPEED: Final[tuple[float, float]] = (0.5, 1.5)


class GeneratorError(OptionError):
    """Bad generator input (``option`` names the command-line option) or no valid layout found."""


@dataclass(frozen=True, kw_only=True, slots=True)
class GeneratorSpec:
    """What ``usvf scenario new`` was asked for."""

    vessels: int
    graph: str = "tree"
    degree: int | None = None
    formation: str = "wedge"
    spacing: float = SPACING_DEFAULT
    obstacles: int = 0
    moving: int = 0
    seed: int = 0
    name: str = "generated"
    duration: float | None = None  #: sim.T, s (None: long enough for the obstacles, >= 160 s)
    jitter: float | None = None  #: max start offset from the slot, m (None: 0.3 (spacing - R_hi))
    clear_time: float = 20.0  #: s of every slot's path kept clear of obstacles
    recovery: float = 40.0  #: s between the last vessel passing the last obstacle and the metrics window


# ----------------------------------------------------------------------------------------------
# Graphs
# ----------------------------------------------------------------------------------------------

def make_graph(kind: str, n: int, degree: int | None, rng: np.random.Generator) -> tuple[list[list[float]], list[float]]:
    """``(A, a0)``: row i of A lists whom vessel i listens to; only vessel 0 hears the reference."""
    A = [[0.0] * n for _ in range(n)]

    def edge(i: int, j: int) -> None:  # i listens to j
        if i != 0 and i != j:
            A[i][j] = 1.0

    if kind == "chain":
        for i in range(1, n):
            edge(i, i - 1)
    elif kind == "star":
        for i in range(1, n):
            edge(i, 0)
    elif kind == "tree":
        k = degree or DEGREE_DEFAULT["tree"]
        for i in range(1, n):
            edge(i, (i - 1) // k)
    elif kind == "ring":
        k = degree or DEGREE_DEFAULT["ring"]
        for i in range(1, n):
            for step in range(1, k + 1):
                edge(i, (i - step) % n)
                edge(i, (i + step) % n)
    elif kind == "random":
        k = degree or DEGREE_DEFAULT["random"]
        for i in range(1, n):
            edge(i, int(rng.integers(0, i)))
        for i in range(1, n):
            others = [j for j in range(1, n) if j != i and A[i][j] == 0.0]
            extra = max(0, min(k, n - 1) - int(sum(1 for a in A[i] if a > 0)))
            if others and extra:
                for j in rng.choice(others, size=min(extra, len(others)), replace=False):
                    edge(i, int(j))
    else:
        raise GeneratorError(f"must be one of {', '.join(GRAPHS)}, got {kind!r}", option="--graph")
    a0 = [1.0] + [0.0] * (n - 1)
    return A, a0


def reaches_all(A: list[list[float]], a0: list[float]) -> bool:
    """Every vessel is reachable from the reference along the edges (0 -> i if a0[i] > 0, j -> i if A[i][j] > 0)."""
    n = len(a0)
    reached = [a > 0 for a in a0]
    changed = True
    while changed:
        changed = False
        for i in range(n):
            if not reached[i] and any(A[i][j] > 0 and reached[j] for j in range(n)):
                reached[i] = changed = True
    return all(reached)


# ----------------------------------------------------------------------------------------------
# Formations (slots in the path frame: along-track a (forward +), cross-track c (left +))
# ----------------------------------------------------------------------------------------------

def formation_slots(kind: str, n: int, spacing: float) -> np.ndarray:
    """``(n, 2)`` slots ``[along, cross]`` in the path frame; slot 0 (the leader) is the origin."""
    s = float(spacing)
    if kind == "line":
        c = [0.0] + [((i + 1) // 2) * s * (1 if i % 2 else -1) for i in range(1, n)]
        pts = [(0.0, ci) for ci in c]
    elif kind == "column":
        pts = [(-i * s, 0.0) for i in range(n)]
    elif kind == "wedge":
        h = s / math.sqrt(2.0)
        pts = [(0.0, 0.0)] + [(-((i + 1) // 2) * h, ((i + 1) // 2) * h * (1 if i % 2 else -1)) for i in range(1, n)]
    elif kind == "circle":
        if n == 1:
            pts = [(0.0, 0.0)]
        else:
            R = s / (2.0 * math.sin(math.pi / n)) if n > 2 else s / 2.0
            pts = [(R * math.cos(2 * math.pi * i / n) - R, R * math.sin(2 * math.pi * i / n)) for i in range(n)]
    elif kind == "grid":
        cols = math.ceil(math.sqrt(n))
        raw = [(-(i // cols) * s, ((i % cols) - (cols - 1) / 2.0) * s) for i in range(n)]
        front = [i for i in range(n) if i < cols]
        lead = min(front, key=lambda i: (abs(raw[i][1]), raw[i][1]))
        order = [lead] + [i for i in range(n) if i != lead]
        a0, c0 = raw[lead]
        pts = [(raw[i][0] - a0, raw[i][1] - c0) for i in order]
    else:
        raise GeneratorError(f"must be one of {', '.join(FORMATIONS)}, got {kind!r}", option="--formation")
    return np.array(pts, dtype=float).reshape(n, 2)


def min_pair_distance(p: np.ndarray) -> float:
    """Smallest distance between two rows of ``p`` (inf for fewer than 2)."""
    if len(p) < 2:
        return math.inf
    best = math.inf
    for i in range(len(p) - 1):
        d = np.hypot(*(p[i + 1:] - p[i]).T)
        best = min(best, float(d.min()))
    return best


def _segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of points ``q`` (n, 2) to the segment a-b."""
    ab = b - a
    L2 = float(ab @ ab)
    t = np.clip(((q - a) @ ab) / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(q))
    return np.hypot(*(q - (a + t[:, None] * ab)).T)


# ----------------------------------------------------------------------------------------------
# The generator
# ----------------------------------------------------------------------------------------------

def moving_supported(base: dict[str, Any]) -> bool:
    """The scenario schema accepts moving obstacles ``{p: [x, y], v: [vx, vy]}`` (spec §17)."""
    probe = copy.deepcopy(base)
    probe["obstacles"] = [{"p": [1.0e4, 1.0e4], "v": [0.0, 0.0]}]
    try:
        scenario_from_dict(probe, source="<probe>")
    except ScenarioError as exc:
        if exc.key.startswith("obstacles"):
            return False
        raise
    return True


def _check_spec(spec: GeneratorSpec, base: dict[str, Any]) -> None:
    if not 1 <= spec.vessels <= 1000:
        raise GeneratorError(f"must be an integer in 1..1000, got {spec.vessels}", option="--vessels")
    if spec.graph not in GRAPHS:
        raise GeneratorError(f"must be one of {', '.join(GRAPHS)}, got {spec.graph!r}", option="--graph")
    if spec.formation not in FORMATIONS:
        raise GeneratorError(f"must be one of {', '.join(FORMATIONS)}, got {spec.formation!r}", option="--formation")
    if spec.degree is not None:
        if spec.graph not in DEGREE_DEFAULT:
            raise GeneratorError(f"applies to --graph {', '.join(DEGREE_DEFAULT)} only, not {spec.graph}",
                                 option="--degree")
        if not 1 <= spec.degree <= max(1, spec.vessels - 1):
            raise GeneratorError(f"must be an integer in 1..{max(1, spec.vessels - 1)} (N - 1), got {spec.degree}",
                                 option="--degree")
    R_hi = float(base["apf"]["R_hi"])
    if not (math.isfinite(spec.spacing) and spec.spacing > R_hi):
        raise GeneratorError(f"must be > apf.R_hi ({R_hi:g} m) so that the formation is outside the "
                             f"inter-vessel potential, got {spec.spacing!r}", option="--spacing")
    if not 0 <= spec.obstacles <= 1000:
        raise GeneratorError(f"must be an integer in 0..1000, got {spec.obstacles}", option="--obstacles")
    if not 0 <= spec.moving <= 1000:
        raise GeneratorError(f"must be an integer in 0..1000, got {spec.moving}", option="--moving")
    if spec.moving and not moving_supported(base):
        raise GeneratorError("moving contacts (spec §17) are not supported by this scenario schema: "
                             "obstacles must be fixed [x, y] pairs; use --moving 0", option="--moving")
    if not 0 <= spec.seed < 2 ** 63:
        raise GeneratorError(f"must be an integer in 0..2^63-1, got {spec.seed}", option="--seed")
    if spec.duration is not None and not (math.isfinite(spec.duration) and spec.duration > 0):
        raise GeneratorError(f"must be a positive number of seconds, got {spec.duration!r}", option="--duration")
    if not (math.isfinite(spec.recovery) and 0 <= spec.recovery <= 1e5):
        raise GeneratorError(f"must be a number of seconds in [0, 1e5], got {spec.recovery!r}", option="--recovery")
    jmax = 0.5 * (spec.spacing - R_hi)
    if spec.jitter is not None and not (math.isfinite(spec.jitter) and 0 <= spec.jitter < jmax):
        raise GeneratorError(f"must be in [0, (spacing - R_hi)/2) = [0, {jmax:g}) m so that the starts stay "
                             f"outside R_hi, got {spec.jitter!r}", option="--jitter")
    if not spec.name.strip():
        raise GeneratorError("must be a non-empty string", option="--name")


def generate(spec: GeneratorSpec) -> dict[str, Any]:
    """The raw scenario mapping for ``spec``, validated by the loader (``scenario_from_dict``).

    Raises:
        GeneratorError: bad input, or no obstacle layout satisfying the rules was found.
    """
    base = load_raw("default")
    _check_spec(spec, base)
    n = spec.vessels
    apf = base["apf"]
    R_hi, Ro_hi = float(apf["R_hi"]), float(apf["Ro_hi"])
    ref = base["reference"]
    v0 = np.array([float(ref["vx"]), float(ref["vy"])])
    U = float(np.hypot(*v0))
    fwd = v0 / U
    left = np.array([-fwd[1], fwd[0]])
    p00 = np.array([float(ref["x0"]), float(ref["y0"])])

    # graph (its own stream of the seed, so the layout does not depend on the graph kind)
    g_rng, p_rng, o_rng = (np.random.default_rng([spec.seed, k]) for k in range(3))
    A, a0 = make_graph(spec.graph, n, spec.degree, g_rng)

    slots_pf = formation_slots(spec.formation, n, spec.spacing)
    base_e = slots_pf[:, :1] * fwd + slots_pf[:, 1:] * left  # Earth-frame offsets
    jitter = 0.3 * (spec.spacing - R_hi) if spec.jitter is None else float(spec.jitter)
    ang = p_rng.uniform(0.0, 2 * math.pi, n)
    rad = jitter * np.sqrt(p_rng.uniform(0.0, 1.0, n))
    init = p00 + base_e + np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])

    depth = float(-slots_pf[:, 0].min())  # m behind the leader
    ss = float(base["metrics"]["ss_window"])
    t_lo = spec.clear_time + 10.0
    need_T = t_lo + 30.0 + depth / U + spec.recovery + ss
    T = spec.duration if spec.duration is not None else max(160.0, 10.0 * math.ceil(need_T / 10.0))
    t_hi = T - ss - spec.recovery - depth / U
    if (spec.obstacles or spec.moving) and t_hi <= t_lo:
        raise GeneratorError(
            f"too short for obstacles: the formation ({depth:.0f} m deep at {U:.2f} m/s) must pass them "
            f"{spec.recovery:g} s (--recovery) before the metrics window; needs >= {need_T - 30.0:.0f} s, "
            f"got {T:g}", option="--duration")

    fixed = _place_obstacles(spec, o_rng, slots_pf, init, p00, fwd, left, U, Ro_hi, t_lo, t_hi)
    moving = _place_moving(spec, o_rng, slots_pf, init, p00, fwd, left, U, Ro_hi, t_lo, t_hi, fixed)

    raw = copy.deepcopy(base)
    raw["name"] = spec.name
    raw["sim"]["T"] = float(T)
    v = raw["vessels"]
    for key in ("m_u", "m_r", "m_v"):
        v[key] = [float(base["vessels"][key][i % len(base["vessels"][key])]) for i in range(n)]
    raw["formation"] = {"base": [[round(float(x), 6) for x in b] for b in base_e],
                        "amp": [[0.0, 0.0] for _ in range(n)], "div": [1.0] * n, "phase": 0.0}
    raw["init"] = {"p": [[round(float(x), 6) for x in p] for p in init], "psi_deg": None,
                   "u": 0.0, "v": 0.0, "r": 0.0}
    raw["graph"] = {"A": A, "a0": a0}
    raw["obstacles"] = [[round(float(x), 4) for x in o] for o in fixed] + moving
    scenario_from_dict(raw, source=f"<generated {spec.name}>")  # validated on write
    return raw


def _slot_tracks(slots_pf: np.ndarray, p00: np.ndarray, fwd: np.ndarray, left: np.ndarray, U: float,
                 t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """Start and end points (Earth frame) of every slot's straight path over [t0, t1]."""
    base_e = slots_pf[:, :1] * fwd + slots_pf[:, 1:] * left
    return p00 + base_e + U * t0 * fwd, p00 + base_e + U * t1 * fwd


def _clear_early(q: np.ndarray, spec: GeneratorSpec, slots_pf: np.ndarray, p00: np.ndarray, fwd: np.ndarray,
                 left: np.ndarray, U: float, radius: float) -> bool:
    """Point q is farther than ``radius`` from every slot's path over the first ``clear_time`` s."""
    a, b = _slot_tracks(slots_pf, p00, fwd, left, U, 0.0, spec.clear_time)
    for i in range(len(a)):
        if _segment_distance(q[None, :], a[i], b[i])[0] <= radius:
            return False
    return True


def _place_obstacles(spec: GeneratorSpec, rng: np.random.Generator, slots_pf: np.ndarray, init: np.ndarray,
                     p00: np.ndarray, fwd: np.ndarray, left: np.ndarray, U: float, Ro_hi: float,
                     t_lo: float, t_hi: float) -> list[np.ndarray]:
    """Fixed obstacles by rejection sampling (rules in the module docstring)."""
    out: list[np.ndarray] = []
    if spec.obstacles == 0:
        return out
    c_slots = np.unique(np.round(slots_pf[:, 1], 6))
    half = 0.5 * spec.spacing
    c_min, c_max = float(c_slots.min()) - half, float(c_slots.max()) + half
    for _ in range(spec.obstacles):
        for _attempt in range(20000):
            t_b = rng.uniform(t_lo, t_hi)
            c_b = rng.uniform(c_min, c_max)
            if np.min(np.abs(c_slots - c_b)) < TRACK_OFFSET:
                continue
            q = p00 + U * t_b * fwd + c_b * left
            if np.min(np.hypot(*(init - q).T)) < Ro_hi + 2.0:
                continue
            if not _clear_early(q, spec, slots_pf, p00, fwd, left, U, Ro_hi):
                continue
            if out and min(float(np.hypot(*(q - o))) for o in out) < 2.0 * Ro_hi:
                continue
            out.append(q)
            break
        else:
            raise GeneratorError(f"no room for obstacle {len(out) + 1} under the placement rules (at least "
                                 f"{2 * Ro_hi:g} m apart in a {t_hi - t_lo:.0f} s stretch of the path): "
                                 f"use fewer obstacles or a longer --duration", option="--obstacles")
    return out


def _place_moving(spec: GeneratorSpec, rng: np.random.Generator, slots_pf: np.ndarray, init: np.ndarray,
                  p00: np.ndarray, fwd: np.ndarray, left: np.ndarray, U: float, Ro_hi: float,
                  t_lo: float, t_hi: float, fixed: list[np.ndarray]) -> list[dict[str, list[float]]]:
    """Moving contacts (spec §17): each crosses the formation's way at a random time in [t_lo, t_hi];
    it keeps ``Ro_hi`` from every slot's path during the first ``clear_time`` s and from the starts."""
    out: list[dict[str, list[float]]] = []
    T_check = np.linspace(0.0, spec.clear_time, 41)
    a, b = _slot_tracks(slots_pf, p00, fwd, left, U, 0.0, spec.clear_time)
    for _ in range(spec.moving):
        for _attempt in range(20000):
            t_x = rng.uniform(t_lo, t_hi)
            c_x = rng.uniform(float(slots_pf[:, 1].min()), float(slots_pf[:, 1].max()) + 1e-9)
            speed = rng.uniform(*MOVING_SPEED)
            heading = rng.uniform(math.radians(45), math.radians(135)) * (1 if rng.uniform() < 0.5 else -1)
            vel = speed * (math.cos(heading) * fwd + math.sin(heading) * left)
            meet = p00 + U * t_x * fwd + c_x * left
            p0 = meet - vel * t_x
            track = p0 + T_check[:, None] * vel
            if np.min(np.hypot(*(init - p0).T)) < Ro_hi + 2.0:
                continue
            if any(np.min(_segment_distance(track, a[i], b[i])) <= Ro_hi for i in range(len(a))):
                continue
            out.append({"p": [round(float(x), 4) for x in p0], "v": [round(float(x), 4) for x in vel]})
            break
        else:
            raise GeneratorError("no room for a moving contact under the placement rules", option="--moving")
    return out


def command_line(spec: GeneratorSpec) -> str:
    """The ``usvf scenario new`` options that reproduce ``spec``."""
    parts = [f"--vessels {spec.vessels}", f"--graph {spec.graph}"]
    if spec.degree is not None:
        parts.append(f"--degree {spec.degree}")
    parts += [f"--formation {spec.formation}", f"--spacing {spec.spacing:g}", f"--obstacles {spec.obstacles}"]
    if spec.moving:
        parts.append(f"--moving {spec.moving}")
    if spec.duration is not None:
        parts.append(f"--duration {spec.duration:g}")
    if spec.jitter is not None:
        parts.append(f"--jitter {spec.jitter:g}")
    if spec.recovery != RECOVERY_S:
        parts.append(f"--recovery {spec.recovery:g}")
    parts += [f"--seed {spec.seed}", f"--name {spec.name}"]
    return "usvf scenario new " + " ".join(parts)


def write_generated(spec: GeneratorSpec, out: Path) -> dict[str, Any]:
    """Generate, validate and write ``out`` (a comment line records the command); returns the raw mapping."""
    raw = generate(spec)
    sc = scenario_from_dict(raw, source=str(out))
    out = Path(out)
    tmp = out.with_name(f".{out.name}.gen.tmp")
    try:
        dump_scenario(sc, tmp)
        body = tmp.read_text(encoding="utf-8")
    finally:
        tmp.unlink(missing_ok=True)
    write_text(out, f"# {command_line(spec)} --out {out.name}\n{body}")
    scenario_from_dict(load_raw(out), source=str(out))  # the file as written loads
    return raw
