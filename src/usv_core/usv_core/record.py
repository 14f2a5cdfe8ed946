"""The time series of one run at the control rate: the one input of every metric and figure.

The in-process simulator fills a :class:`RunRecord` directly; a recorded bag is decoded into
the same structure, so that ``sim``, ``run`` and ``analyze`` share one metrics implementation.

Shapes (``K`` control steps, ``N`` vessels, ``B`` obstacles):

* state-rate arrays have ``K + 1`` rows (state ``k = 0..K``; row ``K`` is the state at ``T``);
* input-rate arrays have ``K`` rows (inputs ``k = 0..K-1``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

#: Fields sampled at the state rate (K + 1 rows).
STATE_FIELDS: tuple[str, ...] = ("t", "X", "pdot", "p0", "p0dot", "pd")
#: Optional §16 fields (None without a ``comms:`` section); link_events is not per step.
COMMS_FIELDS: tuple[str, ...] = ("link_counts", "link_max_age", "link_events", "fail_state")
#: Fields sampled at the input rate (K rows).
INPUT_FIELDS: tuple[str, ...] = (
    "u_d", "r_d", "u_dc", "r_dc", "u_dc_dot", "r_dc_dot", "ud_sat", "rd_sat",
    "tau_u", "tau_r", "n_u", "n_r", "Q_u", "Q_r",
    "s_u", "s_r", "alpha_u", "alpha_r", "Fhat_u", "Fhat_r", "F_u", "F_r",
    "q", "z_if", "E",
)


@dataclass(kw_only=True)
class RunRecord:
    """Logged data of one run (spec §8 step 10); units SI, angles rad, Earth frame unless noted."""

    t: np.ndarray  #: (K+1,) time t_k = k dt_ctrl, s
    X: np.ndarray  #: (K+1, N, 6) state [x, y, psi, u, v, r]
    pdot: np.ndarray  #: (K+1, N, 2) ground velocity incl. current, m/s
    p0: np.ndarray  #: (K+1, 2) virtual leader p_0(t_k), m
    p0dot: np.ndarray  #: (K+1, 2) its rate, m/s
    pd: np.ndarray  #: (K+1, N, 2) original (not lead-compensated) offsets p_id(t_k), m
    u_d: np.ndarray  #: (K, N) surge command after (G9), m/s
    r_d: np.ndarray  #: (K, N) yaw-rate command after (G9), rad/s
    u_dc: np.ndarray  #: (K, N) filtered surge command (F1), m/s
    r_dc: np.ndarray  #: (K, N) filtered yaw-rate command (F1), rad/s
    u_dc_dot: np.ndarray  #: (K, N) its derivative, m/s^2
    r_dc_dot: np.ndarray  #: (K, N) its derivative, rad/s^2
    ud_sat: np.ndarray  #: (K, N) bool, u_d was clipped by (G9)
    rd_sat: np.ndarray  #: (K, N) bool, r_d was clipped by (G9)
    tau_u: np.ndarray  #: (K, N) commanded surge force before the quantizer, N
    tau_r: np.ndarray  #: (K, N) commanded yaw moment before the quantizer, N m
    n_u: np.ndarray  #: (K, N) int64 quantizer level, surge
    n_r: np.ndarray  #: (K, N) int64 quantizer level, yaw
    Q_u: np.ndarray  #: (K, N) applied surge force n_u o_u, N
    Q_r: np.ndarray  #: (K, N) applied yaw moment n_r o_r, N m
    s_u: np.ndarray  #: (K, N) sliding variable (C1), surge
    s_r: np.ndarray  #: (K, N) sliding variable (C1), yaw
    alpha_u: np.ndarray  #: (K, N) alpha hat used at step k (C5), surge
    alpha_r: np.ndarray  #: (K, N) alpha hat used at step k (C5), yaw
    Fhat_u: np.ndarray  #: (K, N) RBF estimate W^T h (C3), surge, m/s^2
    Fhat_r: np.ndarray  #: (K, N) RBF estimate, yaw, rad/s^2
    F_u: np.ndarray  #: (K, N) true f_iu / m_iu (for M8 only), m/s^2
    F_r: np.ndarray  #: (K, N) true f_ir / m_ir (for M8 only), rad/s^2
    q: np.ndarray  #: (K, N, 2) constrained error q_i (G4), body frame, m
    z_if: np.ndarray  #: (K, N, 2) repulsion term z_if (A5), Earth frame, m
    E: np.ndarray  #: (K, N, 2) distributed error E_i (G3), Earth frame, m
    sigma: np.ndarray | None = None  #: (K, N, B) int8 latched turning direction (E4) after step k (escape "vortex" only)
    # ---- §16 (only with a ``comms:`` section; None otherwise) ----
    link_counts: np.ndarray | None = None  #: (K, N, 3) int64 fresh / stale / lost neighbours (§16.2)
    link_max_age: np.ndarray | None = None  #: (K, N) int64 largest neighbour age, steps (-1: none heard)
    link_events: np.ndarray | None = None  #: (M, 6) int64 transitions (k, vessel, neighbour, old, new, age steps)
    #: (K, N, 3) int64 guidance node stopped (0/1), command state (usv_control.failsafe CMD_*, -1 controller
    #: stopped), plant input state (usv_sim.failsafe INPUT_*) (§16.3). While a node is stopped its last
    #: outputs are logged again (what a lockstep node re-sends).
    fail_state: np.ndarray | None = None

    @property
    def K(self) -> int:
        """Number of control steps."""
        return int(self.u_d.shape[0])

    @property
    def N(self) -> int:
        """Number of vessels."""
        return int(self.X.shape[1])

    def truncated(self, k_last: int) -> RunRecord:
        """The first ``k_last`` inputs and ``k_last + 1`` states (for partial bags)."""
        kw = {}
        for f in fields(self):
            arr = getattr(self, f.name)
            if arr is None:
                kw[f.name] = None
            elif f.name == "link_events":
                kw[f.name] = arr[arr[:, 0] < k_last]
            else:
                kw[f.name] = arr[: k_last + 1] if f.name in STATE_FIELDS else arr[:k_last]
        return RunRecord(**kw)

    def arrays(self) -> dict[str, np.ndarray]:
        """Every field that is set (the §16 fields only with a ``comms:`` section)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    def save_npz(self, path: Path) -> None:
        """Write every field to a compressed ``.npz`` (keys = field names)."""
        np.savez_compressed(path, **self.arrays())

    @classmethod
    def load_npz(cls, path: Path) -> RunRecord:
        """Read a file written by :meth:`save_npz`."""
        with np.load(path) as data:
            return cls(**{f.name: np.array(data[f.name]) for f in fields(cls) if f.name in data.files})

    @classmethod
    def empty(cls, *, K: int, N: int) -> RunRecord:
        """Preallocated record of K steps and N vessels (NaN-filled floats, zero ints/bools)."""
        def f(*shape: int) -> np.ndarray:
            return np.full(shape, np.nan)
        return cls(
            t=f(K + 1), X=f(K + 1, N, 6), pdot=f(K + 1, N, 2), p0=f(K + 1, 2), p0dot=f(K + 1, 2),
            pd=f(K + 1, N, 2),
            u_d=f(K, N), r_d=f(K, N), u_dc=f(K, N), r_dc=f(K, N), u_dc_dot=f(K, N), r_dc_dot=f(K, N),
            ud_sat=np.zeros((K, N), bool), rd_sat=np.zeros((K, N), bool),
            tau_u=f(K, N), tau_r=f(K, N), n_u=np.zeros((K, N), np.int64), n_r=np.zeros((K, N), np.int64),
            Q_u=f(K, N), Q_r=f(K, N), s_u=f(K, N), s_r=f(K, N), alpha_u=f(K, N), alpha_r=f(K, N),
            Fhat_u=f(K, N), Fhat_r=f(K, N), F_u=f(K, N), F_r=f(K, N),
            q=f(K, N, 2), z_if=f(K, N, 2), E=f(K, N, 2),
        )
