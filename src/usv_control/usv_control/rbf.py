"""Gaussian RBF basis of Eq. (C3) (spec R18): the NN estimates are F_hat = W^T h(u, v, r).

The Gaussian of a grid node factorises, h_(i,j,k) = g_u(i) g_v(j) g_r(k), so one evaluation
costs len(c_u) + len(c_v) + len(c_r) scalar exps and one outer product instead of L exps.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from numbers import Real

import numpy as np


def _real(owner: str, name: str, val: object) -> float:
    """A finite real number as float, else ValueError naming the field."""
    if isinstance(val, bool) or not isinstance(val, Real) or not math.isfinite(float(val)):
        raise ValueError(f"{owner}.{name} = {val!r}: must be a finite real number")
    return float(val)


@dataclass(frozen=True, kw_only=True, slots=True)
class RbfParams:
    """Eq. (C3): grid centres (u, v, r) and widths of the RBF nodes (scenario key `nn`)."""

    c_u: tuple[float, ...]  #: surge-speed centres, m/s
    c_v: tuple[float, ...]  #: sway-speed centres, m/s
    c_r: tuple[float, ...]  #: yaw-rate centres, rad/s
    w_u: float  #: width in u, m/s, > 0
    w_v: float  #: width in v, m/s, > 0
    w_r: float  #: width in r, rad/s, > 0

    def __post_init__(self) -> None:
        """Eq. (C3): validate; store centres as tuples of float."""
        for name in ("c_u", "c_v", "c_r"):
            val = getattr(self, name)
            if isinstance(val, (str, bytes)) or not hasattr(val, "__iter__"):
                raise ValueError(f"RbfParams.{name} = {val!r}: must be a non-empty sequence of finite reals")
            tup = tuple(_real("RbfParams", name, c) for c in val)
            if not tup:
                raise ValueError(f"RbfParams.{name} = {val!r}: must be a non-empty sequence of finite reals")
            object.__setattr__(self, name, tup)
        for name in ("w_u", "w_v", "w_r"):
            w = _real("RbfParams", name, getattr(self, name))
            if not w > 0.0:
                raise ValueError(f"RbfParams.{name} = {w!r}: must be in (0, inf)")
            object.__setattr__(self, name, w)


class RbfBasis:
    """Eq. (C3): Gaussian RBF basis on the (u, v, r) grid."""

    __slots__ = ("_params", "_size", "_n_u", "_n_vr", "_g", "_g_u", "_g_vr", "_pack", "_unrolled")

    def __init__(self, params: RbfParams) -> None:
        """Eq. (C3): preallocate the separable factors g_u (n_u, 1) and g_v g_r (1, n_v n_r)."""
        if not isinstance(params, RbfParams):
            raise TypeError(f"RbfBasis: params must be RbfParams, got {type(params).__name__}")
        self._params = params
        self._n_u = len(params.c_u)
        self._n_vr = len(params.c_v) * len(params.c_r)
        self._size = self._n_u * self._n_vr
        self._g = np.zeros(self._n_u + self._n_vr)
        self._g_u = self._g[: self._n_u].reshape(self._n_u, 1)
        self._g_vr = self._g[self._n_u :].reshape(1, self._n_vr)
        self._pack = struct.Struct(f"={self._n_u + self._n_vr}d").pack_into
        self._unrolled = (len(params.c_u), len(params.c_v), len(params.c_r)) == (5, 3, 3)

    @property
    def params(self) -> RbfParams:
        """Eq. (C3): the grid this basis was built on."""
        return self._params

    @property
    def size(self) -> int:
        """Eq. (C3): L = len(c_u) len(c_v) len(c_r)."""
        return self._size

    @property
    def shape2d(self) -> tuple[int, int]:
        """Eq. (C3): (len(c_u), len(c_v) len(c_r)), the layout used by :meth:`evaluate_into`."""
        return (self._n_u, self._n_vr)

    def centers(self) -> np.ndarray:
        """Eq. (C3): node centres (L, 3) as [c_u, c_v, c_r]; u slowest, then v, then r (C order)."""
        p = self._params
        cu, cv, cr = np.meshgrid(np.array(p.c_u), np.array(p.c_v), np.array(p.c_r), indexing="ij")
        return np.stack((cu.ravel(), cv.ravel(), cr.ravel()), axis=1)

    def widths(self) -> np.ndarray:
        """Eq. (C3): (w_u, w_v, w_r)."""
        p = self._params
        return np.array((p.w_u, p.w_v, p.w_r))

    def evaluate(self, u: float, v: float, r: float, out: np.ndarray | None = None) -> np.ndarray:
        """Eq. (C3): h(x), shape (L,), x = [u, v, r]; written into `out` if given."""
        if out is None:
            out = np.empty(self._size)
        elif (
            not isinstance(out, np.ndarray)
            or out.shape != (self._size,)
            or out.dtype != np.float64
            or not out.flags.c_contiguous
            or not out.flags.writeable
        ):
            raise ValueError(f"RbfBasis.evaluate: out must be a writeable C-contiguous float64 array of shape ({self._size},)")
        self.evaluate_into(u, v, r, out.reshape(self._n_u, self._n_vr))
        return out

    def evaluate_into(self, u: float, v: float, r: float, out2d: np.ndarray) -> None:
        """Eq. (C3): h(x) into a C-contiguous (len(c_u), len(c_v) len(c_r)) float64 view, unchecked."""
        p = self._params
        exp = math.exp
        if self._unrolled:
            # The 5 x 3 x 3 grid of spec (C3), written out: half the cost of the loops below.
            c0, c1, c2, c3, c4 = p.c_u
            w = p.w_u
            t0 = (u - c0) / w
            t1 = (u - c1) / w
            t2 = (u - c2) / w
            t3 = (u - c3) / w
            t4 = (u - c4) / w
            c0, c1, c2 = p.c_v
            w = p.w_v
            q0 = (v - c0) / w
            q1 = (v - c1) / w
            q2 = (v - c2) / w
            v0 = exp(-0.5 * q0 * q0)
            v1 = exp(-0.5 * q1 * q1)
            v2 = exp(-0.5 * q2 * q2)
            c0, c1, c2 = p.c_r
            w = p.w_r
            q0 = (r - c0) / w
            q1 = (r - c1) / w
            q2 = (r - c2) / w
            r0 = exp(-0.5 * q0 * q0)
            r1 = exp(-0.5 * q1 * q1)
            r2 = exp(-0.5 * q2 * q2)
            self._pack(
                self._g, 0,
                exp(-0.5 * t0 * t0), exp(-0.5 * t1 * t1), exp(-0.5 * t2 * t2),
                exp(-0.5 * t3 * t3), exp(-0.5 * t4 * t4),
                v0 * r0, v0 * r1, v0 * r2, v1 * r0, v1 * r1, v1 * r2, v2 * r0, v2 * r1, v2 * r2,
            )
        else:
            w = p.w_u
            g_u = [exp(-0.5 * (t := (u - c) / w) * t) for c in p.c_u]
            w = p.w_v
            g_v = [exp(-0.5 * (t := (v - c) / w) * t) for c in p.c_v]
            w = p.w_r
            g_r = [exp(-0.5 * (t := (r - c) / w) * t) for c in p.c_r]
            self._pack(self._g, 0, *g_u, *[a * b for a in g_v for b in g_r])
        # k = 1 matrix product = the elementwise outer product g_u (g_v g_r), exactly; faster
        # than np.multiply with broadcasting.
        np.dot(self._g_u, self._g_vr, out=out2d)
