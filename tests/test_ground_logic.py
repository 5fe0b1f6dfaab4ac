"""Pure logic of the ground package: type masks, modes, frames of the target helpers, parameter
value encoding, the paper mission's targets and its tracking statistics."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from fofro_core import frames
from fofro_core.modes import FlightMode
from fofro_core.quaternion import angle_between, euler123_to_quat, rotate
from ground import params
from ground.client import Telemetry, parse_connection
from ground.mission import _lerp, _nlerp, error_stats, paper_targets, tracking_errors, value_at
from ground.targets import AttitudeTarget, PositionTarget, yaw_enu_to_ned

angles = st.floats(-math.pi, math.pi)
finite = st.floats(-1e4, 1e4)


# --------------------------------------------------------------------------- type masks


def test_position_only_mask_is_the_well_known_3576() -> None:
    # 0b1101_1111_1000: velocity, acceleration, yaw and yaw rate ignored (PX4/ArduPilot docs).
    assert PositionTarget(position_m=(1.0, 2.0, -3.0)).type_mask == 3576


def test_velocity_only_mask_is_3527() -> None:
    assert PositionTarget(velocity_mps=(1.0, 0.0, 0.0)).type_mask == 3527


def test_position_velocity_acceleration_and_yaw_use_their_fields() -> None:
    t = PositionTarget(
        position_m=(0, 0, -1), velocity_mps=(1, 0, 0), acceleration_mps2=(0, 0, 0), yaw_rad=0.5
    )
    assert t.type_mask == mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    assert PositionTarget(position_m=(0, 0, 0), yaw_rate_radps=0.1).type_mask == (
        3576 & ~mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    )


def test_ignored_fields_are_sent_as_zero_and_frame_kept() -> None:
    msg = PositionTarget(velocity_mps=(1.0, 2.0, 3.0), frame=mavlink.MAV_FRAME_BODY_FRD).message(1234, 1, 1)
    assert (msg.x, msg.y, msg.z, msg.yaw) == (0.0, 0.0, 0.0, 0.0)
    assert (msg.vx, msg.vy, msg.vz) == (1.0, 2.0, 3.0)
    assert msg.coordinate_frame == mavlink.MAV_FRAME_BODY_FRD and msg.time_boot_ms == 1234


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"position_m": (0.0, math.nan, 0.0)},
        {"velocity_mps": (math.inf, 0.0, 0.0)},
        {"position_m": (0.0, 0.0, 0.0), "yaw_rad": math.nan},
        {"position_m": (0.0, 0.0)},
        {"position_m": (0.0, 0.0, 0.0), "frame": mavlink.MAV_FRAME_GLOBAL},
    ],
)
def test_bad_position_targets_are_refused_before_sending(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        PositionTarget(**kwargs)


def test_attitude_mask_uses_quaternion_ignores_thrust_and_optional_rates() -> None:
    q = (1.0, 0.0, 0.0, 0.0)
    assert AttitudeTarget(q).type_mask == 0b0100_0111
    assert AttitudeTarget(q, (0.1, 0.2, 0.3)).type_mask == mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    assert not AttitudeTarget(q).type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.0, 0.0), (1.02, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0)])
def test_non_unit_or_non_finite_quaternions_are_refused(q: tuple) -> None:
    with pytest.raises(ValueError, match="quaternion"):
        AttitudeTarget(q)


# --------------------------------------------------------------------------- modes


@pytest.mark.parametrize("mode", list(FlightMode))
def test_mode_custom_mode_round_trip(mode: FlightMode) -> None:
    main, sub = mode.value
    assert mode.custom_mode == (main << 16) | (sub << 24)
    assert FlightMode.from_custom_mode(mode.custom_mode) is mode
    hb = mavlink.MAVLink_heartbeat_message(29, 0, 1, mode.custom_mode, 4, 3)
    assert Telemetry({"HEARTBEAT": hb}, None).mode is mode


def test_px4_numbers_and_names() -> None:
    assert FlightMode.OFFBOARD.custom_mode == 6 << 16
    assert FlightMode.HOLD.value == (4, 3) and FlightMode.LAND.value == (4, 6)
    assert FlightMode.from_name("OffBoard") is FlightMode.OFFBOARD
    with pytest.raises(ValueError, match="'bogus'"):
        FlightMode.from_name("bogus")


def test_unknown_custom_mode_reads_as_none() -> None:
    hb = mavlink.MAVLink_heartbeat_message(29, 0, 1, 7 << 16, 4, 3)
    assert Telemetry({"HEARTBEAT": hb}, None).mode is None


# --------------------------------------------------------------------------- frames


@given(angles, st.floats(-1.5, 1.5), angles)
def test_euler123_enu_target_is_the_same_rotation_in_ned(phi: float, theta: float, psi: float) -> None:
    q_enu = euler123_to_quat(phi, theta, psi)
    q_ned = AttitudeTarget.from_euler123_enu(phi, theta, psi).q_ned_frd
    # A body vector given in FRD, rotated by q_ned, is the NED form of that vector in FLU
    # rotated by the paper's quaternion.
    v_flu = (0.3, -1.2, 2.0)
    expected = frames.enu_to_ned(rotate(q_enu, v_flu))
    got = rotate(q_ned, frames.flu_to_frd(v_flu))
    assert got == pytest.approx(expected, abs=1e-9)
    assert angle_between(frames.quat_ned_frd_to_enu_flu(q_ned), q_enu) == pytest.approx(0.0, abs=1e-6)


@given(finite, finite, finite)
def test_enu_position_helper(e: float, n: float, u: float) -> None:
    assert PositionTarget.from_enu((e, n, u)).position_m == (n, e, -u)


@given(angles)
def test_enu_heading_becomes_ned_heading(yaw_enu: float) -> None:
    yaw_ned = yaw_enu_to_ned(yaw_enu)
    # East (ENU 0) is NED +90°; north (ENU +90°) is NED 0.
    expected = math.atan2(math.sin(math.pi / 2 - yaw_enu), math.cos(math.pi / 2 - yaw_enu))
    assert math.cos(yaw_ned - expected) == pytest.approx(1.0, abs=1e-9)


def test_altitude_sign() -> None:
    # DESIGN.md: z = −20 in LOCAL_NED is 20 m up.
    assert PositionTarget.from_enu((0.0, 0.0, 20.0)).position_m == (0.0, 0.0, -20.0)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("udpin:127.0.0.1:14550", ("udpin", "127.0.0.1", 14550)),
        ("udpout:localhost:14540", ("udpout", "localhost", 14540)),
        ("udpin:127.0.0.1:0", ("udpin", "127.0.0.1", 0)),
    ],
)
def test_parse_connection(text: str, expected: tuple) -> None:
    assert parse_connection(text) == expected


@pytest.mark.parametrize("text", ["tcp:127.0.0.1:5760", "udpin:14550", "udpout:host:0", "udpin:h:99999", "x"])
def test_parse_connection_refuses(text: str) -> None:
    with pytest.raises(ValueError, match=r"udpin|port"):
        parse_connection(text)


# --------------------------------------------------------------------------- parameter values


def _wire(value: float) -> float:
    """What a float32 field reads back as."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


@given(st.floats(allow_nan=False, allow_infinity=False, width=32))
def test_real32_round_trip(value: float) -> None:
    wire = params.encode_value(value, mavlink.MAV_PARAM_TYPE_REAL32, bytewise=False)
    assert params.decode_value(_wire(wire), mavlink.MAV_PARAM_TYPE_REAL32, bytewise=False) == value


@given(
    st.integers(-(2**31), 2**31 - 1).filter(
        lambda v: not (-8388607 <= v <= -4194305) and not (2139095041 <= v <= 2143289343)
    )
)
def test_int32_bytewise_round_trip(value: int) -> None:
    wire = params.encode_value(value, mavlink.MAV_PARAM_TYPE_INT32, bytewise=True)
    assert params.decode_value(_wire(wire), mavlink.MAV_PARAM_TYPE_INT32, bytewise=True) == value


@given(st.integers(-(2**24), 2**24))
def test_int32_c_cast_round_trip(value: int) -> None:
    wire = params.encode_value(value, mavlink.MAV_PARAM_TYPE_INT32, bytewise=False)
    assert wire == float(value)
    assert params.decode_value(_wire(wire), mavlink.MAV_PARAM_TYPE_INT32, bytewise=False) == value


def test_bytewise_is_the_integer_bit_pattern() -> None:
    wire = params.encode_value(5, mavlink.MAV_PARAM_TYPE_INT32, bytewise=True)
    assert struct.pack("<f", wire) == struct.pack("<i", 5)
    assert (
        params.encode_value(200, mavlink.MAV_PARAM_TYPE_UINT8, bytewise=True)
        == struct.unpack("<f", bytes([200, 0, 0, 0]))[0]
    )


@pytest.mark.parametrize(
    ("value", "param_type", "bytewise", "match"),
    [
        (math.nan, mavlink.MAV_PARAM_TYPE_REAL32, False, "finite"),
        (1e39, mavlink.MAV_PARAM_TYPE_REAL32, False, "range"),
        (2.5, mavlink.MAV_PARAM_TYPE_INT32, False, "integer"),
        (2**31, mavlink.MAV_PARAM_TYPE_INT32, True, "range"),
        (300, mavlink.MAV_PARAM_TYPE_UINT8, False, "range"),
        (2**24 + 1, mavlink.MAV_PARAM_TYPE_INT32, False, "not exact"),
        (-5_000_000, mavlink.MAV_PARAM_TYPE_INT32, True, "bytewise"),
        (1, mavlink.MAV_PARAM_TYPE_REAL64, False, "unsupported"),
    ],
)
def test_unencodable_values_are_refused(value: float, param_type: int, bytewise: bool, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        params.encode_value(value, param_type, bytewise)


# --------------------------------------------------------------------------- paper mission logic


def test_paper_targets_follow_73_74_in_ned() -> None:
    """Expected values worked out by hand from (73)-(74), not through the frames code.

    t = 1 s: θ_d = 0, the body FLU is aligned with ENU: nose east, left north, up. In NED/FRD
    the nose (x) is east = NED (0, 1, 0), right (y) is south = (−1, 0, 0), down is down: a yaw
    of +90° about D, q = (cos 45°, 0, 0, sin 45°).
    t = 7 s: θ_d = (0, π/2, π/2): R = R_x(0) R_y(π/2) R_z(π/2) takes FLU x to north, y to up
    and z to east. In NED/FRD the nose is north (1, 0, 0), right is down (0, 0, 1) and down is
    west (0, −1, 0): a roll of +90° about N, q = (cos 45°, sin 45°, 0, 0).
    """
    h = math.sqrt(0.5)
    pos, att = paper_targets(1.0)
    assert pos.position_m == (0.0, 0.0, -20.0) and pos.type_mask == 3576
    assert angle_between(att.q_ned_frd, (h, 0.0, 0.0, h)) < 1e-12
    pos, att = paper_targets(7.0)
    # (73): (X, Y, Z) = (5t, 25 cos(t − 5), 20) ENU → NED (Y, X, −Z).
    assert pos.position_m == pytest.approx((25.0 * math.cos(2.0), 35.0, -20.0), abs=1e-12)
    assert angle_between(att.q_ned_frd, (h, h, 0.0, 0.0)) < 1e-12


def test_value_at_is_exact_or_interpolated_within_a_gap() -> None:
    samples = [(0, (0.0,)), (20_000, (2.0,)), (200_000, (9.0,))]
    assert value_at(samples, 20_000, _lerp) == (2.0,)
    assert value_at(samples, 5_000, _lerp) == pytest.approx((0.5,))
    assert value_at(samples, 100_000, _lerp) is None  # neighbours 180 ms apart: a gap
    assert value_at(samples, -1, _lerp) is None and value_at(samples, 300_000, _lerp) is None


def test_nlerp_takes_the_short_way_and_stays_unit() -> None:
    a = (1.0, 0.0, 0.0, 0.0)
    b = tuple(-x for x in euler123_to_quat(0.0, 0.0, 0.2))  # same attitude as +q
    mid = _nlerp(a, b, 0.5)
    assert math.fsum(x * x for x in mid) == pytest.approx(1.0)
    assert angle_between(mid, euler123_to_quat(0.0, 0.0, 0.1)) == pytest.approx(0.0, abs=1e-3)


def test_tracking_errors_and_stats() -> None:
    states = [(t * 20_000, (float(t), 0.0, 0.0)) for t in range(1000)]
    targets = [(t * 20_000, (float(t) + (1.0 if t >= 500 else 0.0), 0.0, 0.0)) for t in range(1000)]
    errors = tracking_errors(states, targets, math.dist, _lerp)
    stats = error_stats([(t / 1e6, e) for t, e in errors], after_s=10.0)
    assert stats["samples"] == 1000 and stats["max"] == 1.0
    assert stats["rms"] == pytest.approx(math.sqrt(0.5))
    assert stats["rms_after_10s"] == 1.0 and stats["max_after_10s"] == 1.0
    assert error_stats([(1.0, 0.5)], after_s=10.0)["rms_after_10s"] is None
