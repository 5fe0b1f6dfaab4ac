"""End to end missions: real `fofro sim` and `fofro fc` processes in lockstep, flown with the
ground library and with `fofro gcs`. Waits are vehicle-time bounded with wall-clock caps."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fofro_core import frames
from fofro_core.modes import FlightMode
from fofro_core.quaternion import angle_between
from fofro_fc import mission_items as mi
from fofro_fc.navigator import MissionState
from ground.client import GroundClient
from ground.mission_client import MissionRefused
from ground.mission_plan import PlanItem, load_plan

pytestmark = pytest.mark.timeout(180)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "missions"
ORIGIN = (47.397742, 8.545594, 488.0)
TELEMETRY_PERIOD_S = 0.02  # LOCAL_POSITION_NED at 50 Hz of vehicle time
NAV_ACC_RAD_M = 1.0  # the parameter's default: the radius of items that give none


def item_ned(item: PlanItem) -> tuple[float, float, float]:
    return mi.position_ned_m(item.to_wire(0), ORIGIN)


def reach_allowance(vehicle: GroundClient) -> float:
    """How far the position a ground station holds when MISSION_ITEM_REACHED arrives can be
    from where the vehicle was when it sent it: one telemetry period at the fastest leg speed
    (the prefilter never exceeds its input's speed)."""
    return max(vehicle.param_get("MPC_XY_CRUISE"), vehicle.param_get("MPC_Z_V_AUTO_UP")) * TELEMETRY_PERIOD_S


def test_px4_plan_from_fofro_gcs_flies_to_the_end_and_reaches_every_item(sitl_stack, fofro) -> None:
    """Done when: a PX4 .plan (global-frame takeoff, waypoints, RTL) uploaded with `fofro gcs`
    flies to the end, reports completion, and each waypoint is reached within its radius."""
    _, port = sitl_stack
    plan_file = EXAMPLES / "square.plan"
    connect = ("--connect", f"udpin:127.0.0.1:{port}")
    up = fofro("gcs", "mission", "upload", str(plan_file), *connect)
    assert up.returncode == 0, up.stderr
    assert "uploaded 6 mission items" in up.stdout
    run = fofro("gcs", "mission", "start", "--wait", "120", *connect)
    assert run.returncode == 0, run.stderr + run.stdout
    assert "mission complete: 6 items reached" in run.stdout
    reached = {
        int(m.group(1)): tuple(float(v) for v in m.group(2).split(", "))
        for m in re.finditer(r"reached item (\d+) at [\d.]+ s, NED \(([^)]*)\) m", run.stdout)
    }
    plan = load_plan(plan_file)
    assert sorted(reached) == list(range(len(plan.mission)))
    allowance = 5.0 * TELEMETRY_PERIOD_S + 1e-3  # MPC_XY_CRUISE default × telemetry period, + printing
    for seq, item in enumerate(plan.mission):
        if item.command == mi.NAV_WAYPOINT:
            assert math.dist(reached[seq], item_ned(item)) <= NAV_ACC_RAD_M + allowance, (seq, reached[seq])
    # RTL ends on the ground at home, disarmed, and the mission says it is complete.
    north, east, _ = reached[5]
    assert math.hypot(north, east) <= NAV_ACC_RAD_M + allowance
    status = fofro("gcs", "mission", "status", *connect)
    assert "item 5 of 6, complete" in status.stdout, status.stdout + status.stderr


def test_mission_from_the_ground_library_resumes_after_hold(vehicle: GroundClient) -> None:
    vehicle.upload_mission(EXAMPLES / "square.plan")
    items = vehicle.download_mission()
    assert [i.command for i in items] == [22, 16, 16, 16, 16, 20]
    vehicle.start_mission()
    vehicle.wait_until(lambda t: _current(t) == (2, MissionState.ACTIVE), 60.0, what="item 2 current")
    vehicle.set_mode(FlightMode.HOLD)
    paused = vehicle.wait_until(
        lambda t: _current(t) == (2, MissionState.PAUSED), 5.0, what="paused at item 2"
    )
    held = vehicle.wait_vehicle_time(3.0)
    assert math.dist(held.position_ned_m, vehicle.wait_vehicle_time(1.0).position_ned_m) < 0.01  # holding
    assert paused.get("MISSION_CURRENT").mission_mode == 2  # suspended: not in mission mode
    vehicle.set_mode(FlightMode.MISSION)
    reached = vehicle.wait_mission_finished(120.0)
    # Resumed at item 2: it and the rest are reached, nothing is flown twice.
    assert [r.seq for r in reached] == [0, 1, 2, 3, 4, 5]
    allowance = reach_allowance(vehicle)
    for r in reached[1:5]:
        assert math.dist(r.position_ned_m, item_ned(items[r.seq])) <= NAV_ACC_RAD_M + allowance
    final = vehicle.wait_until(lambda t: t.armed is False, 5.0, what="disarmed after RTL")
    assert final.mode is FlightMode.HOLD


def _current(tel) -> tuple[int, MissionState] | None:
    m = tel.get("MISSION_CURRENT")
    return None if m is None else (m.seq, MissionState(m.mission_state))


def test_refused_upload_keeps_the_old_mission(vehicle: GroundClient) -> None:
    good = load_plan(EXAMPLES / "square.plan").mission
    vehicle.upload_mission(good)
    bad = [good[0], PlanItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL_RELATIVE_ALT, x=47.3978, y=8.5456, z=math.nan)]
    with pytest.raises(MissionRefused, match=r"MAV_MISSION_INVALID_PARAM7: mission item 1 \(NAV_WAYPOINT\)"):
        vehicle.upload_mission(bad)
    assert len(vehicle.download_mission()) == len(good)
    vehicle.clear_mission()
    assert vehicle.download_mission() == []
    with pytest.raises(Exception, match="no mission uploaded"):
        vehicle.set_mode(FlightMode.MISSION)


def test_orientation_extension_flies_the_side_square_on_its_side(vehicle: GroundClient) -> None:
    """The shipped example: takeoff, roll 90° (on the side), a 10 m square, level again, RTL.

    Along the square the reference attitude must be the item's attitude up to the prefilter's
    exact step residual θ₀·e^(-x)(1 + x + x²/2), x = 2π·f_c·t (third order, about one axis
    from rest); the vehicle must track it within 1 mrad, two orders of magnitude above the
    STSMC's documented Section VI accuracy (docs/paper-notes.md: max 9e-6 rad).
    """
    plan = load_plan(EXAMPLES / "side-square.plan")
    on_side = frames.quat_ned_frd_from_euler_deg(90.0, 0.0, 0.0)  # NED/FRD, as telemetry reports
    cutoff_hz = vehicle.param_get("REF_ATT_FC_HZ")
    vehicle.upload_mission(plan)
    samples = []
    with vehicle.subscribe("ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "MISSION_CURRENT") as inbox:
        vehicle.start_mission()
        reached = vehicle.wait_mission_finished(180.0)
        while not inbox.empty():
            samples.append(inbox.get_nowait())
    assert [r.seq for r in reached] == list(range(len(plan.mission)))
    # The items the roll applies to are 2..5 (the square); MISSION_CURRENT tells when they fly.
    current, t_start, flown = None, None, []
    for m in samples:
        if m.get_type() == "MISSION_CURRENT":
            current = m.seq
            continue
        t_s = m.time_boot_ms / 1000.0
        if current is not None and 2 <= current <= 5:
            t_start = t_s if t_start is None else t_start
            q = (m.q1, m.q2, m.q3, m.q4) if m.get_type() == "ATTITUDE_QUATERNION" else tuple(m.q)
            flown.append((m.get_type(), t_s - t_start, angle_between(q, on_side)))
    assert len(flown) > 500, "too few attitude samples along the square"
    # Level at yaw 90° (nose east) → roll 90°, yaw 0° is 120°; the takeoff held the yaw the vehicle
    # had (NaN yaw), which carries its tracking error, so the step starts from the first target.
    theta0 = next(e for k, t, e in flown if k == "ATTITUDE_TARGET")
    assert abs(theta0 - math.radians(120.0)) < 1e-3, theta0
    for kind, t_s, error in flown:
        x = 2.0 * math.pi * cutoff_hz * max(0.0, t_s - TELEMETRY_PERIOD_S)
        residual = theta0 * math.exp(-x) * (1.0 + x + 0.5 * x * x)
        tolerance = residual + (1e-6 if kind == "ATTITUDE_TARGET" else 1e-3)  # float32 | tracking
        assert error <= tolerance, (kind, t_s, error, tolerance)
    assert max(e for k, t, e in flown if t > 3.0) < 1e-3  # on its side, held, for the whole square


def test_fence_breach_holds_then_land_action_lands(vehicle: GroundClient) -> None:
    # The example's fence: an inclusion square ±30 m about home, an exclusion circle of 4 m
    # radius centred 15 m north. Flying north, the vehicle meets the circle first, at 11 m.
    vehicle.upload_fence(EXAMPLES / "fenced.plan")
    assert [i.command for i in vehicle.download_fence()] == [5001] * 4 + [5004]
    home = load_plan(EXAMPLES / "fenced.plan").mission[0]
    north_40m = frames.ned_to_geodetic((40.0, 0.0, 0.0), ORIGIN)
    vehicle.upload_mission([
        home, PlanItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL_RELATIVE_ALT, x=north_40m[0], y=north_40m[1], z=5.0),
    ])  # fmt: skip
    vehicle.start_mission()
    vehicle.wait_until(lambda t: _current(t) == (1, MissionState.ACTIVE), 30.0, what="flying north")
    status = vehicle.wait_until(lambda t: t.get("SYS_STATUS") is not None, 3.0).get("SYS_STATUS")
    assert status.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_GEOFENCE
    assert status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_GEOFENCE
    # Into the circle GF_ACTION 2 (the default) holds: HOLD stops from speed v within pτ·v
    # (p = 3, τ = 1/(2π·1 Hz)), after at most one 20 ms fence check, at v ≤ MPC_XY_CRUISE.
    vehicle.wait_until(lambda t: t.mode is FlightMode.HOLD, 30.0, what="HOLD on breach")
    texts = [s.text for s in vehicle.statustexts()]
    assert "geofence breached: inside the exclusion circle (item 4): HOLD" in texts, texts
    after = vehicle.wait_vehicle_time(3.0)
    v_max = vehicle.param_get("MPC_XY_CRUISE")
    stop_m = v_max * (3.0 / (2.0 * math.pi * vehicle.param_get("REF_POS_FC_HZ")) + 0.02)
    assert 11.0 < after.position_ned_m[0] <= 11.0 + stop_m + 0.05, after.position_ned_m
    assert _current(after) == (1, MissionState.PAUSED)
    sys_status = vehicle.wait_until(lambda t: t.get("SYS_STATUS") is not None, 3.0).get("SYS_STATUS")
    assert not sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_GEOFENCE
    # Back out of the circle, then out of the square with GF_ACTION 5: it lands where it is.
    vehicle.goto_ned(0.0, 0.0, -4.0, tolerance_m=0.3, timeout_s=60.0)
    assert any(s.text == "geofence: back inside" for s in vehicle.statustexts())
    vehicle.param_set("GF_ACTION", 5)
    vehicle.goto_ned(0.0, 60.0, -4.0, tolerance_m=100.0, timeout_s=1.0)
    vehicle.wait_until(lambda t: t.mode is FlightMode.LAND, 30.0, what="LAND on breach")
    vehicle.stop_stream()
    assert any(
        s.text.startswith("geofence breached: outside the inclusion area") for s in vehicle.statustexts()
    )
    landed = vehicle.wait_until(lambda t: t.armed is False, 60.0, what="landed after the breach")
    assert landed.position_ned_m[1] > 30.0 and landed.position_ned_m[2] > -0.5
    with pytest.raises(Exception, match="GF_ACTION: 4 is not one of"):
        vehicle.param_set("GF_ACTION", 4)


def test_a_mission_flight_with_a_resent_request_replays_bit_exact(fofro_stack, fofro_vehicle, fofro) -> None:
    """The mission protocol's wall-clock retries are logged inputs: `fofro log replay` repeats a
    flight with an upload whose first request went unanswered, bit for bit."""
    from mavlink_peer import RawGcs, of
    from pymavlink.dialects.v20 import development as D

    plan = load_plan(EXAMPLES / "square.plan").wire(mi.MissionType.MISSION)
    peer = RawGcs(fofro_stack.gcs_bind_port)
    try:
        peer.hello()
        peer.send(D.MAVLink_mission_count_message(1, 1, len(plan), 0))
        assert peer.wait(of("MISSION_REQUEST_INT", seq=0), 5.0) is not None
        assert peer.wait(of("MISSION_REQUEST_INT", seq=0), 5.0) is not None  # the FC asked again
        for item in plan:
            peer.send(D.MAVLink_mission_item_int_message(
                1, 1, item.seq, item.frame, item.command, item.current, item.autocontinue, item.param1,
                item.param2, item.param3, item.param4, item.x, item.y, item.z, 0,
            ))  # fmt: skip
            peer.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 5.0)
    finally:
        peer.close()
    assert len(fofro_vehicle.download_mission()) == len(plan)
    fofro_vehicle.start_mission()
    fofro_vehicle.wait_mission_finished(120.0)
    fofro_vehicle.close()
    fofro_stack.stop()
    log = fofro_stack.flight_log()
    assert log is not None
    done = fofro("log", "replay", str(log), timeout_s=300)
    assert done.returncode == 0, done.stdout + done.stderr
