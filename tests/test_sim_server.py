"""`fofro sim` as a real process on loopback, driven by a small pymavlink peer (the FC's role).

Each test starts its own sim on a free port (``--port 0``, read back from the start line) and
stops it by PID.
"""

from __future__ import annotations

import json
import math
import select
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from mavlink_peer import SO_TIMESTAMPNS, arrival_time
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator.mavcrc import x25crc

from fofro_core import airframe
from fofro_core.constants import DT_S
from fofro_fc.allocation import PairwiseOptimalAllocator
from sim_bridge import server as server_module
from sim_bridge.contact import ContactModel
from sim_bridge.fc_session import COUNTERS_PERIOD_S
from sim_bridge.period_stats import PeriodStats
from sim_bridge.plant import RigidBodyPlant
from sim_bridge.resend import CEILING_S
from sim_bridge.server import SimServer, open_socket

pytestmark = pytest.mark.timeout(120)
WAIT_S = 30.0  # for a datagram or an exit that must come: a hung sim, not a slow one

AF = airframe.paper()
REST_Z_ENU = ContactModel.for_airframe(AF).resting_height_m()
HOVER = [w / AF.rotor_speed_max for w in PairwiseOptimalAllocator(AF).allocate(
    (0.0, 0.0, AF.mass_kg * AF.gravity_mps2), (0.0, 0.0, 0.0))]  # fmt: skip
S = math.sqrt(0.5)


class Peer:
    """The FC side of the link: says hello, reads ODOMETRY, answers HIL_ACTUATOR_CONTROLS."""

    def __init__(self, port: int, system: int = 1) -> None:
        self.sim = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=1)
        self.reports: list[mavlink2.MAVLink_message] = []
        self.arrival = math.nan  # when the last ODOMETRY arrived: the kernel's stamp, time.time()

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        self.sock.sendto(msg.pack(self.mav), self.sim)

    def raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.sim)

    def hello(self) -> None:
        self.send(self.mav.heartbeat_encode(mavlink2.MAV_TYPE_DODECAROTOR,
                                            mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, 0))  # fmt: skip

    def odometry(self, timeout: float = WAIT_S) -> mavlink2.MAVLink_odometry_message | None:
        """The next ODOMETRY; the counter reports (NAMED_VALUE_INT) in between are kept."""
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            self.sock.settimeout(remaining)
            try:
                data, ancillary, _, _ = self.sock.recvmsg(2048, socket.CMSG_SPACE(16))
            except TimeoutError:
                return None
            msgs = mavlink2.MAVLink(None).parse_buffer(data) or []
            if len(msgs) == 1 and msgs[0].get_type() == "ODOMETRY":
                self.arrival = arrival_time(ancillary)
                return msgs[0]
            self.reports.extend(msgs)
        return None

    def actuators(self, time_usec: int, controls: list[float] | None = None) -> None:
        c = list(controls if controls is not None else [0.0] * 12) + [0.0] * 4
        self.send(self.mav.hil_actuator_controls_encode(
            time_usec, c, mavlink2.MAV_MODE_FLAG_SAFETY_ARMED,
            mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP))  # fmt: skip

    def step(
        self, msg: mavlink2.MAVLink_odometry_message, controls: list[float] | None = None
    ) -> mavlink2.MAVLink_odometry_message:
        """Answer ``msg`` and return the next state; a resent ``msg`` is answered again, as the
        FC does."""
        self.actuators(msg.time_usec, controls)
        while True:
            nxt = self.odometry()
            assert nxt is not None
            if nxt.time_usec != msg.time_usec:
                return nxt
            self.actuators(msg.time_usec, controls)

    def close(self) -> None:
        self.sock.close()


class Sim:
    def __init__(self, fofro, tmp_path: Path, *args: str) -> None:
        self.stats_path = tmp_path / "stats.json"
        self.fofro = fofro
        self.started = time.monotonic()  # wall time, just before the process exists
        self.proc = fofro.popen(
            # A long resend timeout by default, so that a loaded machine cannot slip a resend
            # between a test's steps; the resend test sets its own.
            "sim", "--port", "0", "--timeout", "2000", "--stats", str(self.stats_path), *args,
            stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        ready, _, _ = select.select([self.proc.stderr], [], [], 60.0)
        assert ready, "fofro sim printed no start line"
        line = self.proc.stderr.readline()  # type: ignore[union-attr]  # started with stderr=PIPE
        assert "listening on udp 127.0.0.1:" in line, line
        self.port = int(line.split("127.0.0.1:")[1].split(",")[0])

    def terminate(self) -> tuple[int, str, float]:
        start = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        _, err = self.proc.communicate(timeout=WAIT_S)
        return self.proc.returncode, err, time.monotonic() - start

    def stats(self) -> dict[str, object]:
        return json.loads(self.stats_path.read_text())

    def kill(self) -> None:
        self.fofro.stop(self.proc, grace_s=0.0)


@pytest.fixture
def sim_factory(tmp_path: Path, fofro) -> Iterator:
    started: list[Sim] = []

    def start(*args: str) -> tuple[Sim, Peer]:
        sim = Sim(fofro, tmp_path, *args)
        started.append(sim)
        return sim, Peer(sim.port)

    yield start
    for sim in started:
        sim.kill()


def test_lockstep_time_frames_and_resting_pose(sim_factory) -> None:
    sim, peer = sim_factory("--no-disturbances")
    peer.hello()
    msg = peer.odometry()
    assert msg is not None and msg.get_srcSystem() == 1 and msg.get_srcComponent() == 25
    assert msg.time_usec == 0
    assert (msg.frame_id, msg.child_frame_id) == (mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD)
    assert math.isnan(msg.pose_covariance[0]) and math.isnan(msg.velocity_covariance[0])
    # Resting on the ground at the origin: the centre of mass is REST_Z above it, D < 0, and
    # the default attitude is the paper's (identity in ENU/FLU: yaw 90° in NED).
    assert (msg.x, msg.y) == (0.0, 0.0)
    assert msg.z == pytest.approx(-REST_Z_ENU, abs=1e-6)
    assert msg.q == pytest.approx([S, 0.0, 0.0, S], abs=1e-6)
    for k in range(1, 200):
        msg = peer.step(msg)
        assert msg.time_usec == 1000 * k
    assert msg.z == pytest.approx(-REST_Z_ENU, abs=1e-5)
    code, err, _ = sim.terminate()
    assert code == 0 and "Traceback" not in err
    assert "199 steps" in err
    stats = sim.stats()
    assert stats["steps"] == 199 and stats["resends"] == 0


def test_thrust_up_climbs_in_ned(sim_factory) -> None:
    sim, peer = sim_factory("--no-ground", "--no-disturbances", "--init-ned", "1,2,-10",
                            "--init-euler", "0,0,0")  # fmt: skip
    peer.hello()
    msg = peer.odometry()
    assert (msg.x, msg.y, msg.z) == pytest.approx((1.0, 2.0, -10.0))
    assert msg.q == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-6)
    climb = [1.2 * h for h in HOVER]
    for _ in range(300):
        msg = peer.step(msg, climb)
    assert msg.z < -10.05 and msg.vz < -0.1  # up is -D, and -z in FRD when level
    assert (msg.x, msg.y) == pytest.approx((1.0, 2.0), abs=1e-4)
    assert sim.terminate()[0] == 0


def test_dropped_answer_is_resent_and_the_cycle_resumes(sim_factory) -> None:
    sim, peer = sim_factory("--timeout", "30")
    peer.hello()
    msg = peer.odometry()
    msg = peer.step(msg)
    assert msg.time_usec == 1000
    again = peer.odometry()  # no answer: the same state comes back
    assert again is not None and again.time_usec == 1000
    again = peer.odometry()
    assert again is not None and again.time_usec == 1000
    msg = peer.step(again)
    assert msg.time_usec == 2000
    code, _, _ = sim.terminate()
    assert code == 0
    assert sim.stats()["resends"] >= 2


def test_resends_back_off_when_the_fc_is_gone(sim_factory) -> None:
    """A silent FC costs at most one resend per 20 ms once the backoff has grown, not one per
    round-trip timeout (which adapts down to 0.3 ms)."""
    sim, peer = sim_factory("--timeout", "auto")
    peer.hello()
    msg = peer.odometry()
    for _ in range(200):  # enough round trips for the timeout to adapt
        msg = peer.step(msg)
    silent_from = time.monotonic()
    resent = 0
    while time.monotonic() - silent_from < 0.5:  # no answers: count what comes back
        got = peer.odometry(timeout=0.05)
        resent += got is not None
        assert got is None or got.time_usec == msg.time_usec
    silent_s = time.monotonic() - silent_from
    code, _, _ = sim.terminate()
    assert code == 0
    # Doubling from the adaptive base (≥ 0.3 ms) reaches 20 ms within 7 resends; after that
    # one per 20 ms, fewer if the machine is slow.
    assert 1 <= resent <= 7 + silent_s / 0.020 + 1
    stats = sim.stats()  # no round lost a datagram: the timeout waits out the slowest round trip
    assert stats["lost_rounds"] == 0.0
    assert stats["resend_timeout_s"] == pytest.approx(
        min(0.020, max(0.0003, 1.1 * stats["max_round_trip_s"]))
    )


@pytest.mark.parametrize("duplicate", ["off", "on"])
def test_a_slow_fc_raises_the_timeout_instead_of_drawing_resends(sim_factory, duplicate: str) -> None:
    """When one round in eight takes twice the ceiling of the timeout (the FC busy, or off the
    core), the resends they draw turn out spurious (the first answer was only late, and more
    answers follow than the resends alone could bring), their rounds count as round trips, and
    the timeout rises to wait them out, up to its ceiling (resend.py). Sampling only the rounds
    without a resend would see none of them and keep the timeout near 1 ms; so did a doubling
    sim, which took every resent round for a loss. Slower than the ceiling, the slow rounds
    draw resends whatever the quick rounds measured on a busy machine. The peer answers every
    copy, as the FC does."""
    sim, peer = sim_factory("--timeout", "auto", "--duplicate", duplicate)
    peer.hello()
    msg = peer.odometry()
    for _ in range(80):  # a first window of quick rounds: the timeout comes down
        msg = peer.step(msg)
    for k in range(3 * 64):
        if k % 8 == 0:
            time.sleep(2 * CEILING_S)
        msg = peer.step(msg)
    assert sim.terminate()[0] == 0
    stats = sim.stats()
    assert stats["resends"] > 0  # the slow rounds drew resends, which were answered too
    assert stats["resend_timeout_s"] == pytest.approx(CEILING_S)  # waits out all it can


def test_duplicated_answers_never_step_twice(sim_factory) -> None:
    """Every answer arrives twice (a duplicating link): each state steps once, the copies are
    counted as duplicates, never as stale, and time advances one step at a time."""
    sim, peer = sim_factory("--no-disturbances")
    peer.hello()
    msg = peer.odometry()
    for k in range(1, 101):
        peer.actuators(msg.time_usec, HOVER)
        peer.actuators(msg.time_usec, HOVER)
        msg = peer.odometry()
        assert msg is not None and msg.time_usec == 1000 * k
    assert sim.terminate()[0] == 0
    stats = sim.stats()
    assert stats["steps"] == 100 and stats["stale"] == 0
    assert 99 <= stats["duplicates"] <= 100  # the last copy may still be in flight at the end


def test_duplicate_on_sends_every_state_twice(sim_factory) -> None:
    sim, peer = sim_factory("--duplicate", "on")
    peer.hello()
    msg = peer.odometry()
    for k in range(1, 51):
        copy = peer.odometry()
        assert copy is not None and copy.time_usec == msg.time_usec == 1000 * (k - 1)
        msg = peer.step(msg)  # one answer; the copy goes unanswered
    assert sim.terminate()[0] == 0
    stats = sim.stats()
    assert stats["steps"] == 50 and stats["doubled"] == 51 and stats["resends"] == 0


def test_a_second_peer_cannot_take_over_a_live_fc(sim_factory) -> None:
    """The sim serves the FC that spoke first (issue 7: 1500 heartbeats from another port took
    the link over and the FC fell). A silent FC is replaced once it is not alive any more."""
    sim, fc = sim_factory("--timeout", "auto")
    fc.hello()
    msg = fc.odometry()
    intruder = Peer(sim.port)
    for _ in range(1500):
        intruder.hello()
    intruder.actuators(msg.time_usec, HOVER)  # a well-formed answer to the pending state
    for k in range(1, 101):
        msg = fc.step(msg)
        assert msg.time_usec == 1000 * k
    intruder.sock.settimeout(0.05)
    with pytest.raises(TimeoutError):
        intruder.sock.recvfrom(2048)
    time.sleep(1.2)  # the FC falls silent for longer than PEER_ALIVE_S (1 s of wall time)
    intruder.hello()
    taken = intruder.odometry()
    assert taken is not None and taken.time_usec == msg.time_usec
    assert sim.terminate()[0] == 0
    stats = sim.stats()
    # Some of the burst may overflow the socket buffer; what arrived was counted and ignored.
    assert stats["steps"] == 100 and 1 <= stats["intruders"] <= 1501 and stats["peer_changes"] == 1
    intruder.close()


def test_session_number_and_counter_reports(sim_factory) -> None:
    """Every state carries the session number in reset_counter; the counters come once a
    second of wall time and at the end, as NAMED_VALUE_INT. Stepped until the first periodic
    report arrives: on a busy machine one step may take longer than the rest of a second."""
    sim, peer = sim_factory("--timeout", "auto")
    peer.hello()
    msg = peer.odometry()
    session = msg.reset_counter
    assert 1 <= session <= 255
    start = time.monotonic()
    while not peer.reports and time.monotonic() - start < WAIT_S:
        msg = peer.step(msg)
        assert msg.reset_counter == session
    # Not before a period of the sim's wall time, which began after the test started it.
    assert peer.reports and time.monotonic() - sim.started >= COUNTERS_PERIOD_S
    steps = msg.time_usec // 1000
    assert sim.terminate()[0] == 0
    while peer.odometry(timeout=0.5) is not None:  # resends of the last state, then the final report
        pass
    reports = [(m.name, m.value) for m in peer.reports if m.get_type() == "NAMED_VALUE_INT"]
    names = ["SIM_STEPS", "SIM_RESEND", "SIM_LATE", "SIM_DUPS", "SIM_STALE", "SIM_INTRUD"]
    groups = len(reports) // len(names)
    assert [n for n, _ in reports] == names * groups  # whole reports, the final one last
    # At most one periodic report per second the sim ran, then the final one.
    stats = sim.stats()
    assert 1 <= groups - 1 <= stats["wall_time_s"] // COUNTERS_PERIOD_S  # type: ignore[operator]  # stats() values are JSON
    sim_steps = [v for n, v in reports if n == "SIM_STEPS"]
    assert sim_steps[0] > 0 and sim_steps == sorted(sim_steps)  # the final one: every step
    assert sim_steps[-1] == steps == stats["steps"]
    assert stats["session"] == session


def test_bad_input_is_counted_and_never_kills_the_loop(sim_factory) -> None:
    sim, peer = sim_factory()
    peer.hello()
    msg = peer.odometry()
    good = mavlink2.MAVLink_hil_actuator_controls_message(msg.time_usec, [0.0] * 16, 0, 1).pack(peer.mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytes([0xFD, 1, 0, 0, 0, 1, 1, 0x21, 0x43, 0x0A, 0x55, 0x00, 0x00])  # msg id 0x0A4321
    peer.raw(b"\x00garbage\xff" * 10)
    peer.raw(bytes(bad_crc))
    peer.raw(good[:20])  # truncated
    peer.raw(unknown)
    Peer(sim.port, system=7).actuators(msg.time_usec, HOVER)  # another system: ignored
    peer.actuators(msg.time_usec + 5000, HOVER)  # not the pending state: stale
    assert peer.odometry(timeout=0.05) is None  # none of that made a step
    nan_high = [math.nan, -1.0, math.inf, 2.0] + [0.0] * 8
    msg = peer.step(msg, nan_high)
    assert msg.time_usec == 1000
    for _ in range(5):
        msg = peer.step(msg)
    code, err, _ = sim.terminate()
    assert code == 0 and "Traceback" not in err
    stats = sim.stats()
    assert stats["steps"] == 6
    assert stats["malformed"] >= 3 and stats["unknown"] == 1 and stats["foreign"] == 1
    assert stats["stale"] == 1 and stats["refused"] == 3 and stats["saturated"] == 1


def _with_flags(frame: bytes, flags: int, signature: bytes = b"") -> bytes:
    b = bytearray(frame)
    b[2] = flags
    crc = x25crc(bytes(b[1:-2]) + bytes((mavlink2.MAVLink_hil_actuator_controls_message.crc_extra,))).crc
    return bytes(b[:-2]) + crc.to_bytes(2, "little") + signature


def test_only_plain_mavlink2_frames_step_the_plant(sim_factory) -> None:
    """Framing per MAVLink 2 (issue 7): an answer with an unknown incompat flag, or signed (the
    sim link has no signing, so no signature verifies), or in MAVLink 1, is malformed."""
    sim, peer = sim_factory()
    peer.hello()
    msg = peer.odometry()
    answer = mavlink2.MAVLink_hil_actuator_controls_message(msg.time_usec, [0.0] * 16, 0, 1).pack(peer.mav)
    v1 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    for bad in (_with_flags(answer, 0x30), _with_flags(answer, 0x01, bytes(13)), _with_flags(answer, 0x04)):
        peer.raw(bad)
    peer.raw(v1.heartbeat_encode(6, 8, 0, 0, 0).pack(v1, force_mavlink1=True))
    assert peer.odometry(timeout=0.1) is None  # no step
    msg = peer.step(msg)
    assert msg.time_usec == 1000
    assert sim.terminate()[0] == 0
    stats = sim.stats()
    assert stats["steps"] == 1 and stats["malformed"] == 4 and stats["stale"] == 0


def test_paced_mode_keeps_the_clock_when_answers_stop(sim_factory) -> None:
    """At 1× the sim keeps releasing states when the answers stop, each step counted late,
    and its clock never runs ahead of the wall clock. A busy machine can only make it slower
    (it then re-anchors rather than bursting), so these hold at any load; the exact schedule
    is the fake-clock twin below. The wall clock is the states' kernel arrival stamps, which a
    test held off by the load does not move. Duplication is off: with every answer missing, the automatic
    mode would start sending each state twice, and this counts one datagram per release."""
    sim, peer = sim_factory("--speed", "1", "--no-disturbances", "--duplicate", "off")
    peer.hello()
    msg = peer.odometry(timeout=30.0)
    for _ in range(50):
        msg = peer.step(msg)
    start_t, start_wall, start_arrival = msg.time_usec, time.monotonic(), peer.arrival
    received = 0
    while time.monotonic() - start_wall < 0.3:  # stop answering: states keep coming
        got = peer.odometry(timeout=30.0)
        assert got is not None and got.time_usec > msg.time_usec
        msg, received = got, received + 1
    wall_s = peer.arrival - start_arrival
    assert (msg.time_usec - start_t) * 1e-6 <= wall_s + 0.002  # one period of slack each side
    assert sim.terminate()[0] == 0
    stats = sim.stats()
    assert stats["late"] >= received - 1 >= 0
    # Every release after the first is one period, stepped or about to be: the histogram
    # keeps counting while answers are missing.
    periods = stats["period"]["periods"]  # type: ignore[index]  # stats() values are JSON
    assert stats["steps"] - 1 <= periods <= stats["steps"]  # type: ignore[operator]  # stats() values are JSON


class FakeLink:
    """A fake clock and socket for an in-process SimServer: ``select`` and ``sleep`` advance
    the clock instead of waiting, and each reading of it costs 1 µs (so the sim's final spin
    ends); the peer answers the first ``answered`` states at once and then goes quiet.
    ``stalls[step] = s`` makes the sim lose ``s`` of wall time just before it releases that
    step (a descheduled process)."""

    TICK_S = 1e-6

    def __init__(self, answered: int) -> None:
        self.now = 50.0
        self.answered = answered
        self.inbox: list[bytes] = []
        self.released: list[tuple[float, int]] = []  # (wall time, time_usec) of each state sent
        self.stalls: dict[int, float] = {}
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        hello = self.mav.heartbeat_encode(
            mavlink2.MAV_TYPE_DODECAROTOR, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, 0
        )
        self.inbox.append(hello.pack(self.mav))

    # the time module
    def perf_counter(self) -> float:
        self.now += self.TICK_S
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(0.0, seconds)

    # the select module
    def select(self, rlist, wlist, xlist, timeout):
        if self.inbox:
            return list(rlist), [], []
        self.now += timeout
        return [], [], []

    # the socket
    def setblocking(self, flag: bool) -> None:
        pass

    def recvfrom(self, size: int) -> tuple[bytes, tuple[str, int]]:
        return self.inbox.pop(0), ("127.0.0.1", 40000)

    def sendto(self, data: bytes, addr: tuple[str, int]) -> int:
        states = [m for m in self.mav.parse_buffer(data) or [] if m.get_type() == "ODOMETRY"]
        if not states:  # the counter report (NAMED_VALUE_INT) at the end of the run
            return len(data)
        (state,) = states
        step = state.time_usec // 1000
        self.now += self.stalls.pop(step, 0.0)
        self.released.append((self.now, state.time_usec))
        if len(self.released) <= self.answered:
            answer = self.mav.hil_actuator_controls_encode(
                state.time_usec, [0.0] * 16, 0, mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
            )
            self.inbox.append(answer.pack(self.mav))
        return len(data)

    def close(self) -> None:
        pass


def _paced_run(monkeypatch, link: FakeLink, steps: int) -> SimServer:
    monkeypatch.setattr(server_module, "time", link)
    monkeypatch.setattr(server_module, "select", link)
    # One copy of each state, as in the real-process test above (see its docstring).
    server = SimServer(
        RigidBodyPlant(AF),
        link,  # type: ignore[arg-type]  # the fake socket: sendto, recvfrom, setblocking, close
        speed=1.0,
        duration_s=steps * 0.001,
        duplication="off",
    )
    server.run()
    return server


def test_paced_schedule_on_a_fake_clock(monkeypatch) -> None:
    """The twin of the test above, exact: state k leaves at anchor + k·dt; the first 50 are
    answered, the other 250 are integrated late with the held command, one each period."""
    link = FakeLink(answered=50)
    server = _paced_run(monkeypatch, link, 300)
    c = server.counters
    assert (c.steps, c.late, c.overruns) == (300, 250, 0)
    times = np.array([t for t, _ in link.released])
    assert [t for _, t in link.released] == [1000 * k for k in range(300)]
    # To the fake clock's 1-µs reading cost: release k is at k·dt after the first.
    np.testing.assert_allclose(times - times[0], np.arange(300) * 0.001, rtol=0, atol=1e-5)


def test_paced_sim_never_bursts_to_catch_up(monkeypatch) -> None:
    """A 50-ms stall (the process held off the CPU while sending step 100) is one overrun:
    the schedule restarts from then (step 101 at once, from the new anchor) instead of
    releasing the 50 missed steps in a burst, so the sim's clock stays behind the wall clock."""
    link = FakeLink(answered=300)
    link.stalls[100] = 0.050
    server = _paced_run(monkeypatch, link, 300)
    assert (server.counters.steps, server.counters.overruns) == (300, 1)
    times = np.array([t for t, _ in link.released])
    gaps = np.diff(times)
    off_pace = np.flatnonzero(np.abs(gaps - 0.001) > 1e-5)
    assert off_pace.tolist() == [99, 100]  # into step 100, and the re-anchored step 101
    assert gaps[99] == pytest.approx(0.001 + 0.050, abs=1e-4) and gaps[100] < 0.001
    sim_time = np.array([t for _, t in link.released]) * 1e-6
    assert np.all(sim_time - sim_time[0] <= times - times[0] + 1e-5)


def test_sigterm_before_any_fc_exits_zero(sim_factory) -> None:
    """How soon it stops is the fake-clock test below: within IDLE_POLL_S of its loop."""
    sim, _ = sim_factory()
    code, err, _ = sim.terminate()
    assert code == 0
    assert "0 steps" in err


def test_a_stop_request_is_seen_within_the_idle_poll(monkeypatch) -> None:
    """Waiting for an FC that never comes, the loop sees stop() (the SIGTERM handler's call)
    within 0.1 s of its own time ("seen within 0.1 s", SimServer.stop), on a fake clock: the
    one wait in between is a select() of at most that long."""
    link = FakeLink(answered=0)
    link.inbox.clear()  # no FC
    monkeypatch.setattr(server_module, "time", link)
    monkeypatch.setattr(server_module, "select", link)
    server = SimServer(RigidBodyPlant(AF), link)  # type: ignore[arg-type]  # a fake link, duck-typed
    requested = link.now + 1.234
    real_select = link.select

    def select(rlist, wlist, xlist, timeout):
        if link.now + timeout >= requested:  # the signal lands during this wait
            server.stop()
        return real_select(rlist, wlist, xlist, timeout)

    monkeypatch.setattr(link, "select", select)
    server.run()
    assert requested <= link.now <= requested + 0.1 + 1e-3
    assert server.counters.steps == 0


def test_duration_stops_the_run(sim_factory) -> None:
    sim, peer = sim_factory("--duration", "0.05")
    peer.hello()
    msg = peer.odometry()
    for _ in range(49):
        msg = peer.step(msg)
    peer.actuators(msg.time_usec)
    assert sim.proc.wait(timeout=WAIT_S) == 0
    assert sim.stats()["steps"] == 50


def test_quiet_prints_nothing(fofro) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    proc = fofro.popen("sim", "--port", str(port), "--quiet", stderr=subprocess.PIPE, text=True)
    try:
        peer = Peer(port)
        msg = None
        deadline = time.monotonic() + 60.0
        while msg is None and time.monotonic() < deadline:  # until the sim is up
            peer.hello()
            msg = peer.odometry(timeout=0.1)
        assert msg is not None
        peer.step(msg)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=WAIT_S)
        assert proc.returncode == 0 and err == ""
    finally:
        fofro.stop(proc)


@pytest.mark.parametrize("args, names", [
    (["--speed", "0"], "'0'"), (["--speed", "fast"], "'fast'"), (["--port", "70000"], "70000"),
    (["--init-ned", "0,0,0"], "0,0,0"), (["--init-euler", "1,x,3"], "1,x,3"),
    (["--airframe", "/no/such.toml"], "/no/such.toml"), (["--timeout", "nan"], "nan"),
])  # fmt: skip
def test_bad_cli_values_exit_2_naming_the_value(args: list[str], names: str, fofro) -> None:
    res = fofro("sim", *args)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    assert names in res.stderr.strip().splitlines()[-1]


controls = st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(0.0, 1.0)),
                    min_size=16, max_size=16)  # fmt: skip


@given(values=controls)
def test_rotor_speeds_are_physical_whatever_the_controls(values: list[float]) -> None:
    sock = open_socket(0)
    try:
        server = SimServer(RigidBodyPlant(AF), sock)
        speeds = server._rotor_speeds(values)
    finally:
        sock.close()
    c = server.counters
    assert all(0.0 <= w <= AF.rotor_speed_max for w in speeds)
    assert c.refused == sum(not (v >= 0.0) or v == math.inf for v in values[:12])
    assert c.saturated == sum(1.0 < v < math.inf for v in values[:12])
    for v, w in zip(values[:12], speeds):
        if 0.0 <= v <= 1.0:
            assert w == v * AF.rotor_speed_max


@given(periods=st.lists(st.floats(0.0, 0.003), min_size=1, max_size=300), p=st.floats(1.0, 100.0))
def test_period_percentiles_within_a_microsecond(periods: list[float], p: float) -> None:
    stats = PeriodStats(DT_S)
    for x in periods:
        stats.record(x)
    devs = sorted(abs(x - DT_S) * 1e6 for x in periods)
    exact = devs[max(0, math.ceil(p / 100.0 * len(devs)) - 1)]
    assert exact <= stats.percentile_us(p) <= exact + 1.0 + 1e-9
