"""The onboard 6-DoF reference generator (fofro_fc.pose_reference): the position prefilter
(71)-(72) and the singularity-free, never-unwinding SO(3) attitude filter (ERRATA 15)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fofro_core.constants import DT_S
from fofro_core.quaternion import (
    axis_angle,
    conjugate,
    euler123_to_quat,
    exp_map,
    log_map,
    multiply,
    normalized,
)
from fofro_fc.pose_reference import PoseReferenceGenerator
from fofro_fc.reference import Prefilter

DT = DT_S


def angle_between(a, b):
    """Rotation angle of a⁻¹ ⊗ b, accurate for tiny angles too (atan2, not acos)."""
    r = log_map(multiply(conjugate(a), b))
    return math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])


def rest_state(pos=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0)):
    return [*pos, 0.0, 0.0, 0.0, *q, 0.0, 0.0, 0.0]


def run(gen: PoseReferenceGenerator, seconds: float):
    n = round(seconds / gen.dt_s)
    return [gen.step() for _ in range(n)]


# -- position ------------------------------------------------------------------------------


def test_hold_is_the_state_at_rest():
    q = normalized((0.3, -0.4, 0.5, 0.7))
    gen = PoseReferenceGenerator(3, 1.0, 1.0, DT, rest_state((1.0, 2.0, 3.0), q))
    refs = run(gen, 0.5)
    for r in (refs[0], refs[-1]):
        np.testing.assert_allclose(r.pos_enu_m, (1.0, 2.0, 3.0), atol=1e-12)
        np.testing.assert_allclose(r.vel_enu_mps, 0.0, atol=1e-12)
        np.testing.assert_allclose(r.acc_enu_mps2, 0.0, atol=1e-12)
        assert angle_between(r.q_d, q) < 1e-9
        np.testing.assert_allclose(r.omega_d_radps, 0.0, atol=1e-9)


@pytest.mark.parametrize("order,cutoff", [(3, 1.0), (4, 0.5), (5, 2.0)])
def test_position_step_is_the_prefilter_response(order, cutoff):
    start, target = (1.0, -2.0, 0.5), (26.0, 23.0, 20.0)
    gen = PoseReferenceGenerator(order, cutoff, 1.0, DT, rest_state(start))
    gen.set_position(target)
    ref_filter = Prefilter(start, order, cutoff, DT)
    refs = run(gen, 6.0)
    for k, r in enumerate(refs):
        x, v, a = ref_filter.step(target)
        assert r.pos_enu_m == pytest.approx(tuple(x), abs=1e-12), k
        assert r.vel_enu_mps == pytest.approx(tuple(v), abs=1e-12), k
        assert r.acc_enu_mps2 == pytest.approx(tuple(a), abs=1e-12), k
    if order == 3 and cutoff == 1.0:
        np.testing.assert_allclose(refs[-1].pos_enu_m, target, atol=1e-6)
        np.testing.assert_allclose(refs[-1].vel_enu_mps, 0.0, atol=1e-5)


def test_position_step_derivatives_are_numerical_derivatives():
    gen = PoseReferenceGenerator(3, 1.0, 1.0, DT, rest_state())
    gen.set_position((25.0, 25.0, 20.0))
    refs = run(gen, 3.0)
    p = np.array([r.pos_enu_m for r in refs])
    v = np.array([r.vel_enu_mps for r in refs])
    a = np.array([r.acc_enu_mps2 for r in refs])
    v_num = (p[2:] - p[:-2]) / (2 * DT)
    a_num = (v[2:] - v[:-2]) / (2 * DT)
    assert np.max(np.abs(v_num - v[1:-1])) < 1e-3 * np.max(np.abs(v))
    assert np.max(np.abs(a_num - a[1:-1])) < 2e-3 * np.max(np.abs(a))
    # 1/(τs+1)^3 has real poles only: no overshoot.
    assert np.max(p[:, 0]) <= 25.0 + 1e-9
    assert np.all(np.diff(p[:, 0]) >= -1e-12)


def test_velocity_target_moves_the_filtered_target():
    gen = PoseReferenceGenerator(3, 1.0, 1.0, DT, rest_state((0.0, 0.0, 5.0)))
    gen.set_velocity((1.0, -0.5, 0.0))
    refs = run(gen, 5.0)
    np.testing.assert_allclose(refs[-1].vel_enu_mps, (1.0, -0.5, 0.0), atol=1e-4)
    np.testing.assert_allclose(refs[-1].acc_enu_mps2, 0.0, atol=1e-3)
    # A ramp through 1/(τs+1)^p lags by p·τ: x ≈ v (t − 3τ)
    lag = 3.0 / (2 * math.pi)
    t = len(refs) * DT - DT
    np.testing.assert_allclose(refs[-1].pos_enu_m, (t - lag, -0.5 * (t - lag), 5.0), atol=1e-3)


def test_trajectory_is_tracked_as_given_and_extrapolated():
    gen = PoseReferenceGenerator(3, 1.0, 1.0, DT, rest_state())
    gen.set_trajectory((1.0, 2.0, 3.0), (0.5, 0.0, -1.0), (0.0, 2.0, 0.0))
    refs = run(gen, 0.2)
    for k, r in enumerate(refs):
        t = k * DT
        assert r.pos_enu_m == pytest.approx((1.0 + 0.5 * t, 2.0 + t * t, 3.0 - t), abs=1e-12)
        assert r.vel_enu_mps == pytest.approx((0.5, 2.0 * t, -1.0), abs=1e-12)
        assert r.acc_enu_mps2 == pytest.approx((0.0, 2.0, 0.0), abs=1e-12)
    # Back to a position target: the filter continues from the trajectory without a jump.
    last = refs[-1]
    gen.set_position((1.0, 2.0, 3.0))
    nxt = gen.step()
    assert nxt.pos_enu_m == pytest.approx(last.pos_enu_m, abs=1e-9)
    assert nxt.vel_enu_mps == pytest.approx(last.vel_enu_mps, abs=1e-9)


def test_configure_continues_without_a_jump():
    gen = PoseReferenceGenerator(3, 1.0, 1.0, DT, rest_state())
    gen.set_position((10.0, 0.0, 0.0))
    gen.set_attitude(axis_angle((0.0, 0.0, 1.0), 1.0))
    before = run(gen, 0.4)[-1]
    gen.configure(4, 0.5, 2.0)
    after = gen.step()
    assert (
        np.linalg.norm(np.subtract(after.pos_enu_m, before.pos_enu_m))
        < 2 * DT * np.linalg.norm(before.vel_enu_mps) + 1e-12
    )
    assert after.vel_enu_mps == pytest.approx(before.vel_enu_mps, rel=1e-9)
    assert angle_between(after.q_d, before.q_d) < 2 * DT * np.linalg.norm(before.omega_d_radps) + 1e-12
    assert after.omega_d_radps == pytest.approx(before.omega_d_radps, rel=1e-6)


# -- attitude --------------------------------------------------------------------------------


def attitude_run(start_q, target_q, seconds=6.0, dt=DT, cutoff=1.0, order=3):
    gen = PoseReferenceGenerator(order, 1.0, cutoff, dt, rest_state(q=start_q))
    gen.set_attitude(target_q)
    n = round(seconds / dt)
    q = np.empty((n, 4))
    w = np.empty((n, 3))
    wd = np.empty((n, 3))
    for k in range(n):
        r = gen.step()
        q[k], w[k], wd[k] = r.q_d, r.omega_d_radps, r.omega_dot_d_radps2
    return q, w, wd


def check_attitude_run(start_q, target_q, q, w, wd, dt):
    initial = angle_between(start_q, target_q)
    # Converges to the target.
    assert angle_between(tuple(q[-1]), target_q) < 1e-3
    np.testing.assert_allclose(w[-1], 0.0, atol=1e-3)
    # Unit norm throughout.
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    # The short way round: the angle travelled is the initial error, never 2π − it.
    steps = np.array([angle_between(tuple(q[k]), tuple(q[k + 1])) for k in range(len(q) - 1)])
    travelled = float(np.sum(steps))
    assert travelled == pytest.approx(initial, abs=1e-6 + 1e-6 * initial)
    # ω_d matches the numerical derivative of Q_d: ω = 2 vec(Q⁻¹ ⊗ dQ/dt); over one step
    # that is log(Q_k⁻¹ ⊗ Q_k+1)/dt, the mid-step rate.
    w_num = np.array([log_map(multiply(conjugate(tuple(q[k])), tuple(q[k + 1]))) for k in range(len(q) - 1)])
    w_num /= dt
    w_mid = 0.5 * (w[:-1] + w[1:])
    peak = max(np.max(np.linalg.norm(w, axis=1)), 1e-9)
    assert np.max(np.abs(w_num - w_mid)) < 2e-3 * peak + 1e-9
    # ω̇_d is the derivative of ω_d.
    wd_num = (w[2:] - w[:-2]) / (2 * dt)
    peak_d = max(np.max(np.linalg.norm(wd, axis=1)), 1e-9)
    assert np.max(np.abs(wd_num - wd[1:-1])) < 5e-3 * peak_d + 1e-9
    return travelled


@pytest.mark.parametrize(
    "name,start,target",
    [
        ("pitch +90", (1.0, 0.0, 0.0, 0.0), euler123_to_quat(0.0, math.pi / 2, 0.0)),
        ("pitch -90", (1.0, 0.0, 0.0, 0.0), euler123_to_quat(0.0, -math.pi / 2, 0.0)),
        ("pitch +90 with yaw", euler123_to_quat(0.0, 0.0, 1.0), euler123_to_quat(0.3, math.pi / 2, -2.0)),
        ("upside down", (1.0, 0.0, 0.0, 0.0), axis_angle((1.0, 0.0, 0.0), math.pi)),
        ("upside down from yawed", axis_angle((0.0, 0.0, 1.0), 0.8), euler123_to_quat(math.pi, 0.0, 0.8)),
        (
            "yaw +179 to -179",
            axis_angle((0.0, 0.0, 1.0), math.radians(179)),
            axis_angle((0.0, 0.0, 1.0), math.radians(-179)),
        ),
        (
            "yaw -179 to +179",
            axis_angle((0.0, 0.0, 1.0), math.radians(-179)),
            axis_angle((0.0, 0.0, 1.0), math.radians(179)),
        ),
        (
            "through pitch 90",
            euler123_to_quat(0.0, math.radians(80), 0.0),
            euler123_to_quat(0.0, math.radians(100), 0.0),
        ),
    ],
)
def test_attitude_targets_singularity_free(name, start, target):
    q, w, wd = attitude_run(start, target)
    travelled = check_attitude_run(start, target, q, w, wd, DT)
    if name.startswith("yaw"):
        assert travelled == pytest.approx(math.radians(2.0), abs=1e-6)


def test_negated_target_is_the_same_attitude_no_unwinding():
    """−Q is Q: a target of −Q_start asks for no motion at all (ERRATA 15)."""
    start = normalized((0.2, 0.5, -0.3, 0.7))
    target = tuple(-c for c in start)
    q, w, _ = attitude_run(start, target, seconds=1.0)
    assert max(angle_between(tuple(qk), start) for qk in q) < 1e-9
    np.testing.assert_allclose(w, 0.0, atol=1e-9)


def test_hemisphere_of_target_does_not_matter():
    start = axis_angle((0.0, 1.0, 0.0), 0.2)
    target = euler123_to_quat(1.0, -0.5, 2.5)
    qa, wa, _ = attitude_run(start, target, seconds=2.0)
    qb, wb, _ = attitude_run(start, tuple(-c for c in target), seconds=2.0)
    np.testing.assert_allclose(wa, wb, atol=1e-12)
    for a, b in zip(qa[::100], qb[::100]):
        assert angle_between(tuple(a), tuple(b)) < 1e-9


@pytest.mark.parametrize("axis", [(1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.48, -0.6, 0.64)])
@pytest.mark.parametrize("angle", [0.3, 2.0, 3.1])
def test_fixed_axis_rotation_matches_scalar_prefilter(axis, angle):
    start = euler123_to_quat(0.4, -0.2, 1.0)
    # Target: a rotation about the body axis `axis` from start.
    target = multiply(start, axis_angle(axis, angle))
    dt = 0.002
    q, w, wd = attitude_run(start, target, seconds=2.0, dt=dt)
    scalar = Prefilter([0.0], 3, 1.0, dt)
    for k in range(len(q)):
        x, v, a = scalar.step([angle])
        rel = log_map(multiply(conjugate(start), tuple(q[k])))
        np.testing.assert_allclose(rel, np.multiply(axis, x[0]), atol=1e-9)
        np.testing.assert_allclose(w[k], np.multiply(axis, v[0]), atol=1e-9)
        np.testing.assert_allclose(wd[k], np.multiply(axis, a[0]), atol=1e-7)


unit_q = (
    st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 4)
    .filter(lambda q: sum(c * c for c in q) > 0.05)
    .map(normalized)
)


@given(unit_q, unit_q)
@settings(max_examples=25, deadline=None)
def test_random_start_and_target_converge_on_the_short_path(start, target):
    dt = 0.004  # exact ZOH discretisation at any step; a coarser one keeps this fast
    q, w, wd = attitude_run(start, target, seconds=6.0, dt=dt)
    check_attitude_run(start, target, q, w, wd, dt)


def test_retarget_mid_flight_stays_smooth_and_converges():
    start = (1.0, 0.0, 0.0, 0.0)
    gen = PoseReferenceGenerator(3, 1.0, 1.0, DT, rest_state(q=start))
    gen.set_attitude(axis_angle((1.0, 0.0, 0.0), 2.5))
    first = run(gen, 0.3)
    final = euler123_to_quat(0.0, math.pi / 2, 0.0)
    gen.set_attitude(final)
    rest = run(gen, 6.0)
    refs = first + rest
    omega = np.array([r.omega_d_radps for r in refs])
    # ω_d is continuous across the retarget (only ω̇_d's derivative jumps).
    assert np.max(np.linalg.norm(np.diff(omega, axis=0), axis=1)) < 0.05
    assert angle_between(rest[-1].q_d, final) < 1e-3


def test_attitude_with_rates_is_propagated_as_given():
    start = (1.0, 0.0, 0.0, 0.0)
    gen = PoseReferenceGenerator(3, 1.0, 1.0, DT, rest_state(q=start))
    q0 = axis_angle((0.0, 1.0, 0.0), 0.5)
    w = (0.2, -0.1, 0.4)
    gen.set_attitude_with_rates(q0, w)
    refs = run(gen, 1.0)
    for k, r in enumerate(refs):
        assert r.omega_d_radps == pytest.approx(w)
        expected = multiply(q0, exp_map(tuple(c * k * DT for c in w)))
        assert angle_between(r.q_d, expected) < 1e-9
    # Back to a plain attitude target: ω_d continues from the rates, no jump.
    gen.set_attitude(refs[-1].q_d)
    nxt = gen.step()
    np.testing.assert_allclose(nxt.omega_d_radps, w, atol=1e-3)
