"""``fofro bench --rows faults``: how fast the stack recovers from the faults of issue 7, in
wall time, with real processes on loopback. Figures, not pass/fail tests.

- Simulator restart: the sim of a flying lockstep (or real-time) stack is killed with SIGKILL
  and a new one started on the same port. Measured from the new sim's start: when it listens
  (its start line; Python's start-up), the first telemetry of the new session (vehicle time
  back near 0), and the first accepted arm.
- Heartbeat flood: one GCS heartbeat from each of 500 ports. Measured: the lockstep real-time
  factor before, in the 5 s after and from 6 to 9 s after, and the wall time from the flood's
  end to the last telemetry any flooding port received (the flooding peers fall out of the
  peer table after 5 s of silence, and the table is bounded anyway).
"""

from __future__ import annotations

import select
import socket
import statistics
import subprocess
import time

from pymavlink.dialects.v20 import common as mavlink

from fofro.stack import Stack, free_udp_port
from fofro_core.constants import LOCALHOST
from ground.client import GroundClient
from ground.errors import GroundError

FLOOD_PORTS = 500
WINDOW_S = 0.5  # wall time per real-time factor sample
AFTER_S = 9.0  # wall time watched after the flood: the flooding peers expire after 5 s
MAX_WAIT_S = 15.0


def _rtf(gcs: GroundClient, window_s: float) -> float:
    t0, w0 = gcs.telemetry().vehicle_time_s or 0.0, time.monotonic()
    time.sleep(window_s)
    t1 = gcs.telemetry().vehicle_time_s or 0.0
    return (t1 - t0) / (time.monotonic() - w0)


def restart_to_rearm(speed: str) -> tuple[float, float, float]:
    """Wall seconds from the new sim's start to its listening, to the new session's first
    telemetry and to an accepted arm, after a SIGKILLed sim is replaced on the same port."""
    port = free_udp_port()
    stack = Stack(speed=speed, gcs_outputs=(f"{LOCALHOST}:{port}",))
    with stack, GroundClient.connect(f"udpin:{LOCALHOST}:{port}", heartbeat_timeout_s=20.0) as gcs:
        gcs.wait_until(lambda t: t.position_ned_m is not None, 10.0, wall_timeout_s=20.0)
        gcs.arm()
        gcs.wait_until(lambda t: (t.vehicle_time_s or 0.0) > 3.0, 10.0, wall_timeout_s=20.0)
        old = stack.processes["sim"]
        old.kill()
        old.wait()
        started = time.monotonic()
        new = subprocess.Popen(
            [a for a in stack.commands["sim"] if a != "--quiet"],  # its start line says when it listens
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        stack.processes["sim"] = new
        assert new.stderr is not None
        if not select.select([new.stderr], [], [], MAX_WAIT_S)[0]:
            raise RuntimeError("the new sim printed no start line")
        new.stderr.readline()
        listening = time.monotonic() - started
        gcs.wait_until(lambda t: (t.vehicle_time_s or 9.0) < 2.0, 10.0, wall_timeout_s=MAX_WAIT_S)
        joined = time.monotonic() - started
        while True:
            try:
                gcs.arm()
                return listening, joined, time.monotonic() - started
            except GroundError:
                if time.monotonic() - started > MAX_WAIT_S:
                    raise
                time.sleep(0.01)


def _drain(socks: list[socket.socket]) -> bool:
    """Whether any of the sockets had something waiting; empties them."""
    got = False
    for s in socks:
        while True:
            try:
                s.recvfrom(65535)
            except BlockingIOError:
                break
            got = True
    return got


def flood_recovery() -> tuple[float, float, float, float]:
    """(real-time factor before the flood, median over the 5 s after it, median from 6 s to
    9 s after it, wall s from its end to the last telemetry any flooding port received)."""
    port = free_udp_port()
    stack = Stack(speed="max", gcs_outputs=(f"{LOCALHOST}:{port}",))
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    heartbeat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 4
    )
    socks: list[socket.socket] = []
    try:
        with stack, GroundClient.connect(f"udpin:{LOCALHOST}:{port}", heartbeat_timeout_s=20.0) as gcs:
            gcs.wait_until(lambda t: t.position_ned_m is not None, 10.0, wall_timeout_s=20.0)
            gcs.arm()
            before = statistics.median(_rtf(gcs, WINDOW_S) for _ in range(4))
            for _ in range(FLOOD_PORTS):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.bind((LOCALHOST, 0))
                s.setblocking(False)
                s.sendto(heartbeat.pack(mav), (LOCALHOST, stack.gcs_bind_port))
                socks.append(s)
            end = time.monotonic()
            samples: list[tuple[float, float]] = []
            last_served = 0.0
            while (now := time.monotonic() - end) < AFTER_S:
                if _drain(socks):
                    last_served = now
                samples.append((now, _rtf(gcs, WINDOW_S)))
            during = statistics.median(r for t, r in samples if t < 5.0)
            after = statistics.median(r for t, r in samples if t >= 6.0)
            return before, during, after, last_served
    finally:
        for s in socks:
            s.close()


def run_fault_figures(repeats: int) -> int:
    print(f"{repeats} runs per row; wall seconds", flush=True)
    for speed in ("max", "1"):
        runs = [restart_to_rearm(speed) for _ in range(repeats)]
        listening, joined, armed = (statistics.median(r[i] for r in runs) for i in range(3))
        print(
            f"sim restart (--speed {speed}), median from the new sim's start: listening {listening:.2f} s, "
            f"new session's telemetry {joined:.2f} s, re-armed {armed:.2f} s (from listening: "
            f"{armed - listening:.2f} s; worst re-arm {max(r[2] for r in runs):.2f} s)",
            flush=True,
        )
    floods = [flood_recovery() for _ in range(repeats)]
    for before, during, after, last_served in floods:
        print(
            f"{FLOOD_PORTS}-port heartbeat flood: lockstep {before:.2f}× before, {during:.2f}× in "
            f"the 5 s after, {after:.2f}× from 6 to 9 s after; the flooding ports got telemetry "
            f"until {last_served:.2f} s after the flood",
            flush=True,
        )
    return 0
