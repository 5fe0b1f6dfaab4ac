"""The simulator link: a :class:`~sim_bridge.plant.RigidBodyPlant` served over UDP MAVLink 2.

DESIGN.md, "Processes and links", "Framing, peers and sessions" and "Time". The sim binds
``127.0.0.1:<port>`` and the FC is the client.

Session (:mod:`sim_bridge.fc_session`): the sim serves one FC, the first to speak, while it
is alive, and names its session in every ODOMETRY's ``reset_counter``.

- Sim → FC, once per step: ODOMETRY with ``time_usec = k · dt`` (integer µs from the step
  counter k), pose in LOCAL_NED, twist in BODY_FRD, fields from
  :func:`fofro_core.frames.state_to_odometry`, covariances unknown (NaN).
- Sim → FC, when the plant models motors (:attr:`~sim_bridge.plant.RigidBodyPlant.models_motors`):
  every :data:`~fofro_core.constants.ESC_PERIOD_US` of sim time (100 Hz) the state's datagram
  starts with three ESC_STATUS (``index`` 0, 4, 8) carrying each rotor's measured speed at
  that ``time_usec``, so the FC reads them before the state they belong to
  (:func:`~sim_bridge.sensing.esc_status_frames`).
- FC → sim: HIL_ACTUATOR_CONTROLS answering that ``time_usec``; ``controls[0..11]`` are rotor
  1..12 speeds normalised by the plant airframe's Ω_max. The ``mode`` (armed) and ``flags``
  (LOCKSTEP) bytes are not interpreted: the commands are applied as physics either way, and a
  disarmed FC sends zeros.

Pacing:

- lockstep (``speed=None``): state(t) → wait for the answer to t → integrate → state(t + dt).
  No answer within the resend timeout → send the same ODOMETRY again (counted); the timeout
  follows the round trip and states may be sent twice under loss (:mod:`sim_bridge.resend`).
  An answer to an earlier state (a duplicate, or the answer to the second copy) is counted as
  a ``duplicate`` and never steps the plant; an answer to a state never sent is ``stale``.
- paced (``speed=N``): step k starts at wall time ``anchor + k·dt/N`` (perf_counter, sleep then
  spin). An answer that misses its step's slot is late: the step is integrated with the last
  applied command (zero-order hold, counted) and the clock moves on. If no answer comes for
  :data:`ESC_SIGNAL_TIMEOUT_S` of sim time, the rotors stop, as ESCs do when their signal
  goes. The step periods' deviations from ``dt/N`` are kept in a 1 µs histogram.

The counters go to the FC too, once a second of wall time and at the end, so that its flight
log holds them.

Anything that arrives on the socket is counted and never stops the loop.

(The module is about 450 lines: it is the one loop that paces, answers and counts;
the session, resend policy, sensing and period statistics are in modules of their own.)
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections.abc import Sequence
from dataclasses import asdict

from pymavlink.dialects.v20 import common as mavlink2

from fofro_core.constants import (
    ESC_PERIOD_US,
    LOCALHOST,
    VEHICLE_SYSTEM_ID,  # actuator commands come from it only
)
from fofro_core.frames import state_to_odometry
from fofro_core.udp_link import frame_refusal, split_frames
from fofro_core.wire import HIL_ACTUATOR_CONTROLS, ODOMETRY
from sim_bridge.fc_session import COUNTERS_PERIOD_S, FcSession, SimLinkCounters
from sim_bridge.period_stats import PeriodStats
from sim_bridge.plant import RigidBodyPlant
from sim_bridge.resend import Duplication, ResendTimer
from sim_bridge.sensing import StateReport, esc_status_frames

SIM_SYSTEM_ID = 1
SIM_COMPONENT_ID = mavlink2.MAV_COMP_ID_USER1
ESC_SIGNAL_TIMEOUT_S = 0.5
# Linux sleeps overshoot by ~50-100 µs; sleep until this close to a deadline, then spin.
SPIN_S = 0.0003
IDLE_POLL_S = 0.1  # longest blocking wait, so a stop request is seen within 0.1 s
RECV_BYTES = 2048

_UNKNOWN_COVARIANCE = [math.nan] * 21  # MAVLink: NaN in the first element means unknown
_ZERO_ROTORS = [0.0] * 12

Address = tuple[str, int]


def open_socket(port: int, host: str = LOCALHOST) -> socket.socket:
    """A UDP socket bound to ``host:port`` (port 0 picks a free one). Raises OSError."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    return sock


class SimServer:
    """The sim's lockstep / paced loop over an already bound UDP socket (see module docstring).

    Args:
        plant: the plant to serve; its ``dt_s`` must be a whole number of microseconds.
        sock: a bound UDP socket; the server closes it in :meth:`close`.
        speed: None for lockstep as fast as possible, else the real-time factor N > 0.
        resend_timeout_s: a fixed lockstep wall-clock wait before resending the pending
            state, or None to follow the round trip (:class:`~sim_bridge.resend.ResendTimer`).
        duration_s: stop after this much sim time, or None to run until :meth:`stop`.
        state_report: turns the true state into the reported one (delay, noise), or None to
            report the truth.
        duplication: "auto", "on" or "off": send each state twice (see
            :class:`~sim_bridge.resend.Duplication`).
        session: the session number in ODOMETRY's ``reset_counter``, or None to draw one.
    """

    def __init__(
        self,
        plant: RigidBodyPlant,
        sock: socket.socket,
        speed: float | None = None,
        resend_timeout_s: float | None = None,
        duration_s: float | None = None,
        state_report: StateReport | None = None,
        duplication: str = "auto",
        session: int | None = None,
    ) -> None:
        dt_us = plant.dt_s * 1e6
        if abs(dt_us - round(dt_us)) > 1e-6 or round(dt_us) < 1:
            raise ValueError(f"plant step {plant.dt_s} s is not a whole number of microseconds")
        self.plant = plant
        self.state_report = state_report
        self.sock = sock
        sock.setblocking(False)  # waits happen in select(), see _receive
        self._rlist = (sock,)
        self.speed = speed
        self.resend = ResendTimer(resend_timeout_s)
        self.duplication = Duplication(duplication)
        self.dt_us = round(dt_us)
        self.max_steps = None if duration_s is None else round(duration_s / plant.dt_s)
        self.counters = SimLinkCounters()
        self.fc = FcSession(self.counters, session)
        self.period_stats = PeriodStats(plant.dt_s / speed) if speed is not None else None
        self._counters_sent_at = -math.inf
        self.wall_s = 0.0
        self._omega_max = plant.airframe.rotor_speed_max
        self._esc = plant.models_motors
        self._mav = mavlink2.MAVLink(None, srcSystem=SIM_SYSTEM_ID, srcComponent=SIM_COMPONENT_ID)
        self._step = 0
        self._stop = False

    @property
    def time_usec(self) -> int:
        """Simulation time of the pending state, µs."""
        return self._step * self.dt_us

    def stop(self) -> None:
        """Ask the loop to return (safe from a signal handler); seen within 0.1 s."""
        self._stop = True

    def close(self) -> None:
        self.sock.close()

    def run(self) -> SimLinkCounters:
        """Wait for the FC, then serve until :meth:`stop` or the duration; returns the counters."""
        start = self._counters_sent_at = time.perf_counter()
        try:
            self._wait_for_peer()
            if self.speed is None:
                self._run_lockstep()
            else:
                self._run_paced(self.speed)
        finally:
            self.wall_s = time.perf_counter() - start
            self._send_counters()
        return self.counters

    # -- loops -------------------------------------------------------------------------------

    def _wait_for_peer(self) -> None:
        while self.fc.peer is None and not self._stop:
            got = self._receive(time.perf_counter() + IDLE_POLL_S, spin=False)
            if got is not None:
                self._accept(*got)

    def _done(self) -> bool:
        return self._stop or (self.max_steps is not None and self._step >= self.max_steps)

    def _run_lockstep(self) -> None:
        timer, duplication, counters, fc = self.resend, self.duplication, self.counters, self.fc
        perf = time.perf_counter
        # (time_usec, round trip, copies its resends sent) of the last state stepped after a
        # resend: once its answers (the one that stepped, then duplicates) outnumber those
        # copies, its first send was answered, only late, and the round trip is a true one;
        # else the round lost a datagram (resend.py).
        resent: tuple[int, float, int] | None = None
        while not self._done():
            packet = self._pack_state()
            # Before the send: on a shared core the receiver can run before sendto returns.
            first_send = perf()
            sent = self._send_state(packet)
            attempt = 0
            deadline = first_send + timer.timeout_s(0)
            rotors = None
            while rotors is None and not self._stop:
                got = self._receive(deadline, spin=False)
                if got is None:
                    if self._stop:
                        break
                    attempt += 1
                    counters.resends += 1
                    sent += self._send_state(packet)
                    deadline = perf() + timer.timeout_s(attempt)
                else:
                    rotors = self._accept(*got)
                    if resent is not None and fc.duplicates_of(resent[0]) >= resent[2]:
                        timer.record(resent[1])
                        resent = None
            if rotors is not None:
                round_trip = perf() - first_send
                if resent is not None:
                    timer.record_loss()  # the resent state's answers never outnumbered those copies
                    resent = None
                if attempt == 0:
                    timer.record(round_trip)
                else:
                    resent = (self.time_usec, round_trip, duplication.copies * attempt)
                duplication.count(sent, fc.take_answers())
                self.plant.step(rotors)
                self._step += 1
                counters.steps += 1
                if first_send - self._counters_sent_at >= COUNTERS_PERIOD_S:
                    self._send_counters()

    def _run_paced(self, speed: float) -> None:
        period = self.plant.dt_s / speed
        esc_steps = round(ESC_SIGNAL_TIMEOUT_S / self.plant.dt_s)
        perf = time.perf_counter
        stats = self.period_stats
        assert stats is not None
        held = _ZERO_ROTORS
        last_answer = self._step
        anchor, anchor_step = perf(), self._step
        last_release = None
        # Each state is packed as soon as it is integrated, so that at its slot only the
        # sendto is left: the period statistics time that release, taken just before sendto.
        packet = self._pack_state()
        while not self._done():
            _wait_until(anchor + (self._step - anchor_step) * period)
            release = perf()
            if last_release is not None:
                stats.record(release - last_release)
            last_release = release
            sent = self._send_state(packet)
            deadline = anchor + (self._step + 1 - anchor_step) * period
            rotors = None
            while rotors is None:
                got = self._receive(deadline, spin=True)
                if got is None:
                    break
                rotors = self._accept(*got)
            if rotors is None:
                self.counters.late += 1
                if self._step - last_answer >= esc_steps:
                    held = _ZERO_ROTORS
                rotors = held
            else:
                held, last_answer = rotors, self._step
            self.duplication.count(sent, self.fc.take_answers())
            self.plant.step(rotors)
            self._step += 1
            self.counters.steps += 1
            packet = self._pack_state()
            now = perf()
            if now - self._counters_sent_at >= COUNTERS_PERIOD_S:
                self._send_counters()
            if now > deadline + period:
                # The loop cannot keep this pace: restart the schedule from now instead of
                # bursting steps to catch up.
                self.counters.overruns += 1
                anchor, anchor_step = now, self._step

    # -- I/O ---------------------------------------------------------------------------------

    def _pack_state(self) -> bytes:
        """ODOMETRY for the pending state; packed once per plant step (resends reuse it)."""
        state = self.plant.state
        if self.state_report is not None:
            state = self.state_report(state)
        o = state_to_odometry(state)
        esc = b""
        if self._esc and self.time_usec % ESC_PERIOD_US == 0:
            esc = esc_status_frames(self._mav, self.time_usec, self.plant.rotor_speeds)
        return esc + ODOMETRY.pack(
            self._mav, self.time_usec, o["x"], o["y"], o["z"], *o["q"], o["vx"], o["vy"], o["vz"],
            o["rollspeed"], o["pitchspeed"], o["yawspeed"], *_UNKNOWN_COVARIANCE, *_UNKNOWN_COVARIANCE,
            mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, self.fc.session,
            mavlink2.MAV_ESTIMATOR_TYPE_NAIVE, 100,  # reset_counter: the session; quality: ground truth
        )  # fmt: skip

    def _send_state(self, packet: bytes) -> int:
        """Send the state once, or twice while duplication is on; returns the copies sent."""
        copies = self.duplication.copies
        self._send(packet)
        if copies == 2:
            self._send(packet)
            self.counters.doubled += 1
        return copies

    def _send(self, packet: bytes) -> None:
        peer = self.fc.peer
        if peer is None:
            return
        try:
            self.sock.sendto(packet, peer)
        except OSError:
            self.counters.socket_errors += 1

    def _send_counters(self) -> None:
        self._counters_sent_at = time.perf_counter()
        self._send(self.fc.counters_report(self._mav, self.time_usec))

    def _receive(self, deadline: float, spin: bool) -> tuple[bytes, Address] | None:
        """The next datagram before ``deadline`` (perf_counter s), or None. With ``spin``
        the last :data:`SPIN_S` is polled instead of slept, for accurate pacing.

        Waits in select(), whose timeout has µs resolution; a socket timeout goes through
        poll() in whole milliseconds, which would wreck a 1 ms period.
        """
        sock, rlist = self.sock, self._rlist
        while not self._stop:
            remaining = deadline - time.perf_counter()
            if remaining <= 0.0:
                return None
            if spin:
                remaining = remaining - SPIN_S if remaining > SPIN_S else 0.0
            if not select.select(rlist, (), (), min(remaining, IDLE_POLL_S))[0]:
                continue
            try:
                return sock.recvfrom(RECV_BYTES)
            except BlockingIOError:
                continue
            except OSError:
                self.counters.socket_errors += 1
                time.sleep(0.001)  # a persistent socket error must not spin the CPU
        return None

    def _answer(self, time_usec: int, controls: Sequence[float]) -> list[float] | None:
        """An answer from the FC: the rotor speeds if it answers the pending state."""
        if self.fc.answers_pending(time_usec, self.time_usec, self.dt_us):
            return self._rotor_speeds(controls)
        return None

    def _accept(self, data: bytes, addr: Address) -> list[float] | None:
        """Handle one datagram; the rotor speeds if it answers the pending state, else None."""
        c = self.counters
        fields = HIL_ACTUATOR_CONTROLS.unpack(data)
        if fields is not None and HIL_ACTUATOR_CONTROLS.source(data)[0] == VEHICLE_SYSTEM_ID:
            # The hot path: one well-formed answer per datagram (the general path is below).
            if not self.fc.admit(addr):
                return None
            return self._answer(fields[0], fields[2:14])  # time_usec, flags, controls[16], mode
        frames = split_frames(data)
        if frames is None:
            c.malformed += 1
            return None
        for frame in frames:
            if frame_refusal(frame, mavlink1=False, verify_signature=None) is not None:
                c.malformed += 1  # the sim link is MAVLink 2 only, and has no signing
                continue
            try:
                msg = self._mav.decode(bytearray(frame))
            except Exception:  # pymavlink raises MAVError, struct.error and more on bad bytes
                c.malformed += 1
                continue
            if isinstance(msg, mavlink2.MAVLink_unknown):
                c.unknown += 1
                continue
            if msg.get_srcSystem() != VEHICLE_SYSTEM_ID:
                c.foreign += 1
                continue
            if not self.fc.admit(addr):
                continue
            if msg.get_msgId() != mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                continue  # HEARTBEAT and the like: they only announce the FC
            rotors = self._answer(msg.time_usec, msg.controls)
            if rotors is not None:
                return rotors
        return None

    def _rotor_speeds(self, controls: Sequence[float]) -> list[float]:
        """Rotor speeds (airframe units) from ``controls[0..11]``.

        Values in [0, 1] scale Ω_max. Above 1 the rotor saturates at Ω_max: that is the motor's
        physical limit, not a refusal (counted as saturated). NaN, ±inf and negative values
        are refused and that rotor gets 0 (counted as refused).
        """
        omega_max = self._omega_max
        out = [0.0] * 12
        for i in range(12):
            v = controls[i]
            if 0.0 <= v <= 1.0:
                out[i] = v * omega_max
            elif 1.0 < v < math.inf:
                out[i] = omega_max
                self.counters.saturated += 1
            else:
                self.counters.refused += 1
        return out

    # -- reporting ---------------------------------------------------------------------------

    def stats(self) -> dict[str, object]:
        """Counters, times and (paced) period statistics, for ``--stats`` and benchmarks."""
        sim_s = self.counters.steps * self.dt_us * 1e-6
        out: dict[str, object] = {
            **asdict(self.counters),
            "sim_time_s": sim_s,
            "wall_time_s": self.wall_s,
            "real_time_factor": sim_s / self.wall_s if self.wall_s > 0 else math.nan,
            "speed": "max" if self.speed is None else self.speed,
            "session": self.fc.session,
            "resend_timeout_s": self.resend.base_s,
            "median_round_trip_s": self.resend.median_rtt_s,
            "max_round_trip_s": self.resend.max_rtt_s,
            "lost_rounds": self.resend.round_loss,
            "round_loss": self.duplication.round_loss,
            "copies": self.duplication.copies,
        }
        if self.period_stats is not None:
            out["period"] = self.period_stats.to_dict()
        return out

    def summary(self) -> str:
        """One line for stderr at exit."""
        c = self.counters
        s = self.stats()
        line = (
            f"{c.steps} steps, {s['sim_time_s']:.3f} s sim time in {self.wall_s:.2f} s wall "
            f"({s['real_time_factor']:.2f}× real time); resends {c.resends}, doubled {c.doubled}, "
            f"late {c.late}, overruns {c.overruns}, duplicates {c.duplicates}, stale {c.stale}, "
            f"refused {c.refused}, saturated {c.saturated}, malformed {c.malformed}, unknown "
            f"{c.unknown}, foreign {c.foreign}, intruders {c.intruders}, peer changes "
            f"{c.peer_changes}, socket errors {c.socket_errors}"
        )
        if self.period_stats is not None and self.period_stats.count:
            p = self.period_stats.to_dict()
            line += f"; |period - {p['nominal_period_us']:g} µs| p50 {p['p50_abs_dev_us']:g} µs, "
            line += f"p99 {p['p99_abs_dev_us']:g} µs"
        return line


def _wait_until(deadline: float) -> None:
    """Sleep, then spin, until ``time.perf_counter() >= deadline``."""
    remaining = deadline - time.perf_counter()
    if remaining > SPIN_S:
        time.sleep(remaining - SPIN_S)
    while time.perf_counter() < deadline:
        pass
