"""Scenario schema, loader and validation (ALGORITHM.md §11; rules of §0, §3, §8, §8.1).

A scenario is one YAML file with the sections of §11. Every section maps onto one frozen
dataclass whose field names are exactly the YAML keys, so ``sc.apf.R_lo`` is ``apf: {R_lo: ...}``.

Everything is checked at load time, before anything runs: unknown and missing keys at every
level, types, finiteness, list shapes against ``N = len(vessels.m_u)``, ranges and the
cross-key rules (``R_lo < R_hi``, integer step ratios, the graph reaching every vessel from
the virtual leader, actuator limits on the quantization grid, ...). The first problem found is
raised as a :class:`ScenarioError` that names the dotted key, the allowed range or shape and
the offending value.

YAML is read with YAML 1.2 core-schema scalars: only ``true``/``false`` are booleans (``yes``,
``no``, ``on``, ``off`` are strings, hence rejected where a boolean is expected), ``1e5`` is a
float, ``010`` is ten and ``1:30`` is a string. Duplicate keys in one mapping are an error.

Indices in key paths (``vessels.m_u[2]``, ``graph.A[1][3]``) are 0-based list positions;
vessel numbers in messages (e.g. unreachable vessels) are 1-based, as everywhere in the
project (§8.1).
"""

from __future__ import annotations

import copy
import difflib
import math
import numbers
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Final

import yaml

from . import limits

__all__ = [
    "ScenarioError",
    "SimCfg", "VesselsCfg", "DisturbanceCfg", "CurrentCfg", "ReferenceCfg", "FormationCfg",
    "InitCfg", "GraphCfg", "GuidanceCfg", "ApfCfg", "ControlCfg", "NnCfg", "QuantCfg",
    "MetricsCfg", "SensingCfg", "LinkCfg", "OutageCfg", "NodeFaultCfg", "CommsCfg", "Scenario",
    "shipped_scenarios", "resolve_scenario", "load_raw", "parse_override", "apply_overrides",
    "schema_keys", "scenario_from_dict", "scenario_from_text", "load_scenario", "scenario_to_dict", "dump_scenario",
    "comms_to_dict", "comms_from_dict",
]

#: Allowed values of the enumerated keys.
INSIDE_MODES: Final[tuple[str, ...]] = ("zero", "clamp")
#: §15 escape keys of ``apf`` (optional; omitted = default, written only when they differ from it).
ESCAPE_MODES: Final[tuple[str, ...]] = ("none", "vortex")
ESCAPE_GATES: Final[tuple[str, ...]] = ("course", "goal", "stall")
PAIR_GATES: Final[tuple[str, ...]] = ("headon", "ahead")
SWAY_MODES: Final[tuple[str, ...]] = ("injection", "direct", "none", "paper")
SIGN_MODES: Final[tuple[str, ...]] = ("sgn", "sat")
FAULT_NODES: Final[tuple[str, ...]] = ("guidance", "controller")

#: Relative tolerance of the "is an integer ratio" checks (dt_ctrl/dt_plant, T/dt_ctrl, tau_max/o).
RATIO_RTOL: Final[float] = 1e-9

_SCENARIO_DIR: Final[Path] = Path(__file__).resolve().parent / "scenarios"


# ----------------------------------------------------------------------------------------------
# Error
# ----------------------------------------------------------------------------------------------

class ScenarioError(ValueError):
    """An invalid scenario, scenario name or override.

    Attributes:
        key: dotted key path of the offending entry (``"apf.R_lo"``, ``"vessels.m_u[2]"``);
            ``""`` for problems of the file as a whole (unreadable, not YAML, not a mapping).
        source: where the data came from (file name, ``"<dict>"``, ``"<override>"``).
        message: what is wrong, naming the allowed range or shape and the value found.

    ``str(err)`` is ``"{source}: {key}: {message}"`` (``"{source}: {message}"`` if ``key`` is empty).
    """

    def __init__(self, message: str, *, key: str = "", source: str = "<dict>") -> None:
        super().__init__(message)
        self.message = message
        self.key = key
        self.source = source

    def __str__(self) -> str:
        if self.key:
            return f"{self.source}: {self.key}: {self.message}"
        return f"{self.source}: {self.message}"

    def __reduce__(self) -> tuple[Any, tuple[str, str, str]]:
        # Keyword-only arguments do not survive the default exception pickling (multiprocessing).
        return _rebuild_error, (self.message, self.key, self.source)


def _rebuild_error(message: str, key: str, source: str) -> ScenarioError:
    """Unpickling helper of :class:`ScenarioError`."""
    return ScenarioError(message, key=key, source=source)


# ----------------------------------------------------------------------------------------------
# Schema: one frozen dataclass per section, field names = YAML keys
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, kw_only=True, slots=True)
class SimCfg:
    """``sim``: duration and the rates (§8). ``dt_ctrl/dt_plant``, ``T/dt_ctrl`` and ``dt_guid/dt_ctrl``
    are integers."""

    T: float  #: simulated duration, s
    dt_plant: float  #: RK4 step of the plant, s
    dt_ctrl: float  #: controller / quantizer period (zero-order hold), s
    #: guidance period (optional key), a whole multiple of dt_ctrl; None = dt_ctrl (guidance at every
    #: control step, as before). A value equal to dt_ctrl is stored as None (the same scenario).
    dt_guid: float | None = None

    @property
    def guid_every(self) -> int:
        """Control steps per guidance step, ``m = dt_guid / dt_ctrl`` (1 without ``dt_guid``); guidance
        runs at the steps k with ``k % m == 0`` (spec §6 (F2))."""
        return 1 if self.dt_guid is None else round(self.dt_guid / self.dt_ctrl)

    @property
    def n_sub(self) -> int:
        """RK4 sub-steps per control step, ``dt_ctrl / dt_plant``."""
        return round(self.dt_ctrl / self.dt_plant)

    @property
    def K(self) -> int:
        """Number of control steps, ``round(T / dt_ctrl)``."""
        return round(self.T / self.dt_ctrl)

    def t(self, k: int) -> float:
        """Time of control step ``k``, ``k * dt_ctrl`` (never accumulated, §8.1)."""
        return k * self.dt_ctrl


@dataclass(frozen=True, kw_only=True, slots=True)
class VesselsCfg:
    """``vessels``: per-vessel masses (length N each) and shared hydrodynamic coefficients (P3)."""

    m_u: tuple[float, ...]  #: surge mass incl. added mass, kg; its length defines N
    m_r: tuple[float, ...]  #: yaw inertia, kg m^2
    m_v: tuple[float, ...]  #: sway mass, kg
    X_uuu: float
    X_uu: float
    X_u: float
    m_23: float
    N_rr: float
    N_r: float
    N_vr: float
    Y_v: float
    Y_vv: float
    Y_rv: float


@dataclass(frozen=True, kw_only=True, slots=True)
class DisturbanceCfg:
    """``disturbance``: amplitudes of ``tau_uw = A_u sin t``, ``tau_vw = A_v cos t``,
    ``tau_rw = A_r (sin t + cos t)`` (P3); also the controller's bounds d̄ (C2)."""

    A_u: float  #: N
    A_v: float  #: N
    A_r: float  #: N m


@dataclass(frozen=True, kw_only=True, slots=True)
class CurrentCfg:
    """``current``: constant uniform ocean current (P1, R4)."""

    u_c: float  #: speed, m/s
    phi_c_deg: float  #: direction it flows towards, deg from +x
    known: bool  #: the guidance compensates it (G5)

    @property
    def velocity(self) -> tuple[float, float]:
        """Earth-frame current ``V_c = u_c [cos phi_c, sin phi_c]``, m/s."""
        phi = math.radians(self.phi_c_deg)
        return (self.u_c * math.cos(phi), self.u_c * math.sin(phi))


@dataclass(frozen=True, kw_only=True, slots=True)
class ReferenceCfg:
    """``reference``: straight virtual-leader path ``p_0(t) = [x0 + vx t, y0 + vy t]`` (§1)."""

    x0: float
    vx: float
    y0: float
    vy: float


@dataclass(frozen=True, kw_only=True, slots=True)
class FormationCfg:
    """``formation``: offsets ``p_id(t) = base_i + amp_i * cos((t + phase)/div_i)`` (G1)."""

    base: tuple[tuple[float, float], ...]  #: N pairs, m
    amp: tuple[tuple[float, float], ...]  #: N pairs, m
    div: tuple[float, ...]  #: N positive divisors, s (FormationOffset needs div > 0)
    phase: float  #: s


@dataclass(frozen=True, kw_only=True, slots=True)
class InitCfg:
    """``init``: initial state of every vessel (§8, R23)."""

    p: tuple[tuple[float, float], ...]  #: N positions, m
    psi_deg: float | tuple[float, ...] | None  #: None: course of the reference; scalar: all; list: per vessel
    u: float  #: m/s (all vessels)
    v: float  #: m/s
    r: float  #: rad/s
    #: optional key: accept vessels starting closer than apf.R_lo or within apf.Ro_lo of an obstacle
    allow_overlap: bool = False

    def psi0(self, i: int, reference: ReferenceCfg) -> float:
        """Initial heading of vessel ``i`` (0-based), rad."""
        if self.psi_deg is None:
            return math.atan2(reference.vy, reference.vx)
        if isinstance(self.psi_deg, tuple):
            return math.radians(self.psi_deg[i])
        return math.radians(self.psi_deg)


@dataclass(frozen=True, kw_only=True, slots=True)
class GraphCfg:
    """``graph``: row ``i`` of ``A`` lists whom vessel ``i`` listens to; ``a0[i]`` its weight on
    the virtual leader (§3). Indices are 0-based."""

    A: tuple[tuple[float, ...], ...]  #: N x N, entries >= 0, zero diagonal
    a0: tuple[float, ...]  #: N, entries >= 0

    def neighbors(self, i: int) -> tuple[tuple[int, float], ...]:
        """``(j, a_ij)`` for every vessel ``j`` that vessel ``i`` listens to (``a_ij > 0``)."""
        return tuple((j, a) for j, a in enumerate(self.A[i]) if a > 0.0)

    def degree(self, i: int) -> float:
        """``d_i = sum_j a_ij + a_i0`` (R3); > 0 for every valid graph.

        Summed exactly as ``GuidanceParams.degree`` does (neighbours in id order, then a_i0), so the
        hand distances of the simulator and of the nodes agree to the bit for any weights."""
        return float(sum(w for _, w in self.neighbors(i)) + self.a0[i])

    def hops(self) -> tuple[int, ...]:
        """§16.2: ``hop(i)``, the number of edges from node 0 to vessel ``i`` in the nominal graph
        (1 for a vessel with ``a0[i] > 0``; edges j -> i for ``A[i][j] > 0``), by breadth-first search."""
        n = len(self.a0)
        hop = [0 if a > 0.0 else -1 for a in self.a0]
        level = [i for i in range(n) if hop[i] == 0]
        depth = 0
        while level:
            depth += 1
            for i in level:
                hop[i] = depth
            nxt = [i for i in range(n) if hop[i] < 0 and any(self.A[i][j] > 0.0 for j in level)]
            for i in nxt:
                hop[i] = 0  # claimed; set at the next level
            level = nxt
        return tuple(hop)

    def is_parent(self, i: int, j: int) -> bool:
        """§16.2: ``(i, j)`` is a parent edge of vessel ``i`` (``A[i][j] > 0`` and ``hop(j) < hop(i)``)."""
        h = self.hops()
        return self.A[i][j] > 0.0 and h[j] < h[i]


@dataclass(frozen=True, kw_only=True, slots=True)
class GuidanceCfg:
    """``guidance``: kinematic law (G0)-(G9) and command filter (F1)."""

    K: tuple[float, float]  #: diag(k_1, k_2), m/s
    delta0: float  #: hand-position constant, m
    eps: float  #: smoothing constant of Pi, m
    u_min: float  #: surge command limits, m/s
    u_max: float
    r_max: float  #: |r_d| limit, rad/s
    T_f: float  #: command-filter time constant, s
    degree_normalize: bool  #: C1
    neighbor_hand: bool  #: C3
    lead_comp: bool  #: C4
    sway_comp: str  #: one of SWAY_MODES
    eps_v: float  #: injection regulariser, m


@dataclass(frozen=True, kw_only=True, slots=True)
class ApfCfg:
    """``apf``: inter-vessel (A1)-(A2) and obstacle (A3)-(A4) potentials, repulsion gains (A5)."""

    R_lo: float  #: collision bound, m
    R_hi: float  #: inter-vessel influence bound, m
    inside: str  #: one of INSIDE_MODES
    eps_b: float  #: finite-barrier offset, m
    Ro_lo: float  #: obstacle safety radius, m
    Ro_hi: float  #: obstacle influence radius, m
    R_ts: float  #: obstacle gain ("inflated radius"), m
    eta_s: float  #: obstacle field coefficient
    rho_min: float  #: clearance clamp, m
    dg_floor: float  #: d_0, m
    T_c: float  #: constant "t" of the inter-vessel term, s
    T_o: float  #: constant "t" of the obstacle term, s
    escape: str = "none"  #: §15: "none" or "vortex"
    esc_kappa_o: float = 1.0  #: (E1) tangential/radial ratio (>= 0)
    esc_ell_b: float = 0.5  #: (E2) starboard bias, m (>= 0)
    esc_hyst: float = 1.0  #: (E4) release band beyond Ro_hi, m (> 0)
    esc_gate: str = "course"  #: (E3) leader gate
    esc_gate_follower: str | None = "stall"  #: (E3) follower gate (None = esc_gate)
    esc_v_stall: float = 0.5  #: (E3) m/s (> 0)
    esc_ahead_pow: float = 1.0  #: (E3) exponent (> 0)
    esc_kappa_c: float = 2.0  #: (E5) pair ratio (>= 0)
    esc_pair_gate: str = "headon"  #: (E5) "headon" or "ahead"


#: The optional keys of ``apf`` (§15) and their defaults.
_APF_OPTIONAL: Final[dict[str, Any]] = {
    "escape": "none", "esc_kappa_o": 1.0, "esc_ell_b": 0.5, "esc_hyst": 1.0, "esc_gate": "course",
    "esc_gate_follower": "stall", "esc_v_stall": 0.5, "esc_ahead_pow": 1.0, "esc_kappa_c": 2.0,
    "esc_pair_gate": "headon",
}


@dataclass(frozen=True, kw_only=True, slots=True)
class ControlCfg:
    """``control``: dynamic controller (C1)-(C5) and actuator limits (Q1)."""

    l_u: float
    l_r: float
    b_u: float
    b_r: float
    eta_u: float
    eta_r: float
    use_dbar: bool
    rho_u: float
    rho_r: float
    gamma1: float  #: NN rate, surge
    gamma2: float  #: alpha rate, surge
    gamma3: float  #: NN rate, yaw
    gamma4: float  #: alpha rate, yaw
    sigma_a: float
    sigma_W: float
    alpha0: float
    alpha_min: float
    alpha_max: float
    sign: str  #: one of SIGN_MODES
    phi_b: float  #: boundary layer of sat(s/phi_b)
    I_max: float  #: integral clamp
    tau_u_max: float | None  #: None: no limit; else a multiple of quant.o_u, N
    tau_r_max: float | None  #: None: no limit; else a multiple of quant.o_r, N m


@dataclass(frozen=True, kw_only=True, slots=True)
class NnCfg:
    """``nn``: RBF grid (C3): centres per input axis and widths."""

    c_u: tuple[float, ...]
    c_v: tuple[float, ...]
    c_r: tuple[float, ...]
    w_u: float
    w_v: float
    w_r: float


@dataclass(frozen=True, kw_only=True, slots=True)
class QuantCfg:
    """``quant``: quantization steps (Q1)."""

    o_u: float  #: N
    o_r: float  #: N m


@dataclass(frozen=True, kw_only=True, slots=True)
class MetricsCfg:
    """``metrics``: steady-state window and convergence criterion (§12)."""

    ss_window: float  #: s, <= sim.T
    conv_thresh: float  #: m
    conv_hold: float  #: s


@dataclass(frozen=True, kw_only=True, slots=True)
class SensingCfg:
    """``sensing`` (optional section): collision-sensing range; None = unlimited (R27)."""

    range: float | None = None  #: m


@dataclass(frozen=True, kw_only=True, slots=True)
class LinkCfg:
    """``comms.links[]``: one directed link sender -> receiver (1-based) overriding the defaults (§16.1).

    YAML keys ``from``, ``to``, ``loss``, ``delay``, ``jitter`` (``from`` is stored as ``src``)."""

    src: int  #: sender vessel (YAML ``from``), 1-based
    dst: int  #: receiver vessel (YAML ``to``), 1-based
    loss: float | None = None  #: None = comms.loss
    delay: float | None = None  #: s; None = comms.delay
    jitter: float | None = None  #: s; None = comms.jitter


@dataclass(frozen=True, kw_only=True, slots=True)
class OutageCfg:
    """``comms.outages[]``: every broadcast sent in [t0, t1) from/to ``vessels``, or on ``links``, is lost."""

    t0: float  #: s
    t1: float  #: s, > t0
    vessels: tuple[int, ...] = ()  #: 1-based; cuts every link with v as sender or receiver
    links: tuple[tuple[int, int], ...] = ()  #: directed (sender, receiver), 1-based


@dataclass(frozen=True, kw_only=True, slots=True)
class NodeFaultCfg:
    """``comms.node_faults[]``: the guidance or controller node of ``vessel`` stops in [t0, t1) (§16.3)."""

    t0: float  #: s
    t1: float  #: s, > t0
    vessel: int  #: 1-based
    node: str  #: one of FAULT_NODES


@dataclass(frozen=True, kw_only=True, slots=True)
class CommsCfg:
    """``comms`` (optional section, §16): lossy links, outages, node faults and the degradation thresholds.

    Absent = ideal links (every earlier result unchanged, bit for bit). Every key has the default of §16.1."""

    seed: int = 1  #: every random draw derives from it, in [0, 2^64)
    loss: float = 0.0  #: default loss probability per broadcast and link, [0, 1]
    delay: float = 0.0  #: default delay, s (rounded up to whole dt_ctrl)
    jitter: float = 0.0  #: extra uniform delay in [0, jitter] s per broadcast (order preserved)
    links: tuple[LinkCfg, ...] = ()
    outages: tuple[OutageCfg, ...] = ()
    node_faults: tuple[NodeFaultCfg, ...] = ()
    stale_after: float = 0.2  #: s
    lost_after: float = 1.0  #: s, >= stale_after
    cmd_stale_after: float = 0.2  #: s
    cmd_lost_after: float = 1.0  #: s, >= cmd_stale_after
    stop_time: float = 5.0  #: s, T_stop of the fail-safe surge ramp


@dataclass(frozen=True, kw_only=True, slots=True)
class Scenario:
    """A complete, validated scenario (§11)."""

    name: str
    sim: SimCfg
    vessels: VesselsCfg
    disturbance: DisturbanceCfg
    current: CurrentCfg
    reference: ReferenceCfg
    formation: FormationCfg
    init: InitCfg
    graph: GraphCfg
    guidance: GuidanceCfg
    apf: ApfCfg
    obstacles: tuple[tuple[float, float], ...]  #: obstacle centres, m (may be empty)
    control: ControlCfg
    nn: NnCfg
    quant: QuantCfg
    metrics: MetricsCfg
    sensing: SensingCfg = SensingCfg()
    comms: CommsCfg | None = None  #: §16; None = ideal links
    #: §17 velocities of the obstacles (m/s), one per obstacle; () when every obstacle is fixed. Written
    #: in the file as ``obstacles: [{p: [x, y], v: [vx, vy]}, ...]``; ``obstacles`` holds p at t = 0.
    obstacle_v: tuple[tuple[float, float], ...] = ()

    @property
    def N(self) -> int:
        """Number of vessels, ``len(vessels.m_u)``."""
        return len(self.vessels.m_u)

    @property
    def B(self) -> int:
        """Number of obstacles."""
        return len(self.obstacles)

    @property
    def moving(self) -> bool:
        """§17: some obstacle moves (a nonzero velocity)."""
        return any(vx != 0.0 or vy != 0.0 for vx, vy in self.obstacle_v)

    def obstacle_velocities(self) -> tuple[tuple[float, float], ...]:
        """§17: the velocity of every obstacle, (0.0, 0.0) for a fixed one (scenario order)."""
        v = self.obstacle_v
        return tuple(v[b] if b < len(v) else (0.0, 0.0) for b in range(len(self.obstacles)))


#: Section name -> dataclass, in file order.
_SECTIONS: Final[tuple[tuple[str, type], ...]] = (
    ("sim", SimCfg), ("vessels", VesselsCfg), ("disturbance", DisturbanceCfg),
    ("current", CurrentCfg), ("reference", ReferenceCfg), ("formation", FormationCfg),
    ("init", InitCfg), ("graph", GraphCfg), ("guidance", GuidanceCfg), ("apf", ApfCfg),
    ("control", ControlCfg), ("nn", NnCfg), ("quant", QuantCfg), ("metrics", MetricsCfg),
    ("sensing", SensingCfg), ("comms", CommsCfg),
)
_SECTION_CLS: Final[Mapping[str, type]] = dict(_SECTIONS)
_LEAF_TOP: Final[tuple[str, ...]] = ("name", "obstacles")
_OPTIONAL_TOP: Final[frozenset[str]] = frozenset({"sensing", "comms"})
#: Fields of :class:`Scenario` that are no key of the file (``obstacle_v`` is written inside ``obstacles``).
_DERIVED_TOP: Final[frozenset[str]] = frozenset({"obstacle_v"})


def _field_names(cls: type) -> tuple[str, ...]:
    """Keys of one section = the dataclass's field names (of a scenario: without the derived ``obstacle_v``)."""
    return tuple(f.name for f in fields(cls) if not (cls is Scenario and f.name in _DERIVED_TOP))


_TOP_KEYS: Final[tuple[str, ...]] = _field_names(Scenario)


def schema_keys() -> tuple[str, ...]:
    """Every settable dotted key (``"name"``, ``"obstacles"``, ``"sim.T"``, ...), in file order."""
    out: list[str] = []
    for top in _TOP_KEYS:
        cls = _SECTION_CLS.get(top)
        if cls is None:
            out.append(top)
        else:
            out.extend(f"{top}.{k}" for k in _field_names(cls))
    return tuple(out)


# ----------------------------------------------------------------------------------------------
# YAML 1.2 core-schema loader (strict scalars, no duplicate keys)
# ----------------------------------------------------------------------------------------------

_PLAIN_TAGS: Final[frozenset[str]] = frozenset(
    {"tag:yaml.org,2002:bool", "tag:yaml.org,2002:int", "tag:yaml.org,2002:float"})


class _Loader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 core-schema booleans and numbers, rejecting duplicate keys and
    documents whose aliases expand to more than ``limits.MAX_YAML_NODES`` values (a 1 kB alias
    "bomb" expands to gigabytes)."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        """Compose as PyYAML does, counting the values an alias (``*a``) stands for."""
        is_alias = isinstance(self.peek_event(), yaml.AliasEvent)
        mark = self.peek_event().start_mark
        node = super().compose_node(parent, index)
        if not hasattr(self, "_expanded"):
            self._expanded, self._sizes = 0, {}
        self._expanded += _node_size(node, self._sizes) if is_alias else 1
        if self._expanded > limits.MAX_YAML_NODES:
            raise yaml.composer.ComposerError(
                None, None, f"the document expands to more than {limits.MAX_YAML_NODES} values "
                "(anchors and aliases &a/*a repeat values): refused", mark)
        return node

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        """Build a mapping; a key that occurs twice is an error (PyYAML would keep the last)."""
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if isinstance(key, Mapping | list):
                continue  # unhashable; the base class reports it
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark,
                    f"found duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node: yaml.ScalarNode) -> int:
        """Decimal integer (``010`` is ten, not octal eight)."""
        return int(self.construct_scalar(node))


def _node_size(node: Any, memo: dict[int, int]) -> int:
    """Values a composed YAML node stands for, aliases expanded (memoised per node)."""
    got = memo.get(id(node))
    if got is not None:
        return got
    if isinstance(node, yaml.SequenceNode):
        n = 1 + sum(_node_size(c, memo) for c in node.value)
    elif isinstance(node, yaml.MappingNode):
        n = 1 + sum(_node_size(k, memo) + _node_size(v, memo) for k, v in node.value)
    else:
        n = 1
    memo[id(node)] = n
    return n


# Own copy of the resolver table (never touch SafeLoader's), minus the YAML 1.1 bool/int/float rules.
_Loader.yaml_implicit_resolvers = {
    ch: [(tag, rx) for tag, rx in rules if tag not in _PLAIN_TAGS]
    for ch, rules in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:int", re.compile(r"^[-+]?[0-9]+$"), list("-+0123456789"))
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?"
               r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"),
    list("-+0123456789."))
_Loader.add_constructor("tag:yaml.org,2002:int", _Loader.construct_yaml_int)


def _yaml_load(text: str, *, source: str) -> Any:
    """Parse YAML text with :class:`_Loader`; syntax errors become :class:`ScenarioError`."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    except yaml.YAMLError as exc:
        raise ScenarioError(f"invalid YAML: {exc}", source=source) from exc
    except RecursionError:
        raise ScenarioError("invalid YAML: nested too deeply", source=source) from None


class _Quoted(str):
    """A string value that :func:`dump_scenario` writes double-quoted (keys stay plain)."""

    __slots__ = ()


class _Dumper(yaml.SafeDumper):
    """Block mappings, flow-style lists, double-quoted string values."""


_Dumper.add_representer(
    list, lambda d, data: d.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True))
_Dumper.add_representer(
    _Quoted, lambda d, data: d.represent_scalar("tag:yaml.org,2002:str", str(data), style='"'))


# ----------------------------------------------------------------------------------------------
# Value checks (each raises ScenarioError naming key, allowed range and the value found)
# ----------------------------------------------------------------------------------------------

def _show(value: Any, limit: int = 80) -> str:
    """Short YAML-flavoured rendering of a value for messages."""
    if value is None:
        text = "null"
    elif isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = repr(value)
    elif isinstance(value, str):
        text = repr(value)
    elif isinstance(value, Mapping):
        text = "{" + ", ".join(f"{k}: {_show(v, limit)}" for k, v in value.items()) + "}"
    elif isinstance(value, list | tuple):
        text = "[" + ", ".join(_show(v, limit) for v in value) + "]"
    else:
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _kind(value: Any) -> str:
    """Rendering of a wrong-typed value: its text and YAML type."""
    if value is None:
        return "null"
    names = {bool: "boolean", str: "string", dict: "mapping", list: "list"}
    return f"{_show(value)} ({names.get(type(value), type(value).__name__)})"


@dataclass(frozen=True, kw_only=True, slots=True)
class _Ctx:
    """Where a value sits: its dotted key and the data source (for error messages)."""

    key: str
    source: str

    def at(self, sub: str | int) -> _Ctx:
        """Context of a child: ``.name`` for mapping keys, ``[i]`` for list positions."""
        if isinstance(sub, int):
            key = f"{self.key}[{sub}]"
        else:
            key = f"{self.key}.{sub}" if self.key else sub
        return _Ctx(key=key, source=self.source)

    def error(self, message: str) -> ScenarioError:
        """A ScenarioError at this key."""
        return ScenarioError(message, key=self.key, source=self.source)


def _bound(x: float) -> str:
    """A bound for messages: ``0`` rather than ``0.0``."""
    return str(int(x)) if float(x).is_integer() else repr(float(x))


def _range_text(*, gt: float | None, ge: float | None, lt: float | None, le: float | None) -> str:
    """``" > 0"``, ``" >= 0"``, ``" in (0, 1]"``, ``""``, ... for the messages."""
    lo = f"({_bound(gt)}" if gt is not None else (f"[{_bound(ge)}" if ge is not None else "")
    hi = f"{_bound(lt)})" if lt is not None else (f"{_bound(le)}]" if le is not None else "")
    if lo and hi:
        return f" in {lo}, {hi}"
    if lo:
        return (" > " if gt is not None else " >= ") + lo[1:]
    if hi:
        return (" < " if lt is not None else " <= ") + hi[:-1]
    return ""


def _number(value: Any, ctx: _Ctx, *, gt: float | None = None, ge: float | None = None,
            lt: float | None = None, le: float | None = None, nonzero: bool = False) -> float:
    """A real finite number (ints accepted, booleans not) within the given bounds, as float."""
    what = "a finite " + ("nonzero " if nonzero else "") + "number" + _range_text(gt=gt, ge=ge, lt=lt, le=le)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ctx.error(f"must be {what}, got {_kind(value)}")
    try:
        x = float(value)
    except OverflowError:
        x = math.inf
    if not math.isfinite(x):
        raise ctx.error(f"must be {what}, got {_show(x)}")
    if ((gt is not None and not x > gt) or (ge is not None and not x >= ge)
            or (lt is not None and not x < lt) or (le is not None and not x <= le)
            or (nonzero and x == 0.0)):
        raise ctx.error(f"must be {what}, got {_show(x)}")
    return x


def _opt_number(value: Any, ctx: _Ctx, *, gt: float) -> float | None:
    """``null`` or a finite number > gt."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ctx.error(f"must be null or a finite number > {gt:g}, got {_kind(value)}")
    try:
        x = float(value)
    except OverflowError:
        x = math.inf
    if not math.isfinite(x) or not x > gt:
        raise ctx.error(f"must be null or a finite number > {gt:g}, got {_show(x)}")
    return x


def _boolean(value: Any, ctx: _Ctx) -> bool:
    """A YAML boolean (``true``/``false``)."""
    if isinstance(value, bool):
        return value
    hint = ""
    if isinstance(value, str) and value.lower() in {"yes", "no", "on", "off", "y", "n"}:
        hint = " (YAML 1.2: yes/no/on/off are strings)"
    raise ctx.error(f"must be a boolean (true or false), got {_kind(value)}{hint}")


def _enum(value: Any, ctx: _Ctx, choices: Sequence[str]) -> str:
    """One of the given strings (case-sensitive)."""
    if isinstance(value, str) and value in choices:
        return value
    allowed = ", ".join(repr(c) for c in choices)
    raise ctx.error(f"must be one of {allowed}, got {_kind(value)}")


def _seq(value: Any, ctx: _Ctx, what: str) -> list[Any]:
    """A YAML list (tuples accepted for dicts built in Python)."""
    if isinstance(value, list | tuple):
        return list(value)
    raise ctx.error(f"must be {what}, got {_kind(value)}")


def _numbers(value: Any, ctx: _Ctx, *, n: int | None, n_text: str = "", nonempty: bool = False,
             **bounds: Any) -> tuple[float, ...]:
    """A list of finite numbers, of length ``n`` if given (``n_text`` explains where n comes from)."""
    rng = _range_text(**{k: bounds.get(k) for k in ("gt", "ge", "lt", "le")})
    nz = "nonzero " if bounds.get("nonzero") else ""
    if n is not None:
        what = f"a list of {n} finite {nz}numbers{rng}{n_text}"
    else:
        what = f"a {'non-empty ' if nonempty else ''}list of finite {nz}numbers{rng}"
    items = _seq(value, ctx, what)
    if (n is not None and len(items) != n) or (nonempty and not items):
        raise ctx.error(f"must be {what}, got a list of {len(items)}")
    return tuple(_number(x, ctx.at(i), **bounds) for i, x in enumerate(items))


def _pair(value: Any, ctx: _Ctx) -> tuple[float, float]:
    """An ``[x, y]`` pair of finite numbers."""
    items = _seq(value, ctx, "an [x, y] pair of finite numbers")
    if len(items) != 2:
        raise ctx.error(f"must be an [x, y] pair of finite numbers, got a list of {len(items)}")
    return (_number(items[0], ctx.at(0)), _number(items[1], ctx.at(1)))


def _pairs(value: Any, ctx: _Ctx, *, n: int | None, n_text: str = "") -> tuple[tuple[float, float], ...]:
    """A list of ``[x, y]`` pairs, ``n`` of them if given."""
    what = (f"a list of {n} [x, y] pairs{n_text}" if n is not None
            else "a list of [x, y] pairs (use [] for none)")
    items = _seq(value, ctx, what)
    if n is not None and len(items) != n:
        raise ctx.error(f"must be {what}, got a list of {len(items)}")
    return tuple(_pair(x, ctx.at(i)) for i, x in enumerate(items))


def _is_multiple(x: float, step: float) -> bool:
    """``x`` is an integer multiple of ``step`` within :data:`RATIO_RTOL` (relative)."""
    ratio = x / step
    n = round(ratio)
    return n >= 1 and abs(ratio - n) <= RATIO_RTOL * n


def _section(raw: Any, ctx: _Ctx, cls: type, *, optional: frozenset[str] = frozenset()) -> Mapping[str, Any]:
    """Check that ``raw`` is a mapping with exactly the keys of ``cls`` (minus ``optional``)."""
    allowed = _field_names(cls)
    if not isinstance(raw, Mapping):
        raise ctx.error(f"must be a mapping with keys {', '.join(allowed)}; got {_kind(raw)}")
    for k in raw:
        if k not in allowed:
            close = difflib.get_close_matches(str(k), allowed, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            where = f"in {ctx.key}" if ctx.key else "at the top level"
            raise ctx.at(str(k)).error(f"unknown key (allowed {where}: {', '.join(allowed)}){hint}")
    for k in allowed:
        if k not in raw and k not in optional:
            where = f"{ctx.key}" if ctx.key else "a scenario"
            raise ctx.at(k).error(f"missing required key ({where} needs: {', '.join(allowed)})")
    return raw


# ----------------------------------------------------------------------------------------------
# Section parsers
# ----------------------------------------------------------------------------------------------

def _parse_sim(raw: Any, ctx: _Ctx) -> SimCfg:
    m = _section(raw, ctx, SimCfg, optional=frozenset({"dt_guid"}))
    T = _number(m["T"], ctx.at("T"), gt=0)
    dt_plant = _number(m["dt_plant"], ctx.at("dt_plant"), gt=0)
    dt_ctrl = _number(m["dt_ctrl"], ctx.at("dt_ctrl"), gt=0)
    if not _is_multiple(dt_ctrl, dt_plant):
        raise ctx.at("dt_ctrl").error(
            f"must be an integer multiple (>= 1) of sim.dt_plant ({dt_plant!r}), "
            f"got {dt_ctrl!r} (ratio {dt_ctrl / dt_plant:.12g})")
    if not _is_multiple(T, dt_ctrl):
        raise ctx.at("T").error(
            f"must be an integer multiple (>= 1) of sim.dt_ctrl ({dt_ctrl!r}), "
            f"got {T!r} (ratio {T / dt_ctrl:.12g})")
    dt_guid = m.get("dt_guid")
    if dt_guid is not None:
        dt_guid = _number(dt_guid, ctx.at("dt_guid"), gt=0)
        if not _is_multiple(dt_guid, dt_ctrl):
            raise ctx.at("dt_guid").error(
                f"must be a whole multiple (>= 1) of sim.dt_ctrl ({dt_ctrl!r}): guidance runs every "
                f"m = dt_guid/dt_ctrl control steps; got {dt_guid!r} (ratio {dt_guid / dt_ctrl:.12g})")
        if round(dt_guid / dt_ctrl) == 1:
            dt_guid = None  # the default: guidance at every control step
    return SimCfg(T=T, dt_plant=dt_plant, dt_ctrl=dt_ctrl, dt_guid=dt_guid)


def _parse_vessels(raw: Any, ctx: _Ctx) -> VesselsCfg:
    m = _section(raw, ctx, VesselsCfg)
    m_u = _numbers(m["m_u"], ctx.at("m_u"), n=None, nonempty=True, gt=0)
    n, n_text = len(m_u), f" (N = len(vessels.m_u) = {len(m_u)})"
    m_r = _numbers(m["m_r"], ctx.at("m_r"), n=n, n_text=n_text, gt=0)
    m_v = _numbers(m["m_v"], ctx.at("m_v"), n=n, n_text=n_text, gt=0)
    coeffs = {k: _number(m[k], ctx.at(k)) for k in _field_names(VesselsCfg) if k not in ("m_u", "m_r", "m_v")}
    return VesselsCfg(m_u=m_u, m_r=m_r, m_v=m_v, **coeffs)


def _parse_disturbance(raw: Any, ctx: _Ctx) -> DisturbanceCfg:
    m = _section(raw, ctx, DisturbanceCfg)
    # Amplitudes are also the controller's bounds d̄ = A/m (C2), hence non-negative.
    return DisturbanceCfg(**{k: _number(m[k], ctx.at(k), ge=0) for k in _field_names(DisturbanceCfg)})


def _parse_current(raw: Any, ctx: _Ctx) -> CurrentCfg:
    m = _section(raw, ctx, CurrentCfg)
    return CurrentCfg(u_c=_number(m["u_c"], ctx.at("u_c"), ge=0),
                      phi_c_deg=_number(m["phi_c_deg"], ctx.at("phi_c_deg")),
                      known=_boolean(m["known"], ctx.at("known")))


def _parse_reference(raw: Any, ctx: _Ctx) -> ReferenceCfg:
    m = _section(raw, ctx, ReferenceCfg)
    return ReferenceCfg(**{k: _number(m[k], ctx.at(k)) for k in _field_names(ReferenceCfg)})


def _parse_formation(raw: Any, ctx: _Ctx, n: int, n_text: str) -> FormationCfg:
    m = _section(raw, ctx, FormationCfg)
    return FormationCfg(base=_pairs(m["base"], ctx.at("base"), n=n, n_text=n_text),
                        amp=_pairs(m["amp"], ctx.at("amp"), n=n, n_text=n_text),
                        div=_numbers(m["div"], ctx.at("div"), n=n, n_text=n_text, gt=0),
                        phase=_number(m["phase"], ctx.at("phase")))


def _parse_init(raw: Any, ctx: _Ctx, n: int, n_text: str) -> InitCfg:
    m = _section(raw, ctx, InitCfg, optional=frozenset({"allow_overlap"}))
    p = _pairs(m["p"], ctx.at("p"), n=n, n_text=n_text)
    raw_psi = m["psi_deg"]
    psi: float | tuple[float, ...] | None
    if raw_psi is None:
        psi = None
    elif isinstance(raw_psi, list | tuple):
        psi = _numbers(raw_psi, ctx.at("psi_deg"), n=n, n_text=n_text)
    elif isinstance(raw_psi, bool) or not isinstance(raw_psi, numbers.Real):
        raise ctx.at("psi_deg").error(
            f"must be null (course of the reference), a finite number or a list of {n} "
            f"finite numbers{n_text}, got {_kind(raw_psi)}")
    else:
        psi = _number(raw_psi, ctx.at("psi_deg"))
    overlap = _boolean(m["allow_overlap"], ctx.at("allow_overlap")) if "allow_overlap" in m else False
    return InitCfg(p=p, psi_deg=psi, u=_number(m["u"], ctx.at("u")),
                   v=_number(m["v"], ctx.at("v")), r=_number(m["r"], ctx.at("r")), allow_overlap=overlap)


def _parse_graph(raw: Any, ctx: _Ctx, n: int, n_text: str) -> GraphCfg:
    m = _section(raw, ctx, GraphCfg)
    actx = ctx.at("A")
    shape = f"{n}x{n}{n_text}"
    rows = _seq(m["A"], actx, f"an {shape} list of lists")
    if any(not isinstance(r, list | tuple) for r in rows):
        bad = next(i for i, r in enumerate(rows) if not isinstance(r, list | tuple))
        raise actx.at(bad).error(f"must be a row of {n} numbers (A must be {shape}), got {_kind(rows[bad])}")
    lens = [len(r) for r in rows]
    if len(rows) != n or any(k != n for k in lens):
        got = (f"{len(rows)}x{lens[0]}" if lens and all(k == lens[0] for k in lens)
               else f"{len(rows)} rows of lengths {lens}")
        raise actx.error(f"must be {shape}, got {got}")
    A = tuple(_numbers(r, actx.at(i), n=n, ge=0) for i, r in enumerate(rows))
    for i in range(n):
        if A[i][i] != 0.0:
            raise actx.at(i).at(i).error(f"must be 0 (no self-loops on the diagonal), got {A[i][i]!r}")
    a0 = _numbers(m["a0"], ctx.at("a0"), n=n, n_text=n_text, ge=0)
    # Directed edges: 0 -> i if a0[i] > 0, j -> i if A[i][j] > 0 (i listens to j). Node i+1 = vessel i.
    reached = [False] * n
    frontier = [i for i in range(n) if a0[i] > 0.0]
    for i in frontier:
        reached[i] = True
    while frontier:
        j = frontier.pop()
        for i in range(n):
            if not reached[i] and A[i][j] > 0.0:
                reached[i] = True
                frontier.append(i)
    missing = [i + 1 for i in range(n) if not reached[i]]
    if missing:
        raise ctx.error(
            f"every vessel needs a directed path from the virtual leader (node 0; edges 0->i "
            f"for a0[i] > 0, j->i for A[i][j] > 0, i.e. i listens to j); unreachable "
            f"vessel(s) (1-based): {', '.join(map(str, missing))}")
    return GraphCfg(A=A, a0=a0)


def _parse_guidance(raw: Any, ctx: _Ctx) -> GuidanceCfg:
    m = _section(raw, ctx, GuidanceCfg)
    K = _numbers(m["K"], ctx.at("K"), n=2, n_text=" ([k_1, k_2])", gt=0)
    u_min = _number(m["u_min"], ctx.at("u_min"))
    u_max = _number(m["u_max"], ctx.at("u_max"))
    if not u_min < u_max:
        raise ctx.at("u_min").error(f"must be < guidance.u_max ({u_max!r}), got {u_min!r}")
    return GuidanceCfg(
        K=(K[0], K[1]),
        delta0=_number(m["delta0"], ctx.at("delta0"), gt=0),
        eps=_number(m["eps"], ctx.at("eps"), gt=0),
        u_min=u_min, u_max=u_max,
        r_max=_number(m["r_max"], ctx.at("r_max"), gt=0),
        T_f=_number(m["T_f"], ctx.at("T_f"), gt=0),
        degree_normalize=_boolean(m["degree_normalize"], ctx.at("degree_normalize")),
        neighbor_hand=_boolean(m["neighbor_hand"], ctx.at("neighbor_hand")),
        lead_comp=_boolean(m["lead_comp"], ctx.at("lead_comp")),
        sway_comp=_enum(m["sway_comp"], ctx.at("sway_comp"), SWAY_MODES),
        eps_v=_number(m["eps_v"], ctx.at("eps_v"), gt=0),
    )


def _parse_apf(raw: Any, ctx: _Ctx) -> ApfCfg:
    m = {**_APF_OPTIONAL, **_section(raw, ctx, ApfCfg, optional=frozenset(_APF_OPTIONAL))}
    gate_f = m["esc_gate_follower"]
    R_lo = _number(m["R_lo"], ctx.at("R_lo"), ge=0)
    R_hi = _number(m["R_hi"], ctx.at("R_hi"), gt=0)
    if not R_lo < R_hi:
        raise ctx.at("R_lo").error(f"must be < apf.R_hi ({R_hi!r}), got {R_lo!r}")
    eps_b = _number(m["eps_b"], ctx.at("eps_b"), ge=0)
    if not R_lo + eps_b < R_hi:
        raise ctx.at("eps_b").error(
            f"must be < apf.R_hi - apf.R_lo ({R_hi - R_lo!r}) so the barrier point lies inside "
            f"the annulus, got {eps_b!r}")
    inside = _enum(m["inside"], ctx.at("inside"), INSIDE_MODES)
    if inside == "clamp" and not (R_lo + eps_b) ** 2 - R_lo ** 2 > 0.0:
        # the law's own condition (usv_guidance.apf.ApfParams): the clamp value is taken at R_lo + eps_b
        raise ctx.at("eps_b").error(f"must be > 0 when apf.inside = 'clamp' (the clamp value is taken at "
                                    f"R_lo + eps_b), got {eps_b!r}")
    Ro_lo = _number(m["Ro_lo"], ctx.at("Ro_lo"), ge=0)
    Ro_hi = _number(m["Ro_hi"], ctx.at("Ro_hi"), gt=0)
    if not Ro_lo < Ro_hi:
        raise ctx.at("Ro_lo").error(f"must be < apf.Ro_hi ({Ro_hi!r}), got {Ro_lo!r}")
    rho_min = _number(m["rho_min"], ctx.at("rho_min"), gt=0)
    if not Ro_hi > Ro_lo + rho_min:  # the law's own condition (usv_guidance.apf.ApfParams)
        raise ctx.at("Ro_lo").error(f"must be < apf.Ro_hi - apf.rho_min ({Ro_hi - rho_min!r}: the influence "
                                    f"band Ro_hi - Ro_lo must exceed the clearance clamp rho_min), got {Ro_lo!r}")
    return ApfCfg(
        R_lo=R_lo, R_hi=R_hi,
        inside=inside,
        eps_b=eps_b, Ro_lo=Ro_lo, Ro_hi=Ro_hi,
        R_ts=_number(m["R_ts"], ctx.at("R_ts"), ge=0),
        eta_s=_number(m["eta_s"], ctx.at("eta_s"), ge=0),
        rho_min=rho_min,
        dg_floor=_number(m["dg_floor"], ctx.at("dg_floor"), ge=0),
        T_c=_number(m["T_c"], ctx.at("T_c"), gt=0),
        T_o=_number(m["T_o"], ctx.at("T_o"), gt=0),
        escape=_enum(m["escape"], ctx.at("escape"), ESCAPE_MODES),
        esc_kappa_o=_number(m["esc_kappa_o"], ctx.at("esc_kappa_o"), ge=0),
        esc_ell_b=_number(m["esc_ell_b"], ctx.at("esc_ell_b"), ge=0),
        esc_hyst=_number(m["esc_hyst"], ctx.at("esc_hyst"), gt=0),
        esc_gate=_enum(m["esc_gate"], ctx.at("esc_gate"), ESCAPE_GATES),
        esc_gate_follower=None if gate_f is None else _enum(gate_f, ctx.at("esc_gate_follower"), ESCAPE_GATES),
        esc_v_stall=_number(m["esc_v_stall"], ctx.at("esc_v_stall"), gt=0),
        esc_ahead_pow=_number(m["esc_ahead_pow"], ctx.at("esc_ahead_pow"), gt=0),
        esc_kappa_c=_number(m["esc_kappa_c"], ctx.at("esc_kappa_c"), ge=0),
        esc_pair_gate=_enum(m["esc_pair_gate"], ctx.at("esc_pair_gate"), PAIR_GATES),
    )


def _parse_quant(raw: Any, ctx: _Ctx) -> QuantCfg:
    m = _section(raw, ctx, QuantCfg)
    return QuantCfg(o_u=_number(m["o_u"], ctx.at("o_u"), gt=0), o_r=_number(m["o_r"], ctx.at("o_r"), gt=0))


def _parse_control(raw: Any, ctx: _Ctx, quant: QuantCfg) -> ControlCfg:
    m = _section(raw, ctx, ControlCfg)
    vals: dict[str, Any] = {}
    for k in ("l_u", "l_r", "b_u", "b_r", "eta_u", "eta_r"):
        vals[k] = _number(m[k], ctx.at(k), ge=0)
    vals["use_dbar"] = _boolean(m["use_dbar"], ctx.at("use_dbar"))
    for k in ("rho_u", "rho_r", "gamma1", "gamma2", "gamma3", "gamma4"):
        vals[k] = _number(m[k], ctx.at(k), gt=0)
    for k in ("sigma_a", "sigma_W"):
        vals[k] = _number(m[k], ctx.at(k), ge=0)
    a_min = _number(m["alpha_min"], ctx.at("alpha_min"), gt=0)
    a_max = _number(m["alpha_max"], ctx.at("alpha_max"), gt=0)
    if not a_min <= a_max:
        raise ctx.at("alpha_max").error(f"must be >= control.alpha_min ({a_min!r}), got {a_max!r}")
    a0 = _number(m["alpha0"], ctx.at("alpha0"))
    if not a_min <= a0 <= a_max:
        raise ctx.at("alpha0").error(
            f"must be in [control.alpha_min, control.alpha_max] = [{a_min!r}, {a_max!r}], got {a0!r}")
    vals.update(alpha0=a0, alpha_min=a_min, alpha_max=a_max)
    vals["sign"] = _enum(m["sign"], ctx.at("sign"), SIGN_MODES)
    vals["phi_b"] = _number(m["phi_b"], ctx.at("phi_b"), gt=0)
    vals["I_max"] = _number(m["I_max"], ctx.at("I_max"), gt=0)
    for k, step_key, step in (("tau_u_max", "quant.o_u", quant.o_u), ("tau_r_max", "quant.o_r", quant.o_r)):
        lim = _opt_number(m[k], ctx.at(k), gt=0)
        if lim is not None and not _is_multiple(lim, step):
            raise ctx.at(k).error(
                f"must be null or a positive integer multiple of {step_key} ({step!r}) so that "
                f"saturated inputs stay on the quantization grid, got {lim!r}")
        vals[k] = lim
    return ControlCfg(**vals)


def _parse_nn(raw: Any, ctx: _Ctx) -> NnCfg:
    m = _section(raw, ctx, NnCfg)
    return NnCfg(**{k: _numbers(m[k], ctx.at(k), n=None, nonempty=True) for k in ("c_u", "c_v", "c_r")},
                 **{k: _number(m[k], ctx.at(k), gt=0) for k in ("w_u", "w_v", "w_r")})


def _parse_metrics(raw: Any, ctx: _Ctx, sim: SimCfg) -> MetricsCfg:
    m = _section(raw, ctx, MetricsCfg)
    ss = _number(m["ss_window"], ctx.at("ss_window"), gt=0)
    if not ss <= sim.T:
        raise ctx.at("ss_window").error(f"must be <= sim.T ({sim.T!r}), got {ss!r}")
    return MetricsCfg(ss_window=ss, conv_thresh=_number(m["conv_thresh"], ctx.at("conv_thresh"), gt=0),
                      conv_hold=_number(m["conv_hold"], ctx.at("conv_hold"), gt=0))


def _parse_sensing(raw: Any, ctx: _Ctx) -> SensingCfg:
    if raw is None:  # `sensing:` with nothing under it = absent
        return SensingCfg()
    m = _section(raw, ctx, SensingCfg)
    return SensingCfg(range=_opt_number(m["range"], ctx.at("range"), gt=0))


_LINK_KEYS: Final[tuple[str, ...]] = ("from", "to", "loss", "delay", "jitter")
_OUTAGE_KEYS: Final[tuple[str, ...]] = ("t0", "t1", "vessels", "links")
_FAULT_KEYS: Final[tuple[str, ...]] = ("t0", "t1", "vessel", "node")


def _keys(raw: Any, ctx: _Ctx, allowed: Sequence[str], required: Sequence[str], what: str) -> Mapping[str, Any]:
    """A mapping whose keys are among ``allowed`` and include ``required`` (list entries of ``comms``)."""
    if not isinstance(raw, Mapping):
        raise ctx.error(f"must be a mapping {what} with keys {', '.join(allowed)}; got {_kind(raw)}")
    for k in raw:
        if k not in allowed:
            close = difflib.get_close_matches(str(k), allowed, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ctx.at(str(k)).error(f"unknown key (allowed in {ctx.key}: {', '.join(allowed)}){hint}")
    for k in required:
        if k not in raw:
            raise ctx.at(k).error(f"missing required key ({ctx.key} needs: {', '.join(required)})")
    return raw


def _vessel(value: Any, ctx: _Ctx, n: int) -> int:
    """A vessel number in 1..n (an integer, not a boolean)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 1 <= int(value) <= n:
        raise ctx.error(f"must be a vessel number in 1..{n} (N = len(vessels.m_u) = {n}), got {_kind(value)}")
    return int(value)


def _interval(m: Mapping[str, Any], ctx: _Ctx) -> tuple[float, float]:
    """``t0 >= 0`` and ``t1 > t0`` of an outage or node fault."""
    t0 = _number(m["t0"], ctx.at("t0"), ge=0)
    t1 = _number(m["t1"], ctx.at("t1"))
    if not t1 > t0:
        raise ctx.at("t1").error(f"must be > t0 ({t0!r}): the interval is [t0, t1), got {t1!r}")
    return t0, t1


def _parse_comms(raw: Any, ctx: _Ctx, n: int) -> CommsCfg | None:
    """§16.1: the optional ``comms`` section; every key optional (defaults of CommsCfg)."""
    if raw is None:
        return None
    allowed = ("seed", "loss", "delay", "jitter", "links", "outages", "node_faults", "stale_after",
               "lost_after", "cmd_stale_after", "cmd_lost_after", "stop_time")
    m = _keys(raw, ctx, allowed, (), "(§16.1)")
    d = CommsCfg()
    seed = m.get("seed", d.seed)
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= int(seed) < 2 ** 64:
        raise ctx.at("seed").error(f"must be an integer in [0, 2^64), got {_kind(seed)}")
    loss = _number(m.get("loss", d.loss), ctx.at("loss"), ge=0, le=1)
    delay = _number(m.get("delay", d.delay), ctx.at("delay"), ge=0)
    jitter = _number(m.get("jitter", d.jitter), ctx.at("jitter"), ge=0)
    links: list[LinkCfg] = []
    seen: set[tuple[int, int]] = set()
    lctx = ctx.at("links")
    for q, e in enumerate(_seq(m.get("links", []), lctx, "a list of {from, to, loss, delay, jitter} mappings")):
        c = lctx.at(q)
        e = _keys(e, c, _LINK_KEYS, ("from", "to"), "{from: j, to: i, ...}")
        src = _vessel(e["from"], c.at("from"), n)
        dst = _vessel(e["to"], c.at("to"), n)
        if dst == src:
            raise c.at("to").error(f"must differ from 'from' (a link joins two vessels), got {dst}")
        if (src, dst) in seen:
            raise c.error(f"duplicate link {src} -> {dst}")
        seen.add((src, dst))
        links.append(LinkCfg(
            src=src, dst=dst,
            loss=None if e.get("loss") is None else _number(e["loss"], c.at("loss"), ge=0, le=1),
            delay=None if e.get("delay") is None else _number(e["delay"], c.at("delay"), ge=0),
            jitter=None if e.get("jitter") is None else _number(e["jitter"], c.at("jitter"), ge=0)))
    outages: list[OutageCfg] = []
    octx = ctx.at("outages")
    for q, e in enumerate(_seq(m.get("outages", []), octx, "a list of {t0, t1, vessels | links} mappings")):
        c = octx.at(q)
        e = _keys(e, c, _OUTAGE_KEYS, ("t0", "t1"), "{t0, t1, vessels: [v, ...] and/or links: [[j, i], ...]}")
        t0, t1 = _interval(e, c)
        vs = tuple(_vessel(v, c.at("vessels").at(p), n)
                   for p, v in enumerate(_seq(e.get("vessels", []), c.at("vessels"), "a list of vessel numbers")))
        lk: list[tuple[int, int]] = []
        for p, pair in enumerate(_seq(e.get("links", []), c.at("links"), "a list of [sender, receiver] pairs")):
            pc = c.at("links").at(p)
            items = _seq(pair, pc, "a [sender, receiver] pair of vessel numbers")
            if len(items) != 2:
                raise pc.error(f"must be a [sender, receiver] pair of vessel numbers, got a list of {len(items)}")
            a, b = _vessel(items[0], pc.at(0), n), _vessel(items[1], pc.at(1), n)
            if a == b:
                raise pc.error(f"must join two different vessels, got [{a}, {b}]")
            lk.append((a, b))
        if not vs and not lk:
            raise c.error("must name at least one vessel (vessels: [v, ...]) or link (links: [[j, i], ...])")
        outages.append(OutageCfg(t0=t0, t1=t1, vessels=vs, links=tuple(lk)))
    faults: list[NodeFaultCfg] = []
    fctx = ctx.at("node_faults")
    for q, e in enumerate(_seq(m.get("node_faults", []), fctx, "a list of {t0, t1, vessel, node} mappings")):
        c = fctx.at(q)
        e = _keys(e, c, _FAULT_KEYS, _FAULT_KEYS, "{t0, t1, vessel, node}")
        t0, t1 = _interval(e, c)
        faults.append(NodeFaultCfg(t0=t0, t1=t1, vessel=_vessel(e["vessel"], c.at("vessel"), n),
                                   node=_enum(e["node"], c.at("node"), FAULT_NODES)))
    stale = _number(m.get("stale_after", d.stale_after), ctx.at("stale_after"), gt=0)
    lost = _number(m.get("lost_after", d.lost_after), ctx.at("lost_after"), ge=stale)
    cstale = _number(m.get("cmd_stale_after", d.cmd_stale_after), ctx.at("cmd_stale_after"), gt=0)
    clost = _number(m.get("cmd_lost_after", d.cmd_lost_after), ctx.at("cmd_lost_after"), ge=cstale)
    stop = _number(m.get("stop_time", d.stop_time), ctx.at("stop_time"), gt=0)
    return CommsCfg(seed=int(seed), loss=loss, delay=delay, jitter=jitter, links=tuple(links),
                    outages=tuple(outages), node_faults=tuple(faults), stale_after=stale, lost_after=lost,
                    cmd_stale_after=cstale, cmd_lost_after=clost, stop_time=stop)


def comms_from_dict(raw: Any, *, n: int, source: str = "<comms>") -> CommsCfg | None:
    """§16.1: validate a ``comms`` mapping on its own (a node's ``comms`` parameter) for a fleet of n."""
    return _parse_comms(raw, _Ctx(key="comms", source=source), n)


def comms_to_dict(c: CommsCfg) -> dict[str, Any]:
    """§16.1: the ``comms`` section as plain YAML data (inverse of the parser)."""
    def link(e: LinkCfg) -> dict[str, Any]:
        out: dict[str, Any] = {"from": e.src, "to": e.dst}
        for k in ("loss", "delay", "jitter"):
            if getattr(e, k) is not None:
                out[k] = getattr(e, k)
        return out

    def outage(o: OutageCfg) -> dict[str, Any]:
        out: dict[str, Any] = {"t0": o.t0, "t1": o.t1}
        if o.vessels:
            out["vessels"] = list(o.vessels)
        if o.links:
            out["links"] = [list(p) for p in o.links]
        return out

    return {"seed": c.seed, "loss": c.loss, "delay": c.delay, "jitter": c.jitter,
            "links": [link(e) for e in c.links], "outages": [outage(o) for o in c.outages],
            "node_faults": [{"t0": f.t0, "t1": f.t1, "vessel": f.vessel, "node": f.node} for f in c.node_faults],
            "stale_after": c.stale_after, "lost_after": c.lost_after, "cmd_stale_after": c.cmd_stale_after,
            "cmd_lost_after": c.cmd_lost_after, "stop_time": c.stop_time}


def _parse_obstacles(raw: Any, ctx: _Ctx) -> tuple[tuple[tuple[float, float], ...], tuple[tuple[float, float], ...]]:
    """§17: a list of fixed ``[x, y]`` and moving ``{p: [x, y], v: [vx, vy]}`` entries -> (positions at
    t = 0, velocities); the velocities are () when every entry is fixed (the file of a fixed-only scenario)."""
    items = _seq(raw, ctx, "a list of [x, y] pairs (use [] for none) or of moving contacts {p: [x, y], v: [vx, vy]}")
    ps: list[tuple[float, float]] = []
    vs: list[tuple[float, float]] = []
    for b, item in enumerate(items):
        c = ctx.at(b)
        if isinstance(item, Mapping):
            for key in item:
                if key not in ("p", "v"):
                    raise c.at(str(key)).error("unknown key (a moving contact has keys p, v)")
            for key in ("p", "v"):
                if key not in item:
                    raise c.at(key).error("missing required key (a moving contact needs p: [x, y], v: [vx, vy])")
            p = _pair(item["p"], c.at("p"))
            v = _pair(item["v"], c.at("v"))
            speed = math.hypot(v[0], v[1])
            if speed > limits.MAX_CONTACT_SPEED:
                raise c.at("v").error(f"speed {speed:.6g} m/s is above the limit, allowed 0..{limits.MAX_CONTACT_SPEED:g} "
                                      "m/s (usv_core.limits.MAX_CONTACT_SPEED)")
        else:
            p = _pair(item, c)
            v = (0.0, 0.0)
        ps.append(p)
        vs.append(v)
    return tuple(ps), (tuple(vs) if any(v != (0.0, 0.0) for v in vs) else ())


def _contact_start_problem(sc: Scenario, ctx: _Ctx) -> ScenarioError | None:
    """§17: a moving contact may not start inside apf.R_lo of a vessel (it would be a collision at t = 0)."""
    for b, ((ox, oy), (vx, vy)) in enumerate(zip(sc.obstacles, sc.obstacle_velocities())):
        if vx == 0.0 and vy == 0.0:
            continue
        for i, (x, y) in enumerate(sc.init.p):
            d = math.hypot(x - ox, y - oy)
            if d < sc.apf.R_lo:
                return ctx.at(b).at("p").error(
                    f"moving contact {b} starts {d:.6g} m from vessel {i + 1} (init.p[{i}]), inside apf.R_lo = "
                    f"{sc.apf.R_lo!r} m; allowed: at least apf.R_lo from every vessel")
    return None


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------

def scenario_from_dict(raw: Mapping[str, Any], *, source: str = "<dict>", allow_large: bool = False) -> Scenario:
    """Validate a raw (YAML-loaded) scenario mapping and build the :class:`Scenario`.

    After the schema, the bounds of :mod:`usv_core.limits` are checked: safe ``name``, start
    geometry, hull stability, and (unless ``allow_large``) the size caps.

    Raises:
        ScenarioError: at the first problem found (see the module docstring).
    """
    top = _Ctx(key="", source=source)
    m = _section(raw, top, Scenario, optional=_OPTIONAL_TOP)
    name = m["name"]
    if not isinstance(name, str) or not name.strip():
        raise top.at("name").error(f"must be a non-empty string, got {_kind(name)}")
    bad_name = limits.name_problem(name)
    if bad_name:
        raise top.at("name").error(bad_name)

    sim = _parse_sim(m["sim"], top.at("sim"))
    vessels = _parse_vessels(m["vessels"], top.at("vessels"))
    n = len(vessels.m_u)
    n_text = f" (N = len(vessels.m_u) = {n})"
    disturbance = _parse_disturbance(m["disturbance"], top.at("disturbance"))
    current = _parse_current(m["current"], top.at("current"))
    reference = _parse_reference(m["reference"], top.at("reference"))
    formation = _parse_formation(m["formation"], top.at("formation"), n, n_text)
    init = _parse_init(m["init"], top.at("init"), n, n_text)
    graph = _parse_graph(m["graph"], top.at("graph"), n, n_text)
    guidance = _parse_guidance(m["guidance"], top.at("guidance"))
    apf = _parse_apf(m["apf"], top.at("apf"))
    obstacles, obstacle_v = _parse_obstacles(m["obstacles"], top.at("obstacles"))
    quant = _parse_quant(m["quant"], top.at("quant"))
    control = _parse_control(m["control"], top.at("control"), quant)
    nn = _parse_nn(m["nn"], top.at("nn"))
    metrics = _parse_metrics(m["metrics"], top.at("metrics"), sim)
    sensing = _parse_sensing(m.get("sensing"), top.at("sensing"))
    if apf.escape == "vortex" and sensing.range is not None:
        raise top.at("apf").at("escape").error(
            "'vortex' needs sensing.range unlimited (null): the latch σ is kept per obstacle of the contacts "
            f"list, which carries no obstacle ids (got sensing.range = {sensing.range!r})")
    comms = _parse_comms(m.get("comms"), top.at("comms"), n)
    if sim.dt_guid is not None and comms is not None:
        raise top.at("sim").at("dt_guid").error(
            f"a guidance period above sim.dt_ctrl (got {sim.dt_guid!r}, dt_ctrl {sim.dt_ctrl!r}) is not "
            "supported with a comms section yet (the §16 link ages and command holds count control steps); "
            "omit sim.dt_guid or set it to sim.dt_ctrl")
    sc = Scenario(name=name, sim=sim, vessels=vessels, disturbance=disturbance, current=current,
                  reference=reference, formation=formation, init=init, graph=graph,
                  guidance=guidance, apf=apf, obstacles=obstacles, control=control, nn=nn,
                  quant=quant, metrics=metrics, sensing=sensing, comms=comms, obstacle_v=obstacle_v)
    bad_contact = _contact_start_problem(sc, top.at("obstacles"))
    if bad_contact is not None:
        raise bad_contact
    problems = ([] if allow_large else limits.size_problems(sc)) + limits.dynamics_problems(sc) \
        + limits.geometry_problems(sc)
    if problems:
        key, message = problems[0]
        raise ScenarioError(message, key=key, source=source)
    return sc


def scenario_from_text(text: str, *, source: str = "<text>") -> Scenario:
    """The scenario of a YAML text (e.g. a bag's ``/usvf/scenario`` message), loaded as files are.

    Raises:
        ScenarioError: invalid YAML, not a mapping, or an invalid scenario.
    """
    raw = _yaml_load(text, source=source)
    if not isinstance(raw, dict):
        raise ScenarioError(f"top level must be a mapping of sections, got {_kind(raw)}", source=source)
    return scenario_from_dict(raw, source=source)


def shipped_scenarios() -> dict[str, Path]:
    """Name -> path of every scenario file shipped in ``usv_core/scenarios``."""
    return {p.stem: p for p in sorted(_SCENARIO_DIR.glob("*.yaml"))}


def resolve_scenario(name_or_path: str | Path) -> Path:
    """Path of a shipped scenario (a ``str`` equal to its name) or of an existing file.

    Raises:
        ScenarioError: neither a shipped name nor an existing file; the message lists the names.
    """
    shipped = shipped_scenarios()
    if isinstance(name_or_path, str) and name_or_path in shipped:
        return shipped[name_or_path]
    path = Path(name_or_path).expanduser()
    if path.is_file():
        return path
    names = ", ".join(shipped) or "(none found)"
    why = "is a directory, not a scenario file" if path.is_dir() else "is neither a shipped scenario nor an existing file"
    raise ScenarioError(f"{why} (shipped scenarios: {names})", source=str(name_or_path))


def _source_name(path: Path) -> str:
    """File name for messages: the bare name for shipped files, the path as given otherwise."""
    return path.name if path.parent.resolve() == _SCENARIO_DIR else str(path)


def load_raw(name_or_path: str | Path, *, allow_large: bool = False) -> dict[str, Any]:
    """The unvalidated mapping of a scenario file (YAML 1.2 scalars, duplicate keys rejected), read
    only up to ``limits.MAX_FILE_BYTES`` (``MAX_FILE_BYTES_LARGE`` with ``allow_large``).

    Raises:
        ScenarioError: unknown name, unreadable file, invalid YAML or not a mapping.
    """
    path = resolve_scenario(name_or_path)
    source = _source_name(path)
    try:
        cap = limits.MAX_FILE_BYTES_LARGE if allow_large else limits.MAX_FILE_BYTES
        with open(path, "rb") as fh:
            data = fh.read(cap + 1)
        if len(data) > cap:
            raise ScenarioError(f"file is larger than {cap} bytes (a scenario of {limits.MAX_N} vessels is a "
                                f"few kB; --allow-large reads up to {limits.MAX_FILE_BYTES_LARGE}): not read",
                                source=source)
        text = data.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read file: {exc}", source=source) from exc
    raw = _yaml_load(text, source=source)
    if not isinstance(raw, dict):
        raise ScenarioError(f"top level must be a mapping of sections, got {_kind(raw)}", source=source)
    return raw


_KEY_RE: Final[re.Pattern[str]] = re.compile(r"[A-Za-z_][A-Za-z0-9_]*|\[\s*-?\d+\s*\]|\.")


def parse_override(text: str) -> tuple[str, object]:
    """Split ``"KEY=VALUE"``; the value is parsed as YAML (``"guidance.K=[1,1]"`` -> ``("guidance.K", [1, 1])``).

    Raises:
        ScenarioError: no ``=``, an empty key or a value that is not valid YAML.
    """
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep:
        raise ScenarioError(f"override must be KEY=VALUE (e.g. guidance.K=[1,1]), got {text!r}",
                            key=key, source="<override>")
    if not key:
        raise ScenarioError(f"override has an empty key, got {text!r}", source="<override>")
    try:
        parsed = yaml.load(value, Loader=_Loader)  # noqa: S506 - SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ScenarioError(f"value is not valid YAML ({exc}), got {value!r}",
                            key=key, source="<override>") from exc
    return key, parsed


def _split_key(key: str) -> list[str | int]:
    """``"obstacles[1][0]"`` -> ``["obstacles", 1, 0]``; ``"apf.R_lo"`` -> ``["apf", "R_lo"]``."""
    err = ScenarioError(
        "malformed key (expected section.key, optionally with [index] suffixes, e.g. "
        "guidance.K[0])", key=key, source="<override>")
    parts: list[str | int] = []
    pos, expect_name = 0, True
    for mt in _KEY_RE.finditer(key):
        if mt.start() != pos:
            raise err
        tok = mt.group()
        pos = mt.end()
        if tok == ".":
            if expect_name:
                raise err
            expect_name = True
        elif tok.startswith("["):
            if expect_name:
                raise err
            parts.append(int(tok[1:-1]))
        else:
            if not expect_name:
                raise err
            parts.append(tok)
            expect_name = False
    if pos != len(key) or expect_name:
        raise err
    return parts


def apply_overrides(raw: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """A deep copy of ``raw`` with every ``KEY=VALUE`` override applied, in order.

    ``KEY`` is a schema key: a section (``sensing``), a top-level entry (``name``, ``obstacles``)
    or ``section.key``, optionally followed by 0-based ``[i]`` list indices into an existing
    list (``guidance.K[0]=1``, ``obstacles[2]=[80, 110]``). The key need not be present in
    ``raw`` (e.g. ``sensing.range=20`` creates the optional section). The result is not
    validated; pass it to :func:`scenario_from_dict`.

    Raises:
        ScenarioError: malformed override, key not in the schema (message lists the valid keys
            of that level), or an index outside the existing list.
    """
    out: dict[str, Any] = copy.deepcopy(dict(raw))
    for text in overrides:
        key, value = parse_override(text)
        parts = _split_key(key)
        names = [p for p in parts if isinstance(p, str)]

        def fail(msg: str, key: str = key) -> ScenarioError:
            return ScenarioError(msg, key=key, source="<override>")

        top = names[0]
        if top not in _TOP_KEYS:
            close = difflib.get_close_matches(top, _TOP_KEYS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise fail(f"unknown key (top-level keys: {', '.join(_TOP_KEYS)}){hint}")
        cls = _SECTION_CLS.get(top)
        if cls is None:  # name / obstacles: only indices may follow
            if len(names) > 1:
                raise fail(f"unknown key ({top!r} has no sub-keys)")
        else:
            if len(parts) > 1 and isinstance(parts[1], int):
                raise fail(f"unknown key ({top!r} is a section: use {top}.KEY)")
            if len(names) > 2:
                raise fail(f"unknown key ({top}.{names[1]} has no sub-keys)")
            allowed = _field_names(cls)
            if len(names) == 2 and names[1] not in allowed:
                close = difflib.get_close_matches(names[1], allowed, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise fail(f"unknown key (keys of {top}: {', '.join(allowed)}){hint}")
        # Walk down, creating the (section) mapping if absent.
        node: Any = out
        walked = ""
        for depth, part in enumerate(parts[:-1]):
            nxt = parts[depth + 1]
            if isinstance(part, str):
                walked = f"{walked}.{part}" if walked else part
                if isinstance(nxt, str):  # part is a section
                    if node.get(part) is None:
                        node[part] = {}
                    elif not isinstance(node[part], dict):
                        raise fail(f"cannot set a key inside it: must be a mapping, got {_kind(node[part])}",
                                   key=walked)
                elif not isinstance(node.get(part), list):
                    raise fail(f"cannot index: {walked} must be an existing list, got "
                               f"{_kind(node.get(part))}", key=walked)
                node = node[part]
            else:
                if not 0 <= part < len(node):
                    raise fail(f"index out of range: {walked} has {len(node)} items (0-based)", key=key)
                walked = f"{walked}[{part}]"
                if not isinstance(node[part], list):
                    raise fail(f"cannot index: {walked} must be a list, got {_kind(node[part])}", key=walked)
                node = node[part]
        last = parts[-1]
        if isinstance(last, int):
            if not 0 <= last < len(node):
                raise fail(f"index out of range: {walked} has {len(node)} items (0-based)")
        node[last] = value
    return out


def load_scenario(name_or_path: str | Path, overrides: Sequence[str] = (), *, allow_large: bool = False) -> Scenario:
    """Resolve, read, override and validate a scenario (see :func:`resolve_scenario`,
    :func:`apply_overrides`, :func:`scenario_from_dict`).

    Raises:
        ScenarioError: on any problem with the name, the file, an override or a value.
    """
    path = resolve_scenario(name_or_path)
    raw = apply_overrides(load_raw(path, allow_large=allow_large), overrides)
    return scenario_from_dict(raw, source=_source_name(path), allow_large=allow_large)


def _plain(value: Any) -> Any:
    """Tuples -> lists (recursively), everything else as is."""
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """Plain YAML-able mapping (lists, floats, str, bool, None) in file order.

    ``scenario_from_dict(scenario_to_dict(sc)) == sc``. The optional ``sensing`` section is
    written only if it differs from its default (unlimited range).
    """
    out: dict[str, Any] = {}
    for top in _TOP_KEYS:
        value = getattr(sc, top)
        if top == "comms":
            if value is not None:
                out[top] = comms_to_dict(value)
            continue
        if top in _SECTION_CLS:
            if top in _OPTIONAL_TOP and value == _SECTION_CLS[top]():
                continue
            out[top] = {k: _plain(getattr(value, k)) for k in _field_names(_SECTION_CLS[top])
                        if not (top == "apf" and k in _APF_OPTIONAL and getattr(value, k) == _APF_OPTIONAL[k])}
            if top == "init" and not value.allow_overlap:
                del out[top]["allow_overlap"]  # optional key, written only when set
            if top == "sim" and value.dt_guid is None:
                del out[top]["dt_guid"]  # optional key, written only when guidance is slower
        elif top == "obstacles" and sc.obstacle_v:  # §17: moving contacts as {p, v}, fixed ones as [x, y]
            out[top] = [list(p) if v == (0.0, 0.0) else {"p": list(p), "v": list(v)}
                        for p, v in zip(value, sc.obstacle_velocities())]
        else:
            out[top] = _plain(value)
    return out


def _quote_strings(value: Any) -> Any:
    """Wrap string values (not keys) so that the dumper double-quotes them."""
    if isinstance(value, str):
        return _Quoted(value)
    if isinstance(value, dict):
        return {k: _quote_strings(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_quote_strings(v) for v in value]
    return value


def dump_scenario(sc: Scenario, path: str | Path) -> None:
    """Write ``sc`` as YAML in the layout of the shipped files (readable by :func:`load_scenario`)."""
    text = yaml.dump(_quote_strings(scenario_to_dict(sc)), Dumper=_Dumper, sort_keys=False,
                     default_flow_style=False, allow_unicode=True, width=100)
    Path(path).write_text(text, encoding="utf-8")

