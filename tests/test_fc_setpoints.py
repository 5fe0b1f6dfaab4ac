"""Target validation (fofro_fc.setpoints): type_mask semantics, NaN/Inf, quaternion norms,
limits and NED/FRD → ENU/FLU conversion, with real pymavlink message objects."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from fofro_core import frames
from fofro_core.frames import level_attitude_with_yaw
from fofro_core.quaternion import angle_between, axis_angle, normalized, rotate
from fofro_fc.setpoints import Limits, TargetError, attitude_target, position_target

LIMITS = Limits(max_distance_m=100.0, max_speed_mps=10.0, max_accel_mps2=20.0, max_rate_radps=5.0)
NAN = float("nan")
INF = float("inf")

# POSITION_TARGET_TYPEMASK combinations (MAVLink common.xml)
POS, VEL, ACC = 0x007, 0x038, 0x1C0  # X|Y|Z, VX|VY|VZ, AX|AY|AZ _IGNORE bits
YAW = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
YAW_RATE = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
FORCE = M.POSITION_TARGET_TYPEMASK_FORCE_SET
ALL_IGNORED = POS | VEL | ACC | YAW | YAW_RATE
POSITION_ONLY = VEL | ACC | YAW | YAW_RATE  # 0x0DF8
POS_VEL = ACC | YAW | YAW_RATE
POS_VEL_ACC = YAW | YAW_RATE
VELOCITY_ONLY = POS | ACC | YAW | YAW_RATE
RATE_IGNORE = 0x07  # ATTITUDE_TARGET_TYPEMASK_BODY_{ROLL,PITCH,YAW}_RATE_IGNORE
YAW_RATE_ONLY_IGNORED = M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
ATT_IGNORE = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE

REST = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]


def sp(
    mask,
    pos=(0.0, 0.0, 0.0),
    vel=(0.0, 0.0, 0.0),
    acc=(0.0, 0.0, 0.0),
    yaw=0.0,
    yaw_rate=0.0,
    frame=M.MAV_FRAME_LOCAL_NED,
):
    return M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, *pos, *vel, *acc, yaw, yaw_rate
    )


def att(q, mask=RATE_IGNORE, rates=(0.0, 0.0, 0.0), thrust=0.5):
    return M.MAVLink_set_attitude_target_message(0, 1, 1, mask, list(q), *rates, thrust)


def state_at(pos_enu, q_enu_flu):
    s = list(REST)
    s[0:3] = pos_enu
    s[6:10] = q_enu_flu
    return s


def close(a, b, tol=1e-12):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert abs(x - y) <= tol, (a, b)


def test_mask_constants_match_the_mavlink_spec():
    x = M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
    assert x | M.POSITION_TARGET_TYPEMASK_Z_IGNORE == POS
    assert VEL == (
        M.POSITION_TARGET_TYPEMASK_VX_IGNORE
        | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
        | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    )
    assert ACC == (
        M.POSITION_TARGET_TYPEMASK_AX_IGNORE
        | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
        | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    )
    assert RATE_IGNORE == (
        M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
        | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        | YAW_RATE_ONLY_IGNORED
    )
    assert POSITION_ONLY == 0x0DF8


# -- SET_POSITION_TARGET_LOCAL_NED ----------------------------------------------------------


def test_gcs_z_minus_20_in_local_ned_is_20_m_altitude():
    t = position_target(sp(POSITION_ONLY, pos=(3.0, 4.0, -20.0)), REST, LIMITS)
    # N = Y, E = X, D = -Z
    close(t.pos_enu_m, (4.0, 3.0, 20.0))
    assert t.vel_enu_mps is None and t.acc_enu_mps2 is None and t.q_level is None


def test_position_only_ignores_garbage_in_ignored_fields():
    msg = sp(
        POSITION_ONLY, pos=(1.0, 2.0, -3.0), vel=(NAN, INF, -INF), acc=(NAN, NAN, NAN), yaw=NAN, yaw_rate=NAN
    )
    t = position_target(msg, REST, LIMITS)
    close(t.pos_enu_m, (2.0, 1.0, 3.0))
    assert t.vel_enu_mps is None and t.acc_enu_mps2 is None and t.q_level is None


def test_position_and_velocity():
    t = position_target(sp(POS_VEL, pos=(1.0, 2.0, -3.0), vel=(0.5, -1.5, 2.0), acc=(NAN,) * 3), REST, LIMITS)
    close(t.pos_enu_m, (2.0, 1.0, 3.0))
    close(t.vel_enu_mps, (-1.5, 0.5, -2.0))
    assert t.acc_enu_mps2 is None


def test_position_velocity_acceleration():
    t = position_target(
        sp(POS_VEL_ACC, pos=(1.0, 2.0, -3.0), vel=(0.5, -1.5, 2.0), acc=(1.0, 2.0, 3.0)), REST, LIMITS
    )
    close(t.acc_enu_mps2, (2.0, 1.0, -3.0))
    close(t.vel_enu_mps, (-1.5, 0.5, -2.0))


def test_velocity_only():
    t = position_target(sp(VELOCITY_ONLY, pos=(NAN,) * 3, vel=(1.0, 0.0, -0.5)), REST, LIMITS)
    assert t.pos_enu_m is None
    close(t.vel_enu_mps, (0.0, 1.0, 0.5))


@pytest.mark.parametrize(
    "yaw_ned,nose_enu",
    [
        (0.0, (0.0, 1.0, 0.0)),  # north
        (math.pi / 2, (1.0, 0.0, 0.0)),  # east
        (math.pi, (0.0, -1.0, 0.0)),  # south
        (-math.pi / 2, (-1.0, 0.0, 0.0)),  # west
    ],
)
def test_yaw_used_gives_level_attitude_with_that_heading(yaw_ned, nose_enu):
    t = position_target(sp(POSITION_ONLY & ~YAW, pos=(0.0, 0.0, -1.0), yaw=yaw_ned), REST, LIMITS)
    q = t.q_level
    assert q is not None
    assert abs(math.sqrt(sum(c * c for c in q)) - 1.0) < 1e-12
    close(rotate(q, (1.0, 0.0, 0.0)), nose_enu, 1e-12)
    close(rotate(q, (0.0, 0.0, 1.0)), (0.0, 0.0, 1.0), 1e-12)  # level: body up is ENU up


@given(st.floats(-10.0, 10.0))
@settings(max_examples=50, deadline=None)
def test_level_attitude_with_yaw_property(yaw):
    q = level_attitude_with_yaw(yaw)
    nose = rotate(q, (1.0, 0.0, 0.0))
    # heading clockwise from north: east = sin(yaw), north = cos(yaw)
    close(nose, (math.sin(yaw), math.cos(yaw), 0.0), 1e-9)
    close(rotate(q, (0.0, 0.0, 1.0)), (0.0, 0.0, 1.0), 1e-9)


def test_body_frd_position_is_offset_along_body_axes():
    # Vehicle at ENU (10, 20, 5), nose pointing east (identity FLU → ENU), level.
    q = (1.0, 0.0, 0.0, 0.0)
    state = state_at((10.0, 20.0, 5.0), q)
    # 2 m forward, 1 m right, 3 m down in FRD
    t = position_target(sp(POSITION_ONLY, pos=(2.0, 1.0, 3.0), frame=M.MAV_FRAME_BODY_FRD), state, LIMITS)
    close(t.pos_enu_m, (12.0, 19.0, 2.0))
    # The same vehicle yawed to face north (+90° about ENU z): forward = north.
    q_north = axis_angle((0.0, 0.0, 1.0), math.pi / 2)
    t = position_target(
        sp(POSITION_ONLY, pos=(2.0, 1.0, 3.0), frame=M.MAV_FRAME_BODY_FRD),
        state_at((10.0, 20.0, 5.0), q_north),
        LIMITS,
    )
    close(t.pos_enu_m, (11.0, 22.0, 2.0), 1e-12)


def test_body_frd_velocity_is_along_body_axes_not_offset():
    q_north = axis_angle((0.0, 0.0, 1.0), math.pi / 2)
    state = state_at((10.0, 20.0, 5.0), q_north)
    t = position_target(sp(VELOCITY_ONLY, vel=(1.0, 0.0, 0.0), frame=M.MAV_FRAME_BODY_FRD), state, LIMITS)
    close(t.vel_enu_mps, (0.0, 1.0, 0.0), 1e-12)


@given(
    st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: sum(c * c for c in q) > 0.01),
    st.tuples(*[st.floats(-20, 20, allow_nan=False)] * 3),
    st.tuples(*[st.floats(-20, 20, allow_nan=False)] * 3),
)
@settings(max_examples=100, deadline=None)
def test_body_frd_offset_property(q_raw, pos_enu, offset_frd):
    """The BODY_FRD target, expressed back in the body frame, is the offset sent."""
    q = normalized(q_raw)
    state = state_at(pos_enu, q)
    t = position_target(sp(POSITION_ONLY, pos=offset_frd, frame=M.MAV_FRAME_BODY_FRD), state, LIMITS)
    d_enu = tuple(t.pos_enu_m[i] - pos_enu[i] for i in range(3))
    # body FLU = C(Q)^T d_enu ; FRD = (x, -y, -z)
    conj = (q[0], -q[1], -q[2], -q[3])
    close(frames.flu_to_frd(rotate(conj, d_enu)), offset_frd, 1e-9)


@pytest.mark.parametrize("field,index", [("x", 0), ("y", 1), ("z", 2)])
@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_used_non_finite_position_refused_naming_field(field, index, bad):
    pos = [1.0, 2.0, -3.0]
    pos[index] = bad
    with pytest.raises(TargetError, match=rf"\b{field}\b"):
        position_target(sp(POSITION_ONLY, pos=pos), REST, LIMITS)


@pytest.mark.parametrize("field,index", [("vx", 0), ("vy", 1), ("vz", 2)])
def test_used_non_finite_velocity_refused_naming_field(field, index):
    vel = [0.1, 0.2, 0.3]
    vel[index] = NAN
    with pytest.raises(TargetError, match=field):
        position_target(sp(POS_VEL, pos=(0.0, 0.0, -1.0), vel=vel), REST, LIMITS)


@pytest.mark.parametrize("field,index", [("afx", 0), ("afy", 1), ("afz", 2)])
def test_used_non_finite_acceleration_refused_naming_field(field, index):
    acc = [0.1, 0.2, 0.3]
    acc[index] = INF
    with pytest.raises(TargetError, match=field):
        position_target(sp(POS_VEL_ACC, pos=(0.0, 0.0, -1.0), acc=acc), REST, LIMITS)


def test_used_nan_yaw_refused_but_ignored_nan_yaw_fine():
    with pytest.raises(TargetError, match="yaw"):
        position_target(sp(POSITION_ONLY & ~YAW, yaw=NAN), REST, LIMITS)
    assert position_target(sp(POSITION_ONLY, yaw=NAN), REST, LIMITS).q_level is None


def test_nan_in_position_fine_when_velocity_only():
    t = position_target(sp(VELOCITY_ONLY, pos=(NAN, INF, NAN), vel=(1.0, 1.0, 1.0)), REST, LIMITS)
    assert t.pos_enu_m is None


@pytest.mark.parametrize(
    "mask,pos,vel,acc,what",
    [
        (POSITION_ONLY, (100.1, 0.0, 0.0), (0, 0, 0), (0, 0, 0), "position"),
        (POSITION_ONLY, (60.0, 60.0, -60.0), (0, 0, 0), (0, 0, 0), "position"),
        (VELOCITY_ONLY, (0, 0, 0), (8.0, 0.0, -6.1), (0, 0, 0), "velocity"),
        (POS_VEL_ACC, (0, 0, 0), (0, 0, 0), (0.0, 20.5, 0.0), "acceleration"),
    ],
)
def test_out_of_range_refused(mask, pos, vel, acc, what):
    with pytest.raises(TargetError, match=what):
        position_target(sp(mask, pos=pos, vel=vel, acc=acc), REST, LIMITS)


def test_limits_are_inclusive_magnitudes():
    # |(60, 80, 0)| = 100 exactly: at the limit is accepted
    t = position_target(sp(POSITION_ONLY, pos=(60.0, 80.0, 0.0)), REST, LIMITS)
    close(t.pos_enu_m, (80.0, 60.0, 0.0))
    t = position_target(sp(VELOCITY_ONLY, vel=(6.0, 8.0, 0.0)), REST, LIMITS)
    close(t.vel_enu_mps, (8.0, 6.0, 0.0))


def test_body_frd_distance_limit_applies_to_resulting_position():
    state = state_at((95.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    with pytest.raises(TargetError, match="position"):
        position_target(sp(POSITION_ONLY, pos=(10.0, 0.0, 0.0), frame=M.MAV_FRAME_BODY_FRD), state, LIMITS)


@pytest.mark.parametrize(
    "frame",
    [M.MAV_FRAME_GLOBAL, M.MAV_FRAME_LOCAL_ENU, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, 99],
)
def test_unsupported_frames_refused(frame):
    with pytest.raises(TargetError, match="coordinate_frame"):
        position_target(sp(POSITION_ONLY, frame=frame), REST, LIMITS)


@pytest.mark.parametrize(
    "mask,pattern",
    [
        (ALL_IGNORED, "neither"),
        (POSITION_ONLY | M.POSITION_TARGET_TYPEMASK_Z_IGNORE, "position must be used on all three"),
        (VELOCITY_ONLY | M.POSITION_TARGET_TYPEMASK_VX_IGNORE, "velocity must be used on all three"),
        (POSITION_ONLY & ~M.POSITION_TARGET_TYPEMASK_AX_IGNORE, "acceleration must be used"),
        (POS | VEL | YAW | YAW_RATE, "neither"),  # acceleration only: also neither pos nor vel
        (POSITION_ONLY & ~ACC, "acceleration needs velocity"),
        (POSITION_ONLY & ~YAW_RATE, "yaw_rate"),
        (POSITION_ONLY | FORCE, "force"),
    ],
)
def test_unsupported_combinations_refused_with_message(mask, pattern):
    with pytest.raises(TargetError, match=pattern):
        position_target(sp(mask, pos=(1.0, 1.0, -1.0)), REST, LIMITS)


def test_yaw_in_body_frd_refused():
    with pytest.raises(TargetError, match="BODY_FRD"):
        position_target(sp(POSITION_ONLY & ~YAW, yaw=0.3, frame=M.MAV_FRAME_BODY_FRD), REST, LIMITS)


# -- SET_ATTITUDE_TARGET --------------------------------------------------------------------


def test_attitude_identity_ned_frd_is_nose_north_in_enu():
    t = attitude_target(att((1.0, 0.0, 0.0, 0.0)), LIMITS)
    close(rotate(t.q, (1.0, 0.0, 0.0)), (0.0, 1.0, 0.0), 1e-12)
    close(rotate(t.q, (0.0, 0.0, 1.0)), (0.0, 0.0, 1.0), 1e-12)
    assert t.omega_flu_radps is None


def test_attitude_matches_frame_conversion_and_is_independent_of_thrust():
    q_ned = normalized((0.9, 0.1, -0.3, 0.2))
    a = attitude_target(att(q_ned, thrust=0.0), LIMITS)
    b = attitude_target(att(q_ned, thrust=1.0), LIMITS)
    close(a.q, frames.quat_ned_frd_to_enu_flu(q_ned), 1e-7)  # float32 on the wire
    close(a.q, b.q, 0.0)


@pytest.mark.parametrize("scale", [0.991, 0.995, 1.0, 1.005, 1.0099])
def test_quaternion_norm_within_one_percent_accepted_and_normalised(scale):
    q_unit = normalized((0.5, 0.5, -0.5, 0.5))
    t = attitude_target(att([c * scale for c in q_unit]), LIMITS)
    assert abs(math.sqrt(sum(c * c for c in t.q)) - 1.0) < 1e-12
    close(t.q, frames.quat_ned_frd_to_enu_flu(q_unit), 1e-6)


@pytest.mark.parametrize("scale", [0.0, 0.5, 0.985, 1.0105, 1.02, 2.0])
def test_quaternion_norm_off_by_more_than_one_percent_refused(scale):
    with pytest.raises(TargetError, match="norm"):
        attitude_target(att([c * scale for c in (0.5, 0.5, -0.5, 0.5)]), LIMITS)


def test_zero_quaternion_refused():
    with pytest.raises(TargetError):
        attitude_target(att((0.0, 0.0, 0.0, 0.0)), LIMITS)


@pytest.mark.parametrize("i", range(4))
def test_non_finite_quaternion_component_refused_naming_it(i):
    q = [1.0, 0.0, 0.0, 0.0]
    q[i] = NAN
    with pytest.raises(TargetError, match=rf"q\[{i}\]"):
        attitude_target(att(q), LIMITS)


def test_ignored_attitude_with_nan_quaternion_and_rates_used():
    t = attitude_target(att((NAN, NAN, 0.0, 0.0), mask=ATT_IGNORE, rates=(0.1, 0.2, 0.3)), LIMITS)
    assert t.q is None
    close(t.omega_flu_radps, (0.1, -0.2, -0.3), 1e-7)  # FRD → FLU


def test_ignored_rates_may_be_nan():
    t = attitude_target(att((1.0, 0.0, 0.0, 0.0), rates=(NAN, INF, NAN)), LIMITS)
    assert t.omega_flu_radps is None


@pytest.mark.parametrize("name,index", [("body_roll_rate", 0), ("body_pitch_rate", 1), ("body_yaw_rate", 2)])
def test_used_non_finite_rate_refused_naming_field(name, index):
    rates = [0.0, 0.0, 0.0]
    rates[index] = NAN
    with pytest.raises(TargetError, match=name):
        attitude_target(att((1.0, 0.0, 0.0, 0.0), mask=0, rates=rates), LIMITS)


def test_rate_limit():
    with pytest.raises(TargetError, match="body rate"):
        attitude_target(att((1.0, 0.0, 0.0, 0.0), mask=0, rates=(3.0, 4.0, 0.1)), LIMITS)
    t = attitude_target(att((1.0, 0.0, 0.0, 0.0), mask=0, rates=(3.0, 4.0, 0.0)), LIMITS)
    close(t.omega_flu_radps, (3.0, -4.0, 0.0))


def test_partial_rates_and_nothing_used_refused():
    with pytest.raises(TargetError, match="body rates must be used on all three"):
        attitude_target(att((1.0, 0.0, 0.0, 0.0), mask=YAW_RATE_ONLY_IGNORED), LIMITS)
    with pytest.raises(TargetError, match="neither"):
        attitude_target(att((1.0, 0.0, 0.0, 0.0), mask=ATT_IGNORE | RATE_IGNORE), LIMITS)


@given(st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: sum(c * c for c in q) > 0.01))
@settings(max_examples=100, deadline=None)
def test_attitude_conversion_property(q_raw):
    """Body FRD axes mapped through the accepted ENU/FLU quaternion equal the NED/FRD
    quaternion's axes mapped to ENU."""
    q_ned = normalized(q_raw)
    t = attitude_target(att(q_ned), LIMITS)
    # Sign-insensitive: angle to the conversion is ~0 (float32 round-off on the wire)
    assert angle_between(t.q, frames.quat_ned_frd_to_enu_flu(q_ned)) < 1e-5
    for v_frd in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)):
        expected = frames.ned_to_enu(rotate(q_ned, v_frd))
        close(rotate(t.q, frames.frd_to_flu(v_frd)), expected, 1e-5)


def test_yaw_then_attitude_level_quaternion_agrees_with_attitude_target():
    """A yaw-only level target equals the SET_ATTITUDE_TARGET of the same heading."""
    yaw = 0.7
    q_ned = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    a = attitude_target(att(q_ned), LIMITS).q
    b = position_target(sp(POSITION_ONLY & ~YAW, yaw=yaw), REST, LIMITS).q_level
    assert angle_between(a, b) < 1e-6


# -- the ground (issue 12) -------------------------------------------------------------------------

GROUNDED = Limits(100.0, 10.0, 20.0, 5.0, rest_height_m=0.2, ground_depth_m=0.5)


@pytest.mark.parametrize(
    ("z_ned", "frame", "refused"),
    [
        (5.0, M.MAV_FRAME_LOCAL_NED, True),  # `fofro gcs goto 0 0 5`: 5 m below the ground
        (0.31, M.MAV_FRAME_LOCAL_NED, True),  # just past the 0.5 m allowed below the rest height
        (0.29, M.MAV_FRAME_LOCAL_NED, False),
        (0.0, M.MAV_FRAME_LOCAL_NED, False),  # the origin, on the ground: allowed
        (-5.0, M.MAV_FRAME_LOCAL_NED, False),
        (5.0, M.MAV_FRAME_BODY_FRD, True),  # 5 m down from a vehicle resting level at 0.2 m
        (0.4, M.MAV_FRAME_BODY_FRD, False),
    ],
)
def test_targets_below_the_ground_are_refused_naming_the_value(z_ned, frame, refused):
    resting = state_at((0.0, 0.0, 0.2), (1.0, 0.0, 0.0, 0.0))
    msg = sp(POSITION_ONLY, pos=(0.0, 0.0, z_ned), frame=frame)
    if refused:
        absolute = z_ned - 0.2 if frame == M.MAV_FRAME_BODY_FRD else z_ned
        with pytest.raises(TargetError, match=rf"position z = {absolute:.4g} m \(NED\) is below the ground"):
            position_target(msg, resting, GROUNDED)
    else:
        assert position_target(msg, resting, GROUNDED).pos_enu_m is not None


def test_no_ground_known_no_ground_check():
    msg = sp(POSITION_ONLY, pos=(0.0, 0.0, 50.0))
    assert position_target(msg, REST, LIMITS).pos_enu_m == pytest.approx((0.0, 0.0, -50.0))


def test_a_velocity_target_is_not_a_position_below_the_ground():
    msg = sp(VELOCITY_ONLY, vel=(0.0, 0.0, 1.0))
    assert position_target(msg, REST, GROUNDED).vel_enu_mps == pytest.approx((0.0, 0.0, -1.0))
