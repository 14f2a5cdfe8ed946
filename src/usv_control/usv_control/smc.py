"""Adaptive RBF-NN integral sliding-mode controller with quantized input, Eqs. (C1)-(C5), (Q1).

Paper (20), (21), (26), (29)-(31) as resolved by spec R14-R20 and C5. One
:class:`QuantizedController` serves one vessel; its surge and yaw channels share the RBF basis
h(u, v, r). Per step (spec §8, steps 8, 9, 11): e, s, h, F_hat, kappa, a, tau with the current
I, alpha, W; quantize; then forward-Euler update of W, alpha, I with dt_ctrl. Both channels run
the same two functions, :func:`channel_input` ((C1), (C2), (C4)) and :func:`channel_update`
((C5), (C1)), with their own constants; the quantizer (Q1) is :func:`usv_control.quantizer.quantize_sat`.

Speed: scalars are Python floats; the two weight vectors are rows 1, 2 of a (3, L) buffer whose
row 0 is h, so one product B B^T gives W_u^T h, W_r^T h, |W_u|^2, |W_r|^2 and one product
M B gives both updated weight vectors (double-buffered, no allocation per step).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from numbers import Integral, Real
from typing import NamedTuple

import numpy as np

from usv_control.quantizer import level_limit, quantize_sat
from usv_control.rbf import RbfBasis, RbfParams

_INF = math.inf
_SIGNS = ("sgn", "sat")


@dataclass(frozen=True, kw_only=True, slots=True)
class ChannelParams:
    """Eqs. (C1)-(C5), (Q1): gains of one channel (surge or yaw) of one vessel."""

    m: float  #: m_iu (surge, kg) or m_ir (yaw, kg m^2): known gain of paper (29)
    l: float  #: l_u / l_r of (C2), 1/s
    b: float  #: integral gain b of (C1), 1/s
    eta: float  #: switching gain eta of (C2)
    dbar: float  #: disturbance bound of (C2): A_u/m_iu or sqrt(2) A_r/m_ir, 0 if use_dbar is false
    rho: float  #: rho of (C4)
    gamma_W: float  #: NN adaptation gain (C5): gamma1 (surge) / gamma3 (yaw)
    gamma_alpha: float  #: alpha adaptation gain (C5): gamma2 (surge) / gamma4 (yaw)
    sigma_a: float  #: sigma-modification of alpha (R16; the paper's constant "s_iu")
    sigma_W: float  #: NN leakage (R19, C5)
    alpha0: float  #: alpha_hat(0)
    alpha_min: float  #: projection lower bound of alpha_hat
    alpha_max: float  #: projection upper bound of alpha_hat
    sign: str  #: "sgn" (paper) or "sat" (boundary layer, R20)
    phi_b: float  #: boundary-layer width Phi_b of sat(s/Phi_b)
    I_max: float  #: clamp of the integral |I| <= I_max
    tau_max: float | None  #: actuator limit (N or N m), None = unlimited
    o: float  #: quantization step of (Q1)

    def __post_init__(self) -> None:
        """Eqs. (C1)-(C5), (Q1): validate ranges (ValueError names the field); store floats."""
        closed = ("l", "b", "eta", "dbar", "gamma_W", "gamma_alpha", "sigma_a", "sigma_W")
        for name in ("m", "rho", "alpha_min", "phi_b", "o"):
            _set_real(self, name, lo=0.0, lo_open=True)
        for name in closed:
            _set_real(self, name, lo=0.0, lo_open=False)
        _set_real(self, "alpha_max", lo=self.alpha_min, lo_open=False, lo_text="alpha_min")
        _set_real(self, "alpha0", lo=self.alpha_min, lo_open=False, hi=self.alpha_max, lo_text="alpha_min", hi_text="alpha_max")
        _set_real(self, "I_max", lo=0.0, lo_open=True, allow_inf=True)
        if self.sign not in _SIGNS:
            raise ValueError(f"ChannelParams.sign = {self.sign!r}: must be one of {_SIGNS}")
        if self.tau_max is not None:
            _set_real(self, "tau_max", lo=self.o, lo_open=False, lo_text="o")


def _set_real(
    obj: object,
    name: str,
    *,
    lo: float,
    lo_open: bool,
    hi: float = _INF,
    allow_inf: bool = False,
    lo_text: str | None = None,
    hi_text: str | None = None,
) -> None:
    """Validate obj.name as a real in the stated range and store it as float (frozen-safe)."""
    owner = type(obj).__name__
    lo_s = lo_text if lo_text is not None else repr(lo)
    hi_s = hi_text if hi_text is not None else ("inf" if hi == _INF else repr(hi))
    closed_hi = allow_inf or hi != _INF
    rng = f"{'(' if lo_open else '['}{lo_s}, {hi_s}{']' if closed_hi else ')'}"
    val = getattr(obj, name)
    if isinstance(val, bool) or not isinstance(val, Real):
        raise ValueError(f"{owner}.{name} = {val!r}: must be a real number in {rng}")
    x = float(val)
    ok = (x > lo if lo_open else x >= lo) and x <= hi and (allow_inf or x < _INF)
    if not ok:  # also rejects NaN
        raise ValueError(f"{owner}.{name} = {val!r}: must be in {rng}")
    object.__setattr__(obj, name, x)


@dataclass(frozen=True, kw_only=True, slots=True)
class ControllerParams:
    """Eqs. (C1)-(C5), (Q1): the controller of one vessel (both channels and the shared RBF grid)."""

    vessel_id: int  #: 1-based vessel id (spec §8.1)
    dt_ctrl: float  #: control step, s (forward Euler of (C5), (C1))
    surge: ChannelParams
    yaw: ChannelParams
    nn: RbfParams

    def __post_init__(self) -> None:
        """Validate types and ranges; ValueError names the field."""
        vid = self.vessel_id
        if isinstance(vid, bool) or not isinstance(vid, Integral) or vid < 1:
            raise ValueError(f"ControllerParams.vessel_id = {vid!r}: must be an integer in [1, inf)")
        object.__setattr__(self, "vessel_id", int(vid))
        _set_real(self, "dt_ctrl", lo=0.0, lo_open=True)
        for name in ("surge", "yaw"):
            if not isinstance(getattr(self, name), ChannelParams):
                raise ValueError(f"ControllerParams.{name}: must be a ChannelParams, got {type(getattr(self, name)).__name__}")
        if not isinstance(self.nn, RbfParams):
            raise ValueError(f"ControllerParams.nn: must be an RbfParams, got {type(self.nn).__name__}")


class ControlOutput(NamedTuple):
    """Eqs. (C1)-(C4), (Q1): everything the controller computed at step k (before its update).

    An immutable named tuple, built by one ``tuple.__new__`` per step (a frozen dataclass with 22
    fields costs ~1.5 us more per step).
    """

    vessel_id: int
    k: int
    tau_u: float  #: commanded surge force before the quantizer (C4), N
    tau_r: float  #: commanded yaw moment before the quantizer (C4), N m
    n_u: int  #: integer level (Q1), surge
    n_r: int  #: integer level (Q1), yaw
    Q_u: float  #: applied n_u o_u, N
    Q_r: float  #: applied n_r o_r, N m
    sat_u: bool  #: surge level clipped by n_max
    sat_r: bool  #: yaw level clipped by n_max
    e_u: float  #: u - u_dc (C1)
    e_r: float  #: r - r_dc (C1)
    s_u: float  #: e_u + b_u I_u (C1)
    s_r: float  #: e_r + b_r I_r (C1)
    kappa_u: float  #: (C2), surge
    kappa_r: float  #: (C2), yaw
    alpha_u: float  #: alpha_hat used at this step (before its update)
    alpha_r: float  #: alpha_hat used at this step (before its update)
    Fhat_u: float  #: W_u^T h used at this step (C3)
    Fhat_r: float  #: W_r^T h used at this step (C3)
    W_norm_u: float  #: |W_u| used at this step
    W_norm_r: float  #: |W_r| used at this step


#: Builds a ControlOutput from one tuple without the keyword-parsing __new__ of NamedTuple.
_new = tuple.__new__
# B B^T is 3x3: read (h.W_u, h.W_r, W_u.W_u, W_r.W_r) = entries (0,1), (0,2), (1,1), (2,2).
_GRAM = struct.Struct("=8xdd8xd24xd")
# M (2x3) is the transpose view of a C-ordered (3, 2) buffer: M's column 0, entries (0,0), (1,0),
# is that buffer's first 16 bytes. (Pad bytes "x" of pack_into write zeros, so the written
# entries must be contiguous.)
_MCOL = struct.Struct("=2d")

#: One channel's per-step constants, the argument ``c`` of :func:`channel_input` / :func:`channel_update`:
#: (m, l + 1/(2m), b, eta + dbar, rho, dt gamma_alpha, sigma_a, alpha_min, alpha_max, sign == "sat",
#: dt gamma_W, dt, I_max, o, Phi_b).
ChannelConstants = tuple[float, float, float, float, float, float, float, float, float, bool, float, float,
                         float, float, float]


def channel_input(
    x: float, x_dc: float, x_dc_dot: float, I: float, alpha: float, F_hat: float, c: ChannelConstants
) -> tuple[float, float, float, float]:
    """Eqs. (C1), (C2), (C4), paper (20)/(21)/(26)/(29), one channel (surge or yaw; the same code for both).

    (C1) e = x − x_dc, s = e + b I;
    (C2) kappa = (l + 1/(2m)) s + (eta + dbar) sg(s) + F_hat + b e − ẋ_dc, sg = sgn or sat(s/Phi_b);
    (C4) a = s alpha kappa, tau = −m alpha kappa a/(|a| + rho). Returns (e, s, kappa, tau).
    """
    m, l_m, b, eta_d, rho, _, _, _, _, sat, _, _, _, _, phi = c
    e = x - x_dc
    s = e + b * I
    if sat:
        y = s / phi
        sg = 1.0 if y > 1.0 else (-1.0 if y < -1.0 else y)
    else:
        sg = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
    kappa = l_m * s + eta_d * sg + F_hat + b * e - x_dc_dot
    a = s * alpha * kappa
    return e, s, kappa, -m * alpha * kappa * (a / (abs(a) + rho))


def channel_update(
    e: float, s: float, kappa: float, I: float, alpha: float, c: ChannelConstants
) -> tuple[float, float]:
    """Eqs. (C5), (C1), (C6), one channel: forward-Euler update of alpha_hat (clipped to [alpha_min, alpha_max]) and I.

    alpha' = gamma_alpha (s kappa − sigma_a alpha), I' = e (|I| <= I_max); returns (alpha[k+1], I[k+1]).
    The weights W (C5) of both channels are updated together in one matrix product by the controller.
    """
    _, _, _, _, _, ga, sa, amin, amax, _, _, dt, I_max, _, _ = c
    alpha = alpha + ga * (s * kappa - sa * alpha)
    I = I + dt * e
    return (amin if alpha < amin else (amax if alpha > amax else alpha),
            -I_max if I < -I_max else (I_max if I > I_max else I))


class QuantizedController:
    """Eqs. (C1)-(C5), (Q1) for one vessel: both channels share the RBF basis h(u, v, r)."""

    __slots__ = (
        "_params", "_basis", "_cu", "_cr", "_B", "_views", "_G", "_M", "_Mt", "_cur",
        "_I_u", "_I_r", "_alpha_u", "_alpha_r", "_n_max_u", "_n_max_r",
    )

    def __init__(self, params: ControllerParams) -> None:
        """Eqs. (C1)-(C5): precompute channel constants and preallocate all arrays."""
        if not isinstance(params, ControllerParams):
            raise TypeError(f"QuantizedController: params must be ControllerParams, got {type(params).__name__}")
        self._params = params
        self._basis = RbfBasis(params.nn)
        self._n_max_u = level_limit(params.surge.tau_max, params.surge.o)
        self._n_max_r = level_limit(params.yaw.tau_max, params.yaw.o)
        self._cu = _channel_constants(params.surge, params.dt_ctrl)
        self._cr = _channel_constants(params.yaw, params.dt_ctrl)
        size = self._basis.size
        # Two (3, L) buffers [h; W_u; W_r]; step k reads buffer cur and writes W into the other.
        self._B = np.zeros((2, 3, size))
        shape2d = self._basis.shape2d
        self._views = tuple(
            (self._B[c], self._B[c].T, self._B[c, 0].reshape(shape2d), self._B[1 - c, 1:3]) for c in (0, 1)
        )
        self._G = np.zeros((3, 3))
        # M = [[c_u s_u, 1 - c_u sigma_Wu, 0], [c_r s_r, 0, 1 - c_r sigma_Wr]], c = dt gamma_W.
        self._Mt = np.zeros((3, 2))
        self._M = self._Mt.T
        self._M[0, 1] = 1.0 - params.dt_ctrl * params.surge.gamma_W * params.surge.sigma_W
        self._M[1, 2] = 1.0 - params.dt_ctrl * params.yaw.gamma_W * params.yaw.sigma_W
        self._cur = 0
        self._I_u = self._I_r = 0.0
        self._alpha_u = self._alpha_r = 0.0
        self.reset()

    @property
    def params(self) -> ControllerParams:
        """The parameters this controller was built with."""
        return self._params

    @property
    def basis(self) -> RbfBasis:
        """Eq. (C3): the shared RBF basis."""
        return self._basis

    @property
    def n_max(self) -> tuple[int | None, int | None]:
        """Eq. (Q1): level limits (surge, yaw), None = unlimited."""
        return (self._n_max_u, self._n_max_r)

    def reset(self) -> None:
        """Initial conditions of spec §8: I = 0, alpha_hat = alpha0, W_hat = 0."""
        self._B.fill(0.0)
        self._cur = 0
        self._I_u = self._I_r = 0.0
        self._alpha_u = self._params.surge.alpha0
        self._alpha_r = self._params.yaw.alpha0

    @property
    def state(self) -> dict[str, np.ndarray | float]:
        """Copies of the adaptive state: I_u, I_r, alpha_u, alpha_r, W_u, W_r."""
        W = self._B[self._cur]
        return {
            "I_u": self._I_u,
            "I_r": self._I_r,
            "alpha_u": self._alpha_u,
            "alpha_r": self._alpha_r,
            "W_u": W[1].copy(),
            "W_r": W[2].copy(),
        }

    def set_state(
        self,
        *,
        I_u: float | None = None,
        I_r: float | None = None,
        alpha_u: float | None = None,
        alpha_r: float | None = None,
        W_u: np.ndarray | None = None,
        W_r: np.ndarray | None = None,
    ) -> None:
        """Overwrite parts of the adaptive state (tests, warm starts); values are not projected."""
        W = self._B[self._cur]
        if I_u is not None:
            self._I_u = float(I_u)
        if I_r is not None:
            self._I_r = float(I_r)
        if alpha_u is not None:
            self._alpha_u = float(alpha_u)
        if alpha_r is not None:
            self._alpha_r = float(alpha_r)
        for row, val in ((1, W_u), (2, W_r)):
            if val is not None:
                arr = np.asarray(val, dtype=np.float64)
                if arr.shape != (self._basis.size,):
                    raise ValueError(f"set_state: W must have shape ({self._basis.size},), got {arr.shape}")
                W[row] = arr

    def step(
        self,
        *,
        k: int,
        u: float,
        v: float,
        r: float,
        u_dc: float,
        u_dc_dot: float,
        r_dc: float,
        r_dc_dot: float,
    ) -> ControlOutput:
        """Eqs. (C1)-(C4), (Q1) with the current I, alpha, W; then the Euler update (C5), (C1)."""
        cur = self._cur
        B, BT, h2d, W_next = self._views[cur]
        G = self._G
        M = self._M
        self._basis.evaluate_into(u, v, r, h2d)
        np.dot(B, BT, out=G)
        F_u, F_r, Wsq_u, Wsq_r = _GRAM.unpack_from(G)

        # (C1), (C2), (C4), (Q1) per channel with the current I, alpha, W; then (C5), (C1) updates
        cu = self._cu
        cr = self._cr
        I_u = self._I_u
        I_r = self._I_r
        alpha_u = self._alpha_u
        alpha_r = self._alpha_r
        e_u, s_u, kappa_u, tau_u = channel_input(u, u_dc, u_dc_dot, I_u, alpha_u, F_u, cu)
        e_r, s_r, kappa_r, tau_r = channel_input(r, r_dc, r_dc_dot, I_r, alpha_r, F_r, cr)
        n_u, Q_u, sat_u = quantize_sat(tau_u, cu[13], self._n_max_u)
        n_r, Q_r, sat_r = quantize_sat(tau_r, cr[13], self._n_max_r)
        self._alpha_u, self._I_u = channel_update(e_u, s_u, kappa_u, I_u, alpha_u, cu)
        self._alpha_r, self._I_r = channel_update(e_r, s_r, kappa_r, I_r, alpha_r, cr)
        cs_u = cu[10] * s_u
        cs_r = cr[10] * s_r

        # (C5) W <- (1 - dt gamma_W sigma_W) W + dt gamma_W s h, both channels in one product.
        _MCOL.pack_into(self._Mt, 0, cs_u, cs_r)
        np.dot(M, B, out=W_next)
        self._cur = 1 - cur

        return _new(ControlOutput, (
            self._params.vessel_id, k, tau_u, tau_r, n_u, n_r, Q_u, Q_r, sat_u, sat_r, e_u, e_r, s_u, s_r,
            kappa_u, kappa_r, alpha_u, alpha_r, F_u, F_r, math.sqrt(Wsq_u), math.sqrt(Wsq_r),
        ))


def _channel_constants(p: ChannelParams, dt: float) -> ChannelConstants:
    """Eqs. (C2), (C5): per-step constants of one channel, in the order of :data:`ChannelConstants`."""
    return (
        p.m,
        p.l + 1.0 / (2.0 * p.m),  # (C2) l + 1/(2m)
        p.b,
        p.eta + p.dbar,  # (C2) eta + dbar
        p.rho,
        dt * p.gamma_alpha,
        p.sigma_a,
        p.alpha_min,
        p.alpha_max,
        p.sign == "sat",
        dt * p.gamma_W,  # (C5) W gain per step; the W update itself runs in M B
        dt,
        p.I_max,
        p.o,
        p.phi_b,
    )
