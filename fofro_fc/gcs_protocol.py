"""The ground-station protocol of the flight controller: what each message from a ground station
does (DESIGN.md, "Semantics that ground stations rely on").

- Addressing: a message for another system or component is ignored (counted, no answer);
  target 0 is a broadcast and honoured.
- Commands (COMMAND_LONG and COMMAND_INT): arm/disarm, DO_SET_MODE, takeoff, land, hold,
  message intervals and requests; exactly one COMMAND_ACK to the sender, with a STATUSTEXT
  saying why when refused, and MAV_RESULT_UNSUPPORTED for anything else.
- Targets: SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET, validated by
  :mod:`fofro_fc.setpoints`, go to the commander.
- The parameter protocol: PARAM_REQUEST_LIST/READ and PARAM_SET, every value REAL32; a change
  is announced to every ground station, a refusal answered with the unchanged value.
- The mission protocol (mission, fence, rally), served by :mod:`fofro_fc.mission_protocol`,
  and the mission commands: DO_SET_MISSION_CURRENT, MISSION_START, NAV_RETURN_TO_LAUNCH.
- Standard modes: DO_SET_STANDARD_MODE, AVAILABLE_MODES on request (:mod:`fofro_fc.standard_modes`).
- PING; SYSTEM_TIME (known, nothing to set: vehicle time belongs to the simulator).
- SETUP_SIGNING (MAVLink 2 signing, :mod:`fofro_fc.sign_control`).

Ground traffic is handled between control steps and takes effect at the next one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, ClassVar, TypeAlias

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.constants import FORCE_DISARM_MAGIC, VEHICLE_COMPONENT_ID, VEHICLE_SYSTEM_ID
from fofro_core.mavlink_ext import (
    MAVLINK_MSG_ID_AVAILABLE_MODES,
    MAVLINK_MSG_ID_COMPONENT_INFORMATION,
    MAVLINK_MSG_ID_COMPONENT_METADATA,
    MAVLINK_MSG_ID_PROTOCOL_VERSION,
)
from fofro_core.modes import FlightMode
from fofro_core.state import Z
from fofro_core.udp_link import Address
from fofro_fc.commander import Outcome
from fofro_fc.params import ParameterError, check_gain_change
from fofro_fc.setpoints import Limits, TargetError, attitude_target, position_target
from fofro_fc.standard_modes import MODES, available_modes

if TYPE_CHECKING:
    from fofro_fc.onboard import Onboard

M = mavlink
Message: TypeAlias = mavlink.MAVLink_message
Handler = Callable[["GcsProtocol", Message, Address], None]

OUTCOME_RESULT = {
    Outcome.ACCEPTED: M.MAV_RESULT_ACCEPTED,
    Outcome.DENIED: M.MAV_RESULT_DENIED,
    Outcome.TEMPORARILY_REJECTED: M.MAV_RESULT_TEMPORARILY_REJECTED,
}


class GcsProtocol:
    """Serves the messages of ground stations for one flight controller (``fc``), like PX4's
    mavlink receiver: it reads the vehicle's state from the loop and acts through its
    commander, telemetry and parameters."""

    def __init__(self, fc: Onboard) -> None:
        self.fc = fc
        self.out = fc.gcs_out
        self.params = fc.params
        self.commander = fc.commander
        self.telemetry = fc.telemetry
        self.missions = fc.missions

    def on_message(self, msg: Message, addr: Address) -> None:
        """One message from the ground station at ``addr``."""
        self.out.note_peer(addr)
        msg_id = msg.get_msgId()
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            if msg.type == M.MAV_TYPE_GCS:
                self.commander.on_gcs_heartbeat(self.fc.now_s, self.fc.wall())
            return
        if not _addressed_to_vehicle(msg):
            self.fc.counters["ignored"] += 1
            return
        if msg_id in self.missions.protocol.message_ids:
            self.missions.protocol.handle(msg, addr, self.fc.wall())
            return
        handler = self._HANDLERS.get(msg_id)
        if handler is None:
            self.fc.counters["ignored"] += 1
            return
        handler(self, msg, addr)

    def _on_system_time(self, msg: Message, addr: Address) -> None:
        """QGroundControl sends its clock on connect. Vehicle time belongs to the simulator, so
        there is nothing to set; the message is known, not "ignored"."""

    def _on_ping(self, msg: Message, addr: Address) -> None:
        """PING protocol: a request (target 0) is answered with its time and sequence."""
        if msg.target_system == 0 and msg.target_component == 0:
            self.out.send(
                M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()),
                addr,
            )

    # -- targets -----------------------------------------------------------------------------

    def target_limits(self) -> Limits:
        p, airframe = self.params, self.fc.airframe
        return Limits(
            p["TGT_MAX_DIST"],
            p["TGT_MAX_VEL"],
            p["TGT_MAX_ACC"],
            p["TGT_MAX_RATE"],
            rest_height_m=self.commander.rest_height_m,
            # The vehicle's height between its rotor planes, L_1 + L_2 of (4): room for it to
            # rest on another face, lower than on the one it was seen on, and no more.
            ground_depth_m=airframe.arm_top_m + airframe.arm_bottom_m,
        )

    def _on_position_target(self, msg: Message, addr: Address) -> None:
        state = self.fc.state
        if state is None:
            self.out.refuse("position target", TargetError("no vehicle state yet"))
            return
        try:
            target = position_target(msg, state, self.target_limits())
        except TargetError as exc:
            self.out.refuse("position target", exc)
            return
        self.commander.on_position_target(target, self.fc.now_s, self.fc.wall())

    def _on_attitude_target(self, msg: Message, addr: Address) -> None:
        try:
            target = attitude_target(msg, self.target_limits())
        except TargetError as exc:
            self.out.refuse("attitude target", exc)
            return
        self.commander.on_attitude_target(target, self.fc.now_s, self.fc.wall())

    # -- commands ----------------------------------------------------------------------------

    def _on_command(self, msg: Message, addr: Address) -> None:
        is_int = msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_INT
        params = (msg.param1, msg.param2, msg.param3, msg.param4,
                  msg.x if is_int else msg.param5, msg.y if is_int else msg.param6,
                  msg.z if is_int else msg.param7)  # fmt: skip
        try:
            result, text = self._execute(msg.command, params, addr)
        except (ValueError, TypeError, OverflowError) as exc:
            result, text = M.MAV_RESULT_DENIED, f"command {msg.command} refused: {exc}"
        if result != M.MAV_RESULT_ACCEPTED and text:
            self.out.refusal(text)
        self.out.send(
            M.MAVLink_command_ack_message(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
            addr,
        )
        self.fc.note_mode()

    def _execute(self, command: int, p: Sequence[float], addr: Address) -> tuple[int, str]:
        """(MAV_RESULT, why) of one command."""
        c, fc = self.commander, self.fc
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                outcome, text = c.arm(fc.state_age_s(), fc.state)
            elif p[0] == 0.0:
                outcome, text = c.disarm(force=p[1] == FORCE_DISARM_MAGIC)
            else:
                return M.MAV_RESULT_DENIED, f"arm/disarm refused: param1 = {p[0]} is neither 1 nor 0"
            return OUTCOME_RESULT[outcome], text
        if command == M.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return M.MAV_RESULT_DENIED, f"set mode refused: param1 = {p[0]:g} lacks CUSTOM_MODE_ENABLED"
            return self._mode(FlightMode.from_main_sub(int(p[1]), int(p[2])))
        if command == M.MAV_CMD_NAV_TAKEOFF:
            ground_m = fc.state[Z] if fc.state is not None else 0.0
            height = None if math.isnan(p[6]) else p[6] - fc.config.origin[2] - ground_m
            outcome, text = c.takeoff(height, fc.state)
            return OUTCOME_RESULT[outcome], text
        if command == M.MAV_CMD_NAV_LAND:
            return self._mode(FlightMode.LAND)
        if command == M.MAV_CMD_NAV_LOITER_UNLIM:
            return self._mode(FlightMode.HOLD)
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(int(p[0]), p[1])
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._mode(FlightMode.RTL)
        if command == M.MAV_CMD_DO_SET_STANDARD_MODE:
            return self._mode(FlightMode.from_standard_mode(int(p[0])))
        if command in (M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_CMD_MISSION_START):
            return self._mission_command(command, p)
        if command == M.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            return self._request_message(MAVLINK_MSG_ID_PROTOCOL_VERSION, 0.0, addr)
        if command in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION if command != M.MAV_CMD_REQUEST_MESSAGE else int(p[0])
            return self._request_message(msg_id, p[1], addr)
        return M.MAV_RESULT_UNSUPPORTED, f"command {command} is not supported"

    def _mission_command(self, command: int, p: Sequence[float]) -> tuple[int, str]:
        """DO_SET_MISSION_CURRENT (param1 item, -1 keeps it; param2 1 resets the mission) and
        MISSION_START (param1 first item, param2 last item, 0 for the mission's own end)."""
        nav = self.missions.navigator
        seq = int(p[0])
        if command == M.MAV_CMD_MISSION_START and p[1] not in (0.0, len(nav.items) - 1):
            return (
                M.MAV_RESULT_DENIED,
                f"mission start refused: stopping early at item {p[1]:g} is not supported",
            )
        if seq != -1 and (command == M.MAV_CMD_DO_SET_MISSION_CURRENT or seq > 0):
            problem = nav.set_current(seq)
            if problem is not None:
                return M.MAV_RESULT_DENIED, f"set current refused: {problem}"
        if command == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            if p[1] == 1.0:
                nav.reset_progress()
            return M.MAV_RESULT_ACCEPTED, ""
        return self._mode(FlightMode.MISSION)

    def _mode(self, mode: FlightMode) -> tuple[int, str]:
        outcome, text = self.commander.set_mode(mode, self.fc.now_s, self.fc.wall(), self.fc.state)
        return OUTCOME_RESULT[outcome], text

    def _set_message_interval(self, msg_id: int, interval_us: float) -> tuple[int, str]:
        if not self.telemetry.knows(msg_id) or msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return M.MAV_RESULT_DENIED, f"message interval refused: message id {msg_id} is not streamed"
        if not math.isfinite(interval_us) or (interval_us < 0 and interval_us != -1):
            return M.MAV_RESULT_DENIED, f"message interval refused: interval {interval_us} us"
        self.telemetry.set_interval(msg_id, int(interval_us), self.fc.state_time_us or 0)
        return M.MAV_RESULT_ACCEPTED, ""

    def _request_message(self, msg_id: int, param2: float, addr: Address) -> tuple[int, str]:
        """REQUEST_MESSAGE: a streamed message, AUTOPILOT_VERSION, PROTOCOL_VERSION, or
        AVAILABLE_MODES (param2: the 1-based mode index, 0 for all modes)."""
        if msg_id == MAVLINK_MSG_ID_AVAILABLE_MODES:
            index = int(param2)
            if not 0 <= index <= len(MODES):
                return M.MAV_RESULT_DENIED, f"request refused: mode index {index} is not in [0, {len(MODES)}]"
            for i in range(1, len(MODES) + 1) if index == 0 else (index,):
                self.out.send(available_modes(i), addr)
            return M.MAV_RESULT_ACCEPTED, ""
        if not self.telemetry.knows(msg_id):
            if msg_id in M.mavlink_map or msg_id in (
                MAVLINK_MSG_ID_COMPONENT_METADATA,
                MAVLINK_MSG_ID_COMPONENT_INFORMATION,
            ):
                # A MAVLink message the vehicle does not implement (no FTP, so no component
                # metadata): a ground station probing for it (QGC does on every connect) is told
                # so by the ACK alone, without a warning text.
                return M.MAV_RESULT_UNSUPPORTED, ""
            return M.MAV_RESULT_DENIED, f"request refused: message id {msg_id} is not available"
        self.fc.sync_link_counters()
        message = self.telemetry.build(msg_id, self.fc.snapshot)
        if message is None:
            return M.MAV_RESULT_TEMPORARILY_REJECTED, f"request refused: no data yet for message {msg_id}"
        self.out.send(message, addr)
        return M.MAV_RESULT_ACCEPTED, ""

    # -- parameters --------------------------------------------------------------------------

    def _param_value(self, name: str, addr: Address | None) -> None:
        """PARAM_VALUE of ``name`` to ``addr``, or to every ground station."""
        msg = M.MAVLink_param_value_message(
            name.encode(),
            self.params[name],
            M.MAV_PARAM_TYPE_REAL32,
            len(self.params),
            self.params.index(name),
        )
        if addr is None:
            self.out.broadcast(msg)
        else:
            self.out.send(msg, addr)

    def _on_param_request_list(self, msg: Message, addr: Address) -> None:
        for name in self.params:
            self._param_value(name, addr)

    def _on_param_request_read(self, msg: Message, addr: Address) -> None:
        try:
            if msg.param_index >= 0:
                name = self.params.name_at(msg.param_index)
            else:
                name = _param_id(msg.param_id)
                self.params.spec(name)
        except ParameterError as exc:
            self.out.refuse("parameter read", exc)
            return
        self._param_value(name, addr)

    def _on_param_set(self, msg: Message, addr: Address) -> None:
        name = _param_id(msg.param_id)
        try:
            self.params.spec(name)
        except ParameterError as exc:
            self.out.refuse("parameter set", exc)
            return
        try:
            self.params.set(name, float(msg.param_value), self._check_param)
        except ParameterError as exc:
            self.out.refuse("parameter set", exc)
            self._param_value(name, addr)  # the unchanged value answers the refusal
            return
        self._param_value(name, None)  # every ground station hears of a change

    def _check_param(self, name: str, value: float) -> None:
        check_gain_change(self.params, name, value)

    # -- signing -----------------------------------------------------------------------------

    def _on_setup_signing(self, msg: Message, addr: Address) -> None:
        """SETUP_SIGNING (:mod:`fofro_fc.sign_control` has the rules). It has no ACK, so the
        outcome is a STATUSTEXT either way, sent under the new key if there is one."""
        accepted, text = self.fc.signing.setup_signing(msg, self.commander.armed)
        if not accepted:
            self.out.refusal(text)
            return
        self.fc.recorder.event({"type": "signing", "on": self.fc.signing.enabled})
        self.out.statustext(M.MAV_SEVERITY_NOTICE, text)

    _HANDLERS: ClassVar[dict[int, Handler]] = {
        M.MAVLINK_MSG_ID_COMMAND_LONG: _on_command,
        M.MAVLINK_MSG_ID_COMMAND_INT: _on_command,
        M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _on_position_target,
        M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: _on_attitude_target,
        M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: _on_param_request_list,
        M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _on_param_request_read,
        M.MAVLINK_MSG_ID_PARAM_SET: _on_param_set,
        M.MAVLINK_MSG_ID_PING: _on_ping,
        M.MAVLINK_MSG_ID_SYSTEM_TIME: _on_system_time,
        M.MAVLINK_MSG_ID_SETUP_SIGNING: _on_setup_signing,
    }


def _addressed_to_vehicle(msg: Message) -> bool:
    system = getattr(msg, "target_system", 0)
    component = getattr(msg, "target_component", 0)
    return system in (0, VEHICLE_SYSTEM_ID) and component in (0, VEHICLE_COMPONENT_ID)


def _param_id(raw: str | bytes) -> str:
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else raw
    return text.split("\x00", 1)[0]
