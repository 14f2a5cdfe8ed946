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
    return _rk4(state, Q_u, Q_r, h, _hull_constants(hull, dist, cur), _wave_phases(t, h))


def _hull_constants(hull: HullParams, dist: Disturbance, cur: Current) -> tuple[float, ...]:
    """The constants of one vessel's RK4 step, in the order _rk4 unpacks them."""
    return (hull.m_u, hull.m_v, hull.m_r, hull.X_uuu, hull.X_uu, hull.X_u, hull.m_23, hull.N_rr,
            hull.N_r, hull.N_vr, hull.Y_v, hull.Y_vv, hull.Y_rv, cur.vx, cur.vy, dist.A_u, dist.A_v,
            dist.A_r)


def _wave_phases(t: float, h: float) -> tuple[float, float, float, float, float, float]:
    """sin and cos of the three RK4 stage times t, t + h/2, t + h (shared by every vessel)."""
    th, t2 = t + 0.5 * h, t + h
    return (math.sin(t), math.cos(t), math.sin(th), math.cos(th), math.sin(t2), math.cos(t2))


def _rk4(state: State, Q_u: float, Q_r: float, h: float, consts: tuple[float, ...],
         phases: tuple[float, float, float, float, float, float]) -> State:
    """RK4 of Eqs. (P1)-(P2) with the four stages inlined (the simulator's hottest loop)."""
    x, y, psi, u, v, r = state
    mu, mv, mr, X3, X2, X1, m23, Nrr, Nr, Nvr, Yv, Yvv, Yrv, cx, cy, Au, Av, Ar = consts
    s0, c0, s1, c1, s2, c2 = phases
    cos, sin = math.cos, math.sin
    # wave forces at the three stage times
    wu0, wv0, wr0 = Q_u + Au * s0, Av * c0, Q_r + Ar * (s0 + c0)
    wu1, wv1, wr1 = Q_u + Au * s1, Av * c1, Q_r + Ar * (s1 + c1)
    wu2, wv2, wr2 = Q_u + Au * s2, Av * c2, Q_r + Ar * (s2 + c2)
    dmv = mu - mv
    hh = 0.5 * h

    # stage 1 at (t, state)
    c, s = cos(psi), sin(psi)
    au, av, ar = abs(u), abs(v), abs(r)
    k1x = u * c - v * s + cx
    k1y = u * s + v * c + cy
    k1p = r
    k1u = (-X3 * u * u * u - X2 * au * u - X1 * u + mv * v * r + m23 * r * r + wu0) / mu
    k1v = (-mu * u * r - (Yv + Yvv * av + Yrv * ar) * v + wv0) / mv
    k1r = (-Nrr * ar * r - Nr * r + Nvr * av * r + dmv * u * v - m23 * u * r + wr0) / mr
    # stage 2 at t + h/2
    ps, uu, vv, rr = psi + hh * k1p, u + hh * k1u, v + hh * k1v, r + hh * k1r
    c, s = cos(ps), sin(ps)
    au, av, ar = abs(uu), abs(vv), abs(rr)
    k2x = uu * c - vv * s + cx
    k2y = uu * s + vv * c + cy
    k2p = rr
    k2u = (-X3 * uu * uu * uu - X2 * au * uu - X1 * uu + mv * vv * rr + m23 * rr * rr + wu1) / mu
    k2v = (-mu * uu * rr - (Yv + Yvv * av + Yrv * ar) * vv + wv1) / mv
    k2r = (-Nrr * ar * rr - Nr * rr + Nvr * av * rr + dmv * uu * vv - m23 * uu * rr + wr1) / mr
    # stage 3 at t + h/2
    ps, uu, vv, rr = psi + hh * k2p, u + hh * k2u, v + hh * k2v, r + hh * k2r
    c, s = cos(ps), sin(ps)
    au, av, ar = abs(uu), abs(vv), abs(rr)
    k3x = uu * c - vv * s + cx
    k3y = uu * s + vv * c + cy
    k3p = rr
    k3u = (-X3 * uu * uu * uu - X2 * au * uu - X1 * uu + mv * vv * rr + m23 * rr * rr + wu1) / mu
    k3v = (-mu * uu * rr - (Yv + Yvv * av + Yrv * ar) * vv + wv1) / mv
    k3r = (-Nrr * ar * rr - Nr * rr + Nvr * av * rr + dmv * uu * vv - m23 * uu * rr + wr1) / mr
    # stage 4 at t + h
    ps, uu, vv, rr = psi + h * k3p, u + h * k3u, v + h * k3v, r + h * k3r
    c, s = cos(ps), sin(ps)
    au, av, ar = abs(uu), abs(vv), abs(rr)
    k4x = uu * c - vv * s + cx
    k4y = uu * s + vv * c + cy
    k4p = rr
    k4u = (-X3 * uu * uu * uu - X2 * au * uu - X1 * uu + mv * vv * rr + m23 * rr * rr + wu2) / mu
    k4v = (-mu * uu * rr - (Yv + Yvv * av + Yrv * ar) * vv + wv2) / mv
    k4r = (-Nrr * ar * rr - Nr * rr + Nvr * av * rr + dmv * uu * vv - m23 * uu * rr + wr2) / mr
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
        self._consts = tuple(_hull_constants(h, disturbance, current) for h in self.hulls)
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
        phases = [_wave_phases(t_k + m * h, h) for m in range(self.n_sub)]
        states = self.states
        for i, consts in enumerate(self._consts):
            s = states[i]
            qu, qr = float(Q_u[i]), float(Q_r[i])
            for ph in phases:
                s = _rk4(s, qu, qr, h, consts, ph)
            states[i] = s
        self.k += 1
