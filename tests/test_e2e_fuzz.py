"""A flood of random and mutated datagrams on the FC's GCS port during a real-time flight:
the control loop keeps its 1 kHz rate, the vehicle keeps tracking, and the FC still answers
afterwards. Loopback only, bounded in count and time."""

from __future__ import annotations

import json
import math
import random
import socket
import struct
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fofro_fc.sitl import Stack, free_udp_port
from ground.client import GroundClient

FLOOD_DATAGRAMS = 15000
FLOOD_RATE_HZ = 5000.0  # 5 bad datagrams per 1 ms control step
FLOOD_WALL_S = 4.0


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


def _datagrams(frames: list[bytes]) -> list[bytes]:
    """The flood, made up front so that sending it costs the test machine little CPU."""
    rng = random.Random(20261212)
    out = []
    for i in range(FLOOD_DATAGRAMS):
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


def _flood(port: int, datagrams: list[bytes], stop: threading.Event, sent: list[int]) -> None:
    """Send ``datagrams`` at about FLOOD_RATE_HZ, for at most FLOOD_WALL_S."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    start = time.monotonic()
    try:
        for i, data in enumerate(datagrams):
            if stop.is_set() or time.monotonic() - start > FLOOD_WALL_S:
                break
            sock.sendto(data, ("127.0.0.1", port))
            sent[0] += 1
            if i % 50 == 49:
                time.sleep(max(0.0, start + (i + 1) / FLOOD_RATE_HZ - time.monotonic()))
    finally:
        sock.close()


def _hover(vehicle: GroundClient, wall_s: float, goal_ned: tuple[float, float, float]) -> tuple[float, float]:
    """(vehicle seconds per wall second, worst distance from ``goal_ned``) over ``wall_s``."""
    worst = 0.0
    t0, w0 = vehicle.telemetry().vehicle_time_s, time.monotonic()
    while time.monotonic() - w0 < wall_s:
        tel = vehicle.wait_vehicle_time(0.2)
        worst = max(worst, math.dist(tel.position_ned_m, goal_ned))
        assert tel.armed, "the vehicle disarmed"
    return (vehicle.telemetry().vehicle_time_s - t0) / (time.monotonic() - w0), worst


@pytest.mark.timeout(120)
def test_flood_does_not_disturb_a_real_time_flight(tmp_path) -> None:
    """At 1× real time, hover through a calm window and then a window with 5000 bad
    datagrams per second on the FC's GCS port: vehicle time keeps the calm window's pace
    (the control loop kept its rate), the hover holds to 2 cm, and the FC still answers."""
    stats = tmp_path / "sim-stats.json"
    port = free_udp_port()
    stack = Stack(
        speed="1", gcs_outputs=(f"127.0.0.1:{port}",), extra_sim_args=("--no-ground", "--stats", str(stats))
    )
    goal = (0.0, 0.0, -2.0)
    with stack, GroundClient.connect(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=20.0) as vehicle:
        vehicle.wait_until(lambda t: t.position_ned_m is not None, 5.0, what="first state")
        vehicle.arm()
        vehicle.goto_enu(0.0, 0.0, 2.0, tolerance_m=0.02, timeout_s=20.0)
        calm_pace, calm_worst = _hover(vehicle, 2.5, goal)
        datagrams = _datagrams(_valid_frames(mavlink.MAVLink(None, 255, 190)))
        stop, sent = threading.Event(), [0]
        flooder = threading.Thread(
            target=_flood, args=(stack.gcs_bind_port, datagrams, stop, sent), daemon=True
        )
        flooder.start()
        try:
            flood_pace, flood_worst = _hover(vehicle, 2.5, goal)
        finally:
            stop.set()
            flooder.join(5.0)
        status = vehicle.wait_vehicle_time(1.1).get("SYS_STATUS")
        vehicle.set_mode(vehicle.telemetry().mode)  # still answers commands with an ACK
        assert vehicle.telemetry().armed
    sim = json.loads(stats.read_text())
    assert sent[0] > 10000
    assert flood_worst < 0.02, (
        f"tracking error reached {flood_worst:.3f} m during the flood ({calm_worst:.3f} calm)"
    )
    assert flood_pace > 0.85 * calm_pace, (
        f"vehicle time ran at {flood_pace:.2f}× wall time, {calm_pace:.2f}× calm"
    )
    assert sim["late"] < 0.1 * sim["steps"], f"{sim['late']} of {sim['steps']} steps missed their 1 ms slot"
    assert status.errors_count1 > 0 and status.errors_count2 > 0  # malformed and refused are counted
