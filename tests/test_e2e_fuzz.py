"""A flood of random and mutated datagrams on the FC's GCS port during a hover: none of it
changes what the vehicle does, it is counted, and the FC still answers afterwards. Loopback
only, bounded in count and time.

Twice: in real time (``--speed 1``), asserting only what no load can break (the vehicle
stays armed in its mode on its target, the frames are counted, the FC answers), and in
lockstep, where each control step waits for its answer, so the same flood can be checked
step by step from the FC's log: no step lost or doubled, no command taken, and the hover
held to the controller's own chatter bound throughout. (A real-time run on a loaded machine
misses 1-ms slots for want of CPU, flood or not: its tracking says nothing about the flood.)
"""

from __future__ import annotations

import json
import math
import random
import socket
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fofro.stack import Stack, free_udp_port
from fofro_core.modes import FlightMode
from fofro_fc.recording import STEP_FIELDS, STEP_RECORD, Kind
from ground.client import GroundClient
from logs.mcap_log import read_log

FLOOD_DATAGRAMS = 15000
FLOOD_RATE_HZ = 5000.0  # 5 bad datagrams per 1 ms control step in real time
GOAL_NED = (0.0, 0.0, -2.0)
# The hover holds to the STSMC's chatter bound: |P_e,i| ≤ (k1_i dt)²/c (see
# test_paper_scenario.py), with the paper's gains k1' = 17.73, 17.73, 25.49 and c = 7, plus the
# float32 resolution of the ODOMETRY position the FC sees (2.4e-7 m at 2 m).
HOVER_BOUND_M = tuple((k1 * 0.001) ** 2 / 7.0 + 3e-7 for k1 in (17.73, 17.73, 25.49))


def _valid_frames(mav: mavlink.MAVLink) -> list[bytes]:
    nan = math.nan
    msgs = [
        mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mavlink.MAVLink_command_long_message(1, 1, 31999, 0, nan, nan, nan, nan, nan, nan, nan),
        mavlink.MAVLink_command_long_message(
            2, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 99, 7, 0, 0, 0, 0),
        mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0x0DF8, nan, 0, -50, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 99, 0x0DF8, 0, 0, -50, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mavlink.MAVLink_set_position_target_local_ned_message(
            0, 3, 1, 1, 0x0DF8, 9, 9, -50, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, [0.0, 0.0, 0.0, 0.0], 0, 0, 0, 0),
        mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, [math.inf, 0.0, 0.0, 0.0], 0, 0, 0, 0),
        mavlink.MAVLink_param_set_message(1, 1, b"ATT_K1_X", nan, mavlink.MAV_PARAM_TYPE_REAL32),
        mavlink.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32),
        mavlink.MAVLink_param_request_read_message(1, 1, b"", 12345),
    ]
    return [m.pack(mav) for m in msgs]


def _unknown_message(rng: random.Random) -> bytes:
    """A MAVLink 2 frame with a message id outside the dialect and a random checksum."""
    payload = rng.randbytes(rng.randint(1, 40))
    msgid = rng.randint(50000, 0xFFFFFF)
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 255, 190, msgid & 0xFFFF, msgid >> 16)
    return header + payload + rng.randbytes(2)


def _datagrams(frames: list[bytes], count: int) -> list[bytes]:
    """The flood, made up front so that sending it costs the test machine little CPU."""
    rng = random.Random(20261212)
    out = []
    for i in range(count):
        kind = i % 4
        if kind == 0:
            data = rng.randbytes(rng.randint(0, 300))
        elif kind == 1:
            frame = bytearray(rng.choice(frames))
            for _ in range(rng.randint(1, 4)):
                frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            data = bytes(frame)
        elif kind == 2:
            data = rng.choice(frames)  # valid CRC, bad content
        else:
            data = _unknown_message(rng) if rng.random() < 0.5 else rng.choice(frames)[: rng.randint(1, 20)]
        out.append(data)
    return out


def _flood(port: int, datagrams: list[bytes], sent: list[int]) -> None:
    """Send every datagram, at FLOOD_RATE_HZ at most (a busy machine only makes it slower)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    start = time.monotonic()
    try:
        for i, data in enumerate(datagrams):
            sock.sendto(data, ("127.0.0.1", port))
            sent[0] += 1
            if i % 50 == 49:
                time.sleep(max(0.0, start + (i + 1) / FLOOD_RATE_HZ - time.monotonic()))
    finally:
        sock.close()


@dataclass
class FloodedFlight:
    sent: int
    flood_s: tuple[float, float]  # vehicle time (s) at the flood's start and end
    before: tuple[object, ...]  # (armed, mode, position target) before and after the flood
    after: tuple[object, ...]
    status: object  # SYS_STATUS after the flood
    log: Path


def _fly_through_a_flood(speed: str, tmp_path: Path, count: int = FLOOD_DATAGRAMS) -> FloodedFlight:
    """Take off to 2 m, hover until the prefilter has settled, flood the FC's GCS port with
    ``count`` bad datagrams while hovering, then check the FC still acknowledges."""
    port = free_udp_port()
    log_dir = tmp_path / "logs"
    stack = Stack(speed=speed, gcs_outputs=(f"127.0.0.1:{port}",), extra_sim_args=("--no-ground",),
                  log_dir=str(log_dir))  # fmt: skip
    datagrams = _datagrams(_valid_frames(mavlink.MAVLink(None, 255, 190)), count)
    with stack, GroundClient.connect(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=60.0) as vehicle:
        vehicle.wait_until(lambda t: t.position_ned_m is not None, 60.0, what="first state")
        vehicle.arm()
        vehicle.goto_enu(0.0, 0.0, 2.0, tolerance_m=0.05, timeout_s=60.0)
        # A 2-m step through the prefilter is within 2·e^{-r}(1 + r + r²/2) of its end after
        # r = t/τ: 5e-9 m after 4 s.
        tel = vehicle.wait_vehicle_time(4.0)
        before = (tel.armed, tel.mode, tel.position_target_ned_m)
        start_s = vehicle.vehicle_time_s
        sent = [0]
        flooder = threading.Thread(target=_flood, args=(stack.gcs_bind_port, datagrams, sent), daemon=True)
        flooder.start()
        flooder.join(300.0)
        assert not flooder.is_alive(), "the flood did not finish"
        end_s = vehicle.vehicle_time_s
        tel = vehicle.wait_vehicle_time(1.1)  # a fresh SYS_STATUS (1 Hz) counts the flood
        after = (tel.armed, tel.mode, tel.position_target_ned_m)
        vehicle.set_mode(tel.mode)  # still answers commands with an ACK
    logs = sorted(log_dir.glob("fofro-*.mcap"))
    assert len(logs) == 1, logs
    return FloodedFlight(sent[0], (start_s, end_s), before, after, tel.get("SYS_STATUS"), logs[0])


def _assert_nothing_was_taken(flight: FloodedFlight) -> None:
    assert flight.sent == FLOOD_DATAGRAMS
    armed, mode, target = flight.after
    assert armed and mode is FlightMode.OFFBOARD
    assert flight.before[:2] == flight.after[:2]
    assert target == pytest.approx(GOAL_NED, abs=1e-6) and flight.before[2] == pytest.approx(
        GOAL_NED, abs=1e-6
    )
    # Malformed (bad CRC, truncated, unknown id) and refused (NaN, bad mode, bad target) counted.
    assert flight.status.errors_count1 > 0 and flight.status.errors_count2 > 0
    # No mode or parameter change while flooded (refusals may say why in a STATUSTEXT).
    start_us, end_us = (round(t * 1e6) for t in flight.flood_s)
    log = read_log(flight.log)
    changes = [json.loads(r.payload) for r in log.records
               if r.kind == Kind.EVENT and start_us <= r.time_us <= end_us]  # fmt: skip
    assert [e for e in changes if e.get("type") in ("mode", "param")] == []


@pytest.mark.timeout(600)
def test_flood_during_a_real_time_hover_changes_nothing(tmp_path) -> None:
    _assert_nothing_was_taken(_fly_through_a_flood("1", tmp_path))


@pytest.mark.timeout(600)
def test_flood_in_lockstep_costs_no_step_and_no_tracking(tmp_path) -> None:
    """The lockstep twin: every control step of the flight, flood or not, from the FC's log."""
    flight = _fly_through_a_flood("max", tmp_path)
    _assert_nothing_was_taken(flight)
    log = read_log(flight.log)
    # Every step from the actuator frame it sent (the lean log keeps STEP records at 50 Hz).
    steps = list(log.step_times().items())
    # One step per state, each 1 ms after the last: none lost or doubled.
    first_step, first_us = steps[0]
    assert steps == [(first_step + i, first_us + 1000 * i) for i in range(len(steps))]
    start_us, end_us = (round(t * 1e6) for t in flight.flood_s)
    assert sum(1 for _, t in steps if start_us <= t <= end_us) >= (end_us - start_us) // 1000
    every = log.metadata["config"]["step_record_every"]
    flooded = [STEP_RECORD.unpack(r.payload) for r in log.of(Kind.STEP) if start_us <= r.time_us <= end_us]
    assert len(flooded) >= (end_us - start_us) // (1000 * every)
    pos = [STEP_FIELDS.index(n) for n in ("X", "Y", "Z")]
    ref = [STEP_FIELDS.index(n) for n in ("pos_d_x", "pos_d_y", "pos_d_z")]
    for v in flooded:
        for axis in range(3):
            assert abs(v[pos[axis]] - v[ref[axis]]) <= HOVER_BOUND_M[axis], (axis, v[pos[axis]], v[ref[axis]])
        # The reference is the goal, ENU (0, 0, 2): nothing moved it.
        assert (v[ref[0]], v[ref[1]], v[ref[2]]) == pytest.approx((0.0, 0.0, 2.0), abs=1e-8)


def _print_flood_figures(count: int, tmp_path: Path) -> None:
    """What the FC counted, what it took and the worst deviation, for a lockstep flood."""
    flight = _fly_through_a_flood("max", tmp_path, count)
    start_us, end_us = (round(t * 1e6) for t in flight.flood_s)
    window = [r for r in read_log(flight.log).records if start_us <= r.time_us <= end_us]
    events = [json.loads(r.payload) for r in window if r.kind == Kind.EVENT]
    taken = [e for e in events if e.get("type") in ("mode", "param")]
    (armed, mode, target), (armed0, mode0, target0) = flight.after, flight.before
    changed = (armed, mode) != (armed0, mode0) or math.dist(target, target0) > 1e-6  # float32 telemetry
    pos = [STEP_FIELDS.index(n) for n in ("X", "Y", "Z")]
    states = [STEP_RECORD.unpack(r.payload) for r in window if r.kind == Kind.STEP]
    worst_m = max(math.dist([v[i] for i in pos], (0.0, 0.0, 2.0)) for v in states)
    flood_s = flight.flood_s[1] - flight.flood_s[0]
    print(f"sent {flight.sent} datagrams over {flood_s:.1f} s of vehicle time")
    print(f"SYS_STATUS: malformed {flight.status.errors_count1}, refused {flight.status.errors_count2}")
    print(f"harmful frames taken: {len(taken) + changed} (mode or parameter changes: {len(taken)})")
    print(f"armed, mode, target before the flood {flight.before}, after {flight.after}")
    print(f"worst distance from the hover target during the flood: {worst_m:.3g} m")


if __name__ == "__main__":
    # Issue 7's figure: `python tests/test_e2e_fuzz.py 100000` floods a lockstep hover.
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        _print_flood_figures(int(sys.argv[1]) if len(sys.argv) > 1 else FLOOD_DATAGRAMS, Path(tmp))
