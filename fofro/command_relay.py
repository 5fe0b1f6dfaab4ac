"""The relay of a closed-loop what-if (:mod:`fofro.closed_loop`): it stands between the FC and
the simulator and hands the FC the logged GCS datagrams at the control steps they took effect at.

Pacing: each logged GCS datagram is handed to the FC between the same two control steps as in
the original flight. The :class:`CommandReplayer` relays the FC ↔ simulator link (the FC's
``--sim`` points at the relay), so the new run's vehicle time is the ``time_usec`` of the
ODOMETRY relayed, and the simulator (in lockstep) cannot send the next state before the relay
passes the FC's answer on. When the FC has answered the state of step n − 1, the relay sends
it every logged datagram tagged with step ≤ n (the tag is the step the datagram took effect
at), then a PING, and holds the answer until the FC's PING reply shows that it has read them
all; only then can state n come. Whichever socket the FC serves first, the datagrams take
effect at step n, as they did. (Pacing on telemetry instead, i.e. sending once a
LOCAL_POSITION_NED stamp reaches the logged time, lagged by up to 40 steps at speed ``max`` on
a loaded 2-core machine: a listener's wall-clock latency is multiplied by the speed-up.) The
FC's telemetry goes to the replayer's GCS socket, which collects COMMAND_ACK and STATUSTEXT and
sends a GCS HEARTBEAT every wall-clock second (the GCS-loss failsafe counts wall time too);
the logged heartbeats are replayed as well.
"""

from __future__ import annotations

import bisect
import select
import socket
import sys
import time
from collections import Counter
from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mavlink

from fofro.stack import Stack
from fofro_core.cliutil import progress_printer
from fofro_core.constants import DT_US
from fofro_core.udp_link import Address, MavlinkCodec, split_frames
from fofro_core.wire import HIL_ACTUATOR_CONTROLS, ODOMETRY, WireCodec

M = mavlink
HEARTBEAT_PERIOD_S = 1.0  # wall time
PROBE_TIMEOUT_S = 2.0  # wall time for the FC to answer a PING probe
SELECT_TIMEOUT_S = 0.05  # wall time; bounds how late a heartbeat or a dead part is noticed
PROGRESS_STEP_S = 0.1  # vehicle time between progress lines
DEFAULT_GCS_IDS = (255, 190)  # MAVProxy's, for a log whose GCS stream has no valid frame


def _time_us(codec: WireCodec, data: bytes) -> int | None:
    """``time_usec`` of the last ``codec`` message in a datagram (the simulator's ODOMETRY or
    the FC's HIL_ACTUATOR_CONTROLS answer, which carries the time of the state it answers),
    or None."""
    out = None
    for frame in split_frames(data) or ():
        fields = codec.unpack(frame)
        if fields is not None:
            out = fields[0]  # time_usec, the first field in wire order of both messages
    return out


def _receive(sock: socket.socket) -> tuple[bytes, Address] | None:
    """One datagram from a non-blocking socket, or None if there is none."""
    try:
        return sock.recvfrom(65535)
    except BlockingIOError:
        return None


def gcs_ids(datagrams: Sequence[tuple[int, bytes]]) -> tuple[int, int]:
    """(system, component) of the logged ground station: the source of its first valid frame."""
    codec = MavlinkCodec(*DEFAULT_GCS_IDS)
    for _, data in datagrams:
        for msg in codec.parse(data):
            return msg.get_srcSystem(), msg.get_srcComponent()
    return DEFAULT_GCS_IDS


class CommandReplayer:
    """Relays the FC ↔ simulator link and hands the log's GCS datagrams to the FC between the
    control steps the original handled them between (see the module docstring).

    Args:
        gcs_sock: bound UDP socket the FC sends its telemetry to; the datagrams go out from it.
        sim_sock: bound UDP socket the FC takes for the simulator.
        fc_gcs: the FC's GCS link address.
        sim: the simulator's address.
        datagrams: (vehicle time µs of the state that runs the step a datagram is tagged
            with, datagram), in log order (:func:`logs.whatif.due_datagrams`).
        step_times_us: vehicle times of the logged control steps, ascending.
        gcs_system, gcs_component: the logged ground station's MAVLink ids; the replayer's own
            heartbeats and PING probes come from that system, component + 1.
    """

    def __init__(self, gcs_sock: socket.socket, sim_sock: socket.socket, fc_gcs: Address, sim: Address,
                 datagrams: Sequence[tuple[int, bytes]], step_times_us: Sequence[int],
                 gcs_system: int, gcs_component: int) -> None:  # fmt: skip
        self.gcs_sock, self.sim_sock = gcs_sock, sim_sock
        for sock in (gcs_sock, sim_sock):
            sock.setblocking(False)
        self.fc_gcs, self.sim = fc_gcs, sim
        self.fc_sim: Address | None = None  # where the FC's simulator link sends from
        self.datagrams = datagrams
        self.step_times_us = step_times_us
        self.sent = 0
        self.vehicle_time_us = -1  # of the last state relayed to the FC
        self.answered_time_us = -1  # of the last state the FC answered
        self.acks: Counter[tuple[int, int]] = Counter()
        self.texts: list[str] = []
        self.probe_timeouts = 0
        self._component = (gcs_component + 1) % 256  # never byte-equal to a logged frame
        self._own = MavlinkCodec(gcs_system, self._component)
        self._ping_seq = 0

    def _heartbeat(self) -> None:
        msg = M.MAVLink_heartbeat_message(
            M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3
        )
        self.gcs_sock.sendto(self._own.pack(msg), self.fc_gcs)

    def _telemetry(self, data: bytes) -> bool:
        """Collect COMMAND_ACK and STATUSTEXT; True if ``data`` answers the current probe."""
        answered = False
        for msg in self._own.parse(data):
            if isinstance(msg, M.MAVLink_statustext_message):
                self.texts.append(msg.text)
            elif isinstance(msg, M.MAVLink_ping_message):
                answered |= msg.seq == self._ping_seq and msg.target_component == self._component
            elif isinstance(msg, M.MAVLink_command_ack_message):
                self.acks[(msg.command, msg.result)] += 1
        return answered

    def _next_state_us(self) -> int:
        """Vehicle time of the state the simulator sends next (the logged step times)."""
        times = self.step_times_us
        if self.vehicle_time_us < 0:
            return times[0] if times else 0
        i = bisect.bisect_right(times, self.vehicle_time_us)
        return times[i] if i < len(times) else self.vehicle_time_us + DT_US

    def _deliver_due(self) -> None:
        """Send the datagrams due before the next state, then wait until the FC has read
        them: it answers a PING only after every datagram that preceded it."""
        limit, first = self._next_state_us(), self.sent
        while self.sent < len(self.datagrams) and self.datagrams[self.sent][0] <= limit:
            self.gcs_sock.sendto(self.datagrams[self.sent][1], self.fc_gcs)
            self.sent += 1
        if self.sent == first:
            return
        self._ping_seq = (self._ping_seq + 1) & 0xFFFFFFFF
        self.gcs_sock.sendto(self._own.pack(M.MAVLink_ping_message(0, self._ping_seq, 0, 0)), self.fc_gcs)
        deadline = time.monotonic() + PROBE_TIMEOUT_S
        while (left := deadline - time.monotonic()) > 0:
            select.select([self.gcs_sock], [], [], left)
            got = _receive(self.gcs_sock)
            if got is not None and self._telemetry(got[0]):
                return
        self.probe_timeouts += 1

    def _relay(self, data: bytes, addr: Address) -> None:
        if addr != self.sim:  # the FC's answer (or hello): the next state follows it
            self.fc_sim = addr
            t_us = _time_us(HIL_ACTUATOR_CONTROLS, data)
            if t_us is not None:
                self.answered_time_us = max(self.answered_time_us, t_us)
            self._deliver_due()
            self.sim_sock.sendto(data, self.sim)
            return
        t_us = _time_us(ODOMETRY, data)
        if t_us is not None:
            self.vehicle_time_us = max(self.vehicle_time_us, t_us)
        if self.fc_sim is not None:
            self.sim_sock.sendto(data, self.fc_sim)

    def run(self, end_us: int, stack: Stack, wall_budget_s: float) -> str | None:
        """Relay and replay until every datagram is sent and the FC has answered the state at
        ``end_us`` (so its step is done and logged before the stack is stopped); None, or why
        the run failed."""
        progress = progress_printer(end_us * 1e-6, unit="vehicle s")
        start = time.monotonic()
        next_heartbeat = start
        shown = -1.0
        while self.sent < len(self.datagrams) or self.answered_time_us < end_us:
            now = time.monotonic()
            if now - start > wall_budget_s:
                t = max(self.vehicle_time_us, 0) * 1e-6
                return f"timed out after {wall_budget_s:.0f} s wall time at vehicle time {t:.3f} s"
            if now >= next_heartbeat and self.fc_sim is not None:
                self._heartbeat()
                next_heartbeat += HEARTBEAT_PERIOD_S
            failed = stack.failed()
            if failed:
                return "; ".join(failed)
            select.select([self.sim_sock, self.gcs_sock], [], [], SELECT_TIMEOUT_S)
            # Non-blocking reads: relaying may have drained a socket select found readable.
            if (got := _receive(self.sim_sock)) is not None:
                self._relay(*got)
            if (got := _receive(self.gcs_sock)) is not None:
                self._telemetry(got[0])
            if progress is not None and self.vehicle_time_us * 1e-6 >= shown + PROGRESS_STEP_S:
                shown = self.vehicle_time_us * 1e-6
                progress(shown)
        if progress is not None:
            print(file=sys.stderr)
        return None
