"""The simulator link: a :class:`~sim_bridge.plant.RigidBodyPlant` served over UDP MAVLink 2.

DESIGN.md, "Processes and links" and "Time". The sim binds ``127.0.0.1:<port>`` and the FC
is the client: the sim learns the FC's address from the first valid message from system 1
and always answers the address that system last sent from.

- Sim → FC, once per step: ODOMETRY with ``time_usec = k · dt`` (integer µs from the step
  counter k), pose in LOCAL_NED, twist in BODY_FRD, fields from
  :func:`fofro_fc.frames.state_to_odometry`, covariances unknown (NaN).
- FC → sim: HIL_ACTUATOR_CONTROLS answering that ``time_usec``; ``controls[0..11]`` are rotor
  1..12 speeds normalised by the plant airframe's Ω_max. The ``mode`` (armed) and ``flags``
  (LOCKSTEP) bytes are not interpreted: the commands are applied as physics either way, and a
  disarmed FC sends zeros.

Pacing:

- lockstep (``speed=None``): state(t) → wait for the answer to t → integrate → state(t + dt).
  No answer within the resend timeout → send the same ODOMETRY again (counted).
- paced (``speed=N``): step k starts at wall time ``anchor + k·dt/N`` (perf_counter, sleep then
  spin). An answer that misses its step's slot is late: the step is integrated with the last
  applied command (zero-order hold, counted) and the clock moves on. If no answer comes for
  :data:`ESC_SIGNAL_TIMEOUT_S` of sim time, the rotors stop, as ESCs do when their signal
  goes. The step periods' deviations from ``dt/N`` are kept in a 1 µs histogram.

Anything that arrives on the socket is counted and never stops the loop.
"""

from __future__ import annotations

import math
import select
import socket
import time
from dataclasses import asdict, dataclass

from pymavlink.dialects.v20 import common as mavlink2

from fofro_fc.frames import state_to_odometry
from fofro_fc.udp_link import split_frames
from fofro_fc.wire import HIL_ACTUATOR_CONTROLS, ODOMETRY
from sim_bridge.plant import RigidBodyPlant

DEFAULT_PORT = 4560
SIM_SYSTEM_ID = 1
SIM_COMPONENT_ID = mavlink2.MAV_COMP_ID_USER1
VEHICLE_SYSTEM_ID = 1  # actuator commands are accepted from this system only
# Lockstep resend timeout. A normal answer takes well under 1 ms; 20 ms stays clear of
# scheduler hiccups and GC pauses of a Python FC on a loaded machine (spurious resends are
# harmless but counted), and a real loss costs only 20 ms of wall time.
DEFAULT_RESEND_TIMEOUT_S = 0.020
ESC_SIGNAL_TIMEOUT_S = 0.5
# Linux sleeps overshoot by ~50-100 µs; sleep until this close to a deadline, then spin.
SPIN_S = 0.0003
IDLE_POLL_S = 0.1  # longest blocking wait, so a stop request is seen within 0.1 s
RECV_BYTES = 2048

_UNKNOWN_COVARIANCE = [math.nan] * 21  # MAVLink: NaN in the first element means unknown
_ZERO_ROTORS = [0.0] * 12

Address = tuple[str, int]


@dataclass
class LinkCounters:
    """What happened on the link. Steps are integration steps of the plant.

    Attributes:
        steps: plant steps integrated.
        resends: lockstep ODOMETRY resent after a timeout.
        late: paced steps integrated with the held command because no answer came in time.
        overruns: paced steps that started more than one period late (the clock re-anchors).
        stale: HIL_ACTUATOR_CONTROLS whose time_usec is not the pending state's.
        refused: rotor commands that were NaN, infinite or negative (applied as 0).
        saturated: rotor commands above 1 (applied as Ω_max).
        malformed: frames that are not MAVLink or fail to decode (bad CRC, truncated...).
        unknown: well-formed frames with a message id outside the common dialect.
        foreign: valid messages from a system other than the vehicle's.
        socket_errors: OSErrors from send or receive.
    """

    steps: int = 0
    resends: int = 0
    late: int = 0
    overruns: int = 0
    stale: int = 0
    refused: int = 0
    saturated: int = 0
    malformed: int = 0
    unknown: int = 0
    foreign: int = 0
    socket_errors: int = 0


class PeriodStats:
    """Histogram of ``|period - nominal|`` in 1 µs bins (constant memory for any run length);
    deviations of :data:`MAX_US` and more share the last bin."""

    MAX_US = 100_000

    def __init__(self, nominal_s: float) -> None:
        self.nominal_s = nominal_s
        self.bins = [0] * (self.MAX_US + 1)
        self.count = 0
        self.max_us = 0.0

    def record(self, period_s: float) -> None:
        dev_us = abs(period_s - self.nominal_s) * 1e6
        self.bins[min(int(dev_us), self.MAX_US)] += 1
        self.count += 1
        if dev_us > self.max_us:
            self.max_us = dev_us

    def percentile_us(self, p: float) -> float:
        """Upper edge of the bin holding the p-th percentile (µs), NaN when empty."""
        if self.count == 0:
            return math.nan
        rank = p / 100.0 * self.count
        seen = 0
        for us, n in enumerate(self.bins):
            seen += n
            if seen >= rank:
                return float(us + 1)
        return float(self.MAX_US)

    def to_dict(self) -> dict[str, float]:
        return {
            "nominal_period_us": self.nominal_s * 1e6,
            "periods": self.count,
            "p50_abs_dev_us": self.percentile_us(50.0),
            "p99_abs_dev_us": self.percentile_us(99.0),
            "max_abs_dev_us": self.max_us,
        }


def open_socket(port: int, host: str = "127.0.0.1") -> socket.socket:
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
        resend_timeout_s: lockstep wall-clock wait before resending the pending state.
        duration_s: stop after this much sim time, or None to run until :meth:`stop`.
    """

    def __init__(
        self,
        plant: RigidBodyPlant,
        sock: socket.socket,
        speed: float | None = None,
        resend_timeout_s: float = DEFAULT_RESEND_TIMEOUT_S,
        duration_s: float | None = None,
    ) -> None:
        dt_us = plant.dt_s * 1e6
        if abs(dt_us - round(dt_us)) > 1e-6 or round(dt_us) < 1:
            raise ValueError(f"plant step {plant.dt_s} s is not a whole number of microseconds")
        self.plant = plant
        self.sock = sock
        sock.setblocking(False)  # waits happen in select(), see _receive
        self._rlist = (sock,)
        self.speed = speed
        self.resend_timeout_s = resend_timeout_s
        self.dt_us = round(dt_us)
        self.max_steps = None if duration_s is None else round(duration_s / plant.dt_s)
        self.counters = LinkCounters()
        self.period_stats = PeriodStats(plant.dt_s / speed) if speed is not None else None
        self.peer: Address | None = None
        self.wall_s = 0.0
        self._omega_max = plant.airframe.rotor_speed_max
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

    def run(self) -> LinkCounters:
        """Wait for the FC, then serve until :meth:`stop` or the duration; returns the counters."""
        start = time.perf_counter()
        try:
            self._wait_for_peer()
            if self.speed is None:
                self._run_lockstep()
            else:
                self._run_paced(self.speed)
        finally:
            self.wall_s = time.perf_counter() - start
        return self.counters

    # -- loops -------------------------------------------------------------------------------

    def _wait_for_peer(self) -> None:
        while self.peer is None and not self._stop:
            got = self._receive(time.perf_counter() + IDLE_POLL_S, spin=False)
            if got is not None:
                self._accept(*got)

    def _done(self) -> bool:
        return self._stop or (self.max_steps is not None and self._step >= self.max_steps)

    def _run_lockstep(self) -> None:
        timeout = self.resend_timeout_s
        perf = time.perf_counter
        while not self._done():
            packet = self._pack_state()
            self._send(packet)
            deadline = perf() + timeout
            rotors = None
            while rotors is None and not self._stop:
                got = self._receive(deadline, spin=False)
                if got is None:
                    if self._stop:
                        break
                    self.counters.resends += 1
                    self._send(packet)
                    deadline = perf() + timeout
                else:
                    rotors = self._accept(*got)
            if rotors is not None:
                self.plant.step(rotors)
                self._step += 1
                self.counters.steps += 1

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
            self._send(packet)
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
            self.plant.step(rotors)
            self._step += 1
            self.counters.steps += 1
            packet = self._pack_state()
            now = perf()
            if now > deadline + period:
                # The loop cannot keep this pace: restart the schedule from now instead of
                # bursting steps to catch up.
                self.counters.overruns += 1
                anchor, anchor_step = now, self._step

    # -- I/O ---------------------------------------------------------------------------------

    def _pack_state(self) -> bytes:
        o = state_to_odometry(self.plant.state)
        return ODOMETRY.pack(
            self._mav, self.time_usec, o["x"], o["y"], o["z"], *o["q"], o["vx"], o["vy"], o["vz"],
            o["rollspeed"], o["pitchspeed"], o["yawspeed"], *_UNKNOWN_COVARIANCE, *_UNKNOWN_COVARIANCE,
            mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, 0, mavlink2.MAV_ESTIMATOR_TYPE_NAIVE,
            100,  # quality: ground truth
        )  # fmt: skip

    def _send(self, packet: bytes) -> None:
        if self.peer is None:
            return
        try:
            self.sock.sendto(packet, self.peer)
        except OSError:
            self.counters.socket_errors += 1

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

    def _accept(self, data: bytes, addr: Address) -> list[float] | None:
        """Handle one datagram; the rotor speeds if it answers the pending state, else None."""
        c = self.counters
        fields = HIL_ACTUATOR_CONTROLS.unpack(data)
        if fields is not None and HIL_ACTUATOR_CONTROLS.source(data)[0] == VEHICLE_SYSTEM_ID:
            # The hot path: one well-formed answer per datagram (the general path is below).
            self.peer = addr
            if fields[0] != self.time_usec:
                c.stale += 1
                return None
            return self._rotor_speeds(fields[2:14])  # time_usec, flags, controls[16], mode
        frames = split_frames(data)
        if frames is None:
            c.malformed += 1
            return None
        for frame in frames:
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
            self.peer = addr
            if msg.get_msgId() != mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                continue  # HEARTBEAT and the like: they only announce the FC
            if msg.time_usec != self.time_usec:
                c.stale += 1
                continue
            return self._rotor_speeds(msg.controls)
        return None

    def _rotor_speeds(self, controls: list[float]) -> list[float]:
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
            f"({s['real_time_factor']:.2f}× real time); resends {c.resends}, late {c.late}, "
            f"overruns {c.overruns}, stale {c.stale}, refused {c.refused}, saturated "
            f"{c.saturated}, malformed {c.malformed}, unknown {c.unknown}, foreign {c.foreign}, "
            f"socket errors {c.socket_errors}"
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
