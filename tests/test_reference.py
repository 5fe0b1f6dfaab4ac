"""Reference generation: prefilter (71)-(72) and Euler 1-2-3 attitude commands (63)-(70)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal
from scipy.spatial.transform import Rotation

from fofro_core.constants import DT_S
from fofro_core.quaternion import axis_angle, conjugate, euler123_to_quat, multiply
from fofro_fc import paper
from fofro_fc.reference import (
    EulerReferenceGenerator,
    Prefilter,
    ReferenceError,
    attitude_from_euler123,
    prefilter_matrices,
)

DT = DT_S
CASES = [(3, 1.0), (3, 0.3), (4, 1.0), (5, 2.0), (6, 0.5), (8, 3.0)]


def run_filter(order, cutoff, commands, initial=0.0, dt=DT) -> np.ndarray:
    """Outputs (n, 3) = [x_f, v_f, a_f] at t_k for a one-channel command sequence."""
    f = Prefilter([initial], order, cutoff, dt)
    return np.array([[out[0] for out in f.step([u])] for u in commands])


def analytic_step(order, cutoff, t) -> np.ndarray:
    """Unit-step response of 1/(τs+1)^p and its two derivatives, continuous time.

    x = 1 − e^{−t/τ} Σ_{k<p} (t/τ)^k/k!,  ẋ = h(t) = t^{p−1} e^{−t/τ}/(τ^p (p−1)!),
    ẍ = h(t) ((p−1)/t − 1/τ).
    """
    tau = 1.0 / (2.0 * math.pi * cutoff)
    r = t / tau
    x = 1.0 - np.exp(-r) * sum(r**k / math.factorial(k) for k in range(order))
    h = t ** (order - 1) * np.exp(-r) / (tau**order * math.factorial(order - 1))
    a = h * ((order - 1) / np.where(t > 0, t, 1.0) - 1.0 / tau)
    return np.stack([x, h, np.where(t > 0, a, 0.0)], axis=1)


@pytest.mark.parametrize("order,cutoff", CASES)
def test_step_matches_continuous_response_exactly(order, cutoff):
    """A held step is exactly ZOH, so the discrete filter samples the continuous response."""
    n = 4000
    out = run_filter(order, cutoff, np.ones(n))
    t = np.arange(n) * DT
    expected = analytic_step(order, cutoff, t)
    tau = 1.0 / (2.0 * math.pi * cutoff)
    for col in range(3):
        scale = tau ** (-col)  # typical size of the col-th derivative
        np.testing.assert_allclose(out[:, col], expected[:, col], atol=1e-11 * scale)
    # scipy's own continuous step response agrees.
    _, x_sp = signal.step(([1.0], np.poly1d([tau, 1.0]) ** order), T=t)
    np.testing.assert_allclose(out[:, 0], x_sp, atol=1e-10)


@pytest.mark.parametrize("order,cutoff", CASES)
def test_matches_scipy_zoh_discretisation_for_arbitrary_input(order, cutoff):
    rng = np.random.default_rng(order)
    n = 3000
    t = np.arange(n) * DT
    u = 3.0 * np.sin(2.0 * t) + np.repeat(rng.uniform(-5.0, 5.0, n // 100), 100)
    x0 = 2.5
    out = run_filter(order, cutoff, u, initial=x0)
    tau = 1.0 / (2.0 * math.pi * cutoff)
    den = (np.poly1d([tau, 1.0]) ** order).coeffs
    for col, num in enumerate(([1.0], [1.0, 0.0], [1.0, 0.0, 0.0])):
        a, b, c, d = signal.tf2ss(num, den)
        ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), DT, method="zoh")
        # Rest at x0: the filter of u equals x0 plus the filter of (u − x0) from zero state.
        _, y, _ = signal.dlsim((ad, bd, cd, dd, DT), u - x0, t=t)
        expected = y[:, 0] + (x0 if col == 0 else 0.0)
        scale = np.abs(expected).max() + 1.0
        np.testing.assert_allclose(out[:, col], expected, atol=1e-9 * scale)


@pytest.mark.parametrize("order,cutoff", CASES)
def test_dc_gain_one_and_settles(order, cutoff):
    tau = 1.0 / (2.0 * math.pi * cutoff)
    n = round((12.0 * order * tau + 0.5) / DT)
    out = run_filter(order, cutoff, np.full(n, -7.25), initial=3.0)
    assert out[-1, 0] == pytest.approx(-7.25, abs=1e-9)
    assert abs(out[-1, 1]) < 1e-8
    assert abs(out[-1, 2]) < 1e-7
    # The matrices: the DC gain (I − A)⁻¹ B is [1, 0, ...]; entry k is a k-th derivative, so
    # compare it in units of τ^k.
    a, b = prefilter_matrices(order, cutoff, DT)
    dc = np.linalg.solve(np.eye(order) - a, b) * tau ** np.arange(order)
    np.testing.assert_allclose(dc, np.eye(order)[0], atol=1e-9)
    # A is the exact ZOH of the p-fold pole −1/τ: det A = e^{−p·dt/τ}.
    assert np.linalg.det(a) == pytest.approx(math.exp(-order * DT / tau), rel=1e-9)


@pytest.mark.parametrize("order,cutoff", CASES)
def test_starts_at_initial_value_at_rest(order, cutoff):
    f = Prefilter([1.5, -20.0], order, cutoff, DT)
    x, v, a = f.step([100.0, 100.0])  # causal: the first sample ignores the new command
    assert x == [1.5, -20.0] and v == [0.0, 0.0] and a == [0.0, 0.0]
    # A command equal to the initial value leaves it exactly there.
    g = Prefilter([4.0], order, cutoff, DT)
    for _ in range(500):
        x, v, a = g.step([4.0])
    assert (x[0], v[0], a[0]) == pytest.approx((4.0, 0.0, 0.0), abs=1e-12)


def _max_third_difference(y: np.ndarray, dt: float) -> float:
    return float(np.abs(np.diff(y, 3)).max() / dt**3)


@pytest.mark.parametrize("order,cutoff", CASES)
def test_velocity_and_acceleration_match_numerical_differentiation(order, cutoff):
    """Central differences: error ≤ dt²/6 · max|y'''| (Taylor); y''' estimated by a third
    difference of the same samples, bound doubled, plus round-off ~eps·|y|/dt."""
    n = 3000
    out = run_filter(order, cutoff, np.full(n, 10.0))
    x, v, a = out[:, 0], out[:, 1], out[:, 2]
    k = slice(3, n - 1)  # skip the step instant, where ZOH makes x^(p) jump
    dv = (x[4:] - x[2:-2]) / (2.0 * DT)
    tol_v = 2.0 * DT**2 / 6.0 * _max_third_difference(x[2:], DT) + 1e-12 * 10.0 / DT
    np.testing.assert_allclose(v[k], dv, rtol=0, atol=tol_v)
    da = (v[4:] - v[2:-2]) / (2.0 * DT)
    tol_a = 2.0 * DT**2 / 6.0 * _max_third_difference(v[2:], DT) + 1e-12 * np.abs(v).max() / DT
    np.testing.assert_allclose(a[k], da, rtol=0, atol=tol_a)
    # The tolerances are meaningful: tiny next to the signals themselves.
    assert tol_v < 1e-3 * np.abs(v).max()
    assert tol_a < 1e-2 * np.abs(a).max()


@pytest.mark.parametrize("order", [2, 1, 0, -3, 3.0, 3.5, True, "3", None])
def test_bad_order_is_refused_naming_the_value(order):
    with pytest.raises(ReferenceError, match="order p") as info:
        prefilter_matrices(order, 1.0, DT)
    assert repr(order) in str(info.value)
    with pytest.raises(ReferenceError, match="order p"):
        Prefilter([0.0], order, 1.0, DT)


@pytest.mark.parametrize("cutoff", [0.0, -1.0, math.nan, math.inf, -math.inf])
def test_bad_cutoff_is_refused_naming_the_value(cutoff):
    with pytest.raises(ReferenceError, match="cut-off") as info:
        prefilter_matrices(3, cutoff, DT)
    assert str(cutoff) in str(info.value)


@pytest.mark.parametrize("dt", [0.0, -0.001, math.nan])
def test_bad_step_is_refused(dt):
    with pytest.raises(ReferenceError, match="dt"):
        prefilter_matrices(3, 1.0, dt)


def test_bad_initial_value_is_refused():
    with pytest.raises(ReferenceError, match="channel 1"):
        Prefilter([0.0, math.nan], 3, 1.0, DT)


# ------------------------------------------------------------ attitude command generation

angles = st.floats(-2.0 * math.pi, 2.0 * math.pi, allow_nan=False)


def q_x(a):
    return axis_angle((1.0, 0.0, 0.0), a)


def q_y(a):
    return axis_angle((0.0, 1.0, 0.0), a)


def q_z(a):
    return axis_angle((0.0, 0.0, 1.0), a)


@settings(max_examples=300, deadline=None)
@given(angles, angles, angles)
def test_q_d_is_product_of_elementary_quaternions(phi, theta, psi):
    q_d, _, _ = attitude_from_euler123((phi, theta, psi), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    product = multiply(multiply(q_x(phi), q_y(theta)), q_z(psi))
    np.testing.assert_allclose(q_d, product, atol=1e-14)
    # (68) with ERRATA 8 written out: third row is c_φ c_ψ s_θ − c_θ s_φ s_ψ.
    c = {n: math.cos(v / 2) for n, v in (("f", phi), ("t", theta), ("p", psi))}
    s = {n: math.sin(v / 2) for n, v in (("f", phi), ("t", theta), ("p", psi))}
    eq68 = (
        c["f"] * c["p"] * c["t"] - s["f"] * s["p"] * s["t"],
        c["p"] * c["t"] * s["f"] + c["f"] * s["p"] * s["t"],
        c["f"] * c["p"] * s["t"] - c["t"] * s["f"] * s["p"],
        c["f"] * c["t"] * s["p"] + c["p"] * s["f"] * s["t"],
    )
    np.testing.assert_allclose(q_d, eq68, atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(angles, angles, angles)
def test_euler123_matches_scipy_intrinsic_xyz(phi, theta, psi):
    q = np.array(euler123_to_quat(phi, theta, psi))
    xyzw = Rotation.from_euler("XYZ", [phi, theta, psi]).as_quat()
    expected = np.array([xyzw[3], xyzw[0], xyzw[1], xyzw[2]])
    assert min(np.abs(q - expected).max(), np.abs(q + expected).max()) < 1e-13


def smooth_euler(t):
    """A smooth Euler 1-2-3 trajectory through θ = π/2 (the paper's pitch) and its derivatives."""
    e = np.array([0.7 * math.sin(1.3 * t) + 0.2, 0.5 * math.pi + 0.6 * math.sin(0.9 * t),
                  1.1 * math.sin(0.5 * t + 0.3) + 0.4 * t * t])  # fmt: skip
    de = np.array([0.7 * 1.3 * math.cos(1.3 * t), 0.6 * 0.9 * math.cos(0.9 * t),
                   1.1 * 0.5 * math.cos(0.5 * t + 0.3) + 0.8 * t])  # fmt: skip
    dde = np.array([-0.7 * 1.69 * math.sin(1.3 * t), -0.6 * 0.81 * math.sin(0.9 * t),
                    -1.1 * 0.25 * math.sin(0.5 * t + 0.3) + 0.8])  # fmt: skip
    return e, de, dde


def generated(t):
    e, de, dde = smooth_euler(t)
    q, w, dw = attitude_from_euler123(tuple(e), tuple(de), tuple(dde))
    return np.array(q), np.array(w), np.array(dw)


TIMES = np.linspace(0.0, 6.0, 61)
H = 1e-5  # central-difference step: truncation ~H²·|f'''| ≈ 1e-9, round-off ~1e-16/H ≈ 1e-11


def test_omega_d_matches_numerically_differentiated_quaternion():
    """(34): Q̇_d = ½ Q_d ⊗ ω_d, so ω_d = 2 vec(Q_d⁻¹ ⊗ Q̇_d) (desired frame)."""
    worst = 0.0
    for t in TIMES:
        q, w, _ = generated(t)
        q_dot = (generated(t + H)[0] - generated(t - H)[0]) / (2.0 * H)
        pure = multiply(conjugate(tuple(q)), tuple(q_dot))
        assert abs(pure[0]) < 1e-8  # unit norm preserved: scalar part of Q⁻¹Q̇ vanishes
        w_num = 2.0 * np.array(pure[1:])
        worst = max(worst, np.abs(w - w_num).max())
    assert worst < 1e-7, worst


def test_omega_dot_d_matches_numerically_differentiated_omega_d():
    worst = 0.0
    for t in TIMES:
        _, _, dw = generated(t)
        dw_num = (generated(t + H)[1] - generated(t - H)[1]) / (2.0 * H)
        worst = max(worst, np.abs(dw - dw_num).max())
    assert worst < 1e-6, worst


def test_attitude_rates_known_values():
    # Pure yaw rate about z at zero pitch: ω = (0, 0, ψ̇).
    _, w, dw = attitude_from_euler123((0.0, 0.0, 0.3), (0.0, 0.0, 0.5), (0.0, 0.0, 0.2))
    np.testing.assert_allclose(w, (0.0, 0.0, 0.5), atol=1e-15)
    np.testing.assert_allclose(dw, (0.0, 0.0, 0.2), atol=1e-15)
    # Paper scenario after 5 s: θ = π/2, ψ̇ = π/4, φ = 0 → ω = T(θ,ψ)(0, 0, π/4) = (0, 0, π/4).
    _, w, _ = attitude_from_euler123((0.0, 0.5 * math.pi, 1.0), (0.0, 0.0, 0.25 * math.pi), (0, 0, 0))
    np.testing.assert_allclose(w, (0.0, 0.0, 0.25 * math.pi), atol=1e-15)
    # Roll rate at θ = π/2, ψ = 0: φ̇ about body x maps onto body z (the 1-2-3 gimbal lock is
    # only in the angles; the quaternion path is unaffected).
    _, w, _ = attitude_from_euler123((0.0, 0.5 * math.pi, 0.0), (1.0, 0.0, 0.0), (0, 0, 0))
    np.testing.assert_allclose(w, (0.0, 0.0, 1.0), atol=1e-15)


def test_euler_reference_generator_is_prefilter_then_eq68_70():
    gen = EulerReferenceGenerator((1.0, 2.0, 3.0), (0.0, 0.1, 0.0), 3, 1.0, DT)
    pf = Prefilter((1.0, 2.0, 3.0, 0.0, 0.1, 0.0), 3, 1.0, DT)
    for k in range(3000):
        t = k * DT
        pos, eul = paper.position_command_enu_m(t + 5.0), paper.euler_command_rad(t + 4.0)
        ref = gen.step(pos, eul)
        x, v, a = pf.step((*pos, *eul))
        assert ref.pos_enu_m == tuple(x[:3])
        assert ref.vel_enu_mps == tuple(v[:3])
        assert ref.acc_enu_mps2 == tuple(a[:3])
        q, w, dw = attitude_from_euler123(tuple(x[3:]), tuple(v[3:]), tuple(a[3:]))
        assert (ref.q_d, ref.omega_d_radps, ref.omega_dot_d_radps2) == (q, w, dw)


def test_paper_reference_values():
    """Section VI settings: p = 3, f_c = 1 Hz. After the 5-s jump the ramp X = 5t lags by 3τ."""
    gen = EulerReferenceGenerator((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), paper.PREFILTER_ORDER,
                                  paper.PREFILTER_CUTOFF_HZ, DT_S)  # fmt: skip
    refs = []
    for k in range(12001):
        t = k * DT_S
        refs.append(gen.step(paper.position_command_enu_m(t), paper.euler_command_rad(t)))
    tau = 1.0 / (2.0 * math.pi)
    # At t = 5 s, Z has settled on 20 m (5 s ≫ 3τ) and θ on π/2.
    assert refs[5000].pos_enu_m[2] == pytest.approx(20.0, abs=1e-3)
    # At 12 s the X ramp 5t lags by 3τ (ramp error of 1/(τs+1)^3) plus dt/2 (the command is
    # sampled and held over each step), velocity 5 m/s.
    assert refs[12000].pos_enu_m[0] == pytest.approx(60.0 - 5.0 * (3.0 * tau + 0.5 * DT_S), abs=1e-6)
    assert refs[12000].vel_enu_mps[0] == pytest.approx(5.0, abs=1e-4)
    # Pitched to 90°, yawing at π/4 rad/s about body z: ω_d → (0, 0, π/4).
    np.testing.assert_allclose(refs[12000].omega_d_radps, (0.0, 0.0, 0.25 * math.pi), atol=1e-4)
    # The reference starts at rest on the initial state (ERRATA 13).
    assert refs[0].pos_enu_m == (0.0, 0.0, 0.0) and refs[0].q_d == (1.0, 0.0, 0.0, 0.0)
