"""The RK4 rigid-body plant (13)-(16), rotor model (17) and disturbances (76)."""

from __future__ import annotations

import math

import numpy as np
import paper_model
import pytest
from paper_model import wrench_eq3_eq4
from scipy.integrate import solve_ivp

from fofro_core import airframe
from fofro_core.constants import DT_S
from fofro_core.disturbances import Disturbances
from fofro_core.quaternion import euler123_to_quat, rotate, rotate_inverse, to_dcm
from fofro_fc.allocation import PairwiseOptimalAllocator
from sim_bridge.plant import STATE_SIZE, RigidBodyPlant, initial_state

AF = airframe.paper()
J = np.array(AF.inertia_kgm2)
JINV = np.linalg.inv(J)
OFF = (0.0,) * 12


def test_initial_state_layout():
    s = initial_state((1.0, 2.0, 3.0), (0.0, 1.0, 0.0, 0.0), (4.0, 5.0, 6.0), (7.0, 8.0, 9.0))
    assert s == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.0, 1.0, 0.0, 0.0, 7.0, 8.0, 9.0]
    assert len(initial_state()) == STATE_SIZE == 13
    with pytest.raises(ValueError, match="13"):
        RigidBodyPlant(AF, [0.0] * 12)


def test_wrench_from_rotor_speeds_is_gamma0_omega_squared():
    rng = np.random.default_rng(4)
    plant = RigidBodyPlant(AF, disturbances=Disturbances.none())
    g0 = AF.gamma0()
    for _ in range(1000):
        omega = rng.uniform(0.0, 50.0, 12)
        force, torque = plant.wrench(tuple(omega))
        expected = g0 @ omega**2
        np.testing.assert_allclose((*force, *torque), expected, atol=1e-12 * np.abs(expected).max())
        np.testing.assert_allclose((*force, *torque), wrench_eq3_eq4(omega, 0.5, 0.3, 0.35, 0.15), atol=1e-11)
    with pytest.raises(ValueError, match="12 rotor speeds"):
        plant.wrench((1.0,) * 11)


def test_plant_uses_its_own_airframe_copy():
    heavy = airframe.from_mapping({**AF.to_dict(), "mass_kg": 10.6, "thrust_coefficient": 1.0})
    plant = RigidBodyPlant(heavy, disturbances=Disturbances.none())
    force, _ = plant.wrench((0.0,) * 10 + (2.0, 0.0))
    assert force == (0.0, 0.0, 4.0)  # C_T = 1.0, not the paper's 0.5
    # Same rotors, twice the mass and twice the thrust: the same acceleration as the paper's.
    s_heavy = plant.step((0.0,) * 10 + (2.0, 0.0))
    s_paper = RigidBodyPlant(AF, disturbances=Disturbances.none()).step((0.0,) * 10 + (2.0, 0.0))
    assert s_heavy[5] == pytest.approx(s_paper[5], rel=1e-14)


def test_free_fall_is_half_g_t_squared():
    plant = RigidBodyPlant(AF, initial_state((1.0, -2.0, 100.0)), Disturbances.none(), dt_s=DT_S)
    g = AF.gravity_mps2
    for k in range(1, 3001):
        s = plant.step(OFF)
        if k % 500 == 0:
            t = k * DT_S
            # RK4 is exact for this quadratic; what is left is round-off over k steps.
            assert s[2] == pytest.approx(100.0 - 0.5 * g * t * t, abs=1e-10)
            assert s[5] == pytest.approx(-g * t, abs=1e-11)
            assert (s[0], s[1], s[3], s[4]) == (1.0, -2.0, 0.0, 0.0)
            assert s[6:13] == [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert plant.t_s == pytest.approx(3.0, abs=1e-12)


@pytest.mark.parametrize("euler", [(0.0, 0.0, 0.0), (0.0, 0.5 * math.pi, 0.0), (0.4, -1.1, 2.5)])
def test_hover_speeds_from_the_allocator_hold_the_vehicle_still(euler):
    q = euler123_to_quat(*euler)
    mg = AF.mass_kg * AF.gravity_mps2
    force = rotate_inverse(q, (0.0, 0.0, mg))  # (58) at rest: F_a = ᴮCᴳ(−W)
    speeds = PairwiseOptimalAllocator(AF).allocate(force, (0.0, 0.0, 0.0))
    start = initial_state((3.0, 4.0, 20.0), q)
    plant = RigidBodyPlant(AF, start, Disturbances.none())
    for _ in range(2000):
        s = plant.step(speeds)
    np.testing.assert_allclose(s[0:3], start[0:3], atol=1e-9)
    np.testing.assert_allclose(s[3:6], 0.0, atol=1e-9)
    np.testing.assert_allclose(s[6:10], q, atol=1e-12)
    np.testing.assert_allclose(s[10:13], 0.0, atol=1e-12)


def test_torque_free_rotation_conserves_momentum_and_energy():
    """Non-diagonal J (75): ᴳCᴮ J ω (inertial angular momentum) and ½ ωᵀJω are invariants."""
    omega0 = np.array([1.2, -0.7, 2.1])
    q0 = euler123_to_quat(0.3, -0.2, 0.9)
    plant = RigidBodyPlant(AF, initial_state(q=q0, omega_flu_radps=tuple(omega0)), Disturbances.none())
    h0 = np.array(to_dcm(q0)) @ J @ omega0
    e0 = 0.5 * omega0 @ J @ omega0
    worst_h = worst_e = worst_n = 0.0
    omegas = []
    for _ in range(10000):  # 10 s, many tumbling periods
        s = plant.step(OFF)
        # Rotors off, no disturbances: the body is in free fall, so only the rotation matters.
        q, w = tuple(s[6:10]), np.array(s[10:13])
        worst_h = max(worst_h, np.abs(np.array(to_dcm(q)) @ J @ w - h0).max())
        worst_e = max(worst_e, abs(0.5 * w @ J @ w - e0))
        worst_n = max(worst_n, abs(math.sqrt(sum(x * x for x in q)) - 1.0))
        omegas.append(w)
    # RK4 at 1 ms, |ω| ≈ 2.5 rad/s: (|ω|h)⁴ ≈ 4e-11 per unit time. Measured over 10 s:
    # 2.9e-13 relative drift of the momentum and 8.7e-15 of the energy.
    assert worst_h < 1e-10 * np.linalg.norm(h0), worst_h
    assert worst_e < 1e-10 * e0, worst_e
    assert worst_n < 1e-14
    # And the motion is Euler's: against an independent integration of (14)-(16) (scipy's
    # DOP853 at 1e-13 on tests/paper_model.py's derivative), within RK4's a-priori error bound
    # over 10 s, (|ω| h)⁴·|ω|·T ≈ 1e-9 rad/s. ω really tumbles (J is non-diagonal and ω is
    # off-axis), so a wrong gyroscopic term or inertia shows up here at once.
    omegas = np.array(omegas)
    t = np.arange(1, len(omegas) + 1) * 0.001
    x0 = np.array([0.0] * 6 + list(q0) + list(omega0))
    reference = solve_ivp(lambda tt, x: paper_model.derivative(tt, x, np.zeros(6), False), (0.0, t[-1]), x0,
                          method="DOP853", rtol=1e-13, atol=1e-13, t_eval=t)  # fmt: skip
    w_max = np.linalg.norm(omegas, axis=1).max()
    np.testing.assert_allclose(
        omegas, reference.y[10:13].T, rtol=0, atol=(w_max * 0.001) ** 4 * w_max * t[-1]
    )


def test_quaternion_stays_unit_while_driven():
    rng = np.random.default_rng(6)
    plant = RigidBodyPlant(AF, initial_state(omega_flu_radps=(3.0, -2.0, 1.0)), Disturbances())
    for _ in range(3000):
        s = plant.step(tuple(rng.uniform(0.0, 30.0, 12)))
        assert abs(math.sqrt(sum(x * x for x in s[6:10])) - 1.0) < 1e-14


def test_pure_body_torque_gives_omega_dot_j_inverse_m_at_rest():
    torque = (1.5, -2.0, 0.8)
    speeds = PairwiseOptimalAllocator(AF).allocate((0.0, 0.0, 0.0), torque)
    q = euler123_to_quat(0.2, 0.4, -0.6)
    dt = 1e-4
    plant = RigidBodyPlant(AF, initial_state((0.0, 0.0, 10.0), q), Disturbances.none(), dt_s=dt)
    force, m = plant.wrench(speeds)
    np.testing.assert_allclose(force, 0.0, atol=1e-12)
    np.testing.assert_allclose(m, torque, atol=1e-12)
    s1 = plant.step(speeds)
    # From rest ω×Jω = O(t²), so ω(dt)/dt = J⁻¹M + O(dt²·|J⁻¹M|²).
    np.testing.assert_allclose(np.array(s1[10:13]) / dt, JINV @ np.array(torque), rtol=1e-6)
    # No force: the body only falls.
    assert s1[5] == pytest.approx(-AF.gravity_mps2 * dt, rel=1e-12)


def derivative(plant: RigidBodyPlant, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(V̇, ω̇) at the plant's current time from two steps h: (−3y0 + 4y1 − y2)/(2h), O(h²)."""
    y0 = np.array(plant.state)
    y1 = np.array(plant.step(OFF))
    y2 = np.array(plant.step(OFF))
    d = (-3.0 * y0 + 4.0 * y1 - y2) / (2.0 * h)
    return d[3:6], d[10:13]


T0 = 0.7
VEL = (2.0, -3.0, 1.5)
Q_PITCHED = euler123_to_quat(0.3, 0.5 * math.pi, -0.4)  # D_F is global, D_M body: not level


def derivative_with(dist: Disturbances, h: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    plant = RigidBodyPlant(AF, initial_state((0.0, 0.0, 20.0), Q_PITCHED, VEL), dist, dt_s=h, t0_s=T0)
    return derivative(plant, h)


def test_disturbance_switches_follow_eq76():
    m, g = AF.mass_kg, AF.gravity_mps2
    sinus = np.array([math.sin(T0), math.cos(T0), -math.sin(T0)])
    drag = -np.array([0.25 * VEL[0], 0.25 * VEL[1], 0.75 * VEL[2]])
    gravity = np.array([0.0, 0.0, -g])
    # Tolerance: the O(h²) one-sided difference at h = 1e-4 (measured ~1e-9).
    tol = 1e-7

    a, w = derivative_with(Disturbances.none())
    np.testing.assert_allclose(a, gravity, atol=tol)
    np.testing.assert_allclose(w, 0.0, atol=tol)

    # Drag only: D_F = −C_D ⊙ Ṗ in the global frame, D_M = 0.
    a, w = derivative_with(Disturbances(sinusoids=False, drag=True))
    np.testing.assert_allclose(a, gravity + drag / m, atol=tol)
    np.testing.assert_allclose(w, 0.0, atol=tol)

    # Sinusoids only: D_F = [sin t, cos t, −sin t] (global) and D_M the same (body), ERRATA 11.
    a, w = derivative_with(Disturbances(sinusoids=True, drag=False))
    np.testing.assert_allclose(a, gravity + sinus / m, atol=tol)
    np.testing.assert_allclose(w, JINV @ sinus, atol=tol)

    # Both (the paper's default) add up.
    a, w = derivative_with(Disturbances())
    np.testing.assert_allclose(a, gravity + (sinus + drag) / m, atol=tol)
    np.testing.assert_allclose(w, JINV @ sinus, atol=tol)

    # Drag coefficients are the ones given.
    a, _ = derivative_with(Disturbances(sinusoids=False, drag=True, drag_coefficients=(1.0, 2.0, 3.0)))
    np.testing.assert_allclose(a, gravity - np.array([1.0, 2.0, 3.0]) * VEL / m, atol=tol)


def test_disturbance_defaults_are_the_papers():
    d = Disturbances()
    assert d.sinusoids and d.drag
    assert d.drag_coefficients == (0.25, 0.25, 0.75)
    assert not Disturbances.none().sinusoids and not Disturbances.none().drag


def test_thrust_accelerates_along_the_rotated_body_axis():
    """(13): m P̈ = ᴳCᴮ F_a + W. A body +z thrust at 90° pitch pushes along global +X."""
    q = euler123_to_quat(0.0, 0.5 * math.pi, 0.0)
    speeds = (0.0,) * 10 + (10.0, 10.0)  # rotors 11, 12: F_z = +2 C_T Ω² = 100 N
    h = 1e-4
    plant = RigidBodyPlant(AF, initial_state(q=q), Disturbances.none(), dt_s=h)
    y0 = np.array(plant.state)
    y1, y2 = np.array(plant.step(speeds)), np.array(plant.step(speeds))
    a = (-3.0 * y0 + 4.0 * y1 - y2)[3:6] / (2.0 * h)
    expected = np.array(rotate(q, (0.0, 0.0, 100.0))) / AF.mass_kg + np.array([0.0, 0.0, -AF.gravity_mps2])
    np.testing.assert_allclose(a, expected, atol=1e-7)
    assert expected[0] == pytest.approx(100.0 / AF.mass_kg)


def test_rk4_order_on_a_driven_tumble():
    """Halving dt cuts the end-point error ≈ 16× (fourth order), against a fine reference."""
    speeds = (3.0, 0.0, 0.0, 5.0, 0.0, 2.0, 0.0, 0.0, 4.0, 0.0, 0.0, 6.0)

    def final(dt: float) -> np.ndarray:
        plant = RigidBodyPlant(AF, initial_state(omega_flu_radps=(1.0, 2.0, -1.0)), Disturbances(), dt_s=dt)
        for _ in range(round(1.0 / dt)):
            s = plant.step(speeds)
        return np.array(s)

    ref = final(0.0005)
    e1 = np.abs(final(0.02) - ref).max()
    e2 = np.abs(final(0.01) - ref).max()
    assert 10.0 < e1 / e2 < 22.0, (e1, e2)
