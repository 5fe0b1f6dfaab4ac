"""The onboard flight-controller loop (``fofro fc``).

One control step per ODOMETRY from the simulator, in the order of Fig. 4 and PX4's module
chain: state → commander → reference → STSMC → allocation → HIL_ACTUATOR_CONTROLS, then
telemetry. Ground-station traffic is served between steps and takes effect at the next
step. Nothing that arrives on a socket can stop the loop: bad input is counted, answered
where MAVLink has an answer, and dropped.

The loop wires the modules and runs them: :mod:`fofro_fc.sim_session` (states in, actuators
out, simulator link loss), :mod:`fofro_fc.gcs_protocol` (what ground-station messages do),
:mod:`fofro_fc.gcs_output` (sending, STATUSTEXT, refusals), :mod:`fofro_fc.telemetry`, the
commander, the reference, the controller, MAVLink signing (:mod:`fofro_fc.sign_control`), and
the recorder (:mod:`fofro_fc.recording`), which is a :class:`~fofro_fc.recording.NullRecorder`
when logging is off.

Actuators (issue 10): the controller allocates within the airframe's rotor limits
(:mod:`fofro_fc.saturating_allocation`); :mod:`fofro_fc.actuator_monitor` reads the ESC
telemetry that comes with a state before its step and watches the allocation for sustained
saturation. A rotor it declares failed is left out of the allocation from that step on, and
:mod:`fofro_fc.reorientation` turns the attitude target to one the remaining rotors can hover
at.

Links (issue 7): a restarted simulator is a new session (:mod:`fofro_fc.sim_session`), to
which the loop answers by resetting to a disarmed vehicle at the new state; the links' health
and counters are :mod:`fofro_fc.link_health`'s. A control step fails safe: whatever raises
inside it, the state is answered for its time with the rotors stopped (a simulator in lockstep
waits for that answer), the vehicle disarms, and the fault is told once and logged with its
traceback. A logger that dies is told once too, and the flight goes on. (The module is about
500 lines: it is where all of these are wired, and each wiring is a few lines.)
"""

from __future__ import annotations

import math
import select
import struct
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.airframe import Airframe
from fofro_core.constants import DEFAULT_ORIGIN, DT_S, FC_GCS_BIND_PORT, GCS_OUTPUTS, LOCALHOST, SIM_PORT
from fofro_core.constants import VEHICLE_COMPONENT_ID as COMPONENT_ID
from fofro_core.constants import VEHICLE_SYSTEM_ID as SYSTEM_ID
from fofro_core.signing import SigningStore, redact_secrets
from fofro_core.state import REST
from fofro_core.udp_link import Address, Link, UdpMavlink
from fofro_fc.actuator_monitor import ActuatorMonitor
from fofro_fc.allocation import AllocationError
from fofro_fc.commander import Commander
from fofro_fc.control import ControlOutput, PoseController, disturbance_bounds
from fofro_fc.gcs_output import GcsOutput
from fofro_fc.gcs_protocol import GcsProtocol
from fofro_fc.link_health import LinkHealth
from fofro_fc.missions import Missions
from fofro_fc.params import Parameters, stsmc_gains
from fofro_fc.pose_reference import PoseReferenceGenerator
from fofro_fc.recording import (
    Kind,
    NullRecorder,
    Recorder,
    encode_json,
    pack_address,
    pack_step,
    run_metadata,
)
from fofro_fc.reference import Reference
from fofro_fc.reorientation import HoverReorientation
from fofro_fc.saturating_allocation import SaturatingPairAllocator
from fofro_fc.sign_control import SignControl
from fofro_fc.sim_session import OdometryFields, SimSession
from fofro_fc.standard_modes import current_mode
from fofro_fc.telemetry import TelemetryStreams, VehicleSnapshot

_DOUBLE = struct.Struct("<d")
_ZERO3 = (0.0, 0.0, 0.0)
_ZERO_ROTORS = (0.0,) * 12
_DISARMED_OUTPUT = ControlOutput(_ZERO3, _ZERO3, _ZERO_ROTORS, _ZERO3, _ZERO3, False)
GCS_DATAGRAMS_PER_POLL = 16  # the control step comes first; a flood waits in the socket
GCS_HEARTBEAT_WALL_S = 1.0  # heartbeats to ground stations while the simulator is silent


@dataclass
class OnboardConfig:
    """Where the FC talks, and its MAVLink signing (:mod:`fofro_fc.sign_control`):
    ``signing_key`` to start with, ``signing_state`` the file that keeps it across restarts,
    ``signing_from_log`` for a replayed FC (verdicts from the log, a stand-in key)."""

    sim_address: Address = (LOCALHOST, SIM_PORT)
    sim_bind: Address = (LOCALHOST, 0)
    gcs_bind: Address = (LOCALHOST, FC_GCS_BIND_PORT)
    gcs_outputs: tuple[Address, ...] = GCS_OUTPUTS
    origin: tuple[float, float, float] = DEFAULT_ORIGIN
    step_record_every: int = 1  # recording.LogProfile: the STEP of every Nth step is recorded
    signing_key: bytes | None = field(default=None, repr=False)
    signing_state: str | None = None
    signing_from_log: bool = False


class Onboard:
    """The flight controller: links, commander, reference, control, telemetry.

    Args:
        recorder: receives every input and output (the onboard logger, or a replay's
            capture); None when logging is off.
        links: (simulator, GCS) links that replace the UDP sockets, for replay; inputs are
            then fed through :meth:`set_wall_time`, the ``handle_*`` methods and
            :meth:`wall_tasks` instead of :meth:`poll`.
    """

    def __init__(
        self,
        airframe: Airframe,
        params: Parameters,
        config: OnboardConfig,
        wall_clock: Callable[[], float] = time.monotonic,
        recorder: Recorder | None = None,
        links: tuple[Link, Link] | None = None,
    ) -> None:
        self.airframe = airframe
        self.params = params
        self.config = config
        self._clock = wall_clock
        self._wall_now = wall_clock()
        self.recorder: Recorder = NullRecorder() if recorder is None else recorder
        self._sockets: tuple[UdpMavlink, UdpMavlink] | None = None
        if links is None:
            self._sockets = _open_links(config)
            links = self._sockets
        self.sim, self.gcs = links
        self._poller: select.poll | None = None
        if self._sockets is not None:
            # poll(2) with the two sockets registered once: select(2) rebuilds its fd sets from
            # Python objects on every pass (measured: 1.2 µs against 2.9 µs a pass).
            self._poller = select.poll()
            for sock in self._sockets:
                self._poller.register(sock.fileno(), select.POLLIN)
        # SigningKeyError for a state file that is not one; OSError if it cannot be written.
        self.signing = SignControl(
            self.gcs.mav,
            config.signing_key,
            SigningStore(config.signing_state) if config.signing_state else None,
            replay=config.signing_from_log,
        )
        self.signing.install(self.gcs)
        self.steps = 0
        self.snapshot = VehicleSnapshot(counters={"malformed": 0, "refused": 0, "ignored": 0})
        self.link_health = LinkHealth(self.counters, self.recorder, self._wall_now)
        self._gcs_heartbeat_wall = -math.inf
        self.gcs_out = GcsOutput(
            self.gcs, config.gcs_outputs, self.recorder, self.counters, self.wall, self._chunk_id
        )
        self.reference = PoseReferenceGenerator(
            int(params["REF_ORDER"]), params["REF_POS_FC_HZ"], params["REF_ATT_FC_HZ"], DT_S, REST
        )
        self.allocator = SaturatingPairAllocator(airframe)
        self.controller = PoseController(
            airframe, stsmc_gains(params, "ATT"), stsmc_gains(params, "POS"), DT_S, self.allocator
        )
        self.actuators = ActuatorMonitor(airframe, self.gcs_out.statustext, self.recorder.event)
        self.reorientation = HoverReorientation(airframe, params["FD_HOVER_MARGIN"], self.gcs_out.statustext)
        self.reference.attitude_gate = self.reorientation.gate
        self.missions = Missions(
            params, self.reference, config.origin, self.gcs_out.send, self.gcs_out.broadcast,
            self.gcs_out.statustext, self.gcs_out.refusal, lambda: self.commander.mode,
            lambda: self.protocol.target_limits(),
        )  # fmt: skip
        self.commander = Commander(params, self.reference, self.gcs_out.statustext, self.missions)
        self.missions.on_mission_replaced = self.commander.on_mission_replaced
        self.telemetry = TelemetryStreams(
            self.commander, config.origin, self._prearm_ok, lambda: self.actuators.healthy
        )
        self.session = SimSession(
            self.sim, config.sim_address, self.recorder, self.counters, airframe.rotor_speed_max,
            self.commander, self.gcs_out.refusal, self._on_new_session,
        )  # fmt: skip
        self.protocol = GcsProtocol(self)
        # 0: no STEP records at all (logging off: not even packed).
        self._step_record_every = 0 if recorder is None else config.step_record_every
        self._param_dirty = False
        self._logging = recorder is not None
        self._logging_failure_told = False
        self._fault_told: str | None = None
        self._reported_mode = (self.commander.mode, self.commander.armed)
        params.on_change(self._on_param_change)
        if recorder is not None:  # logging on: the log starts by saying what it is a log of
            self.recorder.record(Kind.META, encode_json(self._metadata()))

    def _metadata(self) -> dict[str, object]:
        meta = run_metadata(self.airframe.to_dict(), self.params.as_dict(), sys.argv)
        meta["config"] = {
            "sim_address": list(self.config.sim_address),
            "gcs_outputs": [list(a) for a in self.config.gcs_outputs],
            "origin": list(self.config.origin),
            "step_record_every": self.config.step_record_every,
            "signing": self.signing.enabled,  # whether a key was set at start; never the key
        }
        return meta

    # -- the vehicle's time and state ------------------------------------------------------

    @property
    def state(self) -> list[float] | None:
        """The last admitted simulator state (ENU/FLU, :mod:`fofro_core.state`), or None."""
        return self.session.state

    @property
    def state_time_us(self) -> int | None:
        return self.session.time_us

    @property
    def now_s(self) -> float:
        """Vehicle time: the last state's time_usec (DESIGN.md, "Time")."""
        return (self.session.time_us or 0) * 1e-6

    def wall(self) -> float:
        """Wall-clock time (s) of the inputs being handled: read once per loop pass and logged,
        so that replay sees the same value."""
        return self._wall_now

    def state_age_s(self) -> float:
        """Wall seconds since the last simulator state (pre-arm freshness)."""
        return self.session.state_age_s(self.wall())

    @property
    def counters(self) -> dict[str, int]:
        return self.snapshot.counters

    def sync_link_counters(self) -> None:
        self.counters["malformed"] = self.gcs.counters.malformed + self.sim.counters.malformed
        self.counters["signing_dropped"] = self.signing.dropped

    # -- the loop ----------------------------------------------------------------------------

    def run(self, should_stop: Callable[[], bool]) -> None:
        """Serve until ``should_stop()``; each pass waits at most 50 ms for traffic."""
        while not should_stop():
            self.poll(0.05)

    def poll(self, timeout_s: float) -> None:
        """One pass over the UDP sockets (live links only)."""
        if self._sockets is None or self._poller is None:
            raise RuntimeError("offline links: feed inputs through set_wall_time and handle_*")
        sim, gcs = self._sockets
        events = self._poller.poll(timeout_s * 1000.0)
        if events:
            self.set_wall_time(self._clock())
            sim_ready = gcs_ready = False
            for fd, _ in events:
                if fd == sim.fileno():
                    sim_ready = True
                else:
                    gcs_ready = True
            # The simulator first: its answer is on the critical path of the 1 ms step. Ground
            # traffic is served in the slack before the next state and takes effect at that step.
            if sim_ready:
                for data, _ in sim.receive_datagrams(1):
                    self.handle_sim_datagram(data)
            if gcs_ready:
                for data, addr in gcs.receive_datagrams(GCS_DATAGRAMS_PER_POLL):
                    self.handle_gcs_datagram(data, addr)
        self.wall_tasks()
        self.recorder.maybe_flush()
        if self.recorder.failure is not None and not self._logging_failure_told:
            self._logging_failure_told = True
            self.gcs_out.statustext(
                mavlink.MAV_SEVERITY_CRITICAL, f"logging stopped: {self.recorder.failure}"
            )
        if self.signing.enabled:
            self.signing.housekeeping(self._wall_now)

    def set_wall_time(self, wall: float) -> None:
        """The wall time (s) the following inputs are handled at; logged for replay."""
        self._wall_now = wall
        self.recorder.record(Kind.WALL, _DOUBLE.pack(wall))

    def handle_gcs_datagram(self, data: bytes, addr: Address) -> None:
        """One datagram from a ground station (live, or from a log in replay). The log gets
        it with any SETUP_SIGNING key redacted, and the signing verdicts on its signed frames
        (which replay cannot compute without the key) right after it. Only messages signing
        admits act or count towards the link's drop rate."""
        self.recorder.record(Kind.GCS_IN, pack_address(addr) + redact_secrets(data))
        messages = self.gcs.parse(data)
        verdicts = self.signing.take_verdicts()
        if verdicts is not None:
            self.recorder.record(Kind.SIGNING, verdicts)
        for msg in messages:
            if self.signing.admits(msg):
                self.link_health.on_gcs_message(addr, msg)
                self._guarded(self.protocol.on_message, msg, addr)

    def handle_sim_datagram(self, data: bytes) -> None:
        """One datagram from the simulator: its newest ODOMETRY runs a control step; its
        counters report goes into the log with the FC's own link counters."""
        self.recorder.record(Kind.SIM_IN, data)
        fields = self.session.decode(data)
        if fields is not None:
            self._guarded(self._on_state, fields)
        elif self.session.take_report():
            self.record_link_counters()

    def record_link_counters(self) -> None:
        self.link_health.record(self.session.sim_counters)

    def _guarded(self, handler: Callable[..., None], *args: object) -> None:
        try:
            handler(*args)
        except Exception as exc:
            self.gcs_out.refusal(f"input dropped: {type(exc).__name__}: {exc}")

    def wall_tasks(self, wall: float | None = None) -> None:
        """Housekeeping in wall time: hello to a silent simulator, simulator-link loss, and the
        mission protocol's resent requests (ground stations answer in wall time).

        Only a pass that acts is logged, as a TICK with its wall time; replay runs exactly
        those passes, at those times.
        """
        if wall is None:
            wall = self._clock()
        hello, lost = self.session.due(wall, self.params["COM_SIM_LOSS_T"])
        missions_due = self.missions.protocol.due(wall)
        if not (hello or lost or missions_due):
            return
        self._wall_now = wall
        self.recorder.record(Kind.TICK, _DOUBLE.pack(wall))
        if missions_due:
            self.missions.protocol.tick(wall)
        if hello:
            self.session.hello(wall, self.telemetry.heartbeat(self.snapshot))
            if wall - self._gcs_heartbeat_wall >= GCS_HEARTBEAT_WALL_S:
                # Keep ground stations informed in wall time too while the simulator is silent.
                self._gcs_heartbeat_wall = wall
                self.gcs_out.broadcast(self.telemetry.heartbeat(self.snapshot))
        if lost:
            self.session.report_lost()
            self.record_link_counters()
            self.note_mode()

    # -- the control step ------------------------------------------------------------------

    def _on_state(self, fields: OdometryFields) -> None:
        state = self.session.admit(fields, self.wall())
        if state is None:
            return
        time_us = fields[0]
        self.recorder.time_us = time_us
        self._control_step(time_us, state)

    def _rotors_failed(self) -> None:
        """Rotors were declared failed: allocate without them, and re-orient if the attitude
        target cannot hover with the rest."""
        failed = self.actuators.failed
        self.allocator.exclude_rotors(failed)
        self.reorientation.set_failed(failed)
        self.reference.reapply_attitude_target()

    def _on_new_session(self, previous: int, session: int, why: str, time_us: int) -> None:
        """A restarted simulator (:mod:`fofro_core.sim_link`): a new vehicle at a new time.
        It starts disarmed as at boot, telemetry is due from the new time on, the log and
        every ground station hear of it; parameters, peers and counters carry on. Its rotors
        are new too: none is failed until its own ESC telemetry says so."""
        self.commander.on_new_vehicle("simulator restarted: disarmed")
        self.telemetry.restart(time_us)
        self.controller.reset()
        had_failed = bool(self.actuators.failed)
        self.actuators = ActuatorMonitor(self.airframe, self.gcs_out.statustext, self.recorder.event)
        if had_failed:
            self._rotors_failed()  # allocate with all twelve, and the target un-gated
        self.recorder.event(
            {"type": "sim_session", "previous": previous, "session": session, "why": why, "time_us": time_us}
        )
        self.gcs_out.statustext(
            mavlink.MAV_SEVERITY_WARNING,
            f"new simulator session ({why}) at {time_us * 1e-6:.3f} s: vehicle reset, disarmed",
        )
        self.record_link_counters()
        self.note_mode()

    def _control_step(self, time_us: int, state: list[float]) -> None:
        """One step: every state admitted is answered, for its time, whatever happens in the
        step; a simulator in lockstep waits for that answer."""
        try:
            ref, out, speeds = self._control(time_us, state)
        except Exception as exc:  # a fault in our own code, not in an input: fail safe, tell
            ref, out, speeds = self.reference.current, None, _ZERO_ROTORS
            self._control_fault(exc)
        else:
            self._fault_told = None
        self.session.send_actuators(time_us, speeds, self.commander.armed)
        self.steps += 1
        try:
            self.actuators.on_step(self.now_s, speeds, out)
            snap = self.snapshot
            snap.time_us, snap.state, snap.reference, snap.output = time_us, state, ref, out
            snap.logging = None if not self._logging else self.recorder.failure is None
            self.sync_link_counters()
            every = self._step_record_every
            if every and self.recorder.step % every == 0:
                self._record_step(ref, out, speeds, state)
            for message in self.telemetry.due(snap):
                self.gcs_out.broadcast(message)
            self.note_mode()
        finally:
            self.recorder.step = self.steps  # inputs from here on are consumed by the next step

    def _control(
        self, time_us: int, state: list[float]
    ) -> tuple[Reference, ControlOutput | None, Sequence[float]]:
        """The ESC telemetry that came with the state, then commander, reference, STSMC and
        allocation: (reference, output, rotor speeds)."""
        for sample_time_us, index, rpm in self.session.esc_samples:
            if self.actuators.on_esc(time_us, sample_time_us, index, rpm):
                self._rotors_failed()
        if self._param_dirty:
            self._apply_params()
        wall = self.wall()
        self.snapshot.drop_rate_comm = self.link_health.drop_rate_at(wall)
        commander = self.commander
        commander.update(self.now_s, wall, state)
        if not commander.armed:
            self.controller.reset()
            return self.reference.current, None, _ZERO_ROTORS
        ref = self.reference.step()
        try:
            out = self.controller.update(state, ref)
        except AllocationError as exc:
            commander.disarm(force=True, reason=f"control fault, disarmed: {exc}")
            return ref, None, _ZERO_ROTORS
        return ref, out, out.rotor_speeds

    def _control_fault(self, exc: Exception) -> None:
        """A control step raised: this step's rotors are zero, the vehicle disarms, and the
        error is told once (a fault that repeats every step is one fault) and logged with its
        traceback."""
        self.counters["control_faults"] = self.counters.get("control_faults", 0) + 1
        text = f"control step failed: {type(exc).__name__}: {exc}"
        if text == self._fault_told:
            return
        self._fault_told = text
        self.recorder.event({"type": "control_fault", "error": text, "traceback": traceback.format_exc()})
        if self.commander.armed:
            self.commander.disarm(force=True, reason=f"{text}; outputs zero, disarmed")
        else:
            self.gcs_out.statustext(mavlink.MAV_SEVERITY_CRITICAL, text)
        self.note_mode()

    def _record_step(
        self, ref: Reference, out: ControlOutput | None, speeds: Sequence[float], state: Sequence[float]
    ) -> None:
        c, ctl = self.commander, self.controller
        if out is None:
            out = _DISARMED_OUTPUT
        payload = pack_step(
            c.mode.custom_mode, c.armed, ref, ctl.attitude.sliding, ctl.position.sliding, out.force_flu_n,
            out.torque_flu_nm, speeds, state, out.allocated_force_flu_n, out.allocated_torque_flu_nm,
            out.saturated,
        )  # fmt: skip
        self.recorder.record(Kind.STEP, payload)

    def note_mode(self) -> None:
        """Log a change of mode or arming state as an event."""
        c = self.commander
        now = (c.mode, c.armed)
        if now != self._reported_mode:
            self._reported_mode = now
            # Standard modes and the mission protocol: a mode change is announced at once.
            self.gcs_out.broadcast(current_mode(c.mode, c.intended_mode))
            self.gcs_out.broadcast(self.missions.mission_current())
            self.recorder.event(
                {"type": "mode", "mode": c.mode.name, "armed": c.armed, "failsafe": c.failsafe}
            )

    def _chunk_id(self) -> int:
        """The id of a chunked STATUSTEXT: from the step count, 1..65535."""
        return (self.steps % 65535) + 1

    # -- parameters ----------------------------------------------------------------------------

    def _on_param_change(self, name: str, value: float) -> None:
        self._param_dirty = True
        self.recorder.event({"type": "param", "name": name, "value": value})

    def _apply_params(self) -> None:
        """Apply changed gains and prefilter settings at a step boundary; integrals persist."""
        self._param_dirty = False
        p = self.params
        self.controller.set_gains(stsmc_gains(p, "ATT"), stsmc_gains(p, "POS"))
        self.reference.configure(int(p["REF_ORDER"]), p["REF_POS_FC_HZ"], p["REF_ATT_FC_HZ"])
        if p["FD_HOVER_MARGIN"] != self.reorientation.wanted_margin:
            self.reorientation.set_failed(self.actuators.failed, p["FD_HOVER_MARGIN"])
            self.reference.reapply_attitude_target()
        self.check_gain_conditions()

    def check_gain_conditions(self) -> list[str]:
        """(51) and (61) against the (76) disturbance model at TGT_MAX_VEL; violations are
        warnings, relayed as STATUSTEXT."""
        rho_att, rho_pos = disturbance_bounds(self.airframe, self.params["TGT_MAX_VEL"])
        problems = self.controller.check_gain_conditions(rho_att, rho_pos)
        for text in problems:
            self.gcs_out.statustext(mavlink.MAV_SEVERITY_WARNING, text)
        return problems

    def _prearm_ok(self) -> bool:
        return self.commander.prearm_problem(self.state_age_s(), self.state) is None

    def close(self) -> str | None:
        """Close the links and save the signing state; what went wrong saving it, if anything."""
        self.sim.close()
        self.gcs.close()
        return self.signing.close()


def _open_links(config: OnboardConfig) -> tuple[UdpMavlink, UdpMavlink]:
    """The simulator link (MAVLink 2 only, connected to the simulator: the kernel delivers
    its datagrams only) and the GCS link. Raises OSError, closing what it opened."""
    sim = UdpMavlink(config.sim_bind, SYSTEM_ID, COMPONENT_ID, mavlink1=False)
    try:
        sim.connect(config.sim_address)
        return sim, UdpMavlink(config.gcs_bind, SYSTEM_ID, COMPONENT_ID)
    except OSError:
        sim.close()
        raise
