"""The onboard flight-controller loop (``fofro fc``).

One control step per ODOMETRY from the simulator, in the order of Fig. 4 and PX4's module
chain: state → commander → reference → STSMC → allocation → HIL_ACTUATOR_CONTROLS, then
telemetry. Ground-station traffic is served between steps and takes effect at the next
step. Nothing that arrives on a socket can stop the loop: bad input is counted, answered
where MAVLink has an answer, and dropped.
"""

from __future__ import annotations

import math
import select
import struct
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

from pymavlink.dialects.v20 import common as mavlink

from fofro_fc import frames
from fofro_fc.airframe import Airframe
from fofro_fc.allocation import AllocationError
from fofro_fc.commander import Commander, Outcome
from fofro_fc.control import ControlOutput, GainError, PoseController, StsmcGains, disturbance_bounds
from fofro_fc.modes import FlightMode
from fofro_fc.params import ParamError, Parameters
from fofro_fc.pose_reference import PoseReferenceGenerator
from fofro_fc.quaternion import Quat, Vec3
from fofro_fc.reference import Reference
from fofro_fc.setpoints import Limits, TargetError, attitude_target, position_target
from fofro_fc.telemetry import Telemetry, VehicleSnapshot
from fofro_fc.udp_link import Address, UdpMavlink
from fofro_fc.wire import HIL_ACTUATOR_CONTROLS, ODOMETRY
from logs.recorder import Recorder, run_metadata
from logs.records import BROADCAST, STEP_RECORD, Kind, encode_json, pack_address

M = mavlink
_DOUBLE = struct.Struct("<d")
_BROADCAST_ADDRESS = pack_address(BROADCAST)
_ZERO3 = (0.0, 0.0, 0.0)
SYSTEM_ID = 1
COMPONENT_ID = M.MAV_COMP_ID_AUTOPILOT1
DT_S = 0.001
FORCE_DISARM_MAGIC = 21196
SIM_HELLO_PERIOD_S = 0.5  # heartbeats to the simulator until it answers (wall time)
GCS_DATAGRAMS_PER_POLL = 16  # the control step comes first; a flood waits in the socket
REFUSAL_TEXTS_PER_S = 5  # refusals are always counted and ACKed, but a flood is not echoed
DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home, for familiarity

OUTCOME_RESULT = {
    Outcome.ACCEPTED: M.MAV_RESULT_ACCEPTED,
    Outcome.DENIED: M.MAV_RESULT_DENIED,
    Outcome.TEMPORARILY_REJECTED: M.MAV_RESULT_TEMPORARILY_REJECTED,
}


@dataclass
class OnboardConfig:
    sim_address: Address = ("127.0.0.1", 4560)
    sim_bind: Address = ("127.0.0.1", 0)
    gcs_bind: Address = ("127.0.0.1", 14580)
    gcs_outputs: tuple[Address, ...] = (("127.0.0.1", 14550), ("127.0.0.1", 14540))
    origin: tuple[float, float, float] = DEFAULT_ORIGIN


def _gains(params: Mapping[str, float] | Parameters, prefix: str) -> StsmcGains:
    # The paper's attitude sliding gain c is one scalar (45); position has diag(C) (56).
    sliding = (params["ATT_C"],) * 3 if prefix == "ATT" else tuple(params[f"POS_C_{a}"] for a in "XYZ")
    return StsmcGains(
        sliding,  # type: ignore[arg-type]
        tuple(params[f"{prefix}_K1_{a}"] for a in "XYZ"),  # type: ignore[arg-type]
        tuple(params[f"{prefix}_K2_{a}"] for a in "XYZ"),  # type: ignore[arg-type]
        prefix.lower(),
    )


class Onboard:
    """The flight controller: links, commander, reference, control, telemetry."""

    def __init__(
        self,
        airframe: Airframe,
        params: Parameters,
        config: OnboardConfig,
        wall_clock: Callable[[], float] = time.monotonic,
        recorder: Recorder | None = None,
        links: tuple[UdpMavlink, UdpMavlink] | None = None,
    ) -> None:
        """``recorder`` receives every input and output (the onboard logger, or a replay's
        capture); ``links`` (simulator, GCS) replace the UDP sockets, for replay."""
        self.airframe = airframe
        self.params = params
        self.config = config
        self._clock = wall_clock
        self._wall_now = wall_clock()
        self.recorder = recorder
        if links is None:
            self.sim = UdpMavlink(config.sim_bind, SYSTEM_ID, COMPONENT_ID)
            self.gcs = UdpMavlink(config.gcs_bind, SYSTEM_ID, COMPONENT_ID)
        else:
            self.sim, self.gcs = links
        self.peers: dict[Address, None] = dict.fromkeys(config.gcs_outputs)
        rest = [0.0] * 13
        rest[6] = 1.0
        self.reference = PoseReferenceGenerator(
            int(params["REF_ORDER"]), params["REF_POS_FC_HZ"], params["REF_ATT_FC_HZ"], DT_S, rest
        )
        self.controller = PoseController(airframe, _gains(params, "ATT"), _gains(params, "POS"), DT_S)
        self.commander = Commander(params, self.reference, self.statustext)
        self.telemetry = Telemetry(self.commander, config.origin, self._prearm_ok)
        self.snapshot = VehicleSnapshot(counters={"malformed": 0, "refused": 0, "ignored": 0})
        self.state: list[float] | None = None
        self.state_time_us: int | None = None
        self._last_actuator_frame: bytes | None = None
        self.steps = 0
        self._last_state_wall = -math.inf
        self._last_hello_wall = -math.inf
        self._sim_lost_reported = False
        self._param_dirty = False
        self._refusal_window_wall = -math.inf
        self._refusal_texts = 0
        self._refusals_untold = 0
        self._reported_mode = (self.commander.mode, self.commander.armed)
        params.on_change(self._on_param_change)
        if recorder is not None:
            meta = run_metadata(airframe.to_dict(), params.as_dict(), sys.argv)
            meta["config"] = {
                "sim_address": list(config.sim_address),
                "gcs_outputs": [list(a) for a in config.gcs_outputs],
                "origin": list(config.origin),
            }
            recorder.record(Kind.META, encode_json(meta))

    # -- time ------------------------------------------------------------------------------

    @property
    def now_s(self) -> float:
        """Vehicle time: the last state's time_usec (DESIGN.md, "Time")."""
        return (self.state_time_us or 0) * 1e-6

    @property
    def counters(self) -> dict[str, int]:
        return self.snapshot.counters

    # -- the loop ----------------------------------------------------------------------------

    def run(self, should_stop: Callable[[], bool]) -> None:
        """Serve until ``should_stop()``; each pass waits at most 50 ms for traffic."""
        while not should_stop():
            self.poll(0.05)

    def wall(self) -> float:
        """Wall-clock time (s) of the inputs being handled: read once per loop pass and logged,
        so that replay sees the same value."""
        return self._wall_now

    def poll(self, timeout_s: float) -> None:
        readable, _, _ = select.select([self.gcs, self.sim], [], [], timeout_s)
        rec = self.recorder
        if readable:
            self.set_wall_time(self._clock())
        # The simulator first: its answer is on the critical path of the 1 ms step. Ground
        # traffic is served in the slack before the next state and takes effect at that step.
        if self.sim in readable:
            for data, _ in self.sim.receive_datagrams(1):
                self.handle_sim_datagram(data)
        if self.gcs in readable:
            for data, addr in self.gcs.receive_datagrams(GCS_DATAGRAMS_PER_POLL):
                self.handle_gcs_datagram(data, addr)
        self.wall_tasks()
        if rec is not None:
            rec.maybe_flush()

    def set_wall_time(self, wall: float) -> None:
        """The wall time (s) the following inputs are handled at; logged for replay."""
        self._wall_now = wall
        if self.recorder is not None:
            self.recorder.record(Kind.WALL, _DOUBLE.pack(wall))

    def handle_gcs_datagram(self, data: bytes, addr: Address) -> None:
        """One datagram from a ground station (live, or from a log in replay)."""
        if self.recorder is not None:
            self.recorder.record(Kind.GCS_IN, pack_address(addr) + data)
        for msg in self.gcs.parse(data):
            self._guarded(self._on_gcs_message, msg, addr)

    def handle_sim_datagram(self, data: bytes) -> None:
        """One datagram from the simulator: its newest ODOMETRY runs a control step."""
        if self.recorder is not None:
            self.recorder.record(Kind.SIM_IN, data)
        f = ODOMETRY.unpack(data)
        if f is not None:
            # The hot path: a datagram that is exactly one ODOMETRY (the simulator's format).
            self.sim.counters.messages += 1
            self._guarded(self._on_state, f[0], f[1:4], f[4:8], f[8:11], f[11:14])
            return
        latest = None
        for msg in self.sim.parse(data):
            if msg.get_msgId() == M.MAVLINK_MSG_ID_ODOMETRY:
                latest = msg
        if latest is not None:
            m = latest
            self._guarded(
                self._on_state, m.time_usec, (m.x, m.y, m.z), tuple(m.q), (m.vx, m.vy, m.vz),
                (m.rollspeed, m.pitchspeed, m.yawspeed),
            )  # fmt: skip

    def _guarded(self, handler: Callable[..., None], *args: object) -> None:
        try:
            handler(*args)
        except Exception as exc:
            self._refusal(f"input dropped: {type(exc).__name__}: {exc}")

    def wall_tasks(self, wall: float | None = None) -> None:
        """Housekeeping in wall time: hello to a silent simulator, simulator-link loss.

        Only a pass that acts is logged, as a TICK with its wall time; replay runs exactly
        those passes, at those times.
        """
        if wall is None:
            wall = self._clock()
        if self.state is not None and wall - self._last_state_wall <= self.params["COM_SIM_LOSS_T"]:
            return
        hello = wall - self._last_hello_wall >= SIM_HELLO_PERIOD_S
        lost = self.state is not None and not self._sim_lost_reported
        if not (hello or lost):
            return
        self._wall_now = wall
        if self.recorder is not None:
            self.recorder.record(Kind.TICK, _DOUBLE.pack(wall))
        if hello:
            # Until the simulator answers (or after it went quiet) say hello so it learns our
            # address, and keep ground stations informed in wall time.
            self._last_hello_wall = wall
            self._send_sim(self.telemetry.heartbeat(self.snapshot))
            self._broadcast(self.telemetry.heartbeat(self.snapshot))
        if lost:
            self._sim_lost_reported = True
            self.commander.failsafe = "simulator link lost"
            if self.commander.armed:
                self.commander.disarm(force=True, reason="simulator link lost: outputs zero, disarmed")
            else:
                self.statustext(M.MAV_SEVERITY_CRITICAL, "simulator link lost")
            self._note_mode()

    # -- the control step ------------------------------------------------------------------

    def _on_state(
        self, time_usec: int, pos_ned_m: Vec3, q_ned_frd: Quat, vel_frd_mps: Vec3, rates_frd_radps: Vec3
    ) -> None:
        """An ODOMETRY's fields (DESIGN.md: NED position, FRD → NED attitude, FRD twist)."""
        state = frames.odometry_to_state(pos_ned_m, q_ned_frd, vel_frd_mps, rates_frd_radps)
        if not math.isfinite(sum(state)) or not 0.99 < sum(v * v for v in state[6:10]) < 1.01:
            self.counters["refused"] += 1
            self.statustext(
                M.MAV_SEVERITY_ERROR, "simulator state refused: not finite or not a unit quaternion"
            )
            return
        if time_usec == self.state_time_us and self._last_actuator_frame is not None:
            # The simulator resent a state whose answer it missed: answer again, but do not
            # step again, or the integrals and the prefilter would advance twice for one dt.
            self.counters["repeated_states"] = self.counters.get("repeated_states", 0) + 1
            self._send_sim_frame(self._last_actuator_frame)
            return
        if self.state_time_us is not None and time_usec < self.state_time_us:
            self.counters["ignored"] += 1
            return
        self._last_state_wall = self.wall()
        if self._sim_lost_reported:
            self._sim_lost_reported = False
            self.commander.failsafe = None
            self.statustext(M.MAV_SEVERITY_NOTICE, "simulator link restored")
        self.state, self.state_time_us = state, time_usec
        if self.recorder is not None:
            self.recorder.time_us = time_usec
        self._control_step(time_usec, state)

    def _control_step(self, time_us: int, state: list[float]) -> None:
        if self._param_dirty:
            self._apply_params()
        commander = self.commander
        commander.update(self.now_s, self.wall(), state)
        if commander.armed:
            ref = self.reference.step()
            try:
                out = self.controller.update(state, ref)
            except AllocationError as exc:
                commander.disarm(force=True, reason=f"control fault, disarmed: {exc}")
                out = None
            speeds = out.rotor_speeds if out is not None else (0.0,) * 12
        else:
            self.controller.reset()
            ref, out, speeds = self.reference.current, None, (0.0,) * 12
        scale = 1.0 / self.airframe.rotor_speed_max
        frame = HIL_ACTUATOR_CONTROLS.pack(
            self.sim.mav,
            time_us,
            M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
            *[w * scale for w in speeds],
            0.0,
            0.0,
            0.0,
            0.0,
            M.MAV_MODE_FLAG_SAFETY_ARMED if commander.armed else 0,
        )  # fmt: skip; wire order: time_usec, flags, controls[16], mode
        self._send_sim_frame(frame)
        self._last_actuator_frame = frame
        self.steps += 1
        snap = self.snapshot
        snap.time_us, snap.state, snap.reference, snap.output = time_us, state, ref, out
        self._sync_link_counters()
        if self.recorder is not None:
            self._record_step(ref, out, speeds, state)
        for message in self.telemetry.due(snap):
            self._broadcast(message)
        self._note_mode()
        if self.recorder is not None:
            self.recorder.step = self.steps  # inputs from here on are consumed by the next step

    # -- ground station --------------------------------------------------------------------

    def _record_step(
        self, ref: Reference, out: ControlOutput | None, speeds: Sequence[float], state: Sequence[float]
    ) -> None:
        c = self.commander
        force, torque = (out.force_flu_n, out.torque_flu_nm) if out is not None else (_ZERO3, _ZERO3)
        rec = self.recorder
        rec.record(Kind.STEP, STEP_RECORD.pack(  # type: ignore[union-attr]
            c.mode.custom_mode, 1.0 if c.armed else 0.0,
            *ref.pos_enu_m, *ref.vel_enu_mps, *ref.acc_enu_mps2, *ref.q_d, *ref.omega_d_radps,
            *ref.omega_dot_d_radps2, *self.controller.attitude.sliding, *self.controller.position.sliding,
            *force, *torque, *speeds, *state,
        ))  # fmt: skip

    def _note_mode(self) -> None:
        """Log a change of mode or arming state as an event."""
        c = self.commander
        now = (c.mode, c.armed)
        if now != self._reported_mode:
            self._reported_mode = now
            if self.recorder is not None:
                self.recorder.event(
                    {"type": "mode", "mode": c.mode.name, "armed": c.armed, "failsafe": c.failsafe}
                )

    def _send_sim(self, msg: mavlink.MAVLink_message) -> bytes:
        frame = self.sim.pack(msg)
        self._send_sim_frame(frame)
        return frame

    def _send_sim_frame(self, frame: bytes) -> None:
        self.sim.send_bytes(frame, self.config.sim_address)
        if self.recorder is not None:
            self.recorder.record(Kind.SIM_OUT, frame)

    def _send_gcs(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        frame = self.gcs.pack(msg)
        self.gcs.send_bytes(frame, addr)
        if self.recorder is not None:
            self.recorder.record(Kind.GCS_OUT, pack_address(addr) + frame)

    def _broadcast(self, msg: mavlink.MAVLink_message) -> None:
        frame = self.gcs.pack(msg)
        for peer in self.peers:
            self.gcs.send_bytes(frame, peer)
        if self.recorder is not None:
            self.recorder.record(Kind.GCS_OUT, _BROADCAST_ADDRESS + frame)

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT to every ground station; long texts go in 50-byte chunks with an id."""
        data = text.encode("utf-8", "replace")
        chunks = [data[i : i + 50] for i in range(0, len(data), 50)] or [b""]
        ident = 0 if len(chunks) == 1 else (self.steps % 65535) + 1
        if self.recorder is not None:
            self.recorder.event({"type": "statustext", "severity": severity, "text": text})
        for seq, chunk in enumerate(chunks):
            self._broadcast(M.MAVLink_statustext_message(severity, chunk, ident, seq))

    def _addressed_to_us(self, msg: mavlink.MAVLink_message) -> bool:
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        return system in (0, SYSTEM_ID) and component in (0, COMPONENT_ID)

    def _on_gcs_message(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        self.peers.setdefault(addr, None)
        msg_id = msg.get_msgId()
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            if msg.type == M.MAV_TYPE_GCS:
                self.commander.on_gcs_heartbeat(self.now_s, self.wall())
            return
        if not self._addressed_to_us(msg):
            self.counters["ignored"] += 1
            return
        handler = self._GCS_HANDLERS.get(msg_id)
        if handler is None:
            self.counters["ignored"] += 1
            return
        handler(self, msg, addr)

    def _on_ping(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        """PING protocol: a request (target 0) is answered with its time and sequence."""
        if msg.target_system == 0 and msg.target_component == 0:
            self._send_gcs(
                M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()),
                addr,
            )

    def _limits(self) -> Limits:
        p = self.params
        return Limits(p["TGT_MAX_DIST"], p["TGT_MAX_VEL"], p["TGT_MAX_ACC"], p["TGT_MAX_RATE"])

    def _refuse(self, what: str, exc: Exception) -> None:
        self._refusal(f"{what} refused: {exc}")

    def _refusal(self, text: str) -> None:
        """Count a refusal and say why, at most REFUSAL_TEXTS_PER_S times per wall second."""
        self.counters["refused"] += 1
        wall = self.wall()
        if wall - self._refusal_window_wall >= 1.0:
            if self._refusals_untold:
                self.statustext(M.MAV_SEVERITY_WARNING, f"{self._refusals_untold} more inputs refused")
            self._refusal_window_wall, self._refusal_texts, self._refusals_untold = wall, 0, 0
        if self._refusal_texts < REFUSAL_TEXTS_PER_S:
            self._refusal_texts += 1
            self.statustext(M.MAV_SEVERITY_WARNING, text)
        else:
            self._refusals_untold += 1

    def _on_position_target(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        if self.state is None:
            self._refuse("position target", TargetError("no vehicle state yet"))
            return
        try:
            target = position_target(msg, self.state, self._limits())
        except TargetError as exc:
            self._refuse("position target", exc)
            return
        self.commander.on_position_target(target, self.now_s, self.wall())

    def _on_attitude_target(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        try:
            target = attitude_target(msg, self._limits())
        except TargetError as exc:
            self._refuse("attitude target", exc)
            return
        self.commander.on_attitude_target(target, self.now_s, self.wall())

    # -- commands ----------------------------------------------------------------------------

    def _on_command(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        is_int = msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_INT
        params = (msg.param1, msg.param2, msg.param3, msg.param4,
                  msg.x if is_int else msg.param5, msg.y if is_int else msg.param6,
                  msg.z if is_int else msg.param7)  # fmt: skip
        try:
            result, text = self._execute(msg.command, params, addr)
        except (ValueError, TypeError, OverflowError) as exc:
            result, text = M.MAV_RESULT_DENIED, f"command {msg.command} refused: {exc}"
        if result != M.MAV_RESULT_ACCEPTED and text:
            self._refusal(text)
        self._send_gcs(
            M.MAVLink_command_ack_message(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
            addr,
        )
        self._note_mode()

    def _execute(self, command: int, p: Sequence[float], addr: Address) -> tuple[int, str]:
        c = self.commander
        now, wall = self.now_s, self.wall()
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                outcome, text = c.arm(self._state_age_s(), self.state)
            elif p[0] == 0.0:
                outcome, text = c.disarm(force=p[1] == FORCE_DISARM_MAGIC)
            else:
                return M.MAV_RESULT_DENIED, f"arm/disarm refused: param1 = {p[0]} is neither 1 nor 0"
            return OUTCOME_RESULT[outcome], text
        if command == M.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return M.MAV_RESULT_DENIED, f"set mode refused: param1 = {p[0]:g} lacks CUSTOM_MODE_ENABLED"
            mode = FlightMode.from_main_sub(int(p[1]), int(p[2]))
            return self._mode(mode, now, wall)
        if command == M.MAV_CMD_NAV_TAKEOFF:
            height = None if math.isnan(p[6]) else p[6] - self.config.origin[2] - (self.state or [0.0] * 3)[2]
            outcome, text = c.takeoff(height, self.state)
            return OUTCOME_RESULT[outcome], text
        if command == M.MAV_CMD_NAV_LAND:
            return self._mode(FlightMode.LAND, now, wall)
        if command == M.MAV_CMD_NAV_LOITER_UNLIM:
            return self._mode(FlightMode.HOLD, now, wall)
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = int(p[0]), p[1]
            if not self.telemetry.knows(msg_id) or msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                return M.MAV_RESULT_DENIED, f"message interval refused: message id {msg_id} is not streamed"
            if not math.isfinite(interval) or (interval < 0 and interval != -1):
                return M.MAV_RESULT_DENIED, f"message interval refused: interval {interval} us"
            self.telemetry.set_interval(msg_id, int(interval), self.state_time_us or 0)
            return M.MAV_RESULT_ACCEPTED, ""
        if command in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION if command != M.MAV_CMD_REQUEST_MESSAGE else int(p[0])
            if not self.telemetry.knows(msg_id):
                return M.MAV_RESULT_DENIED, f"request refused: message id {msg_id} is not available"
            self._sync_link_counters()
            message = self.telemetry.build(msg_id, self.snapshot)
            if message is None:
                return M.MAV_RESULT_TEMPORARILY_REJECTED, f"request refused: no data yet for message {msg_id}"
            self._send_gcs(message, addr)
            return M.MAV_RESULT_ACCEPTED, ""
        return M.MAV_RESULT_UNSUPPORTED, f"command {command} is not supported"

    def _sync_link_counters(self) -> None:
        self.counters["malformed"] = self.gcs.counters.malformed + self.sim.counters.malformed

    def _mode(self, mode: FlightMode, now: float, wall: float) -> tuple[int, str]:
        outcome, text = self.commander.set_mode(mode, now, wall, self.state)
        return OUTCOME_RESULT[outcome], text

    # -- parameters ----------------------------------------------------------------------------

    def _param_value(self, name: str, addr: Address | None) -> None:
        msg = M.MAVLink_param_value_message(
            name.encode(),
            self.params[name],
            M.MAV_PARAM_TYPE_REAL32,
            len(self.params),
            self.params.index(name),
        )
        if addr is None:
            self._broadcast(msg)
        else:
            self._send_gcs(msg, addr)

    def _on_param_request_list(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        for name in self.params:
            self._param_value(name, addr)

    def _on_param_request_read(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        try:
            if msg.param_index >= 0:
                name = self.params.name_at(msg.param_index)
            else:
                name = _param_id(msg.param_id)
                self.params.spec(name)
        except ParamError as exc:
            self._refuse("parameter read", exc)
            return
        self._param_value(name, addr)

    def _on_param_set(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        name = _param_id(msg.param_id)
        try:
            self.params.spec(name)
        except ParamError as exc:
            self._refuse("parameter set", exc)
            return
        try:
            self.params.set(name, float(msg.param_value), self._validate_param)
        except ParamError as exc:
            self._refuse("parameter set", exc)
            self._param_value(name, addr)  # the unchanged value answers the refusal
            return
        self._param_value(name, None)  # every ground station hears of a change

    def _validate_param(self, name: str, value: float) -> None:
        if name.startswith(("ATT_", "POS_")):
            trial = self.params.as_dict() | {name: value}
            try:
                for prefix in ("ATT", "POS"):
                    _gains(trial, prefix)
            except GainError as exc:
                raise ParamError(str(exc)) from None

    def _on_param_change(self, name: str, value: float) -> None:
        self._param_dirty = True
        if self.recorder is not None:
            self.recorder.event({"type": "param", "name": name, "value": value})

    def _apply_params(self) -> None:
        """Apply changed gains and prefilter settings at a step boundary; integrals persist."""
        self._param_dirty = False
        p = self.params
        self.controller.attitude.gains = _gains(p, "ATT")
        self.controller.position.gains = _gains(p, "POS")
        self.reference.configure(int(p["REF_ORDER"]), p["REF_POS_FC_HZ"], p["REF_ATT_FC_HZ"])
        self.check_gain_conditions()

    def check_gain_conditions(self) -> list[str]:
        """(51) and (61) against the (76) disturbance model at TGT_MAX_VEL; violations are
        warnings, relayed as STATUSTEXT."""
        rho_att, rho_pos = disturbance_bounds(self.airframe, self.params["TGT_MAX_VEL"])
        problems = self.controller.attitude.gains.check_conditions(rho_att, "51")
        problems += self.controller.position.gains.check_conditions(rho_pos, "61")
        for text in problems:
            self.statustext(M.MAV_SEVERITY_WARNING, text)
        return problems

    def _state_age_s(self) -> float:
        """Wall seconds since the last simulator state: in lockstep vehicle time stands still
        while the simulator is gone, so freshness is a wall-clock question."""
        return self.wall() - self._last_state_wall

    def _prearm_ok(self) -> bool:
        return self.commander.prearm_problem(self._state_age_s(), self.state) is None

    def close(self) -> None:
        self.sim.close()
        self.gcs.close()

    _GCS_HANDLERS: ClassVar[dict[int, Callable[[Onboard, mavlink.MAVLink_message, Address], None]]] = {
        M.MAVLINK_MSG_ID_COMMAND_LONG: _on_command,
        M.MAVLINK_MSG_ID_COMMAND_INT: _on_command,
        M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _on_position_target,
        M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: _on_attitude_target,
        M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: _on_param_request_list,
        M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _on_param_request_read,
        M.MAVLINK_MSG_ID_PARAM_SET: _on_param_set,
        M.MAVLINK_MSG_ID_PING: _on_ping,
    }


def _param_id(raw: str | bytes) -> str:
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else raw
    return text.split("\x00", 1)[0]
