"""Validation of ground-station targets: SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET.

A field counts only where ``type_mask`` says it is used (MAVLink POSITION_TARGET_TYPEMASK and
ATTITUDE_TARGET_TYPEMASK). A used field that is NaN or Inf, a quaternion whose norm is off by
more than 1 %, an out-of-range value or an unsupported combination refuses the whole message
with a :class:`TargetError` that names the offending field (DESIGN.md, "Targets").

Accepted targets are converted once, here, from NED/FRD to the controller's ENU/FLU through
:mod:`fofro_core.frames`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeAlias

from pymavlink.dialects.v20 import common as mavlink

from fofro_core import frames
from fofro_core.quaternion import Quat, Vec3, normalized, rotate
from fofro_core.state import X, Y, Z, attitude

# POSITION_TARGET_TYPEMASK
_X, _Y, _Z = 1, 2, 4
_VX, _VY, _VZ = 8, 16, 32
_AX, _AY, _AZ = 64, 128, 256
_FORCE_SET = 512
_YAW_IGNORE = 1024
_YAW_RATE_IGNORE = 2048
# ATTITUDE_TARGET_TYPEMASK
_ROLL_RATE_IGNORE, _PITCH_RATE_IGNORE, _YAW_RATE_IGNORE_ATT = 1, 2, 4
_ATTITUDE_IGNORE = 128

Message: TypeAlias = mavlink.MAVLink_message

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
QUATERNION_NORM_TOLERANCE = 0.01


class TargetError(ValueError):
    """A refused target; the message says which field and why."""


@dataclass(frozen=True)
class Limits:
    """Target limits: the TGT_* parameters, and the ground once the vehicle knows it.

    ``rest_height_m`` is the centre-of-mass height (ENU Z, m) at which the vehicle last rested
    on the ground, None while no ground is known. A position target more than
    ``ground_depth_m`` below it is below the ground, and refused (docs/interfaces.md,
    "Targets").
    """

    max_distance_m: float
    max_speed_mps: float
    max_accel_mps2: float
    max_rate_radps: float
    rest_height_m: float | None = None
    ground_depth_m: float = 0.0


@dataclass(frozen=True)
class PositionSetpoint:
    """An accepted SET_POSITION_TARGET_LOCAL_NED in the controller's frames.

    ``pos_enu_m`` is None for a velocity-only target; ``vel_enu_mps`` is None for a
    position-only one; ``q_level`` is the level attitude with the requested yaw, if any.
    """

    pos_enu_m: Vec3 | None
    vel_enu_mps: Vec3 | None
    acc_enu_mps2: Vec3 | None
    q_level: Quat | None


@dataclass(frozen=True)
class AttitudeSetpoint:
    """An accepted SET_ATTITUDE_TARGET: ``q`` body → ENU, rates body FLU (rad/s) or None."""

    q: Quat | None
    omega_flu_radps: Vec3 | None


def _group(mask: int, bits: tuple[int, int, int], name: str) -> bool:
    used = [not mask & b for b in bits]
    if any(used) and not all(used):
        raise TargetError(f"type_mask 0x{mask:04x}: {name} must be used on all three axes or none")
    return all(used)


def _finite(names: Sequence[str], values: Sequence[float]) -> Vec3:
    for n, v in zip(names, values):
        if not math.isfinite(v):
            raise TargetError(f"{n} = {v} is not finite")
    return (float(values[0]), float(values[1]), float(values[2]))


def _bounded(name: str, v: Vec3, limit: float, unit: str) -> Vec3:
    size = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if size > limit:
        raise TargetError(f"{name} magnitude {size:.4g} {unit} exceeds the limit {limit:g} {unit}")
    return v


def below_ground(up_m: float, rest_height_m: float | None, ground_depth_m: float) -> str | None:
    """Why a position at height ``up_m`` (ENU Z, m) is below the ground, or None if it is not
    (or no ground is known); see :class:`Limits`. Named in NED, the frame of the messages."""
    if rest_height_m is None or up_m >= rest_height_m - ground_depth_m:
        return None
    return (
        f"position z = {-up_m:.4g} m (NED) is below the ground: the vehicle rested at "
        f"z = {-rest_height_m:.3g} m, and no target may be more than {ground_depth_m:.3g} m "
        "(L1 + L2) lower"
    )


def _above_ground(p: Vec3, limits: Limits) -> Vec3:
    # A BODY_FRD target is checked as its absolute position.
    why = below_ground(p[2], limits.rest_height_m, limits.ground_depth_m)
    if why is not None:
        raise TargetError(why)
    return p


def position_target(msg: Message, state: Sequence[float], limits: Limits) -> PositionSetpoint:
    """Validate a SET_POSITION_TARGET_LOCAL_NED against the current state (:mod:`fofro_core.state`).

    LOCAL_NED positions are absolute; BODY_FRD ones are offsets from the vehicle along its
    body axes, and BODY_FRD velocities and accelerations are along the body axes.
    """
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    if frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD):
        raise TargetError(f"coordinate_frame {frame} is not supported (use LOCAL_NED=1 or BODY_FRD=12)")
    if mask & _FORCE_SET:
        raise TargetError(f"type_mask 0x{mask:04x}: force setpoints are not supported")
    use_pos = _group(mask, (_X, _Y, _Z), "position")
    use_vel = _group(mask, (_VX, _VY, _VZ), "velocity")
    use_acc = _group(mask, (_AX, _AY, _AZ), "acceleration")
    if not use_pos and not use_vel:
        raise TargetError(f"type_mask 0x{mask:04x}: neither position nor velocity is used")
    if use_acc and not use_vel:
        raise TargetError(f"type_mask 0x{mask:04x}: acceleration needs velocity as well")
    if not mask & _YAW_RATE_IGNORE:
        raise TargetError(f"type_mask 0x{mask:04x}: yaw_rate targets are not supported; set bit 2048")
    q = attitude(state)
    in_body = frame == MAV_FRAME_BODY_FRD

    def to_enu(v_mavlink: Vec3) -> Vec3:
        return rotate(q, frames.frd_to_flu(v_mavlink)) if in_body else frames.ned_to_enu(v_mavlink)

    pos = vel = acc = None
    if use_pos:
        p = to_enu(_finite(("x", "y", "z"), (msg.x, msg.y, msg.z)))
        if in_body:
            p = (state[X] + p[0], state[Y] + p[1], state[Z] + p[2])
        pos = _above_ground(_bounded("position", p, limits.max_distance_m, "m"), limits)
    if use_vel:
        v = _finite(("vx", "vy", "vz"), (msg.vx, msg.vy, msg.vz))
        vel = _bounded("velocity", to_enu(v), limits.max_speed_mps, "m/s")
    if use_acc:
        a = _finite(("afx", "afy", "afz"), (msg.afx, msg.afy, msg.afz))
        acc = _bounded("acceleration", to_enu(a), limits.max_accel_mps2, "m/s^2")
    q_level = None
    if not mask & _YAW_IGNORE:
        yaw = float(msg.yaw)
        if not math.isfinite(yaw):
            raise TargetError(f"yaw = {yaw} is not finite")
        if in_body:
            raise TargetError("yaw in BODY_FRD is not supported; send it in LOCAL_NED")
        q_level = frames.level_attitude_with_yaw(yaw)
    return PositionSetpoint(pos, vel, acc, q_level)


def attitude_target(msg: Message, limits: Limits) -> AttitudeSetpoint:
    """Validate a SET_ATTITUDE_TARGET (quaternion body FRD → NED, rates FRD).

    ``thrust`` and ``thrust_body`` are ignored: on a fully actuated vehicle the body force
    comes from the position loop (58), which holds the position while the attitude changes;
    a separate thrust command would fight it.
    """
    mask = int(msg.type_mask)
    use_att = not mask & _ATTITUDE_IGNORE
    use_rates = _group(mask, (_ROLL_RATE_IGNORE, _PITCH_RATE_IGNORE, _YAW_RATE_IGNORE_ATT), "body rates")
    if not use_att and not use_rates:
        raise TargetError(f"type_mask 0x{mask:04x}: neither attitude nor body rates are used")
    q = None
    if use_att:
        raw = (float(msg.q[0]), float(msg.q[1]), float(msg.q[2]), float(msg.q[3]))
        for i, v in enumerate(raw):
            if not math.isfinite(v):
                raise TargetError(f"q[{i}] = {v} is not finite")
        n = math.sqrt(sum(v * v for v in raw))
        if abs(n - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise TargetError(f"quaternion norm {n:.4g} is not 1 (±{QUATERNION_NORM_TOLERANCE:.0%})")
        q = frames.quat_ned_frd_to_enu_flu(normalized(raw))
    rates = None
    if use_rates:
        r = _finite(
            ("body_roll_rate", "body_pitch_rate", "body_yaw_rate"),
            (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
        )
        rates = _bounded("body rate", frames.frd_to_flu(r), limits.max_rate_radps, "rad/s")
    return AttitudeSetpoint(q, rates)
