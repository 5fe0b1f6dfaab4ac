"""STSMC attitude (45)/(47) and position (56)/(58) laws, gains and conditions (51)/(61).

The laws' closed loop (Section VI, the sliding variables' band and the reduced-order error
dynamics (62)) is checked in test_paper_scenario.py."""

from __future__ import annotations

import math
import warnings

import numpy as np
import paper_model
import pytest

from fofro.inprocess import run_paper_scenario
from fofro_core import airframe
from fofro_core.constants import DT_S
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
from fofro_fc.reference import Reference

AF = airframe.paper()
DT = DT_S


def unit(rng, n=4) -> np.ndarray:
    v = rng.normal(size=n)
    return v / np.linalg.norm(v)


def random_reference(rng) -> Reference:
    return Reference(
        tuple(rng.uniform(-10, 10, 3)), tuple(rng.uniform(-3, 3, 3)), tuple(rng.uniform(-5, 5, 3)),
        tuple(unit(rng)), tuple(rng.uniform(-2, 2, 3)), tuple(rng.uniform(-4, 4, 3)),
    )  # fmt: skip


def attitude_law(q, omega, ref, gains, integral):
    """(36), (39), (45), (47) in matrix form, straight from the paper (tests/paper_model.py)."""
    return paper_model.attitude_law(
        q, omega, ref.q_d, ref.omega_d_radps, ref.omega_dot_d_radps2, integral,
        np.array(gains.sliding), np.array(gains.k1), np.array(gains.k2), np.array(AF.inertia_kgm2),
    )  # fmt: skip


def position_law(p, v, q, ref, gains, integral):
    """(56), (58) in matrix form (tests/paper_model.py)."""
    return paper_model.position_law(
        p, v, q, np.array(ref.pos_enu_m), np.array(ref.vel_enu_mps), np.array(ref.acc_enu_mps2), integral,
        np.array(gains.sliding), np.array(gains.k1), np.array(gains.k2), AF.mass_kg, AF.gravity_mps2,
    )  # fmt: skip


# ---------------------------------------------------------------- the laws themselves


def test_attitude_law_matches_matrix_form_over_consecutive_steps():
    rng = np.random.default_rng(21)
    gains = StsmcGains((7.0, 5.0, 3.0), (17.73, 12.0, 25.49), (70.0, 40.0, 150.0), "att")
    ctl = AttitudeController(AF, gains, DT)
    integral = np.zeros(3)
    for _ in range(50):
        q, omega, ref = unit(rng), rng.uniform(-3, 3, 3), random_reference(rng)
        expected, s = attitude_law(q, omega, ref, gains, integral)
        got = ctl.update(tuple(q), tuple(omega), ref)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(ctl.sliding, s, atol=1e-12)
        np.testing.assert_allclose(ctl.integral, integral, atol=1e-15)  # update leaves it
        # ∫sgn(S) advances by forward Euler after the control is computed (ZOH, ERRATA 16).
        ctl.integrate()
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
        expected, s = position_law(p, v, q, ref, gains, integral)
        got = ctl.update(tuple(p), tuple(v), tuple(q), ref)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(ctl.sliding, s, atol=1e-12)
        ctl.integrate()
        integral = integral + np.sign(s) * DT
        np.testing.assert_allclose(ctl.integral, integral, atol=1e-15)


def test_on_reference_at_rest_gives_hover_and_zero_torque():
    """On the reference with zero error: S = S' = 0, F_a = ᴮCᴳ(0, 0, mg) and M_a = 0."""
    q = tuple(unit(np.random.default_rng(3)))
    ref = Reference((1.0, 2.0, 20.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ctl = PoseController(AF, paper_attitude_gains(), paper_position_gains(), DT)
    out = ctl.update([1.0, 2.0, 20.0, 0.0, 0.0, 0.0, *q, 0.0, 0.0, 0.0], ref)
    mg = AF.mass_kg * AF.gravity_mps2
    np.testing.assert_allclose(paper_model.dcm(q) @ np.array(out.force_flu_n), (0.0, 0.0, mg), atol=1e-12)
    np.testing.assert_allclose(out.torque_flu_nm, (0.0, 0.0, 0.0), atol=1e-12)
    assert ctl.attitude.sliding == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)
    assert ctl.position.sliding == (0.0, 0.0, 0.0)
    # sgn(0) = 0: the integrals do not move on an exact zero.
    assert ctl.position.integral == [0.0, 0.0, 0.0]
    # The allocator's rotor speeds reproduce the wrench (Γ₀ from (3)-(4), independently).
    w = paper_model.GAMMA0 @ np.array(out.rotor_speeds) ** 2
    np.testing.assert_allclose(w, (*out.force_flu_n, *out.torque_flu_nm), atol=1e-12)


def test_limited_airframe_never_commands_above_its_limit_and_reports_the_wrench_it_makes():
    rng = np.random.default_rng(31)
    af = airframe.realistic()
    ctl = PoseController(af, paper_attitude_gains(), paper_position_gains(), DT)
    saturated = 0
    for _ in range(200):
        state = [*rng.uniform(-5, 5, 3), *rng.uniform(-3, 3, 3), *unit(rng), *rng.uniform(-2, 2, 3)]
        out = ctl.update(state, random_reference(rng))
        speeds = np.array(out.rotor_speeds)
        assert speeds.max() <= af.omega_max and speeds.min() >= af.omega_min
        made = af.gamma0() @ speeds**2
        allocated = (*out.allocated_force_flu_n, *out.allocated_torque_flu_nm)
        np.testing.assert_allclose(made, allocated, atol=1e-9)
        if not out.saturated:
            assert allocated == (*out.force_flu_n, *out.torque_flu_nm)
        saturated += out.saturated
    assert 20 < saturated < 200  # both cases were exercised


@pytest.mark.parametrize("anti_windup", [True, False])
def test_anti_windup_holds_exactly_the_axes_whose_increment_points_out_of_reach(anti_windup):
    """Conditional integration, checked against its definition with numpy: an axis keeps its
    ∫sgn(S) when its increment δW would move the wrench further along the unallocated
    ΔW = commanded − allocated (δW · ΔW > 0), every other axis takes its Euler step."""
    rng = np.random.default_rng(32)
    af = airframe.realistic()
    att, pos = paper_attitude_gains(), paper_position_gains()
    ctl = PoseController(af, att, pos, DT, anti_windup=anti_windup)
    j = np.array(af.inertia_kgm2)
    held = 0
    for _ in range(300):
        state = [*rng.uniform(-5, 5, 3), *rng.uniform(-3, 3, 3), *unit(rng), *rng.uniform(-2, 2, 3)]
        i_pos, i_att = np.array(ctl.position.integral), np.array(ctl.attitude.integral)
        out = ctl.update(state, random_reference(rng))
        s_pos, s_att = np.sign(ctl.position.sliding), np.sign(ctl.attitude.sliding)
        d_force = np.array(out.force_flu_n) - np.array(out.allocated_force_flu_n)
        d_torque = np.array(out.torque_flu_nm) - np.array(out.allocated_torque_flu_nm)
        r = paper_model.dcm(state[6:10])
        for i in range(3):
            # δF = ᴮCᴳ (−m k2' sgn(S'_i) dt e_i) of (58); δM = J (−k2 sgn(S_i) dt e_i) of (47).
            d_f = r.T @ (-af.mass_kg * pos.k2[i] * s_pos[i] * DT * np.eye(3)[i])
            d_m = j @ (-att.k2[i] * s_att[i] * DT * np.eye(3)[i])
            hold_pos = anti_windup and out.saturated and d_f @ d_force > 0.0
            hold_att = anti_windup and out.saturated and d_m @ d_torque > 0.0
            assert ctl.position.integral[i] == (i_pos[i] if hold_pos else i_pos[i] + s_pos[i] * DT)
            assert ctl.attitude.integral[i] == (i_att[i] if hold_att else i_att[i] + s_att[i] * DT)
            held += hold_pos + hold_att
    assert (held > 50) if anti_windup else held == 0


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


def test_realistic_paper_mission_meets_the_anti_windup_target_and_winds_up_less():
    """Issue 10's target, on fofro-realistic (the climb at t = 0 and the jump at t = 5 s
    saturate): back within 1e-2 m and 1e-2 rad by t = 10 s; the position integral term
    k2'·∫sgn(S') peaks lower with the anti-windup than without (34 vs 74 m/s² in the figure of
    docs/actuators-and-faults.md)."""
    from fofro.actuator_figures import errors

    af = airframe.realistic()
    k2 = np.array(paper_position_gains().k2)
    peaks = {}
    for anti_windup in (True, False):
        run = run_paper_scenario(
            duration_s=12.0, controller_airframe=af, plant_airframe=af, anti_windup=anti_windup
        )
        assert run.saturated.any()
        assert run.table[:, -12:].max() <= af.omega_max
        t, pos, att = errors(run)
        late = t >= 10.0
        assert pos[late].max() < 1e-2 and att[late].max() < 1e-2
        peaks[anti_windup] = np.abs(run.integrals[:, 3:] * k2).max()
    assert peaks[True] < 0.6 * peaks[False]
