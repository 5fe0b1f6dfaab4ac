"""Telemetry: which messages go to the ground stations, how often, and what they carry.

Rates are in vehicle time (DESIGN.md) and each can be changed with
MAV_CMD_SET_MESSAGE_INTERVAL. Every outgoing conversion to NED/FRD goes through
:mod:`fofro_core.frames`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from fofro_core import __version__, frames
from fofro_core.mavlink_ext import (
    MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR,
    MAVLINK_MSG_ID_CURRENT_MODE,
    MAVLINK_MSG_ID_PROTOCOL_VERSION,
    ProtocolVersion,
)
from fofro_core.quaternion import to_euler321
from fofro_core.state import position_enu_m, velocity_enu_mps
from fofro_fc.commander import Commander
from fofro_fc.control import ControlOutput
from fofro_fc.reference import Reference
from fofro_fc.standard_modes import MONITOR_INTERVAL_US, current_mode, monitor

M = mavlink

DEFAULT_INTERVALS_US: dict[int, int] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1_000_000,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1_000_000,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1_000_000,
    M.MAVLINK_MSG_ID_HOME_POSITION: 5_000_000,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 20_000,
    M.MAVLINK_MSG_ID_ATTITUDE: 20_000,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20_000,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 20_000,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 20_000,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 20_000,
    M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 20_000,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1_000_000,
    MAVLINK_MSG_ID_CURRENT_MODE: 1_000_000,
    MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR: MONITOR_INTERVAL_US,
}

CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)  # MAVLINK2 signing has no bit of its own; MISSION_FLOAT is not claimed: downloads are _INT only
# Messages the vehicle can say before its first state.
_STATELESS = frozenset({
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, M.MAVLINK_MSG_ID_SYS_STATUS,
    M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_MISSION_CURRENT,
    MAVLINK_MSG_ID_CURRENT_MODE, MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR, MAVLINK_MSG_ID_PROTOCOL_VERSION,
})  # fmt: skip


def _version_word() -> int:
    """PX4-style flight_sw_version: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_DEV."""
    parts = [int(p) for p in __version__.split(".")[:3] if p.isdigit()] + [0, 0, 0]
    return (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8)


@dataclass
class VehicleSnapshot:
    """What telemetry reports, refreshed by the onboard loop after each control step."""

    time_us: int = 0
    state: Sequence[float] | None = None
    reference: Reference | None = None
    output: ControlOutput | None = None
    counters: dict[str, int] = field(default_factory=dict)
    logging: bool | None = None  # None: no onboard logger; True: logging; False: the logger died
    drop_rate_comm: float = 0.0  # share of GCS-link frames lost (sequence gaps), last window


class TelemetryStreams:
    """Builds telemetry messages and decides when each is due (vehicle time)."""

    def __init__(
        self,
        commander: Commander,
        origin: tuple[float, float, float],
        prearm_ok: Callable[[], bool],
        motor_outputs_ok: Callable[[], bool] = lambda: True,
    ) -> None:
        self.commander = commander
        self.origin = origin
        self.prearm_ok = prearm_ok
        self.motor_outputs_ok = motor_outputs_ok
        self.intervals_us = dict(DEFAULT_INTERVALS_US)
        self._next_due_us = dict.fromkeys(self.intervals_us, 0)
        self._builders: dict[int, Callable[[VehicleSnapshot], object]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            M.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            M.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            M.MAVLINK_MSG_ID_ATTITUDE_TARGET: self.attitude_target,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self.position_target_local_ned,
            M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: self.actuator_output_status,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self.mission_current,
            MAVLINK_MSG_ID_CURRENT_MODE: self.current_mode,
            MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR: lambda snap: monitor(),
            MAVLINK_MSG_ID_PROTOCOL_VERSION: self.protocol_version,
        }
        # Cheapest test first in the hot path: the earliest due time of any stream.
        self._earliest_due_us: float = 0  # math.inf when nothing is streamed
        self._odometry_of: Sequence[float] | None = None
        self._odometry_cache: frames.Odometry | None = None

    def knows(self, msg_id: int) -> bool:
        return msg_id in self._builders

    def set_interval(self, msg_id: int, interval_us: int, now_us: int) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 stops, 0 restores the default."""
        if interval_us == 0:
            interval_us = DEFAULT_INTERVALS_US.get(msg_id, -1)
        if interval_us < 0:
            self.intervals_us.pop(msg_id, None)
            self._next_due_us.pop(msg_id, None)
        else:
            self.intervals_us[msg_id] = interval_us
            self._next_due_us[msg_id] = now_us
        self._earliest_due_us = min(self._next_due_us.values(), default=math.inf)

    def restart(self, now_us: int) -> None:
        """Vehicle time started again at ``now_us`` (a new simulator session): every stream is
        due now, instead of when the old timeline would have reached its next slot."""
        self._next_due_us = dict.fromkeys(self._next_due_us, now_us)
        self._earliest_due_us = now_us if self._next_due_us else math.inf

    def build(self, msg_id: int, snap: VehicleSnapshot) -> object | None:
        """One message now (REQUEST_MESSAGE), or None if the vehicle cannot say it yet."""
        if snap.state is None and msg_id not in _STATELESS:
            return None
        return self._builders[msg_id](snap)

    def due(self, snap: VehicleSnapshot) -> list[object]:
        """Messages due at ``snap.time_us``; a stream skips ahead rather than bursting."""
        now = snap.time_us
        if now < self._earliest_due_us:
            return []
        out = []
        for msg_id, due in self._next_due_us.items():
            if now >= due:
                interval = self.intervals_us[msg_id]
                self._next_due_us[msg_id] = due + interval if now < due + interval else now + interval
                msg = self.build(msg_id, snap)
                if msg is not None:
                    out.append(msg)
        self._earliest_due_us = min(self._next_due_us.values(), default=math.inf)
        return out

    # -- builders ------------------------------------------------------------------------

    def heartbeat(self, snap: VehicleSnapshot) -> object:
        c = self.commander
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if c.armed else 0)
        if c.failsafe is not None:
            status = M.MAV_STATE_CRITICAL
        else:
            status = M.MAV_STATE_ACTIVE if c.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_DODECAROTOR, M.MAV_AUTOPILOT_GENERIC, base, c.mode.custom_mode, status, 3
        )

    def sys_status(self, snap: VehicleSnapshot) -> object:
        """Present and enabled: pre-arm checks, motor outputs, the onboard logger when there is
        one (healthy while it writes). Motor outputs are unhealthy while a rotor has failed or
        the allocation is in sustained saturation (fofro_fc.actuator_monitor). drop_rate_comm:
        GCS-link sequence gaps; errors_comm: malformed frames; errors_count1: refused inputs;
        errors_count2: ignored ones; errors_count3: frames dropped by MAVLink signing."""
        logging = M.MAV_SYS_STATUS_LOGGING if snap.logging is not None else 0
        sensors = M.MAV_SYS_STATUS_PREARM_CHECK | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | logging
        health = (
            (M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS if self.motor_outputs_ok() else 0)
            | (M.MAV_SYS_STATUS_PREARM_CHECK if self.prearm_ok() else 0)
            | (logging if snap.logging else 0)
        )
        missions = self.commander.missions
        if missions is not None and missions.fence:
            # The geofence is a "sensor" as in PX4: present and enabled, unhealthy while breached.
            sensors |= M.MAV_SYS_STATUS_GEOFENCE
            health |= M.MAV_SYS_STATUS_GEOFENCE if self.commander.fence_breach is None else 0
        errors = snap.counters
        return M.MAVLink_sys_status_message(
            sensors, sensors, health, 0, 0xFFFF, -1, -1, round(10000 * snap.drop_rate_comm),  # c%
            min(0xFFFF, errors.get("malformed", 0)), min(0xFFFF, errors.get("refused", 0)),
            min(0xFFFF, errors.get("ignored", 0)), min(0xFFFF, errors.get("signing_dropped", 0)), 0,
        )  # fmt: skip

    def extended_sys_state(self, snap: VehicleSnapshot) -> object:
        return M.MAVLink_extended_sys_state_message(
            M.MAV_VTOL_STATE_UNDEFINED, self.commander.landed_state.value
        )

    def home_position(self, snap: VehicleSnapshot) -> object:
        lat, lon, alt = self.origin
        return M.MAVLink_home_position_message(
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            snap.time_us,
        )

    def autopilot_version(self, snap: VehicleSnapshot) -> object:
        version = _version_word()
        return M.MAVLink_autopilot_version_message(
            CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x46F0F0, [0] * 18
        )

    def mission_current(self, snap: VehicleSnapshot) -> object:
        missions = self.commander.missions
        if missions is None:
            return M.MAVLink_mission_current_message(0, 0xFFFF, 1, 0)
        return missions.mission_current()

    def current_mode(self, snap: VehicleSnapshot) -> object:
        return current_mode(self.commander.mode, self.commander.intended_mode)

    def protocol_version(self, snap: VehicleSnapshot) -> object:
        """PROTOCOL_VERSION: MAVLink 2 (200), down to 1 (100) on the GCS link; no spec hash."""
        return ProtocolVersion(200, 100, 200, [0] * 8, [0] * 8)

    def _odometry(self, snap: VehicleSnapshot) -> frames.Odometry:
        """The state in MAVLink frames, converted once per state for all the messages of a tick."""
        state = _state(snap)
        if self._odometry_of is not state or self._odometry_cache is None:
            self._odometry_of, self._odometry_cache = state, frames.state_to_odometry(state)
        return self._odometry_cache

    def attitude_quaternion(self, snap: VehicleSnapshot) -> object:
        o = self._odometry(snap)
        return M.MAVLink_attitude_quaternion_message(
            snap.time_us // 1000,
            *o["q"],
            o["rollspeed"],
            o["pitchspeed"],
            o["yawspeed"],
            [0.0] * 4,
        )

    def attitude(self, snap: VehicleSnapshot) -> object:
        o = self._odometry(snap)
        roll, pitch, yaw = to_euler321(o["q"])
        return M.MAVLink_attitude_message(
            snap.time_us // 1000, roll, pitch, yaw, o["rollspeed"], o["pitchspeed"], o["yawspeed"]
        )

    def local_position_ned(self, snap: VehicleSnapshot) -> object:
        s = _state(snap)
        n, e, d = frames.enu_to_ned(position_enu_m(s))
        vn, ve, vd = frames.enu_to_ned(velocity_enu_mps(s))
        return M.MAVLink_local_position_ned_message(snap.time_us // 1000, n, e, d, vn, ve, vd)

    def global_position_int(self, snap: VehicleSnapshot) -> object:
        s = _state(snap)
        pos_ned = frames.enu_to_ned(position_enu_m(s))
        vn, ve, vd = frames.enu_to_ned(velocity_enu_mps(s))
        lat, lon, alt = frames.ned_to_geodetic(pos_ned, self.origin)
        o = self._odometry(snap)
        heading = math.degrees(to_euler321(o["q"])[2]) % 360.0
        return M.MAVLink_global_position_int_message(
            snap.time_us // 1000, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
            round(-pos_ned[2] * 1000), _cm(vn), _cm(ve), _cm(vd), round(heading * 100) % 36000,
        )  # fmt: skip

    def attitude_target(self, snap: VehicleSnapshot) -> object:
        ref = snap.reference
        if ref is None:
            return None
        q = frames.quat_enu_flu_to_ned_frd(ref.q_d)
        rates = frames.flu_to_frd(ref.omega_d_radps)
        return M.MAVLink_attitude_target_message(
            snap.time_us // 1000, M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE, list(q), *rates, 0.0
        )

    def position_target_local_ned(self, snap: VehicleSnapshot) -> object:
        ref = snap.reference
        if ref is None:
            return None
        p = frames.enu_to_ned(ref.pos_enu_m)
        v = frames.enu_to_ned(ref.vel_enu_mps)
        a = frames.enu_to_ned(ref.acc_enu_mps2)
        yaw = to_euler321(frames.quat_enu_flu_to_ned_frd(ref.q_d))[2]
        return M.MAVLink_position_target_local_ned_message(
            snap.time_us // 1000,
            M.MAV_FRAME_LOCAL_NED,
            M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
            *p,
            *v,
            *a,
            yaw,
            0.0,
        )

    def actuator_output_status(self, snap: VehicleSnapshot) -> object:
        speeds = list(snap.output.rotor_speeds) if snap.output is not None else [0.0] * 12
        return M.MAVLink_actuator_output_status_message(snap.time_us, 0xFFF, speeds + [0.0] * 20)


def _state(snap: VehicleSnapshot) -> Sequence[float]:
    """The snapshot's state; :meth:`TelemetryStreams.build` never asks for a message that needs
    one before there is a state."""
    if snap.state is None:
        raise ValueError("no vehicle state yet")
    return snap.state


def _cm(v_mps: float) -> int:
    return max(-32768, min(32767, round(v_mps * 100.0)))
