"""Tests of the Gaussian RBF basis (C3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_control.rbf import RbfBasis, RbfParams

SPEC = RbfParams(c_u=(-1.0, 0.0, 1.0, 2.0, 3.0), c_v=(-0.5, 0.0, 0.5), c_r=(-1.0, 0.0, 1.0), w_u=1.0, w_v=0.5, w_r=1.0)
ODD = RbfParams(c_u=(0.0, 1.5), c_v=(-1.0, 0.0, 1.0, 2.0), c_r=(0.25,), w_u=0.7, w_v=1.3, w_r=0.2)

us = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
vs = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
rs = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)


def direct(p: RbfParams, u: float, v: float, r: float) -> np.ndarray:
    """(C3) literally: h_l = exp(-1/2 [((u-c_lu)/w_u)^2 + ((v-c_lv)/w_v)^2 + ((r-c_lr)/w_r)^2])."""
    return np.array(
        [
            math.exp(-0.5 * (((u - cu) / p.w_u) ** 2 + ((v - cv) / p.w_v) ** 2 + ((r - cr) / p.w_r) ** 2))
            for cu in p.c_u
            for cv in p.c_v
            for cr in p.c_r
        ]
    )


def test_size_and_centres_order() -> None:
    """(C3): L = 45; node order u slowest, then v, then r (C order of the grid)."""
    basis = RbfBasis(SPEC)
    assert basis.size == 45
    c = basis.centers()
    assert c.shape == (45, 3)
    for l in range(45):
        assert tuple(c[l]) == (SPEC.c_u[l // 9], SPEC.c_v[(l // 3) % 3], SPEC.c_r[l % 3])
    assert basis.evaluate(0.0, 0.0, 0.0).shape == (45,)
    assert tuple(basis.widths()) == (1.0, 0.5, 1.0)
    assert RbfBasis(ODD).size == 8


@pytest.mark.parametrize("params", [SPEC, ODD], ids=["spec-5x3x3", "odd-2x4x1"])
def test_value_one_at_each_centre(params: RbfParams) -> None:
    """(C3): h_l(c_l) = 1 exactly, and every other node is < 1."""
    basis = RbfBasis(params)
    for l, (u, v, r) in enumerate(basis.centers()):
        h = basis.evaluate(float(u), float(v), float(r))
        assert h[l] == 1.0
        assert np.all(np.delete(h, l) < 1.0)
        assert int(np.argmax(h)) == l


@pytest.mark.parametrize("params", [SPEC, ODD], ids=["spec-5x3x3", "odd-2x4x1"])
@settings(deadline=None)  # shared, loaded machine: no per-example deadline
@given(u=us, v=vs, r=rs)
def test_matches_direct_formula(params: RbfParams, u: float, v: float, r: float) -> None:
    """(C3): the separable evaluation equals the direct formula to rounding."""
    h = RbfBasis(params).evaluate(u, v, r)
    ref = direct(params, u, v, r)
    np.testing.assert_allclose(h, ref, rtol=1e-12, atol=1e-300)
    assert np.all(h >= 0.0) and np.all(h <= 1.0)


@settings(deadline=None)  # shared, loaded machine: no per-example deadline
@given(u=us, v=vs, r=rs)
def test_unrolled_path_equals_generic_path_bitwise(u: float, v: float, r: float) -> None:
    """(C3): the written-out 5x3x3 evaluation and the generic loops give the same bits."""
    fast = RbfBasis(SPEC)
    generic = RbfBasis(SPEC)
    generic._unrolled = False  # noqa: SLF001 - select the other code path
    a = fast.evaluate(u, v, r)
    b = generic.evaluate(u, v, r)
    assert a.tobytes() == b.tobytes()
    def g(x: float, c: float, w: float) -> float:
        t = (x - c) / w
        return math.exp(-0.5 * t * t)  # t*t: pow(t, 2) is not correctly rounded in this libm

    gu = [g(u, c, SPEC.w_u) for c in SPEC.c_u]
    gv = [g(v, c, SPEC.w_v) for c in SPEC.c_v]
    gr = [g(r, c, SPEC.w_r) for c in SPEC.c_r]
    separable = np.array([x * (y * z) for x in gu for y in gv for z in gr])
    assert a.tobytes() == separable.tobytes()


def test_out_buffer_and_determinism() -> None:
    """(C3): evaluate writes into `out`, returns it, and repeats bitwise; bad buffers are rejected."""
    basis = RbfBasis(SPEC)
    out = np.full(45, np.nan)
    res = basis.evaluate(0.3, -0.1, 0.2, out=out)
    assert res is out
    assert out.tobytes() == basis.evaluate(0.3, -0.1, 0.2).tobytes()
    assert out.tobytes() == RbfBasis(SPEC).evaluate(0.3, -0.1, 0.2).tobytes()
    for bad in (np.zeros(44), np.zeros((45, 1)), np.zeros(45, dtype=np.float32), np.zeros(90)[::2]):
        with pytest.raises(ValueError, match="out"):
            basis.evaluate(0.0, 0.0, 0.0, out=bad)


def test_far_inputs_underflow_to_zero() -> None:
    """(C3): far from the grid h -> 0 without overflow; infinite inputs give 0."""
    basis = RbfBasis(SPEC)
    assert np.all(basis.evaluate(1e3, 0.0, 0.0) == 0.0)
    assert np.all(basis.evaluate(math.inf, 0.0, 0.0) == 0.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("c_u", ()),
        ("c_v", (0.0, math.nan)),
        ("c_r", (math.inf,)),
        ("c_u", "123"),
        ("c_v", 1.0),
        ("c_r", (True,)),
        ("w_u", 0.0),
        ("w_v", -1.0),
        ("w_r", math.nan),
        ("w_u", math.inf),
    ],
)
def test_invalid_params_name_the_field(field: str, value: object) -> None:
    """RbfParams: invalid centres or widths raise ValueError naming the field."""
    kw = {
        "c_u": SPEC.c_u, "c_v": SPEC.c_v, "c_r": SPEC.c_r, "w_u": SPEC.w_u, "w_v": SPEC.w_v, "w_r": SPEC.w_r,
    }
    kw[field] = value
    with pytest.raises(ValueError, match=f"RbfParams.{field}"):
        RbfParams(**kw)


def test_params_are_coerced_to_float_tuples() -> None:
    """RbfParams: lists and ints (as parsed from YAML) become tuples of float."""
    p = RbfParams(c_u=[-1, 0, 1, 2, 3], c_v=[-0.5, 0, 0.5], c_r=[-1, 0, 1], w_u=1, w_v=0.5, w_r=1)
    assert p == SPEC
    assert all(type(c) is float for c in p.c_u) and type(p.w_u) is float
    with pytest.raises(TypeError):
        RbfBasis(object())  # type: ignore[arg-type]
