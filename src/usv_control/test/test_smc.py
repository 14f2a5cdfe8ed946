"""Tests of the adaptive RBF-NN sliding-mode controller (C1)-(C5) with quantized input (Q1)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_control.rbf import RbfBasis, RbfParams
from usv_control.smc import ChannelParams, ControllerParams, ControlOutput, QuantizedController

NN = RbfParams(c_u=(-1.0, 0.0, 1.0, 2.0, 3.0), c_v=(-0.5, 0.0, 0.5), c_r=(-1.0, 0.0, 1.0), w_u=1.0, w_v=0.5, w_r=1.0)
DT = 0.01


def channel(**kw: object) -> ChannelParams:
    """A valid channel (the `default` surge gains of vessel 2) with overrides."""
    base: dict[str, object] = {
        "m": 25.8, "l": 1.0, "b": 0.5, "eta": 2.0, "dbar": 1.0 / 25.8, "rho": 0.5, "gamma_W": 3.0,
        "gamma_alpha": 3.0, "sigma_a": 0.1, "sigma_W": 0.05, "alpha0": 1.0, "alpha_min": 0.2,
        "alpha_max": 3.0, "sign": "sat", "phi_b": 0.1, "I_max": 2.0, "tau_max": 300.0, "o": 0.1,
    }
    base.update(kw)
    return ChannelParams(**base)  # type: ignore[arg-type]


def controller(surge: ChannelParams | None = None, yaw: ChannelParams | None = None, dt: float = DT) -> QuantizedController:
    """A controller of vessel 2 with the given channels."""
    return QuantizedController(
        ControllerParams(vessel_id=2, dt_ctrl=dt, surge=surge or channel(), yaw=yaw or channel(m=2.76, tau_max=60.0), nn=NN)
    )


def bits(out: ControlOutput) -> tuple[object, ...]:
    """Every field, floats as their IEEE bits, for bitwise comparison."""
    return tuple(struct.pack("=d", x) if isinstance(x, float) else x for x in out)


IDLE = {"v": 0.0, "r": 0.0, "r_dc": 0.0, "r_dc_dot": 0.0}


# ------------------------------------------------------------------------------- single step


def test_hand_computed_step() -> None:
    """(C1)-(C4), (Q1) at W = 0, alpha = 1, I = 0, values computed by hand (exact fractions)."""
    # Surge, sgn: e = s = -1/2, kappa = (1 + 1/4)(-1/2) + (2 + 1/2)(-1) + 0 + (1/2)(-1/2) - 1/4 = -29/8,
    # a = s alpha kappa = 29/16, tau = -m alpha kappa a/(|a| + rho) = (29/4)(29/16)/(37/16) = 841/148.
    surge = channel(m=2.0, l=1.0, b=0.5, eta=2.0, dbar=0.5, rho=0.5, sign="sgn", tau_max=None, o=0.1)
    # Yaw, sat: e = s = 1/50, sg = s/phi_b = 1/5, kappa = (1 + 1)(1/50) + 1 (1/5) + (1/2)(1/50) = 1/4,
    # a = 1/200, tau = -(1/2)(1/4)(1/200)/(1/200 + 1/2) = -1/808.
    yaw = channel(m=0.5, l=1.0, b=0.5, eta=1.0, dbar=0.0, rho=0.5, sign="sat", phi_b=0.1, tau_max=None, o=0.001)
    c = controller(surge, yaw)
    out = c.step(k=7, u=1.0, v=0.2, r=0.02, u_dc=1.5, u_dc_dot=0.25, r_dc=0.0, r_dc_dot=0.0)
    assert (out.vessel_id, out.k) == (2, 7)
    assert out.e_u == -0.5 and out.s_u == -0.5
    assert out.kappa_u == pytest.approx(-29 / 8, rel=1e-15)
    assert out.tau_u == pytest.approx(841 / 148, rel=1e-14)
    assert (out.n_u, out.Q_u, out.sat_u) == (57, 57 * 0.1, False)  # 56.82 levels
    assert out.e_r == 0.02 and out.s_r == 0.02
    assert out.kappa_r == pytest.approx(0.25, rel=1e-15)
    assert out.tau_r == pytest.approx(-1 / 808, rel=1e-14)
    assert (out.n_r, out.Q_r, out.sat_r) == (-1, -0.001, False)  # -1.2376 levels
    assert (out.alpha_u, out.alpha_r, out.Fhat_u, out.Fhat_r, out.W_norm_u, out.W_norm_r) == (1.0, 1.0, 0.0, 0.0, 0.0, 0.0)


def test_saturated_step() -> None:
    """(Q1): with tau_max = 5 the 841/148 N of the hand-computed step is clipped to 50 levels."""
    surge = channel(m=2.0, l=1.0, b=0.5, eta=2.0, dbar=0.5, rho=0.5, sign="sgn", tau_max=5.0, o=0.1)
    out = controller(surge).step(k=0, u=1.0, u_dc=1.5, u_dc_dot=0.25, **IDLE)
    assert out.tau_u == pytest.approx(841 / 148, rel=1e-14)
    assert (out.n_u, out.Q_u, out.sat_u) == (50, 50 * 0.1, True)


def test_tau_formula_general_state() -> None:
    """(C1)-(C4) with nonzero I, alpha, W agree with the formulas evaluated directly."""
    c = controller(channel(sign="sgn"), channel(m=2.76, tau_max=60.0))
    rng = np.random.default_rng(1)
    W_u, W_r = rng.normal(size=45), rng.normal(size=45)
    c.set_state(I_u=0.3, I_r=-0.2, alpha_u=1.7, alpha_r=0.6, W_u=W_u, W_r=W_r)
    x = {"u": 1.2, "v": -0.1, "r": 0.3, "u_dc": 1.5, "u_dc_dot": 0.2, "r_dc": 0.1, "r_dc_dot": -0.05}
    out = c.step(k=0, **x)
    h = RbfBasis(NN).evaluate(x["u"], x["v"], x["r"])
    for ch, p, val, ref, dot, I, alpha, W in (
        ("u", c.params.surge, x["u"], x["u_dc"], x["u_dc_dot"], 0.3, 1.7, W_u),
        ("r", c.params.yaw, x["r"], x["r_dc"], x["r_dc_dot"], -0.2, 0.6, W_r),
    ):
        e = val - ref
        s = e + p.b * I
        sg = np.sign(s) if p.sign == "sgn" else min(1.0, max(-1.0, s / p.phi_b))
        F = float(W @ h)
        kappa = (p.l + 1 / (2 * p.m)) * s + (p.eta + p.dbar) * sg + F + p.b * e - dot
        a = s * alpha * kappa
        tau = -p.m * alpha * kappa * a / (abs(a) + p.rho)
        assert getattr(out, f"e_{ch}") == e
        assert getattr(out, f"s_{ch}") == s
        assert getattr(out, f"Fhat_{ch}") == pytest.approx(F, rel=1e-13, abs=1e-15)
        assert getattr(out, f"W_norm_{ch}") == pytest.approx(float(np.linalg.norm(W)), rel=1e-13)
        assert getattr(out, f"kappa_{ch}") == pytest.approx(kappa, rel=1e-13, abs=1e-15)
        assert getattr(out, f"tau_{ch}") == pytest.approx(tau, rel=1e-12, abs=1e-15)
        assert getattr(out, f"alpha_{ch}") == alpha


# ------------------------------------------------------------------------------- adaptation


def test_update_after_one_step_matches_euler() -> None:
    """(C5), (C1): W += dt gW (s h - sW W); alpha += dt ga (s kappa - sa alpha); I += dt e."""
    c = controller()
    rng = np.random.default_rng(2)
    W_u0, W_r0 = rng.normal(size=45), rng.normal(size=45)
    c.set_state(I_u=0.1, I_r=-0.05, alpha_u=1.3, alpha_r=0.9, W_u=W_u0, W_r=W_r0)
    x = {"u": 0.8, "v": 0.1, "r": -0.2, "u_dc": 1.0, "u_dc_dot": 0.1, "r_dc": 0.05, "r_dc_dot": 0.0}
    out = c.step(k=0, **x)
    st_ = c.state
    h = RbfBasis(NN).evaluate(x["u"], x["v"], x["r"])
    ps, py = c.params.surge, c.params.yaw
    W_u1 = W_u0 + DT * ps.gamma_W * (out.s_u * h - ps.sigma_W * W_u0)
    W_r1 = W_r0 + DT * py.gamma_W * (out.s_r * h - py.sigma_W * W_r0)
    np.testing.assert_allclose(st_["W_u"], W_u1, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(st_["W_r"], W_r1, rtol=1e-14, atol=1e-16)
    a_u = 1.3 + DT * ps.gamma_alpha * (out.s_u * out.kappa_u - ps.sigma_a * 1.3)
    a_r = 0.9 + DT * py.gamma_alpha * (out.s_r * out.kappa_r - py.sigma_a * 0.9)
    assert st_["alpha_u"] == min(ps.alpha_max, max(ps.alpha_min, a_u))
    assert st_["alpha_r"] == min(py.alpha_max, max(py.alpha_min, a_r))
    assert st_["I_u"] == 0.1 + DT * out.e_u
    assert st_["I_r"] == -0.05 + DT * out.e_r
    # the next step uses the updated state
    out2 = c.step(k=1, **x)
    assert out2.alpha_u == st_["alpha_u"] and out2.s_u == out2.e_u + ps.b * st_["I_u"]
    assert out2.Fhat_u == pytest.approx(float(st_["W_u"] @ h), rel=1e-13)


def test_first_step_from_reset() -> None:
    """Spec §8: from reset (W = 0, alpha = alpha0, I = 0) one step gives W = dt gW s h exactly-ish."""
    c = controller()
    out = c.step(k=0, u=0.0, v=0.0, r=0.0, u_dc=1.0, u_dc_dot=0.0, r_dc=0.1, r_dc_dot=0.0)
    h = RbfBasis(NN).evaluate(0.0, 0.0, 0.0)
    np.testing.assert_allclose(c.state["W_u"], DT * 3.0 * out.s_u * h, rtol=1e-15)
    assert c.state["I_u"] == DT * -1.0 and c.state["I_r"] == DT * -0.1


def test_leakage_decays_W_when_s_is_zero() -> None:
    """(C5), C5: with s = 0 the weights decay as (1 - dt gW sW)^k; tau = 0; I stays 0."""
    c = controller(channel(sigma_W=0.05), channel(m=2.76, sigma_W=0.2))
    rng = np.random.default_rng(3)
    W_u0, W_r0 = rng.normal(size=45), rng.normal(size=45)
    c.set_state(W_u=W_u0, W_r=W_r0)
    norms = []
    for k in range(200):
        out = c.step(k=k, u=0.7, v=0.1, r=0.2, u_dc=0.7, u_dc_dot=0.0, r_dc=0.2, r_dc_dot=0.0)
        assert out.s_u == 0.0 and out.s_r == 0.0 and out.tau_u == 0.0 and out.Q_u == 0.0 and out.n_r == 0
        norms.append(out.W_norm_u)
    assert all(b < a for a, b in zip(norms, norms[1:]))
    np.testing.assert_allclose(c.state["W_u"], W_u0 * (1 - DT * 3.0 * 0.05) ** 200, rtol=1e-12)
    np.testing.assert_allclose(c.state["W_r"], W_r0 * (1 - DT * 3.0 * 0.2) ** 200, rtol=1e-12)
    assert c.state["I_u"] == 0.0 and c.state["I_r"] == 0.0
    # without leakage (paper) the weights stay put
    c0 = controller(channel(sigma_W=0.0), channel(m=2.76, sigma_W=0.0))
    c0.set_state(W_u=W_u0)
    c0.step(k=0, u=0.7, v=0.1, r=0.2, u_dc=0.7, u_dc_dot=0.0, r_dc=0.2, r_dc_dot=0.0)
    assert np.array_equal(c0.state["W_u"], W_u0)


inputs = st.fixed_dictionaries(
    {
        "u": st.floats(-3, 5), "v": st.floats(-2, 2), "r": st.floats(-2, 2),
        "u_dc": st.floats(-1, 3), "u_dc_dot": st.floats(-5, 5),
        "r_dc": st.floats(-1, 1), "r_dc_dot": st.floats(-5, 5),
    }
)


@settings(max_examples=60, deadline=None)
@given(
    seq=st.lists(inputs, min_size=1, max_size=30),
    amin=st.floats(0.01, 1.0),
    span=st.floats(0.0, 5.0),
    gamma=st.floats(0.0, 1e3),
    I_max=st.floats(1e-3, 5.0),
    sign=st.sampled_from(["sgn", "sat"]),
)
def test_projection_and_integral_bounds(
    seq: list[dict[str, float]], amin: float, span: float, gamma: float, I_max: float, sign: str
) -> None:
    """(C5), (C1): alpha_hat stays in [alpha_min, alpha_max] and |I| <= I_max for any inputs."""
    amax = amin + span
    ch = {"alpha_min": amin, "alpha_max": amax, "alpha0": amin + span / 2, "gamma_alpha": gamma, "I_max": I_max, "sign": sign}
    c = controller(channel(**ch), channel(m=2.76, tau_max=60.0, **ch), dt=0.05)
    for k, x in enumerate(seq):
        out = c.step(k=k, **x)
        st_ = c.state
        for ch_ in ("u", "r"):
            assert amin <= getattr(out, f"alpha_{ch_}") <= amax
            assert amin <= st_[f"alpha_{ch_}"] <= amax
            assert abs(st_[f"I_{ch_}"]) <= I_max
        assert abs(out.n_u) <= 3000 and abs(out.n_r) <= 600
        assert out.Q_u == out.n_u * 0.1 and out.Q_r == out.n_r * 0.1


def test_integral_clamp_holds_under_persistent_error() -> None:
    """(C1): a persistent error winds I up to exactly +-I_max, no further."""
    c = controller(channel(I_max=0.5))
    for k in range(300):
        c.step(k=k, u=0.0, u_dc=1.0, u_dc_dot=0.0, **IDLE)
    assert c.state["I_u"] == -0.5
    for k in range(300):
        c.step(k=k, u=2.0, u_dc=1.0, u_dc_dot=0.0, **IDLE)
    assert c.state["I_u"] == 0.5


# ------------------------------------------------------------------------------- sign function and sign of tau


@pytest.mark.parametrize(
    ("sign", "s", "expected_sg"),
    [
        ("sgn", 0.03, 1.0), ("sgn", -0.03, -1.0), ("sgn", 0.0, 0.0), ("sgn", 5.0, 1.0),
        ("sat", 0.03, 0.3), ("sat", -0.05, -0.5), ("sat", 0.0, 0.0), ("sat", 5.0, 1.0), ("sat", -5.0, -1.0),
    ],
)
def test_sign_modes(sign: str, s: float, expected_sg: float) -> None:
    """(C2), R20: sg(s) = sgn(s) (paper, sgn(0) = 0) or sat(s/phi_b) (default)."""
    ch = channel(l=0.0, b=0.0, eta=2.0, dbar=0.0, m=1e12, sign=sign, phi_b=0.1)  # kappa = 2 sg(s)
    out = controller(ch).step(k=0, u=1.0 + s, u_dc=1.0, u_dc_dot=0.0, **IDLE)
    assert out.s_u == (1.0 + s) - 1.0
    assert out.kappa_u == pytest.approx(2.0 * expected_sg, rel=1e-12, abs=1e-11)
    if s == 0.0:
        assert out.kappa_u == 0.0 and out.tau_u == 0.0 and out.n_u == 0


@settings(deadline=None)  # shared, loaded machine: no per-example deadline
@given(e=st.floats(1e-6, 10.0), alpha=st.floats(0.2, 3.0), sign=st.sampled_from(["sgn", "sat"]))
def test_tau_opposes_positive_s(e: float, alpha: float, sign: str) -> None:
    """(C4): s > 0, F_hat = 0, u_dc_dot = 0 (I = 0) give tau < 0, and s < 0 gives tau > 0."""
    c = controller(channel(sign=sign, tau_max=None))
    c.set_state(alpha_u=alpha)
    out = c.step(k=0, u=1.0 + e, u_dc=1.0, u_dc_dot=0.0, **IDLE)
    assert out.s_u > 0 and out.Fhat_u == 0.0 and out.tau_u < 0 and out.Q_u <= 0
    c.reset()
    c.set_state(alpha_u=alpha)
    out = c.step(k=0, u=1.0 - e, u_dc=1.0, u_dc_dot=0.0, **IDLE)
    assert out.s_u < 0 and out.tau_u > 0 and out.Q_u >= 0


@settings(max_examples=50, deadline=None)
@given(x=inputs, I=st.floats(-2, 2), alpha=st.floats(0.2, 3.0), w=st.floats(-50, 50))
def test_tau_never_has_the_sign_of_s(x: dict[str, float], I: float, alpha: float, w: float) -> None:
    """(C4): tau = -m s alpha^2 kappa^2/(|s alpha kappa| + rho), so sign(tau) is -sign(s) or 0, always."""
    c = controller(channel(tau_max=None), channel(m=2.76, tau_max=None))
    c.set_state(I_u=I, I_r=-I, alpha_u=alpha, alpha_r=alpha, W_u=np.full(45, w), W_r=np.full(45, -w))
    out = c.step(k=0, **x)
    assert out.tau_u * out.s_u <= 0 and out.tau_r * out.s_r <= 0
    assert out.Q_u * out.s_u <= 0 and out.Q_r * out.s_r <= 0


# ------------------------------------------------------------------------------- state, determinism, output


def test_reset_and_state_are_copies() -> None:
    """reset(): I = 0, alpha = alpha0, W = 0; state returns copies."""
    c = controller(channel(alpha0=1.5), channel(m=2.76, alpha0=0.5, tau_max=60.0))
    for k in range(20):
        c.step(k=k, u=0.5, v=0.1, r=0.1, u_dc=1.0, u_dc_dot=0.3, r_dc=0.0, r_dc_dot=0.1)
    st_ = c.state
    assert np.any(st_["W_u"] != 0) and st_["I_u"] != 0
    st_["W_u"][:] = 99.0
    assert np.all(c.state["W_u"] != 99.0)
    c.reset()
    assert c.state["I_u"] == 0.0 and c.state["I_r"] == 0.0
    assert c.state["alpha_u"] == 1.5 and c.state["alpha_r"] == 0.5
    assert not np.any(c.state["W_u"]) and not np.any(c.state["W_r"])
    assert set(c.state) == {"I_u", "I_r", "alpha_u", "alpha_r", "W_u", "W_r"}
    assert c.n_max == (3000, 600)
    with pytest.raises(ValueError, match="shape"):
        c.set_state(W_u=np.zeros(44))


def _trajectory(c: QuantizedController, n: int, seed: int) -> list[tuple[object, ...]]:
    """Outputs of n steps on a pseudo-random measurement sequence."""
    rng = np.random.default_rng(seed)
    xs = rng.uniform(-1.0, 2.0, size=(n, 7)).tolist()
    return [bits(c.step(k=k, u=a, v=b * 0.3, r=cc * 0.5, u_dc=d, u_dc_dot=e, r_dc=f * 0.2, r_dc_dot=g)) for k, (a, b, cc, d, e, f, g) in enumerate(xs)]  # noqa: E501


def test_deterministic_bitwise() -> None:
    """Same inputs give bitwise the same outputs: two instances, and one instance after reset."""
    a, b = controller(), controller()
    ta = _trajectory(a, 400, 5)
    assert ta == _trajectory(b, 400, 5)
    a.reset()
    assert ta == _trajectory(a, 400, 5)
    assert a.state["W_u"].tobytes() == b.state["W_u"].tobytes()


def test_output_is_an_immutable_record() -> None:
    """ControlOutput from step() equals, hashes and compares like one built by its constructor."""
    out = controller().step(k=3, u=0.5, v=0.1, r=0.1, u_dc=1.0, u_dc_dot=0.3, r_dc=0.0, r_dc_dot=0.1)
    twin = ControlOutput(**out._asdict())
    assert out == twin and hash(out) == hash(twin) and repr(out) == repr(twin)
    with pytest.raises(AttributeError):
        out.tau_u = 0.0  # type: ignore[misc]
    assert type(out.n_u) is int and type(out.sat_u) is bool and type(out.tau_u) is float
    assert out._replace(k=4).k == 4


def test_nan_measurement_is_rejected() -> None:
    """(Q1): a NaN measurement cannot silently become a zero input."""
    with pytest.raises(ValueError, match="not a number"):
        controller().step(k=0, u=math.nan, u_dc=1.0, u_dc_dot=0.0, **IDLE)


# ------------------------------------------------------------------------------- parameter validation


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("m", 0.0), ("m", -1.0), ("m", math.inf), ("m", math.nan), ("m", "1"), ("m", True),
        ("l", -0.1), ("b", -1.0), ("eta", -1.0), ("dbar", -0.1), ("rho", 0.0), ("gamma_W", -1.0),
        ("gamma_alpha", -1.0), ("sigma_a", -0.1), ("sigma_W", -0.1), ("alpha_min", 0.0),
        ("alpha_max", 0.1), ("alpha0", 0.1), ("alpha0", 3.5), ("sign", "tanh"), ("sign", None),
        ("phi_b", 0.0), ("I_max", 0.0), ("I_max", math.nan), ("tau_max", 0.05), ("tau_max", -1.0),
        ("tau_max", math.inf), ("o", 0.0), ("o", -0.1), ("o", math.inf),
    ],
)
def test_invalid_channel_params_name_the_field(field: str, value: object) -> None:
    """ChannelParams: out-of-range values raise ValueError naming the field and its range."""
    with pytest.raises(ValueError, match=rf"ChannelParams\.{field} = .*(must be|one of)"):
        channel(**{field: value})


def test_valid_edge_values_and_coercion() -> None:
    """ChannelParams: zero gains, infinite I_max, tau_max = None, ints from YAML are accepted."""
    p = channel(l=0, b=0, eta=0, dbar=0, gamma_W=0, gamma_alpha=0, sigma_a=0, sigma_W=0, I_max=math.inf, tau_max=None, m=25)
    assert type(p.m) is float and p.tau_max is None and p.I_max == math.inf
    assert channel(tau_max=300).tau_max == 300.0 and channel(alpha0=0.2, alpha_min=0.2).alpha0 == 0.2
    assert "[alpha_min, alpha_max]" in _message(lambda: channel(alpha0=9.0))
    assert "(0.0, inf)" in _message(lambda: channel(m=-1.0))


def _message(fn: object) -> str:
    """The ValueError message raised by fn()."""
    with pytest.raises(ValueError) as info:
        fn()  # type: ignore[operator]
    return str(info.value)


@pytest.mark.parametrize(
    ("field", "value"),
    [("vessel_id", 0), ("vessel_id", 1.0), ("vessel_id", True), ("dt_ctrl", 0.0), ("dt_ctrl", math.nan),
     ("surge", None), ("yaw", 3), ("nn", None)],
)
def test_invalid_controller_params_name_the_field(field: str, value: object) -> None:
    """ControllerParams: invalid fields raise ValueError naming the field."""
    kw: dict[str, object] = {"vessel_id": 1, "dt_ctrl": 0.01, "surge": channel(), "yaw": channel(), "nn": NN}
    kw[field] = value
    with pytest.raises(ValueError, match=rf"ControllerParams\.{field}"):
        ControllerParams(**kw)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        QuantizedController(channel())  # type: ignore[arg-type]
