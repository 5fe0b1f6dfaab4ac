"""Interop: pymavlink's ``mavutil`` used directly (not through ``ground``) flies the vehicle.

Heartbeat identity, arm (COMMAND_ACK ACCEPTED), a SET_POSITION_TARGET_LOCAL_NED stream,
OFFBOARD through MAV_CMD_DO_SET_MODE, and LOCAL_POSITION_NED converging on the target.
Waits are bounded both by the vehicle's ``time_boot_ms`` and by a wall-clock cap.
"""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink import mavutil

pytestmark = pytest.mark.timeout(300)
WALL_S = 60.0  # for any one awaited message, wall time: a hung peer, not a slow one

M = mavutil.mavlink
OFFBOARD = 6 << 16
TARGET_NED = (0.0, 0.0, -5.0)
TOLERANCE_M = 0.1
SETPOINT_PERIOD_S = 0.04  # 25 Hz of wall time, like a ground station would pace it
POSITION_ONLY = (
    M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)  # fmt: skip


class Gcs:
    """A minimal ground station: pymavlink plus wall-paced heartbeats and setpoints."""

    def __init__(self, port: int) -> None:
        self.mav = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        # At ~5x real time the FC sends ~2000 datagrams/s; a roomy buffer rides out GC pauses.
        self.mav.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.target: tuple[float, float, float] | None = None
        self._next_heartbeat = 0.0
        self._next_setpoint = 0.0
        self.boot_ms = 0  # latest vehicle time seen

    def close(self) -> None:
        self.mav.close()

    def service(self) -> None:
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            self.mav.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
        if self.target is not None and now >= self._next_setpoint:
            self._next_setpoint = now + SETPOINT_PERIOD_S
            self.mav.mav.set_position_target_local_ned_send(
                self.boot_ms, 1, 1, M.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
                *self.target, 0, 0, 0, 0, 0, 0, 0, 0,
            )  # fmt: skip

    def wait(self, predicate, wall_s: float, vehicle_s: float | None = None, types=None):
        """First message satisfying ``predicate``, servicing the link meanwhile; fails after
        ``wall_s`` of wall time or ``vehicle_s`` of vehicle time (time_boot_ms)."""
        wall_deadline = time.monotonic() + wall_s
        start_ms: int | None = None
        last = None
        while time.monotonic() < wall_deadline:
            self.service()
            msg = self.mav.recv_match(type=types, blocking=True, timeout=0.02)
            if msg is None:
                continue
            boot_ms = getattr(msg, "time_boot_ms", None)
            if boot_ms is not None and msg.get_srcSystem() == 1:
                self.boot_ms = boot_ms
                start_ms = boot_ms if start_ms is None else start_ms
                if vehicle_s is not None and boot_ms - start_ms > vehicle_s * 1000:
                    pytest.fail(f"not within {vehicle_s} s of vehicle time; last: {last}")
            if msg.get_type() == "STATUSTEXT":
                print(f"FC: {msg.text}")
            last = msg
            if predicate(msg):
                return msg
        pytest.fail(f"not within {wall_s} s of wall time; last: {last}")

    def pump(self, wall_s: float) -> None:
        """Keep reading and servicing the link for ``wall_s`` (nothing is awaited)."""
        deadline = time.monotonic() + wall_s
        while time.monotonic() < deadline:
            self.service()
            self.mav.recv_match(blocking=True, timeout=0.01)

    def command(self, command: int, *params: float, attempts: int = 3) -> object:
        """COMMAND_LONG and its COMMAND_ACK; resent with ``confirmation`` + 1 after 1.5 s
        without an answer, as ground stations do (MAVLink command protocol)."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        for confirmation in range(attempts):
            self.mav.mav.command_long_send(1, 1, command, confirmation, *p)
            deadline = time.monotonic() + 1.5
            while time.monotonic() < deadline:
                self.service()
                msg = self.mav.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.02)
                if msg is not None and msg.get_type() == "STATUSTEXT":
                    print(f"FC: {msg.text}")
                elif msg is not None and msg.command == command:
                    if confirmation:
                        print(f"command {command}: ACK after {confirmation} resend(s)")
                    return msg
        pytest.fail(f"no COMMAND_ACK for command {command} after {attempts} attempts")


def test_pymavlink_arm_offboard_and_track(sitl_stack):
    _, gcs_port = sitl_stack
    gcs = Gcs(gcs_port)
    try:
        hb = gcs.mav.wait_heartbeat(timeout=WALL_S)
        assert hb is not None, "no heartbeat from the vehicle"
        assert (hb.type, hb.autopilot) == (M.MAV_TYPE_DODECAROTOR, M.MAV_AUTOPILOT_GENERIC)
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED

        # The FC needs state before it can arm; LOCAL_POSITION_NED says it has some.
        start = gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED", WALL_S)
        assert abs(start.z) < 0.5, start  # resting on the ground

        ack = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == M.MAV_RESULT_ACCEPTED, ack
        assert (ack.target_system, ack.target_component) == (255, 190)

        gcs.target = TARGET_NED
        gcs.pump(0.3)  # OFFBOARD needs a live target stream: send some setpoints first
        ack = gcs.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
        assert ack.result == M.MAV_RESULT_ACCEPTED, ack

        hb = gcs.wait(
            lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.custom_mode == OFFBOARD,
            WALL_S,
            vehicle_s=5.0,
        )
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

        def arrived(m) -> bool:
            if m.get_type() != "LOCAL_POSITION_NED":
                return False
            err = max(abs(m.x - TARGET_NED[0]), abs(m.y - TARGET_NED[1]), abs(m.z - TARGET_NED[2]))
            return err < TOLERANCE_M and abs(m.vz) < 0.1

        t0 = time.monotonic()
        pos = gcs.wait(arrived, 2 * WALL_S, vehicle_s=30.0)
        print(
            f"arrived at {pos.x:.3f},{pos.y:.3f},{pos.z:.3f} after {time.monotonic() - t0:.1f} s wall, "
            f"t = {pos.time_boot_ms / 1000:.1f} s vehicle"
        )

        # It stays there: 1 s of vehicle time later it is still within tolerance, still OFFBOARD.
        settle_until = pos.time_boot_ms + 1000
        pos = gcs.wait(
            lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms >= settle_until, WALL_S
        )
        assert abs(pos.z - TARGET_NED[2]) < TOLERANCE_M, pos
        ref = gcs.wait(lambda m: m.get_type() == "POSITION_TARGET_LOCAL_NED", WALL_S)  # the FC's reference
        assert (ref.x, ref.y, ref.z) == pytest.approx(TARGET_NED, abs=0.01), ref
        hb = gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1, WALL_S)
        assert hb.custom_mode == OFFBOARD and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    finally:
        gcs.close()
