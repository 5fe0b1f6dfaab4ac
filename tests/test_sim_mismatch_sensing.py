"""Model mismatch and the imperfect state the sim reports (issue 10)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fofro_core import airframe
from fofro_core.quaternion import angle_between, conjugate, exp_map, log_map, multiply, normalized
from sim_bridge import mismatch
from sim_bridge.mismatch import MismatchError
from sim_bridge.sensing import StateNoise, StateReport

PAPER = airframe.paper()


def test_mismatch_scales_the_named_parameters_by_hand():
    af = mismatch.apply(PAPER, mismatch.parse("mass=+10%,Jxx=-20%,CT=-5%"))
    assert af.mass_kg == pytest.approx(5.83, rel=1e-15)  # 5.3 × 1.10
    assert af.inertia_kgm2[0][0] == pytest.approx(2.0, rel=1e-15)  # 2.5 × 0.80
    assert af.thrust_coefficient == pytest.approx(0.475, rel=1e-15)  # 0.5 × 0.95
    # Everything else is the paper's.
    assert (
        af.inertia_kgm2[1:] == PAPER.inertia_kgm2[1:] and af.inertia_kgm2[0][1:] == PAPER.inertia_kgm2[0][1:]
    )
    for field in ("gravity_mps2", "torque_coefficient", "arm_top_m", "arm_bottom_m", "rotor_speed_max"):
        assert getattr(af, field) == getattr(PAPER, field)
    assert "mass=+10%" in af.name


def test_off_diagonal_inertia_stays_symmetric():
    af = mismatch.apply(PAPER, mismatch.parse("Jxz=+50%,Jyz=-100%"))
    j = np.array(af.inertia_kgm2)
    assert j[0, 2] == j[2, 0] == pytest.approx(-1.26)  # −0.84 × 1.5
    assert j[1, 2] == j[2, 1] == 0.0


def test_mismatch_of_the_motor_lag():
    af = mismatch.apply(airframe.realistic(), mismatch.parse("tau=+100%"))
    assert af.motor_time_constant_s == pytest.approx(0.05)


@pytest.mark.parametrize("text, fragment", [
    ("wingspan=+3%", "'wingspan'"), ("mass=10", "'mass=10'"), ("mass", "'mass'"),
    ("mass=+x%", "'+x%'"), ("mass=+nan%", "'+nan%'"), ("mass=+1%,mass=+2%", "twice"),
])  # fmt: skip
def test_bad_mismatch_text_is_refused_naming_it(text, fragment):
    with pytest.raises(MismatchError, match=fragment.replace("+", r"\+")):
        mismatch.parse(text)


@pytest.mark.parametrize("text, fragment", [
    ("mass=-100%", "mass_kg"), ("mass=-150%", "mass_kg"), ("Jxx=-90%", "positive definite"),
    ("Jzz=-100%", "inertia_kgm2[2][2]"), ("CT=-100%", "thrust_coefficient"),
])  # fmt: skip
def test_non_physical_mismatch_is_refused_naming_it(text, fragment):
    with pytest.raises(MismatchError, match=fragment.replace("[", r"\[").replace("]", r"\]")) as info:
        mismatch.apply(PAPER, mismatch.parse(text))
    assert text.split("=")[0] in str(info.value) and "\n" not in str(info.value)


def states(n: int) -> list[list[float]]:
    """A made-up trajectory: every element differs from step to step."""
    out = []
    for k in range(n):
        q = normalized(exp_map((0.01 * k, -0.02 * k, 0.005 * k)))
        out.append([0.1 * k, -0.2 * k, 5.0 + 0.01 * k, 1.0, 2.0, 3.0, *q, 0.1, 0.2, 0.3 + k])
    return out


def test_delay_reports_the_state_of_d_steps_ago():
    report = StateReport(delay_steps=7)
    truth = states(50)
    reported = [report(s) for s in truth]
    for k, r in enumerate(reported):
        assert r == truth[max(0, k - 7)]  # before 7 steps have passed: the first state


def test_no_noise_no_delay_is_the_truth():
    report = StateReport()
    for s in states(5):
        assert report(s) == s


def test_noise_has_the_asked_spread_and_is_seeded():
    noise = StateNoise.parse("pos=0.01,att=0.2")
    assert noise == StateNoise(0.01, 0.2)
    truth = states(1)[0]
    report = StateReport(noise, seed=4)
    out = np.array([report(truth) for _ in range(20_000)])
    dp = out[:, :3] - truth[:3]
    q_true = tuple(truth[6:10])
    rot = np.array([log_map(multiply(conjugate(q_true), tuple(q))) for q in out[:, 6:10]])
    n = len(out)
    # Sample std of n normal draws: relative standard error 1/√(2n); 5 of them.
    tol = 5.0 / math.sqrt(2 * n)
    np.testing.assert_allclose(dp.std(axis=0), 0.01, rtol=tol)
    np.testing.assert_allclose(rot.std(axis=0), math.radians(0.2), rtol=tol)
    np.testing.assert_allclose(dp.mean(axis=0), 0.0, atol=5.0 * 0.01 / math.sqrt(n))
    # Unit quaternions, velocity and rates untouched.
    np.testing.assert_allclose(np.linalg.norm(out[:, 6:10], axis=1), 1.0, atol=1e-15)
    assert np.all(out[:, 3:6] == truth[3:6]) and np.all(out[:, 10:] == truth[10:])
    again = StateReport(noise, seed=4)
    assert [again(truth) for _ in range(3)] == out[:3].tolist()
    other = StateReport(noise, seed=5)
    assert other(truth) != out[0].tolist()
    assert angle_between(q_true, tuple(out[0, 6:10])) < math.radians(2.0)


@pytest.mark.parametrize("text, fragment", [
    ("pos=-0.1", "'pos=-0.1'"), ("att=nan", "'att=nan'"), ("vel=0.1", "'vel=0.1'"), ("pos", "'pos'"),
    ("pos=abc", "'abc'"), ("pos=1,pos=2", "twice"),
])  # fmt: skip
def test_bad_noise_is_refused_naming_it(text, fragment):
    with pytest.raises(ValueError, match=fragment):
        StateNoise.parse(text)


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_bad_delay_is_refused(bad):
    with pytest.raises(ValueError, match="delay"):
        StateReport(delay_steps=bad)
