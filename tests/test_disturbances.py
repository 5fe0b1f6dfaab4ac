"""The one disturbance model (76) (fofro_core.disturbances): the bound the flight controller
checks (51)/(61) against is a true bound of what the plant applies, for the same model."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fofro_core import airframe
from fofro_core.disturbances import Disturbances
from fofro_core.state import ATTITUDE, VELOCITY
from fofro_fc.control import disturbance_bounds, position_disturbance_bound
from sim_bridge.plant import RigidBodyPlant, initial_state

AF = airframe.paper()
ZERO = (0.0, 0.0, 0.0)


def test_bounds_of_each_part_of_eq76():
    # Sinusoids of unit amplitude, drag C_D·v with the paper's C_D = (0.25, 0.25, 0.75) N·s/m.
    assert Disturbances().force_bound_n(30.0) == (8.5, 8.5, 23.5)
    assert Disturbances().torque_bound_nm() == (1.0, 1.0, 1.0)
    assert Disturbances(drag=False).force_bound_n(30.0) == (1.0, 1.0, 1.0)
    assert Disturbances(sinusoids=False).force_bound_n(30.0) == (7.5, 7.5, 22.5)
    assert Disturbances(sinusoids=False).torque_bound_nm() == ZERO
    assert Disturbances.none().force_bound_n(30.0) == ZERO


def test_controller_bound_follows_the_model_it_is_given():
    model = Disturbances(drag_coefficients=(1.0, 2.0, 3.0))
    _, rho_p = disturbance_bounds(AF, 10.0, model)
    assert rho_p == position_disturbance_bound(AF, (11.0, 21.0, 31.0))
    assert disturbance_bounds(AF, 10.0) == disturbance_bounds(AF, 10.0, Disturbances())


def _applied(plant: RigidBodyPlant, t_s: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """D_F (N, ENU) and D_M (N·m, FLU) the plant applies in still air at its attitude and velocity,
    with the rotors off: its derivative (13), (16) minus gravity."""
    s = plant.state
    y = (*s[VELOCITY], *s[ATTITUDE], 0.0, 0.0, 0.0)  # H = Jω = 0
    d = plant._derivative(t_s, y, (0.0,) * 10, 0.0, ZERO, ZERO, ZERO, None)  # still air
    m, g = AF.mass_kg, AF.gravity_mps2
    return (m * d[0], m * d[1], m * (d[2] + g)), (d[7], d[8], d[9])


@settings(max_examples=300, deadline=None)
@given(
    t=st.floats(0.0, 1000.0),
    v=st.tuples(*[st.floats(-20.0, 20.0)] * 3),
    coefficients=st.tuples(*[st.floats(0.0, 5.0)] * 3),
    sinusoids=st.booleans(),
    drag=st.booleans(),
)
def test_what_the_plant_applies_stays_within_the_models_bound(t, v, coefficients, sinusoids, drag):
    model = Disturbances(sinusoids=sinusoids, drag=drag, drag_coefficients=coefficients)
    plant = RigidBodyPlant(AF, initial_state(vel_enu_mps=v), model)
    force, torque = _applied(plant, t)
    speed = max(abs(c) for c in v)
    for applied, bound in zip(force, model.force_bound_n(speed)):
        assert abs(applied) <= bound * (1.0 + 1e-12) + 1e-12
    for applied, bound in zip(torque, model.torque_bound_nm()):
        assert abs(applied) <= bound * (1.0 + 1e-12) + 1e-12


def test_bound_is_reached_where_the_model_peaks():
    """Tight, not loose: at t = π/2 the sinusoid of D_F,x peaks and adds to the drag at -v_max."""
    plant = RigidBodyPlant(AF, initial_state(vel_enu_mps=(-4.0, 0.0, 0.0)), Disturbances())
    force, torque = _applied(plant, math.pi / 2.0)
    assert force[0] == pytest.approx(Disturbances().force_bound_n(4.0)[0], rel=1e-12)
    assert torque[0] == pytest.approx(Disturbances().torque_bound_nm()[0], rel=1e-12)
