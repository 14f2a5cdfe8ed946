"""Escape from APF local minima: latched vortex repulsion, Eqs. (E1)-(E5) of spec §15 (``apf.escape: vortex``).

Pure math on floats (no numpy, no rclpy), in the form of :mod:`usv_guidance.apf`: constants as
plain tuples built once per vessel (:func:`escape_constants`), the latch σ per obstacle as a list
the caller keeps as guidance state (:class:`usv_guidance.guidance.GuidanceLaw`). Only ``z_if`` (A5)
changes, through G^o_i (E1) and G^c_i (E5); with ``escape: "none"`` none of this runs.

Sign convention: S = [[0, −1], [1, 0]] (+90°). The guidance moves the target by −z_if, so with
σ = +1 the added term circulates counter-clockwise about the obstacle: the vessel turns to
starboard and keeps the obstacle to port.
"""

from __future__ import annotations

import math
from collections.abc import MutableSequence, Sequence

from .apf import OBSTACLE_SKIP_DIST, ApfParams, ObstacleConstants, VesselConstants, obstacle_coefs, pair_gradient_coef

__all__ = [
    "GATE_CODES",
    "EscapeConstants",
    "escape_constants",
    "turning_direction",
    "latch",
    "escape_gate",
    "vortex_obstacle_gradient_sum",
    "pair_gate",
    "contact_headon_ratio",
    "vortex_vessel_gradient_sum",
]

#: (E3) gate names -> codes used in the constants tuple.
GATE_CODES: dict[str, int] = {"course": 0, "goal": 1, "stall": 2}

#: (E1)-(E5) constants: (kappa_o, ell_b, hyst, gate code (own: leader or follower), v_stall, p, kappa_c,
#: pair gate is "headon").
EscapeConstants = tuple[float, float, float, int, float, float, float, bool]


def escape_constants(apf: ApfParams, *, leader: bool) -> EscapeConstants:
    """Eqs. (E1)-(E5): the per-vessel constants; the (E3) gate is esc_gate for a leader (a_i0 > 0), else esc_gate_follower."""
    gate = apf.esc_gate if leader else apf.esc_gate_follower
    return (float(apf.esc_kappa_o), float(apf.esc_ell_b), float(apf.esc_hyst), GATE_CODES[gate],
            float(apf.esc_v_stall), float(apf.esc_ahead_pow), float(apf.esc_kappa_c), apf.esc_pair_gate == "headon")


def turning_direction(cx: float, cy: float, bx: float, by: float, ell_b: float) -> int:
    """Eq. (E2), COLREGs bias: ℓ_ib = (S ĉ_i)^T (p_b − p_i), σ = +1 if ℓ_ib >= −ell_b else −1; (bx, by) = p_b − p_i.

    ℓ_ib > 0: the obstacle lies to port of the desired course ĉ_i; starboard (+1) is preferred, an
    obstacle clearly to starboard is passed the short way (−1).
    """
    ell = -cy * bx + cx * by
    return 1 if ell >= -ell_b else -1


def latch(sigma: int, D: float, Ro_hi: float, hyst: float, cx: float, cy: float, bx: float, by: float,
          ell_b: float) -> int:
    """Eq. (E4) with (E2): σ_ib held; reset to 0 once D_ib > Ro_hi + hyst; set by (E2) at the first
    step with D_ib < Ro_hi while 0.

    σ changes only where F_io = 0 (D >= Ro_hi), so z_if stays continuous in time.
    """
    if sigma != 0:
        return 0 if D > Ro_hi + hyst else sigma
    if D < Ro_hi:
        return turning_direction(cx, cy, bx, by, ell_b)
    return 0


def escape_gate(code: int, rx: float, ry: float, cx: float, cy: float, edx: float, edy: float, d02: float,
                vx: float, vy: float, v_stall: float, p: float) -> float:
    """Eq. (E3): gate h_ib in [0, 1], r̂ = (rx, ry) the unit vector from the obstacle to the vessel.

    "course": h = max(0, −ĉ_i^T r̂)^p (obstacle ahead of the desired course; the leader's default);
    "goal":   h = max(0, (E_i/d_i)^T r̂ / sqrt(||E_i/d_i||² + d_0²))^p (goal attraction opposes the radial field);
    "stall":  the "goal" gate · clip(1 − v_close/v_s, 0, 1), v_close = −ṗ_i^T r̂ (the followers' default:
    brake first, rotate once stalled). (vx, vy) = ṗ_i measured ground velocity.
    """
    if code == 0:
        g = -(cx * rx + cy * ry)
    else:
        g = (edx * rx + edy * ry) / math.sqrt(edx * edx + edy * edy + d02)
    if g <= 0.0:
        return 0.0
    h = g if p == 1.0 else g**p
    if code == 2:
        f = 1.0 + (vx * rx + vy * ry) / v_stall  # 1 − v_close/v_s
        h *= 0.0 if f < 0.0 else (1.0 if f > 1.0 else f)
    return h


def vortex_obstacle_gradient_sum(
    x: float, y: float, edx: float, edy: float, obstacles: Sequence[tuple[float, float]],
    sigma: MutableSequence[int], oc: ObstacleConstants, ec: EscapeConstants,
    cx: float, cy: float, vx: float, vy: float,
    velocities: Sequence[tuple[float, float]] | None = None,
) -> tuple[float, float, bool]:
    """Eq. (E1) with (E2)-(E4): G^o_i = sum_b [F_io + kappa_o σ_ib h_ib S F_io + F_i1] for D_ib < Ro_hi; updates σ.

    F_io, F_i1 are the two parts of (A4) (:func:`usv_guidance.apf.obstacle_coefs`); sigma[b] is the
    latch of obstacle b (same order as ``obstacles``), updated in place by (E4); (cx, cy) = ĉ_i,
    (vx, vy) = ṗ_i. Returns (G^o_x, G^o_y, some D < Ro_hi).

    §17 moving contacts: ``obstacles`` are their positions at t and ``velocities`` their measured
    velocities (None: all fixed). A moving contact b (speed > 0) adds the head-on rule (E5) with its
    measured course ĉ_b = v_b/‖v_b‖ on its radial part: kappa_c h^c_ib S F_io,
    h^c_ib = :func:`pair_gate` (r̂_ib, ĉ_i, ĉ_b), always to starboard (COLREGs rule 14).
    """
    kappa_o, ell_b, hyst, gate, v_stall, p = ec[0], ec[1], ec[2], ec[3], ec[4], ec[5]
    kappa_c, headon = ec[6], ec[7]
    Ro_hi = oc[1]
    d02 = oc[5]
    dg2 = edx * edx + edy * edy + d02
    gox = 0.0
    goy = 0.0
    active = False
    for b, (ox, oy) in enumerate(obstacles):
        dx = x - ox
        dy = y - oy
        D = math.hypot(dx, dy)
        s = sigma[b] = latch(sigma[b], D, Ro_hi, hyst, cx, cy, -dx, -dy, ell_b)
        if D >= Ro_hi:
            continue
        active = True
        if D < OBSTACLE_SKIP_DIST:
            continue
        f_io, f_i1 = obstacle_coefs(D, dg2, oc)
        Fx = f_io * dx
        Fy = f_io * dy
        rx = dx / D
        ry = dy / D
        h = escape_gate(gate, rx, ry, cx, cy, edx, edy, d02, vx, vy, v_stall, p)
        k = kappa_o * s * h if h > 0.0 else 0.0
        if velocities is not None and kappa_c > 0.0:
            k += contact_headon_ratio(rx, ry, cx, cy, velocities[b], kappa_c, headon)
        if k != 0.0:
            Fx, Fy = Fx - k * Fy, Fy + k * Fx
        gox += Fx + f_i1 * edx
        goy += Fy + f_i1 * edy
    return gox, goy, active


def pair_gate(rx: float, ry: float, cx: float, cy: float, cjx: float, cjy: float, headon: bool) -> float:
    """Eq. (E5) gate: h^c_ij = max(0, −ĉ_i^T r̂_ij) · max(0, −ĉ_i^T ĉ_j) ("headon"; "ahead" drops the second factor).

    r̂_ij = (p_i − p_j)/d_ij; ĉ_j is the desired course of j's slot (or a contact's measured course).
    """
    a = -(cx * rx + cy * ry)
    if a <= 0.0:
        return 0.0
    if headon:
        o = -(cx * cjx + cy * cjy)
        return a * o if o > 0.0 else 0.0
    return a


def contact_headon_ratio(rx: float, ry: float, cx: float, cy: float, vb: tuple[float, float], kappa_c: float,
                         headon: bool) -> float:
    """Eq. (E5) for a moving contact (§17): kappa_c h^c_ib with ĉ_b = v_b/‖v_b‖ its measured course
    (0 for a fixed obstacle, v_b = 0); r̂ = (rx, ry) the unit vector from the contact to the vessel."""
    vbx, vby = vb
    if vbx == 0.0 and vby == 0.0:
        return 0.0
    sb = math.hypot(vbx, vby)
    h = pair_gate(rx, ry, cx, cy, vbx / sb, vby / sb, headon)
    return kappa_c * h


def vortex_vessel_gradient_sum(
    x: float, y: float, others: Sequence[tuple[float, float]], courses: Sequence[tuple[float, float]],
    vc: VesselConstants, kappa_c: float, headon: bool, cx: float, cy: float,
) -> tuple[float, float, bool]:
    """Eq. (E5), COLREGs rule 14: G^c_i = sum_{j≠i} [g_ij + kappa_c h^c_ij S g_ij], g_ij = ∂phi^c_ij/∂p_i of (A2).

    courses[j] = ĉ_j of others[j]; (cx, cy) = ĉ_i. Head-on vessels both turn to starboard and pass
    port to port; inside a formation the slot courses agree, h^c = 0. Returns (G^c_x, G^c_y, active).
    """
    gcx = 0.0
    gcy = 0.0
    active = False
    rh2 = vc[1]
    for (ox, oy), (cjx, cjy) in zip(others, courses):
        dx = x - ox
        dy = y - oy
        d2 = dx * dx + dy * dy
        if d2 >= rh2:
            continue
        c = pair_gradient_coef(d2, vc)
        if c is None:
            continue
        gx = c * dx
        gy = c * dy
        d = math.sqrt(d2)
        h = pair_gate(dx / d, dy / d, cx, cy, cjx, cjy, headon)
        if h > 0.0:
            k = kappa_c * h
            gx, gy = gx - k * gy, gy + k * gx
        gcx += gx
        gcy += gy
        active = True
    return gcx, gcy, active
