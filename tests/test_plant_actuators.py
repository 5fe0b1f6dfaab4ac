"""The plant's actuators (issue 10): motor lag, rotor limits and idle, rotor failures."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fofro_core import airframe
from sim_bridge.motors import MotorModel, RotorFailure
from sim_bridge.plant import Disturbances, RigidBodyPlant, initial_state

PAPER = airframe.paper()
REALISTIC = airframe.realistic()
TAU = REALISTIC.motor_time_constant_s
DT = 0.001
X = DT / TAU  # h/τ
R = 1.0 - X + X**2 / 2.0 - X**3 / 6.0 + X**4 / 24.0  # RK4's factor for Ω̇ = −Ω/τ
HIGH = initial_state((0.0, 0.0, 1000.0))


def lagged(af=REALISTIC, **kwargs) -> RigidBodyPlant:
    return RigidBodyPlant(af, HIGH, Disturbances.none(), dt_s=DT, **kwargs)


def test_lag_step_response_is_the_exponential():
    """0 → Ω_c on every rotor: Ω(t) = Ω_c (1 − e^{−t/τ}). RK4 gives Ω_c (1 − Rᵏ) exactly, and
    |Rᵏ − e^{−kx}| ≤ k (R − e^{−x}) Rᵏ⁻¹ with R − e^{−x} < x⁵/120."""
    command = 10.0
    plant = lagged()
    assert plant.rotor_speeds == [0.0] * 12
    local = X**5 / 120.0
    for k in range(1, 301):
        plant.step([command] * 12)
        speeds = np.array(plant.rotor_speeds)
        assert np.all(speeds == speeds[0])
        assert speeds[0] == pytest.approx(command * (1.0 - R**k), rel=1e-12)
        exact = command * (1.0 - math.exp(-k * DT / TAU))
        assert abs(speeds[0] - exact) <= command * k * local * R ** (k - 1) + 1e-12


def test_lagged_thrust_lifts_as_the_ode_with_the_lagged_speeds():
    """Hover speeds on rotors 11 and 12 from rest: m Z̈ = 2 C_T Ω(t)² − m g with
    Ω(t) = Ω_h (1 − e^{−t/τ}). The plant converges to scipy's integration of that ODE at
    fourth order (error ÷16 per halved step): the lag is inside the RK4 state, not held."""
    af = REALISTIC
    hover = math.sqrt(af.mass_kg * af.gravity_mps2 / (2.0 * af.thrust_coefficient))

    def rhs(t, y):
        omega = hover * (1.0 - math.exp(-t / TAU))
        return [y[1], 2.0 * af.thrust_coefficient * omega**2 / af.mass_kg - af.gravity_mps2]

    ref = solve_ivp(rhs, (0.0, 0.2), [1000.0, 0.0], method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    errors = []
    for dt in (DT, DT / 2.0):
        plant = RigidBodyPlant(af, HIGH, Disturbances.none(), dt_s=dt)
        for _ in range(round(0.2 / dt)):
            state = plant.step([0.0] * 10 + [hover, hover])
        errors.append(np.abs([state[2] - ref[0], state[5] - ref[1]]))
    assert np.all(errors[0] < 1e-8)  # m, m/s
    assert np.all(errors[1] < errors[0] / 12.0)
    # The lag shows: the vehicle sinks while the rotors spin up.
    assert ref[1] < -0.1


def test_zero_time_constant_takes_the_command_at_once():
    plant = RigidBodyPlant(PAPER, HIGH, Disturbances.none(), dt_s=DT)
    plant.step([3.0] * 12)
    assert plant.rotor_speeds == [3.0] * 12


def test_a_lag_too_fast_to_integrate_is_refused():
    with pytest.raises(ValueError, match=r"0\.0009"):
        lagged(replace(REALISTIC, motor_time_constant_s=0.0009))
    lagged(replace(REALISTIC, motor_time_constant_s=0.001))  # one step: still fine


def test_plant_applies_the_motor_limit_and_idle():
    af = replace(REALISTIC, motor_time_constant_s=0.0)
    plant = RigidBodyPlant(af, HIGH, Disturbances.none(), dt_s=DT)
    commands = [0.0, 1.0, 2.5, 10.0, 25.0, 26.0, 1e9, 0.0, 0.0, 0.0, 0.0, 0.0]
    plant.step(commands)
    assert plant.rotor_speeds == [0.0, 2.5, 2.5, 10.0, 25.0, 25.0, 25.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    # The wrench is that of the speeds applied, not the commands.
    applied, _ = plant.wrench(plant.rotor_speeds)
    assert plant.force_flu_n == applied


def test_paper_motors_pass_commands_through():
    model = MotorModel(PAPER)
    commands = [0.0, 1e-9, 60.0] + [7.0] * 9
    assert model.targets(commands, 0.0) is commands


@pytest.mark.parametrize("rotor", [1, 11])
def test_failed_rotor_decays_through_the_lag_from_its_failure_step(rotor):
    """Rotor K fails at T = 0.05 s = step 50: up to step 50 it tracks its command, from then
    on its target is 0 and it decays as Ω(T) Rⁿ ≈ Ω(T) e^{−(t−T)/τ}."""
    plant = lagged(failures=[RotorFailure(rotor, 0.05)])
    for _ in range(50):
        plant.step([10.0] * 12)
    at_failure = plant.rotor_speeds
    assert at_failure[rotor - 1] == pytest.approx(10.0 * (1.0 - R**50), rel=1e-12)
    for n in range(1, 101):
        plant.step([10.0] * 12)
        speeds = plant.rotor_speeds
        assert speeds[rotor - 1] == pytest.approx(at_failure[rotor - 1] * R**n, rel=1e-12)
        others = [s for i, s in enumerate(speeds) if i != rotor - 1]
        assert others == pytest.approx([10.0 * (1.0 - R ** (50 + n))] * 11, rel=1e-12)
    assert plant.motors.failed == {rotor}


def test_failure_without_lag_stops_at_once_and_is_for_good():
    plant = RigidBodyPlant(PAPER, HIGH, Disturbances.none(), dt_s=DT, failures=[RotorFailure(3, 0.002)])
    speeds = []
    for _ in range(5):
        plant.step([5.0] * 12)
        speeds.append(plant.rotor_speeds[2])
    assert speeds == [5.0, 5.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize("text, rotor, time", [("11@5", 11, 5.0), ("1@0", 1, 0.0), ("12@2.5", 12, 2.5)])
def test_failure_parses(text, rotor, time):
    assert RotorFailure.parse(text) == RotorFailure(rotor, time)


@pytest.mark.parametrize("text, fragment", [
    ("13@5", "13"), ("0@5", "0"), ("-1@5", "-1"), ("x@5", "'x'"), ("11", "'11'"),
    ("11@-1", "-1"), ("11@nan", "nan"), ("11@inf", "inf"), ("11@soon", "'soon'"), ("1.5@2", "'1.5'"),
])  # fmt: skip
def test_bad_failures_are_refused_naming_the_value(text, fragment):
    with pytest.raises(ValueError, match=fragment.replace(".", r"\.")):
        RotorFailure.parse(text)
