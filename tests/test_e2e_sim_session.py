"""The simulator link as a session (issue 7), with real sim and FC processes on loopback:
nobody but the FC's simulator can feed it states, nobody but the sim's FC can take the sim
over, and a restarted simulator is a new session the FC joins at once instead of a deadlock.
Every wait has a wall-clock cap; the assertions are on order and state, not on speed."""

from __future__ import annotations

import math
import socket
import subprocess
import time

import pytest
from pymavlink.dialects.v20 import common as M

from fofro.stack import Stack, free_udp_port
from fofro_core import frames
from ground.client import GroundClient
from ground.errors import GroundError

pytestmark = pytest.mark.timeout(240)
HOVER_ENU_M = (0.0, 0.0, 2.0)


def _stack(speed: str, extra_fc_args: tuple[str, ...] = (), **options) -> tuple[Stack, int, int]:
    gcs_port, fc_sim_port = free_udp_port(), free_udp_port()
    stack = Stack(
        speed=speed,
        gcs_outputs=(f"127.0.0.1:{gcs_port}",),
        extra_fc_args=("--sim-bind", f"127.0.0.1:{fc_sim_port}", *extra_fc_args),
        **options,
    )
    return stack, gcs_port, fc_sim_port


def _hover(gcs: GroundClient) -> None:
    gcs.wait_until(lambda t: t.position_ned_m is not None, 10.0, wall_timeout_s=20.0, what="first state")
    gcs.arm()
    gcs.goto_enu(*HOVER_ENU_M, tolerance_m=0.1, timeout_s=20.0)


def _odometry(time_usec: int, pos_ned_m: tuple[float, float, float]) -> M.MAVLink_odometry_message:
    state = [0.0] * 13
    state[6] = 1.0
    f = frames.state_to_odometry(state)
    return M.MAVLink_odometry_message(
        time_usec, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *pos_ned_m, f["q"], 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, [math.nan] * 21, [math.nan] * 21, 0, M.MAV_ESTIMATOR_TYPE_NAIVE, 100,
    )  # fmt: skip


def test_a_forged_state_from_another_port_changes_nothing() -> None:
    """Issue 7: one ODOMETRY 1000 s ahead, from any local port, to the FC's sim-side port moved
    vehicle time to 1008 s; the FC then ignored every genuine state and fell."""
    stack, gcs_port, fc_sim_port = _stack("max")
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with stack, forger, GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=20.0) as gcs:
        _hover(gcs)
        before = gcs.telemetry().vehicle_time_s
        mav = M.MAVLink(None, srcSystem=1, srcComponent=M.MAV_COMP_ID_USER1)
        forged = _odometry(round((before + 1000.0) * 1e6), (0.0, 0.0, 30.0)).pack(mav)
        for _ in range(3):
            forger.sendto(forged, ("127.0.0.1", fc_sim_port))
        after = gcs.wait_vehicle_time(2.0)
        assert after.vehicle_time_s < before + 100.0
        assert after.armed
        assert math.dist(after.position_ned_m, frames.enu_to_ned(HOVER_ENU_M)) < 0.1
        assert not [s for s in gcs.statustexts() if "simulator" in s.text and "lost" in s.text]
        assert not stack.failed()


def test_a_second_peer_cannot_take_the_sim_over() -> None:
    """Issue 7: 1500 heartbeats from system 1 on another port made the sim follow them; the
    real FC lost its link, disarmed and fell from 5 m."""
    stack, gcs_port, _ = _stack("1")
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with (
        stack,
        intruder,
        GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=20.0) as gcs,
    ):
        _hover(gcs)
        mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_DODECAROTOR, M.MAV_AUTOPILOT_GENERIC, 0, 0, 0, 3)
        start = time.monotonic()
        for i in range(1500):
            intruder.sendto(hb.pack(mav), ("127.0.0.1", stack.sim_port))
            time.sleep(max(0.0, start + i * (2.0 / 1500) - time.monotonic()))
        after = gcs.wait_vehicle_time(1.0)
        assert after.armed
        assert math.dist(after.position_ned_m, frames.enu_to_ned(HOVER_ENU_M)) < 0.1
        assert not [s for s in gcs.statustexts() if "simulator" in s.text]
        intruder.settimeout(0.2)
        with pytest.raises(TimeoutError):
            intruder.recvfrom(2048)  # the sim never served it


def _restart_sim(stack: Stack) -> float:
    """SIGKILL the sim, start a new one on the same port; returns the wall time of the start."""
    old = stack.processes["sim"]
    old.kill()
    old.wait()
    started = time.monotonic()
    stack.processes["sim"] = subprocess.Popen(stack.commands["sim"], start_new_session=True)
    return started


@pytest.mark.parametrize("speed", ["max", "1"])
def test_a_restarted_sim_is_a_new_session_the_fc_flies_at_once(speed: str) -> None:
    """Issue 7: the new sim starts at time 0 and the FC ignored every state older than the last
    one it saw: lockstep deadlocked (592 resends in 12.8 s, 0 steps)."""
    stack, gcs_port, _ = _stack(speed)
    with stack, GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=20.0) as gcs:
        _hover(gcs)
        gcs.wait_until(lambda t: t.vehicle_time_s > 3.0, 10.0, wall_timeout_s=20.0, what="3 s flown")
        started = _restart_sim(stack)
        # The new sim's vehicle, at rest on the ground at time 0, disarmed (telemetry of the new
        # session may come before its LOCAL_POSITION_NED does: wait for all three).
        gcs.wait_until(
            lambda t: t.vehicle_time_s < 2.0 and t.armed is False and t.position_ned_m[2] > -0.5,
            10.0,
            wall_timeout_s=60.0,  # a failure detector: the new sim's start is slow on a busy machine
            what="new session",
        )
        texts = [s.text for s in gcs.statustexts()]
        assert any("new simulator session" in t for t in texts), texts
        rearmed = None
        while rearmed is None and time.monotonic() - started < 90.0:  # a failure detector
            try:
                gcs.arm()
                rearmed = time.monotonic()
            except GroundError:
                time.sleep(0.05)
        assert rearmed is not None, "the FC could not be armed in the new session"
        flown = gcs.wait_vehicle_time(1.0)
        assert flown.armed
        assert not stack.failed()


def _motor_outputs_healthy(gcs: GroundClient) -> bool | None:
    status = gcs.latest("SYS_STATUS")
    return (
        None
        if status is None
        else bool(status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
    )


def test_a_restarted_sim_brings_a_new_vehicle_with_all_twelve_rotors() -> None:
    """A rotor declared failed belongs to the old simulator's vehicle: a new session's vehicle
    flies on all twelve again (motor outputs healthy). The FC used to keep the failed set, and
    allocated without the rotor, and re-oriented, for the rest of its run."""
    realistic = ("--airframe", "realistic")
    stack, gcs_port, _ = _stack(
        "max", extra_sim_args=(*realistic, "--fail-rotor", "9@3"), extra_fc_args=realistic
    )
    with stack, GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=20.0) as gcs:
        _hover(gcs)
        gcs.wait_until(
            lambda t: _motor_outputs_healthy(gcs) is False, 10.0, wall_timeout_s=30.0, what="rotor 9 failed"
        )
        assert any("rotor 9 failed" in s.text for s in gcs.statustexts())
        stack.commands["sim"] = [a for a in stack.commands["sim"] if a not in ("--fail-rotor", "9@3")]
        _restart_sim(stack)
        gcs.wait_until(
            lambda t: t.vehicle_time_s < 2.0 and t.armed is False,
            10.0,
            wall_timeout_s=60.0,  # a failure detector, as above
            what="new session",
        )
        healthy = gcs.wait_until(
            lambda t: t.vehicle_time_s < 2.0 and _motor_outputs_healthy(gcs) is True,
            1.5,
            wall_timeout_s=15.0,
            what="motor outputs healthy in the new session",
        )
        assert healthy.vehicle_time_s < 2.0
        assert not stack.failed()
