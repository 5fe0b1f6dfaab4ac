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
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from fofro_fc import airframe
from fofro_fc.allocation import PairwiseOptimalAllocator
from sim_bridge.contact import ContactModel
from sim_bridge.plant import RigidBodyPlant
from sim_bridge.server import PeriodStats, SimServer, open_socket

pytestmark = pytest.mark.timeout(30)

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
        self.sock.bind(("127.0.0.1", 0))
        self.mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=1)

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        self.sock.sendto(msg.pack(self.mav), self.sim)

    def raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.sim)

    def hello(self) -> None:
        self.send(self.mav.heartbeat_encode(mavlink2.MAV_TYPE_DODECAROTOR,
                                            mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, 0))  # fmt: skip

    def odometry(self, timeout: float = 2.0) -> mavlink2.MAVLink_odometry_message | None:
        self.sock.settimeout(timeout)
        try:
            data, _ = self.sock.recvfrom(2048)
        except TimeoutError:
            return None
        return self.mav.decode(bytearray(data))

    def actuators(self, time_usec: int, controls: list[float] | None = None) -> None:
        c = list(controls if controls is not None else [0.0] * 12) + [0.0] * 4
        self.send(self.mav.hil_actuator_controls_encode(
            time_usec, c, mavlink2.MAV_MODE_FLAG_SAFETY_ARMED,
            mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP))  # fmt: skip

    def step(
        self, msg: mavlink2.MAVLink_odometry_message, controls: list[float] | None = None
    ) -> mavlink2.MAVLink_odometry_message:
        self.actuators(msg.time_usec, controls)
        nxt = self.odometry()
        assert nxt is not None
        return nxt

    def close(self) -> None:
        self.sock.close()


class Sim:
    def __init__(self, tmp_path: Path, *args: str) -> None:
        self.stats_path = tmp_path / "stats.json"
        self.proc = subprocess.Popen(
            # A long resend timeout by default, so that a loaded machine cannot slip a resend
            # between a test's steps; the resend test sets its own.
            [sys.executable, "-m", "fofro_fc.cli", "sim", "--port", "0", "--timeout", "2000",
             "--stats", str(self.stats_path), *args],
            stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        ready, _, _ = select.select([self.proc.stderr], [], [], 15.0)
        assert ready, "fofro sim printed no start line"
        line = self.proc.stderr.readline()  # type: ignore[union-attr]
        assert "listening on udp 127.0.0.1:" in line, line
        self.port = int(line.split("127.0.0.1:")[1].split(",")[0])

    def terminate(self) -> tuple[int, str, float]:
        start = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        _, err = self.proc.communicate(timeout=5)
        return self.proc.returncode, err, time.monotonic() - start

    def stats(self) -> dict[str, object]:
        return json.loads(self.stats_path.read_text())

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture
def sim_factory(tmp_path: Path) -> Iterator:
    started: list[Sim] = []

    def start(*args: str) -> tuple[Sim, Peer]:
        sim = Sim(tmp_path, *args)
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
    again = peer.odometry(timeout=1.0)  # no answer: the same state comes back
    assert again is not None and again.time_usec == 1000
    again = peer.odometry(timeout=1.0)
    assert again is not None and again.time_usec == 1000
    msg = peer.step(again)
    assert msg.time_usec == 2000
    code, _, _ = sim.terminate()
    assert code == 0
    assert sim.stats()["resends"] >= 2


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


def test_paced_mode_keeps_the_clock_when_answers_stop(sim_factory) -> None:
    sim, peer = sim_factory("--speed", "1", "--no-disturbances")
    peer.hello()
    msg = peer.odometry()
    for _ in range(50):
        msg = peer.step(msg)
    start_t, start_wall = msg.time_usec, time.monotonic()
    while time.monotonic() - start_wall < 0.3:  # stop answering: states keep coming
        got = peer.odometry(timeout=0.5)
        assert got is not None
        msg = got
    advanced_s = (msg.time_usec - start_t) * 1e-6
    assert 0.15 < advanced_s < 0.45
    assert sim.terminate()[0] == 0
    stats = sim.stats()
    assert stats["late"] >= 100
    # Every release after the first is one period, stepped or about to be: the histogram
    # keeps counting while answers are missing.
    periods = stats["period"]["periods"]  # type: ignore[index]
    assert stats["steps"] - 1 <= periods <= stats["steps"]  # type: ignore[operator]


def test_sigterm_before_any_fc_exits_zero_within_a_second(sim_factory) -> None:
    sim, _ = sim_factory()
    code, err, elapsed = sim.terminate()
    assert code == 0 and elapsed < 1.0
    assert "0 steps" in err


def test_duration_stops_the_run(sim_factory) -> None:
    sim, peer = sim_factory("--duration", "0.05")
    peer.hello()
    msg = peer.odometry()
    for _ in range(49):
        msg = peer.step(msg)
    peer.actuators(msg.time_usec)
    assert sim.proc.wait(timeout=5) == 0
    assert sim.stats()["steps"] == 50


def test_quiet_prints_nothing() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "fofro_fc.cli", "sim", "--port", str(port), "--quiet"],
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        peer = Peer(port)
        msg = None
        for _ in range(100):  # until the sim is up
            peer.hello()
            if (msg := peer.odometry(timeout=0.1)) is not None:
                break
        assert msg is not None
        peer.step(msg)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=5)
        assert proc.returncode == 0 and err == ""
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("args, names", [
    (["--speed", "0"], "'0'"), (["--speed", "fast"], "'fast'"), (["--port", "70000"], "70000"),
    (["--init-ned", "0,0,0"], "0,0,0"), (["--init-euler", "1,x,3"], "1,x,3"),
    (["--airframe", "/no/such.toml"], "/no/such.toml"), (["--timeout", "nan"], "nan"),
])  # fmt: skip
def test_bad_cli_values_exit_2_naming_the_value(args: list[str], names: str) -> None:
    res = subprocess.run([sys.executable, "-m", "fofro_fc.cli", "sim", *args],
                         capture_output=True, text=True, timeout=20)  # fmt: skip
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
    stats = PeriodStats(0.001)
    for x in periods:
        stats.record(x)
    devs = sorted(abs(x - 0.001) * 1e6 for x in periods)
    exact = devs[max(0, math.ceil(p / 100.0 * len(devs)) - 1)]
    assert exact <= stats.percentile_us(p) <= exact + 1.0 + 1e-9
