"""End to end: real `fofro sim` and `fofro fc` processes in lockstep, driven over UDP by the
ground library. Numbers are vehicle-time bounded; every wait also has a wall-clock cap."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fofro_core import frames
from fofro_core.modes import FlightMode
from fofro_core.quaternion import angle_between, euler123_to_quat
from fofro_fc.params import SPECS
from ground.client import GroundClient
from ground.errors import CommandRefused, GroundError
from ground.targets import AttitudeTarget

ON_GROUND, IN_AIR = 1, 2


def _landed_state(tel) -> int | None:
    msg = tel.get("EXTENDED_SYS_STATE")
    return None if msg is None else msg.landed_state


def test_heartbeat_identity_and_parameters(vehicle: GroundClient) -> None:
    hb = vehicle.wait_heartbeat()
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_DODECAROTOR, mavlink.MAV_AUTOPILOT_GENERIC)
    assert FlightMode.from_custom_mode(hb.custom_mode) is FlightMode.HOLD  # disarmed reports HOLD
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    values = vehicle.param_list()
    assert set(values) == {s.name for s in SPECS}
    assert values["ATT_K2_Z"] == pytest.approx(150.0)
    version = vehicle.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET


def test_arming_on_the_ground_stays_on_the_ground(vehicle: GroundClient) -> None:
    rest = vehicle.wait_until(lambda t: t.position_ned_m is not None and _landed_state(t) == ON_GROUND, 5.0)
    vehicle.arm()
    after = vehicle.wait_vehicle_time(2.0)
    assert after.armed
    assert math.dist(after.position_ned_m, rest.position_ned_m) < 0.02
    assert _landed_state(after) == ON_GROUND
    vehicle.disarm()
    assert vehicle.wait_until(lambda t: t.armed is False, 2.0).armed is False


def test_takeoff_then_hold_then_land_and_disarm(vehicle: GroundClient) -> None:
    start = vehicle.wait_until(lambda t: t.position_ned_m is not None, 5.0).position_ned_m
    vehicle.arm()
    vehicle.set_mode(FlightMode.TAKEOFF)
    climb = vehicle.param_get("MIS_TAKEOFF_ALT")
    vehicle.wait_until(lambda t: t.mode is FlightMode.TAKEOFF, 2.0, what="TAKEOFF reported")
    held = vehicle.wait_until(lambda t: t.mode is FlightMode.HOLD, 20.0, what="takeoff complete")
    assert held.position_ned_m[2] == pytest.approx(start[2] - climb, abs=0.25)
    vehicle.wait_until(lambda t: _landed_state(t) == IN_AIR, 2.0, what="landed state IN_AIR")
    with pytest.raises(CommandRefused, match="airborne"):
        vehicle.disarm()
    vehicle.set_mode(FlightMode.LAND)
    landed = vehicle.wait_until(lambda t: t.armed is False, 30.0, what="land and disarm")
    assert landed.position_ned_m[2] == pytest.approx(start[2], abs=0.05)
    assert any("landed" in s.text for s in vehicle.statustexts())


@pytest.mark.sim_args("--no-ground")
def test_any_attitude_at_a_fixed_position(vehicle: GroundClient) -> None:
    """Pitch ±90°, upside down and the yaw wrap, each held while the position stays put."""
    vehicle.arm()
    vehicle.goto_enu(0.0, 0.0, 3.0, tolerance_m=0.05, timeout_s=20.0)
    goal = (0.0, 0.0, -3.0)
    for phi, theta, psi in (
        (0.0, 0.5 * math.pi, 0.0),
        (0.0, -0.5 * math.pi, 0.0),
        (math.pi, 0.0, 0.0),
        (0.0, 0.0, math.radians(179.0)),
        (0.0, 0.0, math.radians(-179.0)),
    ):
        tel = vehicle.attitude_euler123_enu(phi, theta, psi, tolerance_rad=0.01, timeout_s=15.0)
        assert math.dist(tel.position_ned_m, goal) < 0.05
        target = frames.quat_enu_flu_to_ned_frd(euler123_to_quat(phi, theta, psi))
        assert angle_between(tel.q_ned_frd, target) < 0.01


@pytest.mark.sim_args("--no-ground")
def test_yaw_wrap_takes_the_short_way(vehicle: GroundClient) -> None:
    """From +179° to -179° is 2°, not 358°: the target never swings through 0° (ERRATA 15)."""
    vehicle.arm()
    vehicle.attitude_euler123_enu(0.0, 0.0, math.radians(179.0), tolerance_rad=0.01, timeout_s=15.0)
    far = frames.quat_enu_flu_to_ned_frd(euler123_to_quat(0.0, 0.0, 0.0))
    vehicle.set_attitude_target(AttitudeTarget.from_euler123_enu(0.0, 0.0, math.radians(-179.0)))
    widest = 0.0
    goal = frames.quat_enu_flu_to_ned_frd(euler123_to_quat(0.0, 0.0, math.radians(-179.0)))

    def reached(tel) -> bool:
        nonlocal widest
        if tel.q_ned_frd is None:
            return False
        widest = max(widest, math.pi - angle_between(tel.q_ned_frd, far))
        return angle_between(tel.q_ned_frd, goal) < 0.005

    vehicle.wait_until(reached, 10.0)
    assert widest < math.radians(3.0)


@pytest.mark.sim_args("--no-ground")
def test_offboard_stream_loss_falls_back_to_hold(vehicle: GroundClient) -> None:
    vehicle.arm()
    vehicle.goto_enu(0.0, 0.0, 2.0, tolerance_m=0.1, timeout_s=20.0)
    vehicle.stop_stream()
    held = vehicle.wait_until(lambda t: t.mode is FlightMode.HOLD, 5.0, what="offboard loss → HOLD")
    assert held.armed
    assert any("offboard stream lost" in s.text for s in vehicle.statustexts())
    drift = vehicle.wait_vehicle_time(2.0)
    assert math.dist(drift.position_ned_m, (0.0, 0.0, -2.0)) < 0.1


@pytest.mark.sim_args("--no-ground")
def test_bad_targets_are_refused_and_change_nothing(vehicle: GroundClient) -> None:
    vehicle.arm()
    goal = (1.0, 0.0, -2.0)  # NED of ENU (0, 1, 2)
    vehicle.goto_enu(0.0, 1.0, 2.0, tolerance_m=0.05, timeout_s=20.0)
    vehicle.wait_until(lambda t: math.dist(t.position_target_ned_m, goal) < 1e-3, 10.0, what="settled")
    nan_target = mavlink.MAVLink_set_position_target_local_ned_message(
        0,
        1,
        1,
        mavlink.MAV_FRAME_LOCAL_NED,
        0b0000_1101_1111_1000,
        math.nan,
        0.0,
        -9.0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    half_quat = mavlink.MAVLink_set_attitude_target_message(
        0, 1, 1, 0b0000_0111, [0.5, 0.0, 0.0, 0.0], 0, 0, 0, 0
    )
    for msg in (nan_target, half_quat):
        vehicle._send(msg)  # raw frames a buggy GCS might send
    after = vehicle.wait_vehicle_time(1.0)
    texts = " | ".join(s.text for s in vehicle.statustexts())
    assert "x = nan is not finite" in texts
    assert "quaternion norm 0.5" in texts
    assert math.dist(after.position_target_ned_m, goal) < 1e-3
    with pytest.raises(GroundError, match="ATT_K1_X"):
        vehicle.param_set("ATT_K1_X", -1.0)
    assert vehicle.param_get("ATT_K1_X") == pytest.approx(17.73, abs=1e-4)
