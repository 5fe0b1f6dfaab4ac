"""The flight controller's side of the simulator session (DESIGN.md, "Framing, peers and
sessions" and "Time").

- Peer: the link is connected to the simulator's address, so the kernel delivers datagrams
  from that address only (a forged state from any other port never arrives), and it takes
  MAVLink 2 only.
- States in: ODOMETRY, NED/FRD on the wire, converted once to the controller's ENU/FLU state.
  A state that is not finite or not a unit quaternion is refused; a state the simulator
  resends (its answer was lost) is answered again with the same frame and never stepped twice;
  an older one (a late or duplicated datagram) is dropped unanswered (``late_states``); one
  more than :data:`~fofro_core.sim_link.MAX_STATE_LEAD_US` ahead of the last is refused and
  never moves the clock (``time_jumps``).
- Sessions (:mod:`fofro_core.sim_link`): a state with another session number than the last
  one's, or a state back in time or far ahead after the link was lost, starts a new session:
  the loop resets to a disarmed vehicle at that state (``on_new_session``).
- Counters: the simulator's counters report (NAMED_VALUE_INT) is kept in
  :attr:`SimSession.sim_counters` for the log.
- Rotor telemetry in: the ESC_STATUS frames that come in a state's datagram, before it (the
  simulator's format, DESIGN.md), as :attr:`SimSession.esc_samples`; the loop reads them once
  the state is admitted.
- Actuators out: one HIL_ACTUATOR_CONTROLS per stepped state, rotor speeds normalised by the
  airframe's Ω_max, echoing the state's ``time_usec``.
- Wall-clock housekeeping: a heartbeat to the simulator every :data:`SIM_HELLO_PERIOD_S` until
  it answers (so it learns our address; a restarted one is joined that fast), and the
  link-loss timeout COM_SIM_LOSS_T (wall time: in lockstep, vehicle time stands still while
  the simulator is gone).

Everything sent is recorded (SIM_OUT); the loop records what came in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from fofro_core import frames
from fofro_core.sim_link import MAX_STATE_LEAD_US, SIM_COUNTER_NAMES
from fofro_core.state import ATTITUDE
from fofro_core.udp_link import Address, Link, split_frames
from fofro_core.wire import ESC_STATUS, HIL_ACTUATOR_CONTROLS, ODOMETRY_STATE
from fofro_fc.commander import Commander
from fofro_fc.recording import Kind, Recorder

M = mavlink
# Heartbeats to a silent simulator (wall time): cheap, and a restarted sim waits for one
# before it can send its first state.
SIM_HELLO_PERIOD_S = 0.1
UNIT_SQUARED_NORM = (0.99, 1.01)  # bounds of a state quaternion's squared norm, exclusive

# One ODOMETRY's values as the loop uses them (:data:`~fofro_core.wire.ODOMETRY_STATE`): time_usec,
# x, y, z (NED), q[4] (FRD → NED), vx, vy, vz (FRD), rollspeed, pitchspeed, yawspeed (FRD), and
# the session number (reset_counter).
OdometryFields = tuple[
    int, float, float, float, float, float, float, float, float, float, float, float, float, float, int
]
# on_new_session(previous session number, new one, why, its time_usec): reset the vehicle.
NewSessionHandler = Callable[[int, int, str, int], None]
_REPORT_NAMES = {name: counter for counter, name in SIM_COUNTER_NAMES.items()}
# One ESC_STATUS: time_usec, index (the first rotor, 0-based), rpm of four rotors (see
# fofro_core.constants.ESC_RPM_PER_SPEED_UNIT).
EscSample = tuple[int, int, tuple[int, int, int, int]]
_NO_ESC: tuple[EscSample, ...] = ()


class SimSession:
    """The FC's end of the session with one simulator.

    Args:
        link: the simulator link (a UDP endpoint, or an offline codec in replay).
        address: the simulator's address: states are answered there.
        recorder: receives every frame sent.
        counters: the FC's input counters ("refused_states", "time_jumps", "late_states",
            "repeated_states", "sim_sessions").
        rotor_speed_max: the airframe's Ω_max, which normalises the actuator outputs.
        commander: told when the link is lost and restored (its failsafe).
        refuse: ``refuse(text)`` counts a refused input and says why, rate-limited.
        on_new_session: called when a state starts a new session, before it is admitted.
    """

    def __init__(
        self,
        link: Link,
        address: Address,
        recorder: Recorder,
        counters: dict[str, int],
        rotor_speed_max: float,
        commander: Commander,
        refuse: Callable[[str], None],
        on_new_session: NewSessionHandler,
    ) -> None:
        self.link = link
        self.address = address
        self.recorder = recorder
        self.counters = counters
        for name in ("refused_states", "time_jumps", "late_states", "repeated_states", "sim_sessions"):
            counters.setdefault(name, 0)
        self.commander = commander
        self._refuse = refuse
        self._on_new_session = on_new_session
        self.session_number: int | None = None
        self.sim_counters: dict[str, int] = {}  # the simulator's last counters report
        self._report_pending = False
        self._scale = 1.0 / rotor_speed_max
        self.state: list[float] | None = None
        self.time_us: int | None = None
        self.last_state_wall = -math.inf
        self.link_lost = False
        self._last_hello_wall = -math.inf
        self._last_actuator_frame: bytes | None = None
        self.esc_samples: tuple[EscSample, ...] = _NO_ESC
        """The ESC_STATUS of the last decoded datagram, in order."""

    # -- states in ---------------------------------------------------------------------------

    def decode(self, data: bytes) -> OdometryFields | None:
        """The newest ODOMETRY of a datagram, or None; its ESC_STATUS go to :attr:`esc_samples`."""
        self.esc_samples = _NO_ESC
        f = ODOMETRY_STATE.unpack(data)
        if f is not None:
            # The hot path: a datagram that is exactly one ODOMETRY (the simulator's format).
            self.link.counters.messages += 1
            return f
        frames = split_frames(data)
        if frames is not None and len(frames) > 1:
            # The simulator's format with rotor telemetry: ESC_STATUS frames, then ODOMETRY.
            handled, odometry = self._decode_fast(frames)
            if handled:
                return odometry
        latest = None
        for msg in self.link.parse(data):
            msg_id = msg.get_msgId()
            if msg_id == M.MAVLINK_MSG_ID_ODOMETRY:
                latest = msg
            elif msg_id == M.MAVLINK_MSG_ID_NAMED_VALUE_INT:
                counter = _REPORT_NAMES.get(msg.name)
                if counter is not None:
                    self.sim_counters[counter] = msg.value
                    self._report_pending = True
        if latest is None:
            return None
        m = latest
        return (
            m.time_usec, m.x, m.y, m.z, m.q[0], m.q[1], m.q[2], m.q[3], m.vx, m.vy, m.vz,
            m.rollspeed, m.pitchspeed, m.yawspeed, m.reset_counter,
        )  # fmt: skip

    def _decode_fast(self, frames: list[bytes]) -> tuple[bool, OdometryFields | None]:
        """(True, the last ODOMETRY or None) for frames that are all ESC_STATUS or ODOMETRY
        (the fast codecs), else (False, None): the general path's. ESC_STATUS is not in
        pymavlink's common dialect, so only this path reads it (:mod:`fofro_core.wire`)."""
        odometry = None
        esc = []
        for frame in frames:
            e = ESC_STATUS.unpack(frame)
            if e is not None:
                esc.append((e[0], e[13], (e[1], e[2], e[3], e[4])))
                continue
            o = ODOMETRY_STATE.unpack(frame)
            if o is None:
                return False, None
            odometry = o
        self.link.counters.messages += len(frames)
        self.esc_samples = tuple(esc)
        return True, odometry

    def admit(self, fields: OdometryFields, wall: float) -> list[float] | None:
        """The ENU/FLU state to step on, now the vehicle's state, or None when this ODOMETRY runs
        no control step (refused, answered again, late). ``wall`` is the wall time it is
        handled at. A state that starts a new session calls ``on_new_session`` first."""
        time_usec, session = fields[0], fields[-1]
        state = frames.odometry_values_to_state(fields)
        low, high = UNIT_SQUARED_NORM
        q0, q1, q2, q3 = state[ATTITUDE]
        if not math.isfinite(sum(state)) or not low < q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3 < high:
            self.counters["refused_states"] += 1
            self._refuse("simulator state refused: not finite or not a unit quaternion")
            return None
        last = self.time_us
        if last is not None:
            why = self._new_session_reason(time_usec, session)
            if why is not None:
                self.counters["sim_sessions"] += 1
                self._on_new_session(self.session_number or 0, session, why, time_usec)
            elif time_usec == last:
                if self._last_actuator_frame is not None:
                    # The simulator resent a state whose answer it missed: answer again, but do
                    # not step again, or the integrals and the prefilter would advance twice.
                    self.counters["repeated_states"] += 1
                    self._send(self._last_actuator_frame)
                return None
            elif time_usec < last:
                self.counters["late_states"] += 1  # overtaken or duplicated on the way
                return None
            elif time_usec - last > MAX_STATE_LEAD_US:
                self.counters["refused_states"] += 1
                self.counters["time_jumps"] += 1
                self._refuse(
                    f"simulator state refused: time {time_usec * 1e-6:.3f} s is "
                    f"{(time_usec - last) * 1e-6:.3f} s ahead of the last state "
                    f"({MAX_STATE_LEAD_US * 1e-6:g} s at most)"
                )
                return None
        self.session_number = session
        self.last_state_wall = wall
        if self.link_lost:
            self.link_lost = False
            self.commander.on_sim_link_restored()
        self.state, self.time_us = state, time_usec
        return state

    def take_report(self) -> bool:
        """Whether a counters report came since the last call (:attr:`sim_counters`)."""
        pending, self._report_pending = self._report_pending, False
        return pending

    def _new_session_reason(self, time_usec: int, session: int) -> str | None:
        """Why a state starts a new session, or None (see the module docstring). After the
        link was lost, a time that runs back or leaps ahead is a restarted simulator even
        when it drew the same session number."""
        assert self.time_us is not None
        if session != self.session_number:
            return f"session number {self.session_number} became {session}"
        if self.link_lost and time_usec < self.time_us:
            return "time went back after the link was lost"
        if self.link_lost and time_usec - self.time_us > MAX_STATE_LEAD_US:
            return "time leapt ahead after the link was lost"
        return None

    # -- actuators out ---------------------------------------------------------------------

    def send_actuators(self, time_usec: int, rotor_speeds: Sequence[float], armed: bool) -> None:
        """HIL_ACTUATOR_CONTROLS answering the state of ``time_usec`` (DESIGN.md)."""
        scale = self._scale
        frame = HIL_ACTUATOR_CONTROLS.pack(
            self.link.mav,
            time_usec,
            M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
            *[w * scale for w in rotor_speeds],
            0.0,
            0.0,
            0.0,
            0.0,
            M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0,
        )  # fmt: skip; wire order: time_usec, flags, controls[16], mode
        self._send(frame)
        self._last_actuator_frame = frame

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self._send(self.link.pack(msg))

    def _send(self, frame: bytes) -> None:
        self.link.send_bytes(frame, self.address)
        self.recorder.record(Kind.SIM_OUT, frame)

    # -- wall-clock housekeeping -------------------------------------------------------------

    def due(self, wall: float, loss_timeout_s: float) -> tuple[bool, bool]:
        """(hello, lost): whether a hello is due at ``wall``, and whether the link has just
        been lost (no state for ``loss_timeout_s`` of wall time, not yet reported)."""
        if self.state is not None and wall - self.last_state_wall <= loss_timeout_s:
            return False, False
        hello = wall - self._last_hello_wall >= SIM_HELLO_PERIOD_S
        lost = self.state is not None and not self.link_lost
        return hello, lost

    def report_lost(self) -> None:
        """The link is lost (see :meth:`due`): the commander's failsafe zeroes the outputs."""
        self.link_lost = True
        self.commander.on_sim_link_lost()

    def hello(self, wall: float, heartbeat: mavlink.MAVLink_message) -> None:
        """Until the simulator answers (or after it went quiet) say hello, so it learns our
        address."""
        self._last_hello_wall = wall
        self.send(heartbeat)

    def state_age_s(self, wall: float) -> float:
        """Wall seconds since the last state: in lockstep vehicle time stands still while the
        simulator is gone, so freshness is a wall-clock question."""
        return wall - self.last_state_wall
