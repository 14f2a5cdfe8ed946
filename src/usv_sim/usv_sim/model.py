"""3-DOF under-actuated vessel model with current and wave disturbances, and its RK4 integrator.

Pure Python (scalar ``math`` on floats: 2- and 6-vectors are too small for numpy to pay off).
The plant node and the in-process simulator both integrate the fleet with :class:`FleetPlant`, whose
RK4 sub-steps are :func:`rk4_step` on :func:`derivative` (Eqs. (P1)-(P3)); the measured ground
velocity and the true dynamics of metric M8 are :func:`derivative` too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

#: One vessel's state ``(x, y, psi, u, v, r)`` (m, m, rad, m/s, m/s, rad/s).
State = tuple[float, float, float, float, float, float]


@dataclass(frozen=True, kw_only=True, slots=True)
class HullParams:
    """Masses and hydrodynamic coefficients of one vessel, Eq. (P3) (CyberShip II, R11)."""

    m_u: float  #: surge mass incl. added mass, kg
    m_v: float  #: sway mass incl. added mass, kg
    m_r: float  #: yaw inertia incl. added inertia, kg m^2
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

    def __post_init__(self) -> None:
        for name in ("m_u", "m_v", "m_r"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"HullParams.{name}: must be a finite number > 0, got {val!r}")


@dataclass(frozen=True, kw_only=True, slots=True)
class Disturbance:
    """Wave disturbances of Eq. (P3): tau_uw = A_u sin t, tau_vw = A_v cos t, tau_rw = A_r (sin t + cos t)."""

    A_u: float = 1.0
    A_v: float = 1.0
    A_r: float = 1.0


@dataclass(frozen=True, kw_only=True, slots=True)
class Current:
    """Constant uniform ocean current V_c (Earth frame, m/s), Eq. (P1)."""

    vx: float = 0.0
    vy: float = 0.0

    @classmethod
    def from_polar(cls, *, u_c: float, phi_c: float) -> Current:
        """V_c = u_c [cos phi_c, sin phi_c]^T (phi_c in rad)."""
        return cls(vx=u_c * math.cos(phi_c), vy=u_c * math.sin(phi_c))


#: One vessel's constants of :func:`derivative`: (m_u, m_v, m_r, X_uuu, X_uu, X_u, m_23, N_rr, N_r, N_vr,
#: Y_v, Y_vv, Y_rv, V_c x, V_c y).
HullConstants = tuple[float, ...]


def hull_constants(hull: HullParams, cur: Current) -> HullConstants:
    """Eqs. (P1)-(P3): the constants of one vessel's :func:`derivative`, in the order of :data:`HullConstants`."""
    return (hull.m_u, hull.m_v, hull.m_r, hull.X_uuu, hull.X_uu, hull.X_u, hull.m_23, hull.N_rr,
            hull.N_r, hull.N_vr, hull.Y_v, hull.Y_vv, hull.Y_rv, cur.vx, cur.vy)


def derivative(c, s, u, v, r, w_u, w_v, w_r, k: HullConstants):  # noqa: ANN001, ANN201 - floats or arrays
    """Eqs. (P1)-(P3), paper (1)/(2): time derivative (ẋ, ẏ, ψ̇, u̇, v̇, ṙ) of one vessel's state.

    (P1) ẋ = u cos ψ − v sin ψ + V_cx, ẏ = u sin ψ + v cos ψ + V_cy, ψ̇ = r;
    (P2) m_u u̇ = f_u + w_u, m_v v̇ = f_v + w_v, m_r ṙ = f_r + w_r, with w = Q(tau) + tau_w(t) the held
    input plus the wave force of the stage time (w_v = tau_vw);
    (P3) f_u = −X_uuu u³ − X_uu |u|u − X_u u + m_v v r + m_23 r², f_v = −m_u u r − (Y_v + Y_vv|v| + Y_rv|r|) v,
    f_r = −N_rr |r|r − N_r r + N_vr |v| r + (m_u − m_v) u v − m_23 u r.
    (c, s) = (cos ψ, sin ψ). Plain arithmetic and ``abs`` only: u, v, r (and c, s) may be numpy arrays.
    """
    mu, mv, mr, X3, X2, X1, m23, Nrr, Nr, Nvr, Yv, Yvv, Yrv, cx, cy = k
    au = abs(u)
    av = abs(v)
    ar = abs(r)
    return (u * c - v * s + cx,
            u * s + v * c + cy,
            r,
            (-X3 * u * u * u - X2 * au * u - X1 * u + mv * v * r + m23 * r * r + w_u) / mu,
            (-mu * u * r - (Yv + Yvv * av + Yrv * ar) * v + w_v) / mv,
            (-Nrr * ar * r - Nr * r + Nvr * av * r + (mu - mv) * u * v - m23 * u * r + w_r) / mr)


def true_accelerations(u, v, r, hull: HullParams):  # noqa: ANN001, ANN201 - floats or arrays
    """Eq. (P3), §8.1 (metric M8): the unknown dynamics (f_u/m_u, f_v/m_v, f_r/m_r), by :func:`derivative` with w = 0."""
    return derivative(1.0, 0.0, u, v, r, 0.0, 0.0, 0.0, hull_constants(hull, Current()))[3:]


def ground_velocity(state: State, k: HullConstants) -> tuple[float, float]:
    """Eq. (P1): measured ground velocity R(psi)[u, v]^T + V_c, by :func:`derivative` (k from :func:`hull_constants`)."""
    _, _, psi, u, v, r = state
    d = derivative(math.cos(psi), math.sin(psi), u, v, r, 0.0, 0.0, 0.0, k)
    return d[0], d[1]


def wave_phases(t: float, h: float) -> tuple[float, float, float, float, float, float]:
    """Eq. (P3), §8: sin and cos of the three RK4 stage times t, t + h/2, t + h (shared by every vessel)."""
    th, t2 = t + 0.5 * h, t + h
    return (math.sin(t), math.cos(t), math.sin(th), math.cos(th), math.sin(t2), math.cos(t2))


def rk4_step(state: State, Q_u: float, Q_r: float, h: float, k: HullConstants, dist: Disturbance,
             phases: tuple[float, float, float, float, float, float]) -> State:
    """Spec §8 step 12: classical RK4 of Eqs. (P1)-(P3) over [t, t + h] with Q(tau) held; phases = wave_phases(t, h).

    tau_uw = A_u sin t, tau_vw = A_v cos t, tau_rw = A_r (sin t + cos t) at the stage times (§8).
    """
    x, y, psi, u, v, r = state
    Au = dist.A_u
    Av = dist.A_v
    Ar = dist.A_r
    s0, c0, s1, c1, s2, c2 = phases
    cos, sin = math.cos, math.sin
    f = derivative
    # held input plus the wave forces at the three stage times
    wu0, wv0, wr0 = Q_u + Au * s0, Av * c0, Q_r + Ar * (s0 + c0)
    wu1, wv1, wr1 = Q_u + Au * s1, Av * c1, Q_r + Ar * (s1 + c1)
    wu2, wv2, wr2 = Q_u + Au * s2, Av * c2, Q_r + Ar * (s2 + c2)
    hh = 0.5 * h
    k1x, k1y, k1p, k1u, k1v, k1r = f(cos(psi), sin(psi), u, v, r, wu0, wv0, wr0, k)
    ps = psi + hh * k1p
    k2x, k2y, k2p, k2u, k2v, k2r = f(cos(ps), sin(ps), u + hh * k1u, v + hh * k1v, r + hh * k1r, wu1, wv1, wr1, k)
    ps = psi + hh * k2p
    k3x, k3y, k3p, k3u, k3v, k3r = f(cos(ps), sin(ps), u + hh * k2u, v + hh * k2v, r + hh * k2r, wu1, wv1, wr1, k)
    ps = psi + h * k3p
    k4x, k4y, k4p, k4u, k4v, k4r = f(cos(ps), sin(ps), u + h * k3u, v + h * k3v, r + h * k3r, wu2, wv2, wr2, k)
    h6 = h / 6.0
    return (x + h6 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x),
            y + h6 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y),
            psi + h6 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p),
            u + h6 * (k1u + 2.0 * k2u + 2.0 * k3u + k4u),
            v + h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v),
            r + h6 * (k1r + 2.0 * k2r + 2.0 * k3r + k4r))


class FleetPlant:
    """The whole fleet's plant: RK4 sub-steps of Eqs. (P1)-(P3) over one control interval."""

    def __init__(self, *, hulls: Sequence[HullParams], disturbance: Disturbance, current: Current,
                 dt_ctrl: float, dt_plant: float, initial: Sequence[State]) -> None:
        if len(hulls) != len(initial):
            raise ValueError(f"FleetPlant: {len(hulls)} hulls but {len(initial)} initial states")
        n_sub = dt_ctrl / dt_plant
        if not (dt_plant > 0 and abs(n_sub - round(n_sub)) < 1e-9 * max(1.0, n_sub) and round(n_sub) >= 1):
            raise ValueError(f"FleetPlant: dt_ctrl/dt_plant must be a positive integer, got {n_sub!r}")
        self.hulls: tuple[HullParams, ...] = tuple(hulls)
        self.disturbance = disturbance
        self.current = current
        self.dt_ctrl = float(dt_ctrl)
        self.dt_plant = float(dt_plant)
        self.n_sub = int(round(n_sub))
        self._consts = tuple(hull_constants(h, current) for h in self.hulls)
        self._initial: tuple[State, ...] = tuple(tuple(map(float, s)) for s in initial)  # type: ignore[misc]
        self.states: list[State] = list(self._initial)
        self.k = 0

    @property
    def N(self) -> int:
        """Number of vessels."""
        return len(self.hulls)

    def reset(self) -> None:
        """Back to the initial states at k = 0."""
        self.states = list(self._initial)
        self.k = 0

    def time(self, k: int | None = None) -> float:
        """t_k = k dt_ctrl (never accumulated, §8.1)."""
        return (self.k if k is None else k) * self.dt_ctrl

    def ground_velocities(self) -> list[tuple[float, float]]:
        """Eq. (P1): every vessel's ground velocity at the current state."""
        return [ground_velocity(s, k) for s, k in zip(self.states, self._consts)]

    def advance(self, Q_u: Sequence[float], Q_r: Sequence[float]) -> None:
        """Integrate [t_k, t_k + dt_ctrl] with n_sub RK4 steps, sub-step m starting at t_k + m dt_plant."""
        if len(Q_u) != self.N or len(Q_r) != self.N:
            raise ValueError(f"FleetPlant.advance: need {self.N} inputs per channel")
        t_k = self.k * self.dt_ctrl
        h = self.dt_plant
        phases = [wave_phases(t_k + m * h, h) for m in range(self.n_sub)]
        states = self.states
        dist = self.disturbance
        for i, consts in enumerate(self._consts):
            s = states[i]
            qu, qr = float(Q_u[i]), float(Q_r[i])
            for ph in phases:
                s = rk4_step(s, qu, qr, h, consts, dist, ph)
            states[i] = s
        self.k += 1
