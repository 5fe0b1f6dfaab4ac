"""Ground contact (sim_bridge.contact) inside the RK4 plant: rest, drops, energy, zero cost off."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fofro_core import airframe
from fofro_core.disturbances import Disturbances
from fofro_core.quaternion import Quat, euler123_to_quat, normalized, to_dcm
from sim_bridge.contact import ContactModel
from sim_bridge.plant import RigidBodyPlant, initial_state

AF = airframe.paper()
CONTACT = ContactModel.for_airframe(AF)
OFF = [0.0] * 12
REST_DEPTH = CONTACT.weight_n / (4.0 * CONTACT.stiffness_npm)


def _plant(
    z: float,
    q: Quat = (1.0, 0.0, 0.0, 0.0),
    disturbances: Disturbances | None = None,
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0),
    omega: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> RigidBodyPlant:
    return RigidBodyPlant(AF, initial_state((0.0, 0.0, z), q, vel, omega),
                          disturbances or Disturbances.none(), contact=CONTACT)  # fmt: skip


def _lowest(state: list[float]) -> float:
    return CONTACT.lowest_point_m(state[2], tuple(state[6:10]))  # type: ignore[arg-type]  # four elements: a Quat


def _energy(state: list[float]) -> float:
    """Kinetic + gravity + contact-spring energy, J."""
    (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = AF.inertia_kgm2
    wx, wy, wz = state[10:13]
    rot = 0.5 * (wx * (j00 * wx + j01 * wy + j02 * wz) + wy * (j10 * wx + j11 * wy + j12 * wz)
                 + wz * (j20 * wx + j21 * wy + j22 * wz))  # fmt: skip
    lin = 0.5 * AF.mass_kg * sum(v * v for v in state[3:6])
    c20, c21, c22 = to_dcm(tuple(state[6:10]))[2]  # type: ignore[arg-type]  # four elements: a Quat
    spring = sum(0.5 * CONTACT.stiffness_npm * d * d for x, y, z in CONTACT.corners_flu_m
                 if (d := -(state[2] + c20 * x + c21 * y + c22 * z)) > 0.0)  # fmt: skip
    return lin + rot + AF.mass_kg * AF.gravity_mps2 * state[2] + spring


def test_rest_point_is_an_exact_equilibrium() -> None:
    plant = _plant(CONTACT.resting_height_m())
    for _ in range(2000):
        s = plant.step(OFF)
    assert s[2] == pytest.approx(CONTACT.resting_height_m(), abs=1e-9)
    assert max(abs(v) for v in s[3:6] + s[10:13]) < 1e-9
    assert _lowest(s) == pytest.approx(-REST_DEPTH, abs=1e-9)
    assert math.isclose(REST_DEPTH, 0.002)


def test_level_drop_from_1m_settles_without_bounce() -> None:
    plant = _plant(1.0 + CONTACT.resting_height_m())
    touched, deepest, highest_after_touch = False, 0.0, -math.inf
    for _ in range(3000):
        s = plant.step(OFF)
        low = _lowest(s)
        deepest = min(deepest, low)
        touched = touched or low < 0.0
        if touched:
            highest_after_touch = max(highest_after_touch, low)
    assert touched
    assert deepest > -0.03  # a few cm at the 4.4 m/s impact
    assert highest_after_touch < 0.0  # never airborne again: no bounce
    assert _lowest(s) == pytest.approx(-REST_DEPTH, abs=2e-4)
    assert math.hypot(*s[3:6]) < 1e-3
    assert math.hypot(*s[10:13]) < 1e-3


def test_upside_down_rests_on_the_top_face() -> None:
    q = euler123_to_quat(math.pi, 0.0, 0.0)
    plant = _plant(CONTACT.resting_height_m(q) + 0.5, q)
    for _ in range(4000):
        s = plant.step(OFF)
    assert s[2] == pytest.approx(CONTACT.top_m - REST_DEPTH, abs=2e-4)
    assert math.hypot(*s[3:6]) < 1e-3


def test_resting_under_the_paper_disturbances_stays_put() -> None:
    """(76) pushes with 1 N and 1 N·m; friction and the hull hold the vehicle within mm."""
    plant = _plant(CONTACT.resting_height_m(), disturbances=Disturbances())
    for _ in range(10000):
        s = plant.step(OFF)
        assert math.hypot(s[0], s[1]) < 0.005
        assert -0.003 < _lowest(s) < 0.0


def test_contact_far_above_ground_changes_nothing() -> None:
    """Above the hull's reach the contact is skipped: bit-identical to the paper's plant."""
    hover = [0.0] * 10 + [7.3, 7.3]
    with_ground = _plant(20.0, disturbances=Disturbances())
    without = RigidBodyPlant(AF, initial_state((0.0, 0.0, 20.0)), Disturbances())
    for _ in range(500):
        assert with_ground.step(hover) == without.step(hover)


quaternions = (
    st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: sum(v * v for v in q) > 0.1).map(normalized)
)


@settings(max_examples=25, deadline=None)
@given(q=quaternions, height=st.floats(0.0, 1.5),
       vel=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 0)),
       omega=st.tuples(*[st.floats(-2, 2)] * 3))  # fmt: skip
def test_contact_never_adds_energy_nor_lets_the_hull_through(q, height, vel, omega) -> None:
    plant = _plant(CONTACT.resting_height_m(q) + REST_DEPTH + height, q, vel=vel, omega=omega)
    energy = _energy(plant.state)
    # The contact is dissipative; a step may gain energy only by RK4's local error, at most
    # (ω_n h)⁵/120 of the energy in play for the stiffest mode, ω_n = √(4k/m) = 70 rad/s.
    omega_n = math.sqrt(4.0 * CONTACT.stiffness_npm / AF.mass_kg)
    local_error = (omega_n * 0.001) ** 5 / 120.0
    for _ in range(1500):
        s = plant.step(OFF)
        e = _energy(s)
        assert e <= energy + local_error * max(abs(energy), AF.mass_kg * AF.gravity_mps2 * 2.0)
        energy = e
        assert _lowest(s) > -0.10
