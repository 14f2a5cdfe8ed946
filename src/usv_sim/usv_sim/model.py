"""3-DOF under-actuated vessel model with current and wave disturbances, and its RK4 integrator.

Pure Python (scalar ``math`` on floats: 2- and 6-vectors are too small for numpy to pay off).
The plant node and the in-process simulator both integrate the fleet with :class:`FleetPlant`.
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


def hydrodynamics(u: float, v: float, r: float, hull: HullParams) -> tuple[float, float, float]:
    """Eq. (P3): the unknown dynamics (f_u, f_v, f_r)."""
    h = hull
    f_u = -h.X_uuu * u * u * u - h.X_uu * abs(u) * u - h.X_u * u + h.m_v * v * r + h.m_23 * r * r
    f_v = -h.m_u * u * r - (h.Y_v + h.Y_vv * abs(v) + h.Y_rv * abs(r)) * v
    f_r = (-h.N_rr * abs(r) * r - h.N_r * r + h.N_vr * abs(v) * r
           + (h.m_u - h.m_v) * u * v - h.m_23 * u * r)
    return f_u, f_v, f_r


def derivative(state: State, Q_u: float, Q_r: float, t: float, hull: HullParams,
               dist: Disturbance, cur: Current) -> State:
    """Eqs. (P1)-(P2): time derivative of one vessel's state under held inputs Q(tau)."""
    _, _, psi, u, v, r = state
    c, s = math.cos(psi), math.sin(psi)
    st, ct = math.sin(t), math.cos(t)
    f_u, f_v, f_r = hydrodynamics(u, v, r, hull)
    return (u * c - v * s + cur.vx, u * s + v * c + cur.vy, r,
            (f_u + Q_u + dist.A_u * st) / hull.m_u,
            (f_v + dist.A_v * ct) / hull.m_v,
            (f_r + Q_r + dist.A_r * (st + ct)) / hull.m_r)


def ground_velocity(state: State, cur: Current) -> tuple[float, float]:
    """Eq. (P1): measured ground velocity R(psi)[u, v]^T + V_c."""
    _, _, psi, u, v, _ = state
    c, s = math.cos(psi), math.sin(psi)
    return u * c - v * s + cur.vx, u * s + v * c + cur.vy


def rk4_step(state: State, Q_u: float, Q_r: float, t: float, h: float, hull: HullParams,
             dist: Disturbance, cur: Current) -> State:
    """Classical RK4 of Eqs. (P1)-(P2) over [t, t + h] with Q(tau) held (spec §8 step 12)."""
    x, y, psi, u, v, r = state
    # Inlined four stages: this is the simulator's hottest loop.
    mu, mv, mr = hull.m_u, hull.m_v, hull.m_r
    X3, X2, X1, m23 = hull.X_uuu, hull.X_uu, hull.X_u, hull.m_23
    Nrr, Nr, Nvr = hull.N_rr, hull.N_r, hull.N_vr
    Yv, Yvv, Yrv = hull.Y_v, hull.Y_vv, hull.Y_rv
    cx, cy = cur.vx, cur.vy
    Au, Av, Ar = dist.A_u, dist.A_v, dist.A_r
    cos, sin = math.cos, math.sin
    th = t + 0.5 * h
    s0, c0 = sin(t), cos(t)
    s1, c1 = sin(th), cos(th)
    s2, c2 = sin(t + h), cos(t + h)
    # wave forces at the three stage times
    wu0, wv0, wr0 = Q_u + Au * s0, Av * c0, Q_r + Ar * (s0 + c0)
    wu1, wv1, wr1 = Q_u + Au * s1, Av * c1, Q_r + Ar * (s1 + c1)
    wu2, wv2, wr2 = Q_u + Au * s2, Av * c2, Q_r + Ar * (s2 + c2)
    dmv = mu - mv

    def f(ps: float, uu: float, vv: float, rr: float, wu: float, wv: float, wr: float
          ) -> tuple[float, float, float, float, float, float]:
        c, s = cos(ps), sin(ps)
        au, av, ar = abs(uu), abs(vv), abs(rr)
        return (uu * c - vv * s + cx, uu * s + vv * c + cy, rr,
                (-X3 * uu * uu * uu - X2 * au * uu - X1 * uu + mv * vv * rr + m23 * rr * rr + wu) / mu,
                (-mu * uu * rr - (Yv + Yvv * av + Yrv * ar) * vv + wv) / mv,
                (-Nrr * ar * rr - Nr * rr + Nvr * av * rr + dmv * uu * vv - m23 * uu * rr + wr) / mr)

    hh = 0.5 * h
    k1 = f(psi, u, v, r, wu0, wv0, wr0)
    k2 = f(psi + hh * k1[2], u + hh * k1[3], v + hh * k1[4], r + hh * k1[5], wu1, wv1, wr1)
    k3 = f(psi + hh * k2[2], u + hh * k2[3], v + hh * k2[4], r + hh * k2[5], wu1, wv1, wr1)
    k4 = f(psi + h * k3[2], u + h * k3[3], v + h * k3[4], r + h * k3[5], wu2, wv2, wr2)
    h6 = h / 6.0
    return (x + h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            y + h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            psi + h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
            u + h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
            v + h6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
            r + h6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]))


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
        return [ground_velocity(s, self.current) for s in self.states]

    def advance(self, Q_u: Sequence[float], Q_r: Sequence[float]) -> None:
        """Integrate [t_k, t_k + dt_ctrl] with n_sub RK4 steps, sub-step m starting at t_k + m dt_plant."""
        if len(Q_u) != self.N or len(Q_r) != self.N:
            raise ValueError(f"FleetPlant.advance: need {self.N} inputs per channel")
        t_k = self.k * self.dt_ctrl
        h = self.dt_plant
        dist, cur = self.disturbance, self.current
        states = self.states
        for i, hull in enumerate(self.hulls):
            s = states[i]
            qu, qr = float(Q_u[i]), float(Q_r[i])
            for m in range(self.n_sub):
                s = rk4_step(s, qu, qr, t_k + m * h, h, hull, dist, cur)
            states[i] = s
        self.k += 1
