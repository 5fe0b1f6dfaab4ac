"""STSMC attitude (45)/(47) and position (56)/(58) laws, gains and conditions (51)/(61)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from fofro_fc import airframe
from fofro_fc.control import (
    AttitudeController,
    GainConditionWarning,
    GainError,
    PoseController,
    PositionController,
    StsmcGains,
    attitude_disturbance_bound,
    disturbance_bounds,
    paper_attitude_gains,
    paper_position_gains,
    position_disturbance_bound,
)
from fofro_fc.quaternion import conjugate, multiply
from fofro_fc.reference import Reference
from sim_bridge.inprocess import run_paper_scenario

AF = airframe.paper()
DT = 0.001


def cross_matrix(a) -> np.ndarray:
    """Eq. (2)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def dcm(q) -> np.ndarray:
    """Eq. (1)."""
    v = np.array(q[1:])
    return (q[0] ** 2 - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) + 2.0 * q[0] * cross_matrix(v)


def unit(rng, n=4) -> np.ndarray:
    v = rng.normal(size=n)
    return v / np.linalg.norm(v)


def random_reference(rng) -> Reference:
    return Reference(
        tuple(rng.uniform(-10, 10, 3)), tuple(rng.uniform(-3, 3, 3)), tuple(rng.uniform(-5, 5, 3)),
        tuple(unit(rng)), tuple(rng.uniform(-2, 2, 3)), tuple(rng.uniform(-4, 4, 3)),
    )  # fmt: skip


def attitude_law(q, omega, ref, gains, integral, j):
    """(36), (39), (45), (47) in matrix form, straight from the paper."""
    q_e = np.array(multiply(conjugate(ref.q_d), tuple(q)))
    if q_e[0] < 0.0:  # hemisphere q0e ≥ 0 (ERRATA 15)
        q_e = -q_e
    r_e = dcm(q_e)
    w_d, dw_d = np.array(ref.omega_d_radps), np.array(ref.omega_dot_d_radps2)
    w = np.array(omega)
    w_e = w - r_e.T @ w_d
    c = np.array(gains.sliding)
    s = w_e + c * q_e[1:]
    k1, k2 = np.diag(gains.k1), np.diag(gains.k2)
    m_n = -k1 @ s / math.sqrt(np.linalg.norm(s)) - k2 @ np.array(integral)
    bracket = (
        (r_e @ cross_matrix(w_e)).T @ w_d + r_e.T @ dw_d
        - 0.5 * c * ((q_e[0] * np.eye(3) + cross_matrix(q_e[1:])) @ w_e) + m_n
    )  # fmt: skip
    return cross_matrix(w) @ j @ w + j @ bracket, s


def position_law(p, v, q, ref, gains, integral, m, g):
    """(56), (58): F_a = ᴮCᴳ[−W + m(P̈_d − C Ṗ_e + F_a,N)], W = (0, 0, −mg)."""
    p_e = np.array(p) - np.array(ref.pos_enu_m)
    v_e = np.array(v) - np.array(ref.vel_enu_mps)
    c = np.diag(gains.sliding)
    s = v_e + c @ p_e
    f_n = -np.diag(gains.k1) @ s / math.sqrt(np.linalg.norm(s)) - np.diag(gains.k2) @ np.array(integral)
    w = np.array([0.0, 0.0, -m * g])
    return dcm(q).T @ (-w + m * (np.array(ref.acc_enu_mps2) - c @ v_e + f_n)), s


# ---------------------------------------------------------------- the laws themselves


def test_attitude_law_matches_matrix_form_over_consecutive_steps():
    rng = np.random.default_rng(21)
    gains = StsmcGains((7.0, 5.0, 3.0), (17.73, 12.0, 25.49), (70.0, 40.0, 150.0), "att")
    ctl = AttitudeController(AF, gains, DT)
    j = np.array(AF.inertia_kgm2)
    integral = np.zeros(3)
    for _ in range(50):
        q, omega, ref = unit(rng), rng.uniform(-3, 3, 3), random_reference(rng)
        expected, s = attitude_law(q, omega, ref, gains, integral, j)
        got = ctl.update(tuple(q), tuple(omega), ref)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(ctl.sliding, s, atol=1e-12)
        # ∫sgn(S) advances by forward Euler after the control is computed (ZOH, ERRATA 16).
        integral = integral + np.sign(s) * DT
        np.testing.assert_allclose(ctl.integral, integral, atol=1e-15)
    ctl.reset()
    assert ctl.integral == [0.0, 0.0, 0.0]


def test_position_law_matches_matrix_form_over_consecutive_steps():
    rng = np.random.default_rng(22)
    gains = StsmcGains((7.0, 6.0, 2.0), (17.73, 17.0, 25.49), (70.0, 60.0, 150.0), "pos")
    ctl = PositionController(AF, gains, DT)
    integral = np.zeros(3)
    for _ in range(50):
        p, v, q, ref = rng.uniform(-10, 10, 3), rng.uniform(-3, 3, 3), unit(rng), random_reference(rng)
        expected, s = position_law(p, v, q, ref, gains, integral, AF.mass_kg, AF.gravity_mps2)
        got = ctl.update(tuple(p), tuple(v), tuple(q), ref)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(ctl.sliding, s, atol=1e-12)
        integral = integral + np.sign(s) * DT
        np.testing.assert_allclose(ctl.integral, integral, atol=1e-15)


def test_on_reference_at_rest_gives_hover_and_zero_torque():
    """On the reference with zero error: S = S' = 0, F_a = ᴮCᴳ(0, 0, mg) and M_a = 0."""
    q = tuple(unit(np.random.default_rng(3)))
    ref = Reference((1.0, 2.0, 20.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ctl = PoseController(AF, paper_attitude_gains(), paper_position_gains(), DT)
    out = ctl.update([1.0, 2.0, 20.0, 0.0, 0.0, 0.0, *q, 0.0, 0.0, 0.0], ref)
    mg = AF.mass_kg * AF.gravity_mps2
    np.testing.assert_allclose(dcm(q) @ np.array(out.force_flu_n), (0.0, 0.0, mg), atol=1e-12)
    np.testing.assert_allclose(out.torque_flu_nm, (0.0, 0.0, 0.0), atol=1e-12)
    assert ctl.attitude.sliding == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)
    assert ctl.position.sliding == (0.0, 0.0, 0.0)
    # sgn(0) = 0: the integrals do not move on an exact zero.
    assert ctl.position.integral == [0.0, 0.0, 0.0]
    # The allocator's rotor speeds reproduce the wrench.
    w = AF.gamma0() @ np.array(out.rotor_speeds) ** 2
    np.testing.assert_allclose(w, (*out.force_flu_n, *out.torque_flu_nm), atol=1e-12)


def test_attitude_error_sign_picks_the_short_way():
    """Q and −Q give the same torque with shortest_path (ERRATA 15)."""
    rng = np.random.default_rng(9)
    q, omega, ref = unit(rng), rng.uniform(-1, 1, 3), random_reference(rng)
    a = AttitudeController(AF, paper_attitude_gains(), DT).update(tuple(q), tuple(omega), ref)
    b = AttitudeController(AF, paper_attitude_gains(), DT).update(tuple(-q), tuple(omega), ref)
    np.testing.assert_allclose(a, b, atol=1e-12)


# ---------------------------------------------------------------- gains and conditions


def test_paper_gains_are_section_vi():
    for g in (paper_attitude_gains(), paper_position_gains()):
        assert g.sliding == (7.0, 7.0, 7.0)
        assert g.k1 == (17.73, 17.73, 25.49)
        assert g.k2 == (70.0, 70.0, 150.0)
    assert paper_attitude_gains().name == "att" and paper_position_gains().name == "pos"


def test_attitude_disturbance_bound_is_errata_12_and_bounds_the_sinusoids():
    rho = attitude_disturbance_bound(AF, (1.0, 1.0, 1.0))
    np.testing.assert_allclose(rho, (1.04, 0.89, 1.38), atol=0.006)
    # It is a true bound of |J⁻¹ D_M| for D_M = [sin t, cos t, −sin t] (76).
    t = np.linspace(0.0, 2.0 * math.pi, 20001)
    d = np.linalg.inv(np.array(AF.inertia_kgm2)) @ np.stack([np.sin(t), np.cos(t), -np.sin(t)])
    assert np.all(np.abs(d).max(axis=1) <= np.array(rho) + 1e-12)
    # It is the tight bound over the box |D_M,i| ≤ 1: a corner of the box attains it per axis.
    jinv = np.linalg.inv(np.array(AF.inertia_kgm2))
    for r in range(3):
        assert abs(jinv[r] @ np.sign(jinv[r])) == pytest.approx(rho[r], rel=1e-12)


def test_paper_gains_satisfy_51_and_61_without_warnings():
    rho = attitude_disturbance_bound(AF, (1.0, 1.0, 1.0))
    # D_F bound (76): |sinusoid| ≤ 1 N plus drag C_D·|V| with |V| ≤ 30 m/s (paper run: ~5).
    rho_p = position_disturbance_bound(AF, (1.0 + 0.25 * 30.0, 1.0 + 0.25 * 30.0, 1.0 + 0.75 * 30.0))
    np.testing.assert_allclose(rho_p, (8.5 / 5.3, 8.5 / 5.3, 23.5 / 5.3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert paper_attitude_gains().check_conditions(rho, "51") == []
        assert paper_position_gains().check_conditions(rho_p, "61") == []
    g = paper_attitude_gains()
    for i in range(3):
        assert g.k2[i] > 10.0 * rho[i]  # "a wide margin" (ERRATA 12)
        assert g.k1[i] ** 2 > 4.0 * g.k2[i]


def test_k2_below_rho_warns_naming_the_gain():
    gains = StsmcGains((7.0, 7.0, 7.0), (17.73, 17.73, 25.49), (70.0, 0.5, 150.0), "att")
    rho = attitude_disturbance_bound(AF, (1.0, 1.0, 1.0))
    with pytest.warns(GainConditionWarning, match=r"att\.k2\[1\] = 0\.5 violates \(51\)") as rec:
        problems = gains.check_conditions(rho, "51")
    assert len(problems) == 1 and len(rec) == 1
    assert "0.89" in problems[0]  # the ρ it needed


def test_k1_squared_below_4_k2_warns_naming_the_gain():
    gains = StsmcGains((7.0, 7.0, 7.0), (17.73, 17.73, 20.0), (70.0, 70.0, 150.0), "pos")
    rho = position_disturbance_bound(AF, (1.0, 1.0, 1.0))
    with pytest.warns(GainConditionWarning, match=r"pos\.k1\[2\] = 20\.0 violates \(61\)"):
        problems = gains.check_conditions(rho, "61")
    assert problems == ["gain pos.k1[2] = 20.0 violates (61): needs k1² > 4·k2 = 600"]


def test_both_conditions_on_one_axis_give_two_warnings():
    gains = StsmcGains((1.0, 1.0, 1.0), (1.0, 17.73, 25.49), (1.0, 70.0, 150.0), "att")
    with pytest.warns(GainConditionWarning) as rec:
        problems = gains.check_conditions((1.04, 0.89, 1.38), "51")
    assert len(problems) == 2
    assert {str(w.message) for w in rec} == set(problems)
    assert any("att.k2[0]" in p for p in problems) and any("att.k1[0]" in p for p in problems)


@pytest.mark.parametrize("field,index", [("k1", 0), ("k1", 2), ("k2", 1), ("sliding", 2)])
@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf, -math.inf, True, "7"])
def test_negative_or_nan_gain_raises_naming_the_gain(field, index, bad):
    values = {"sliding": [7.0, 7.0, 7.0], "k1": [17.73, 17.73, 25.49], "k2": [70.0, 70.0, 150.0]}
    values[field][index] = bad
    name = {"sliding": "c", "k1": "k1", "k2": "k2"}[field]
    with pytest.raises(GainError, match=rf"gain att\.{name}\[{index}\]"):
        StsmcGains(tuple(values["sliding"]), tuple(values["k1"]), tuple(values["k2"]), "att")


def test_zero_sliding_gain_is_refused_zero_k_is_allowed():
    with pytest.raises(GainError, match=r"pos\.c\[0\] must be > 0"):
        StsmcGains((0.0, 7.0, 7.0), (1.0, 1.0, 1.0), (1.0, 1.0, 1.0), "pos")
    StsmcGains((7.0, 7.0, 7.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), "pos")


def test_wrong_gain_length_is_refused():
    with pytest.raises(GainError, match=r"att\.k1 must have 3 elements"):
        StsmcGains((7.0, 7.0, 7.0), (1.0, 1.0), (1.0, 1.0, 1.0), "att")


def test_disturbance_bounds_of_eq76_and_the_check_the_fc_runs_when_gains_are_set():
    """``disturbance_bounds`` is what the flight controller checks (51)/(61) against when gains
    are set (``Onboard.check_gain_conditions``): ρ for |D_M,i| ≤ 1 N·m and ρ' for
    |D_F,i| ≤ 1 N + C_D,i·v_max (76)."""
    rho, rho_p = disturbance_bounds(AF, 30.0)
    np.testing.assert_allclose(rho, attitude_disturbance_bound(AF, (1.0, 1.0, 1.0)), rtol=1e-15)
    np.testing.assert_allclose(rho_p, (8.5 / 5.3, 8.5 / 5.3, 23.5 / 5.3), rtol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert paper_attitude_gains().check_conditions(rho, "51") == []
        assert paper_position_gains().check_conditions(rho_p, "61") == []
    # ρ'_z = 4.43 at 30 m/s: a k2'_z of 4 is enough at rest but not at that speed.
    weak = StsmcGains((7.0, 7.0, 7.0), (17.73, 17.73, 25.49), (70.0, 70.0, 4.0), "pos")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert weak.check_conditions(disturbance_bounds(AF, 0.0)[1], "61") == []
    with pytest.warns(GainConditionWarning, match=r"pos\.k2\[2\] = 4\.0 violates \(61\).*4\.434"):
        assert len(weak.check_conditions(rho_p, "61")) == 1


# ---------------------------------------------------------------- closed loop: S and S'


@pytest.fixture(scope="module")
def paper_run():
    return run_paper_scenario(duration_s=12.0, record_every=1)


def test_sliding_variables_reach_and_stay_in_a_small_band(paper_run):
    """Measured (12 s, 1 ms rows): |S| ≤ 2.7e-4 after t = 0.01 s; |S'| ≤ 2.3e-4 after
    t = 0.02 s except within 0.1 s of the t = 5 s command jump, where it peaks at 1.4e-2.
    Bands below are ~4× the measured values."""
    t = paper_run.column("t")
    s, sp = np.abs(paper_run.sliding[:, :3]), np.abs(paper_run.sliding[:, 3:])
    # Reaching: both start non-zero (the prefilter starts moving towards Z = 20 m at once).
    assert sp[: round(0.005 / DT)].max() > 1e-3
    settled = t >= 0.05
    assert s[settled].max() < 1e-3
    away_from_jump = settled & ~((t >= 5.0) & (t < 5.2))
    assert sp[away_from_jump].max() < 1e-3
    # The jump at 5 s is absorbed within 0.2 s, and S' stays in the band to the end.
    assert sp[(t >= 5.0) & (t < 5.2)].max() < 0.05
    assert sp[t >= 5.2].max() < 1e-3
    # Late in the run, with the sinusoidal disturbance and drag acting throughout.
    late = t >= 10.0
    assert s[late].max() < 1e-3 and sp[late].max() < 1e-3
    assert np.all(np.isfinite(paper_run.sliding))


def test_reduced_order_dynamics_errors_shrink(paper_run):
    """On the sliding surface P_e obeys Ṗ_e = −C P_e (62): the error stays tiny after 6 s."""
    t = paper_run.column("t")
    pe = paper_run.table[:, 1:4] - paper_run.table[:, 4:7]
    assert np.abs(pe[t >= 6.0]).max() < 1e-4  # measured 5.9e-6 m
