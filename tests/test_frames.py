"""The one frame-conversion module (DESIGN.md, "Frames and units")."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fofro_core import frames
from fofro_core.quaternion import euler123_to_quat, multiply, rotate, to_dcm

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
vectors = st.tuples(finite, finite, finite)
components = st.floats(-1.0, 1.0, allow_nan=False)

# Independent rotation matrices, written from DESIGN.md: N = Y, E = X, D = −Z and
# x_frd = x, y_frd = −y, z_frd = −z.
M_NED_FROM_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
M_FLU_FROM_FRD = np.diag([1.0, -1.0, -1.0])


@st.composite
def unit_quaternions(draw):
    q = [draw(components) for _ in range(4)]
    n = math.sqrt(sum(x * x for x in q))
    if n < 1e-3:
        return (1.0, 0.0, 0.0, 0.0)
    return tuple(x / n for x in q)


def same_rotation(a, b, tol=1e-12) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return min(np.max(np.abs(a - b)), np.max(np.abs(a + b))) < tol


def test_conversion_matrices_are_proper_rotations():
    # Both frame changes are rotations (det +1), so they have quaternions.
    assert np.linalg.det(M_NED_FROM_ENU) == pytest.approx(1.0)
    assert np.linalg.det(M_FLU_FROM_FRD) == pytest.approx(1.0)


@settings(max_examples=200, deadline=None)
@given(vectors)
def test_global_and_body_vector_round_trips(v):
    assert frames.ned_to_enu(frames.enu_to_ned(v)) == v
    assert frames.enu_to_ned(frames.ned_to_enu(v)) == v
    assert frames.frd_to_flu(frames.flu_to_frd(v)) == v
    assert frames.flu_to_frd(frames.frd_to_flu(v)) == v
    np.testing.assert_array_equal(frames.enu_to_ned(v), M_NED_FROM_ENU @ np.array(v))
    np.testing.assert_array_equal(frames.flu_to_frd(v), M_FLU_FROM_FRD.T @ np.array(v))


def test_axes_by_name():
    # East, north, up in NED.
    assert frames.enu_to_ned((1.0, 0.0, 0.0)) == (0.0, 1.0, -0.0)
    assert frames.enu_to_ned((0.0, 1.0, 0.0)) == (1.0, 0.0, -0.0)
    assert frames.enu_to_ned((0.0, 0.0, 1.0)) == (0.0, 0.0, -1.0)
    # Left and up in FRD.
    assert frames.flu_to_frd((0.0, 1.0, 0.0)) == (0.0, -1.0, -0.0)
    assert frames.flu_to_frd((0.0, 0.0, 1.0)) == (0.0, -0.0, -1.0)


def test_gcs_z_minus_20_in_local_ned_is_20_m_altitude():
    x_enu, y_enu, z_enu = frames.ned_to_enu((3.0, -4.0, -20.0))
    assert z_enu == 20.0
    # N = 3 → Y (north) = 3, E = −4 → X (east) = −4.
    assert (x_enu, y_enu) == (-4.0, 3.0)


@settings(max_examples=200, deadline=None)
@given(unit_quaternions())
def test_quaternion_conversion_round_trip_and_unit_norm(q):
    ned = frames.quat_enu_flu_to_ned_frd(q)
    assert sum(x * x for x in ned) == pytest.approx(1.0, abs=1e-13)
    np.testing.assert_allclose(frames.quat_ned_frd_to_enu_flu(ned), q, atol=1e-15)
    back = frames.quat_enu_flu_to_ned_frd(frames.quat_ned_frd_to_enu_flu(q))
    np.testing.assert_allclose(back, q, atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(unit_quaternions())
def test_quaternion_conversion_is_the_design_product(q):
    """q_NED←FRD = q_NED←ENU ⊗ q_ENU←FLU ⊗ q_FLU←FRD, with the factors built independently."""
    s = math.sqrt(0.5)
    q_ned_enu = (0.0, s, s, 0.0)  # half turn about (1, 1, 0)/√2
    q_flu_frd = (0.0, 1.0, 0.0, 0.0)  # half turn about x
    np.testing.assert_allclose(np.array(to_dcm(q_ned_enu)), M_NED_FROM_ENU, atol=1e-15)
    np.testing.assert_allclose(np.array(to_dcm(q_flu_frd)), M_FLU_FROM_FRD, atol=1e-15)
    product = multiply(multiply(q_ned_enu, q), q_flu_frd)
    assert same_rotation(frames.quat_enu_flu_to_ned_frd(q), product, 1e-14)
    # And as matrices: C_NED←FRD = M_NED←ENU C_ENU←FLU M_FLU←FRD.
    expected = M_NED_FROM_ENU @ np.array(to_dcm(q)) @ M_FLU_FROM_FRD
    np.testing.assert_allclose(np.array(to_dcm(frames.quat_enu_flu_to_ned_frd(q))), expected, atol=1e-14)


@settings(max_examples=200, deadline=None)
@given(unit_quaternions(), vectors)
def test_body_vector_two_paths_agree(q, v_flu):
    """FLU → ENU (Q) → NED equals FLU → FRD → NED (the NED quaternion)."""
    via_enu = frames.enu_to_ned(rotate(q, v_flu))
    via_frd = rotate(frames.quat_enu_flu_to_ned_frd(q), frames.flu_to_frd(v_flu))
    np.testing.assert_allclose(via_enu, via_frd, atol=1e-12 * (1.0 + max(map(abs, v_flu))))


def test_identity_enu_flu_is_90_deg_yaw_in_ned_nose_east():
    q = frames.quat_enu_flu_to_ned_frd((1.0, 0.0, 0.0, 0.0))
    s = math.sqrt(0.5)
    np.testing.assert_allclose(q, (s, 0.0, 0.0, s), atol=1e-15)  # +90° about D, q0 > 0
    assert q[0] > 0.0
    # Body x (nose) in NED points east; body z (FRD: down) points down.
    np.testing.assert_allclose(rotate(q, (1.0, 0.0, 0.0)), (0.0, 1.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(rotate(q, (0.0, 0.0, 1.0)), (0.0, 0.0, 1.0), atol=1e-15)
    roll, pitch, yaw = Rotation.from_quat(frames.scalar_last(q)).as_euler("ZYX")[::-1]
    assert (roll, pitch) == (pytest.approx(0.0, abs=1e-12), pytest.approx(0.0, abs=1e-12))
    assert math.degrees(yaw) == pytest.approx(90.0, abs=1e-12)


def test_nose_north_in_enu_is_zero_yaw_in_ned():
    q_enu = euler123_to_quat(0.0, 0.0, 0.5 * math.pi)  # nose from east to north
    q_ned = frames.quat_enu_flu_to_ned_frd(q_enu)
    assert same_rotation(q_ned, (1.0, 0.0, 0.0, 0.0), 1e-15)


@settings(max_examples=200, deadline=None)
@given(unit_quaternions())
def test_scalar_last_first_against_scipy(q):
    xyzw = frames.scalar_last(q)
    assert frames.scalar_first(xyzw) == q
    assert xyzw == (q[1], q[2], q[3], q[0])
    np.testing.assert_allclose(Rotation.from_quat(xyzw).as_matrix(), np.array(to_dcm(q)), atol=1e-13)
    back = frames.scalar_first(tuple(Rotation.from_matrix(np.array(to_dcm(q))).as_quat()))
    assert same_rotation(back, q, 1e-12)


state_strategy = st.tuples(vectors, unit_quaternions(), vectors, vectors)


@settings(max_examples=200, deadline=None)
@given(state_strategy)
def test_state_to_odometry_fields_and_round_trip(parts):
    pos, q, vel, rates = parts
    state = [*pos, *vel, *q, *rates]
    odo = frames.state_to_odometry(state)
    # Independent expectations from DESIGN.md: position NED, velocity and rates in FRD.
    np.testing.assert_array_equal((odo["x"], odo["y"], odo["z"]), (pos[1], pos[0], -pos[2]))
    q_ned = np.array(odo["q"])
    c_ned_frd = np.array(to_dcm(tuple(q_ned)))
    v_ned = M_NED_FROM_ENU @ np.array(vel)
    scale = 1.0 + max(map(abs, vel))
    np.testing.assert_allclose((odo["vx"], odo["vy"], odo["vz"]), c_ned_frd.T @ v_ned, atol=1e-12 * scale)
    np.testing.assert_array_equal(
        (odo["rollspeed"], odo["pitchspeed"], odo["yawspeed"]), (rates[0], -rates[1], -rates[2])
    )
    back = frames.odometry_to_state(
        (odo["x"], odo["y"], odo["z"]),
        tuple(q_ned),
        (odo["vx"], odo["vy"], odo["vz"]),
        (odo["rollspeed"], odo["pitchspeed"], odo["yawspeed"]),
    )
    assert len(back) == 13
    np.testing.assert_array_equal(back[0:3], pos)
    np.testing.assert_allclose(back[3:6], vel, atol=1e-12 * scale)
    np.testing.assert_allclose(back[6:10], q, atol=1e-15)
    np.testing.assert_array_equal(back[10:13], rates)


def test_odometry_of_level_hover_at_20_m():
    odo = frames.state_to_odometry([1.0, 2.0, 20.0, 0.5, 0.0, -1.0, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3])
    assert (odo["x"], odo["y"], odo["z"]) == (2.0, 1.0, -20.0)
    # Nose east, moving east at 0.5 m/s and descending at 1 m/s: forward 0.5, down +1 in FRD.
    np.testing.assert_allclose((odo["vx"], odo["vy"], odo["vz"]), (0.5, 0.0, 1.0), atol=1e-15)
    assert (odo["rollspeed"], odo["pitchspeed"], odo["yawspeed"]) == (0.1, -0.2, -0.3)


angles = st.floats(-10.0, 10.0, allow_nan=False)


@given(angles)
@settings(max_examples=200, deadline=None)
def test_heading_of_a_level_attitude_is_its_yaw(yaw):
    q = frames.level_attitude_with_yaw(yaw)
    heading = frames.heading_ned_rad(q)
    assert math.isclose(math.remainder(heading - yaw, 2.0 * math.pi), 0.0, abs_tol=1e-12)
    # Level: body up is ENU up; nose at yaw clockwise from north (east = sin, north = cos).
    assert np.allclose(rotate(q, (0.0, 0.0, 1.0)), (0.0, 0.0, 1.0), atol=1e-12)
    assert np.allclose(rotate(q, (1.0, 0.0, 0.0)), (math.sin(yaw), math.cos(yaw), 0.0), atol=1e-12)


@given(unit_quaternions())
@settings(max_examples=300, deadline=None)
def test_heading_is_the_yaw_of_the_ned_frd_attitude(q_enu_flu):
    """Independently: scipy's intrinsic z-y-x Euler angles of q NED←FRD; the yaw is the
    heading wherever the nose is not vertical."""
    q_ned_frd = frames.quat_enu_flu_to_ned_frd(q_enu_flu)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # scipy's gimbal-lock note: skipped below
        yaw, pitch, _ = Rotation.from_quat(frames.scalar_last(q_ned_frd)).as_euler("ZYX")
    if abs(abs(pitch) - math.pi / 2.0) < 1e-3:
        return  # gimbal lock: the heading of a vertical nose is not defined
    heading = frames.heading_ned_rad(q_enu_flu)
    assert math.isclose(math.remainder(heading - yaw, 2.0 * math.pi), 0.0, abs_tol=1e-6)


@given(st.floats(-180.0, 180.0), st.floats(-89.0, 89.0), st.floats(-180.0, 180.0))
@settings(max_examples=300, deadline=None)
def test_mavlink_euler_degrees_against_scipy(roll, pitch, yaw):
    q = frames.quat_ned_frd_from_euler_deg(roll, pitch, yaw)
    expected = Rotation.from_euler("ZYX", (yaw, pitch, roll), degrees=True).as_quat()
    assert same_rotation(frames.scalar_last(q), expected, 1e-12)


latitudes = st.floats(-80.0, 80.0, allow_nan=False)
longitudes = st.floats(-179.0, 179.0, allow_nan=False)
offsets_m = st.floats(-20_000.0, 20_000.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(latitudes, longitudes, offsets_m, offsets_m, st.floats(-500.0, 500.0, allow_nan=False))
def test_geodetic_projection_round_trip(lat0, lon0, north, east, down):
    # Mission items and fences come in lat/lon: the inverse projection must undo the one
    # telemetry uses, to well under a millimetre within 20 km of the origin.
    origin = (lat0, lon0, 488.0)
    lat, lon, alt = frames.ned_to_geodetic((north, east, down), origin)
    back = frames.geodetic_to_ned(lat, lon, alt, origin)
    assert back == pytest.approx((north, east, down), abs=1e-4)


def test_geodetic_projection_against_the_sphere():
    # Independent check: 0.001° of latitude is R·π/180·0.001 m north on the sphere, and
    # 0.001° of longitude at latitude φ is R·cos φ·π/180·0.001 m east (to first order).
    origin = (47.397742, 8.545594, 488.0)
    north, east, down = frames.geodetic_to_ned(origin[0] + 0.001, origin[1], 500.0, origin)
    assert north == pytest.approx(frames.EARTH_RADIUS_M * math.radians(0.001), rel=1e-6)
    assert east == pytest.approx(0.0, abs=1e-9) and down == pytest.approx(-12.0)
    _, east, _ = frames.geodetic_to_ned(origin[0], origin[1] + 0.001, 488.0, origin)
    expected = frames.EARTH_RADIUS_M * math.cos(math.radians(origin[0])) * math.radians(0.001)
    assert east == pytest.approx(expected, rel=1e-6)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(allow_nan=False, allow_infinity=False, width=32), min_size=13, max_size=13),
    st.integers(0, 2**64 - 1),
)
def test_the_loops_odometry_conversion_is_the_composed_one_bit_for_bit(values, time_usec):
    """frames.odometry_values_to_state, written out for the 1 kHz loop, against
    odometry_to_state, which composes the named conversions: the same bits (replay of old
    logs depends on it)."""
    import struct

    n, e, d, w, x, y, z, u, v, wd, p, q, r = values
    composed = frames.odometry_to_state((n, e, d), (w, x, y, z), (u, v, wd), (p, q, r))
    flat = frames.odometry_values_to_state((time_usec, *values))
    assert struct.pack("<13d", *flat) == struct.pack("<13d", *composed)
