"""Offboard targets and their MAVLink type masks.

A :class:`PositionTarget` becomes a SET_POSITION_TARGET_LOCAL_NED and an
:class:`AttitudeTarget` a SET_ATTITUDE_TARGET. Both are in the MAVLink frames (NED / FRD);
the ``*_enu`` constructors take the paper's frames (ENU / FLU) and convert through
:mod:`fofro_core.frames`, the one conversion module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from fofro_core import frames
from fofro_core.quaternion import Quat, Vec3, euler123_to_quat, norm, quat_to_euler123
from fofro_fc.setpoints import QUATERNION_NORM_TOLERANCE

_POSITION_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
_VELOCITY_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
_ACCELERATION_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
_BODY_RATES_IGNORE = (
    mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD)


def _check_finite(name: str, values: tuple[float, ...]) -> None:
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name} must be finite, got {values}")


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """A heading in ENU (from east, counter-clockwise) → NED (from north, clockwise), rad.

    Computed through the quaternion conversion of :mod:`fofro_core.frames`, so this module
    holds no frame formula of its own; the result is wrapped to (-π, π].
    """
    q_ned = frames.quat_enu_flu_to_ned_frd(euler123_to_quat(0.0, 0.0, yaw_enu_rad))
    return quat_to_euler123(q_ned)[2]


@dataclass(frozen=True)
class PositionTarget:
    """A SET_POSITION_TARGET_LOCAL_NED: each field that is None is ignored via ``type_mask``.

    Units: position m, velocity m/s, acceleration m/s², yaw rad (from north, clockwise),
    yaw rate rad/s. In ``MAV_FRAME_LOCAL_NED`` the vectors are NED; in ``MAV_FRAME_BODY_FRD``
    they are FRD, relative to the vehicle. Position only lets the onboard prefilter make the
    velocity and acceleration; adding them makes them feed-forward. A yaw asks the vehicle
    for a level attitude with that heading; without one the attitude target is untouched.
    """

    position_m: Vec3 | None = None
    velocity_mps: Vec3 | None = None
    acceleration_mps2: Vec3 | None = None
    yaw_rad: float | None = None
    yaw_rate_radps: float | None = None
    frame: int = mavlink.MAV_FRAME_LOCAL_NED

    def __post_init__(self) -> None:
        if self.position_m is None and self.velocity_mps is None and self.acceleration_mps2 is None:
            raise ValueError("a position target needs a position, a velocity or an acceleration")
        if self.frame not in _FRAMES:
            raise ValueError(f"frame must be MAV_FRAME_LOCAL_NED or MAV_FRAME_BODY_FRD, got {self.frame}")
        for name in ("position_m", "velocity_mps", "acceleration_mps2"):
            vector = getattr(self, name)
            if vector is not None:
                if len(vector) != 3:
                    raise ValueError(f"{name} must have 3 components, got {vector}")
                _check_finite(name, tuple(vector))
        for name in ("yaw_rad", "yaw_rate_radps"):
            value = getattr(self, name)
            if value is not None:
                _check_finite(name, (value,))

    @classmethod
    def from_enu(cls, position_enu_m: Vec3, yaw_enu_rad: float | None = None) -> PositionTarget:
        """A LOCAL_NED position target from an ENU position (m) and optional ENU heading (rad)."""
        return cls(
            position_m=frames.enu_to_ned(position_enu_m),
            yaw_rad=None if yaw_enu_rad is None else yaw_enu_to_ned(yaw_enu_rad),
        )

    @property
    def type_mask(self) -> int:
        """The MAVLink ``type_mask``: a set bit means "ignore this field"."""
        mask = 0
        if self.position_m is None:
            mask |= _POSITION_IGNORE
        if self.velocity_mps is None:
            mask |= _VELOCITY_IGNORE
        if self.acceleration_mps2 is None:
            mask |= _ACCELERATION_IGNORE
        if self.yaw_rad is None:
            mask |= mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        if self.yaw_rate_radps is None:
            mask |= mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        return mask

    def message(
        self, time_boot_ms: int, target_system: int, target_component: int
    ) -> mavlink.MAVLink_set_position_target_local_ned_message:
        """The message; ignored fields are sent as 0 (a receiver must not read them)."""
        x, y, z = self.position_m or (0.0, 0.0, 0.0)
        vx, vy, vz = self.velocity_mps or (0.0, 0.0, 0.0)
        ax, ay, az = self.acceleration_mps2 or (0.0, 0.0, 0.0)
        return mavlink.MAVLink_set_position_target_local_ned_message(
            time_boot_ms,
            target_system,
            target_component,
            self.frame,
            self.type_mask,
            x,
            y,
            z,
            vx,
            vy,
            vz,
            ax,
            ay,
            az,
            self.yaw_rad or 0.0,
            self.yaw_rate_radps or 0.0,
        )


@dataclass(frozen=True)
class AttitudeTarget:
    """A SET_ATTITUDE_TARGET: quaternion body FRD → NED (scalar first), optional FRD body rates
    (rad/s) as feed-forward. Thrust is always marked ignored: the vehicle makes its own force
    from the position target, and a full-orientation vehicle has no single thrust axis.
    """

    q_ned_frd: Quat
    body_rates_frd_radps: Vec3 | None = None

    def __post_init__(self) -> None:
        if len(self.q_ned_frd) != 4:
            raise ValueError(f"quaternion must have 4 components, got {self.q_ned_frd}")
        _check_finite("quaternion", tuple(self.q_ned_frd))
        # Refuse here what the vehicle would refuse (DESIGN.md: norm off by more than 1 %).
        if abs(norm(self.q_ned_frd) - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise ValueError(f"quaternion must be unit (norm {norm(self.q_ned_frd):.4f}): {self.q_ned_frd}")
        if self.body_rates_frd_radps is not None:
            if len(self.body_rates_frd_radps) != 3:
                raise ValueError(f"body rates must have 3 components, got {self.body_rates_frd_radps}")
            _check_finite("body rates", tuple(self.body_rates_frd_radps))

    @classmethod
    def from_enu_flu(cls, q_enu_flu: Quat) -> AttitudeTarget:
        """From the paper's quaternion body FLU → ENU."""
        return cls(frames.quat_enu_flu_to_ned_frd(q_enu_flu))

    @classmethod
    def from_euler123_enu(cls, phi_rad: float, theta_rad: float, psi_rad: float) -> AttitudeTarget:
        """From the paper's Euler 1-2-3 angles (φ, θ, ψ) of body FLU in ENU, eq. (63), rad."""
        return cls.from_enu_flu(euler123_to_quat(phi_rad, theta_rad, psi_rad))

    @property
    def type_mask(self) -> int:
        """The MAVLink ``type_mask``: attitude used, thrust ignored, rates used if given."""
        mask = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
        if self.body_rates_frd_radps is None:
            mask |= _BODY_RATES_IGNORE
        return mask

    def message(
        self, time_boot_ms: int, target_system: int, target_component: int
    ) -> mavlink.MAVLink_set_attitude_target_message:
        rates = self.body_rates_frd_radps or (0.0, 0.0, 0.0)
        return mavlink.MAVLink_set_attitude_target_message(
            time_boot_ms,
            target_system,
            target_component,
            self.type_mask,
            list(self.q_ned_frd),
            rates[0],
            rates[1],
            rates[2],
            0.0,
        )


Target = PositionTarget | AttitudeTarget
