"""The commander (fofro_fc.commander): arming, modes, land detector and link-loss failsafes,
driven with synthetic vehicle and wall clocks; plus the PX4 custom-mode encoding (modes)."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fofro_core.constants import DT_S
from fofro_core.frames import level_attitude_with_yaw
from fofro_core.modes import FlightMode
from fofro_core.quaternion import angle_between, axis_angle, multiply, rotate
from fofro_fc.commander import LANDED_DWELL_S, Commander, LandedState, Outcome
from fofro_fc.params import Parameters
from fofro_fc.pose_reference import PoseReferenceGenerator
from fofro_fc.setpoints import AttitudeSetpoint, PositionSetpoint

DT = 0.01  # the reference filters are exact ZOH at any step; coarse keeps the tests fast


def state(pos=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)):
    return [*pos, *vel, *q, 0.0, 0.0, 0.0]


class Rig:
    def __init__(self, start=None):
        self.params = Parameters()
        self.start = start or state()
        self.ref = PoseReferenceGenerator(3, 1.0, 1.0, DT, self.start)
        self.texts: list[tuple[int, str]] = []
        self.c = Commander(self.params, self.ref, lambda sev, text: self.texts.append((sev, text)))

    def said(self, fragment):
        return any(fragment in t for _, t in self.texts)

    def fly(self, seconds, now0, state0, wall_rate=1.0, follow=True, floor=None):
        """Run update → reference.step, with a vehicle that follows the reference perfectly
        (stopped by the ground at ``floor``). Returns (now, state)."""
        s = list(state0)
        now = now0
        for _ in range(round(seconds / DT)):
            self.c.update(now, now * wall_rate, s)
            r = self.ref.step() if self.c.armed else self.ref.current
            if follow:
                s[0:3], s[3:6], s[6:10] = list(r.pos_enu_m), list(r.vel_enu_mps), list(r.q_d)
                if floor is not None and s[2] <= floor:
                    s[2], s[3:6] = floor, [0.0, 0.0, 0.0]
            now += DT
        return now, s


def pos_target(p):
    return PositionSetpoint(p, None, None, None)


# -- modes: PX4 custom-mode encoding ------------------------------------------------------------


@pytest.mark.parametrize(
    "mode,main,sub,word",
    [
        (FlightMode.OFFBOARD, 6, 0, 0x00060000),
        (FlightMode.HOLD, 4, 3, 0x03040000),
        (FlightMode.TAKEOFF, 4, 2, 0x02040000),
        (FlightMode.LAND, 4, 6, 0x06040000),
    ],
)
def test_px4_custom_mode_numbers(mode, main, sub, word):
    assert mode.value == (main, sub)
    assert mode.custom_mode == word
    assert FlightMode.from_custom_mode(word) is mode
    assert FlightMode.from_main_sub(main, sub) is mode
    assert FlightMode.from_name(mode.name.lower()) is mode


@given(st.sampled_from(list(FlightMode)), st.integers(0, 0xFFFF))
def test_custom_mode_round_trip_ignores_low_bytes(mode, low):
    assert FlightMode.from_custom_mode(mode.custom_mode | low) is mode


@pytest.mark.parametrize("main,sub", [(0, 0), (1, 0), (4, 0), (4, 7), (4, 9), (5, 3), (7, 0), (255, 255)])
def test_unknown_main_sub_refused_naming_numbers(main, sub):
    with pytest.raises(ValueError, match=f"main mode {main}, sub mode {sub}"):
        FlightMode.from_main_sub(main, sub)
    with pytest.raises(ValueError):
        FlightMode.from_custom_mode((main << 16) | (sub << 24))


def test_unknown_mode_name_refused():
    with pytest.raises(ValueError, match="'acro'"):
        FlightMode.from_name("acro")


# -- arming -----------------------------------------------------------------------------------


def test_arm_refused_without_state():
    r = Rig()
    outcome, text = r.c.arm(0.0, None)
    assert outcome is Outcome.DENIED and "no vehicle state" in text
    assert not r.c.armed


def test_arm_refused_with_stale_state():
    """Stale is older than the sim-loss failsafe's default, 0.5 s of wall time. Before, it was
    0.1 s: a loaded machine that held the sim off for 0.3 s would have refused arming."""
    r = Rig()
    outcome, text = r.c.arm(0.75, state())
    assert outcome is Outcome.DENIED and "0.75 s old" in text
    assert r.c.arm(0.3, state())[0] is Outcome.ACCEPTED


def test_arm_refused_with_non_finite_state():
    r = Rig()
    s = state()
    s[4] = math.nan
    outcome, text = r.c.arm(0.0, s)
    assert outcome is Outcome.DENIED and "not finite" in text


def test_arm_refused_with_failsafe_pending():
    r = Rig()
    r.c.on_sim_link_lost()
    assert r.texts == [(2, "simulator link lost")]  # MAV_SEVERITY_CRITICAL
    outcome, text = r.c.arm(0.0, state())
    assert outcome is Outcome.DENIED and "failsafe pending: simulator link lost" in text
    assert not r.c.armed
    r.c.on_sim_link_restored()
    assert r.c.failsafe is None and r.texts[-1] == (5, "simulator link restored")  # NOTICE
    assert r.c.arm(0.0, state())[0] is Outcome.ACCEPTED


def test_sim_link_loss_disarms_an_armed_vehicle_even_in_the_air():
    r = Rig()
    r.c.arm(0.0, state())
    r.fly(0.5, 0.0, state())
    r.c.landed_state = LandedState.IN_AIR
    r.c.on_sim_link_lost()
    assert not r.c.armed and r.c.failsafe == "simulator link lost"
    assert r.texts[-1] == (4, "simulator link lost: outputs zero, disarmed")  # WARNING


@pytest.mark.parametrize(
    "tilt_deg,ok", [(0.0, True), (30.0, True), (44.0, True), (46.0, False), (90.0, False), (180.0, False)]
)
def test_arm_refused_when_tilted_beyond_45_deg(tilt_deg, ok):
    r = Rig()
    q = axis_angle((0.6, 0.8, 0.0), math.radians(tilt_deg))
    outcome, text = r.c.arm(0.0, state(q=q))
    assert (outcome is Outcome.ACCEPTED) == ok, text
    if not ok:
        assert f"tilted {tilt_deg:.0f}°" in text and "attitude target" in text


def test_tilted_arm_accepted_with_matching_attitude_target_only():
    tilted = axis_angle((1.0, 0.0, 0.0), math.radians(90.0))
    r = Rig(state(q=tilted))
    far = AttitudeSetpoint(multiply(tilted, axis_angle((0.0, 1.0, 0.0), math.radians(15.0))), None)
    r.c.on_attitude_target(far, 0.0, 0.0)
    assert r.c.arm(0.0, state(q=tilted))[0] is Outcome.DENIED
    near = AttitudeSetpoint(multiply(tilted, axis_angle((0.0, 1.0, 0.0), math.radians(5.0))), None)
    r.c.on_attitude_target(near, 0.0, 0.0)
    assert r.c.arm(0.0, state(q=tilted))[0] is Outcome.ACCEPTED


def test_arm_in_hold_holds_current_pose_at_rest():
    q = multiply(axis_angle((0.0, 0.0, 1.0), 1.2), axis_angle((1.0, 0.0, 0.0), 0.2))
    s = state((3.0, -4.0, 0.0), q)
    r = Rig()
    outcome, _ = r.c.arm(0.0, s)
    assert outcome is Outcome.ACCEPTED and r.c.armed and r.c.mode is FlightMode.HOLD
    assert r.said("armed in HOLD")
    assert r.ref.current.pos_enu_m == pytest.approx((3.0, -4.0, 0.0))
    _, s_after = r.fly(2.0, 0.0, s)
    assert s_after[0:3] == pytest.approx([3.0, -4.0, 0.0], abs=1e-9)
    assert s_after[3:6] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert angle_between(tuple(s_after[6:10]), q) < 1e-6
    assert r.c.landed_state is LandedState.ON_GROUND


def test_disarmed_heartbeat_mode_is_hold_by_default_and_disarmed_reference_tracks_state():
    r = Rig()
    assert r.c.mode is FlightMode.HOLD and not r.c.armed
    r.c.update(0.0, 0.0, state((1.0, 2.0, 0.0)))
    assert r.ref.current.pos_enu_m == (1.0, 2.0, 0.0)


# -- modes -------------------------------------------------------------------------------------


def test_offboard_refused_without_stream_then_accepted():
    r = Rig()
    outcome, text = r.c.set_mode(FlightMode.OFFBOARD, 0.0, 0.0, state())
    assert outcome is Outcome.DENIED and "no target stream" in text
    r.c.on_position_target(pos_target((0.0, 0.0, 2.0)), 1.0, 1.0)
    assert r.c.set_mode(FlightMode.OFFBOARD, 1.2, 1.2, state())[0] is Outcome.ACCEPTED
    assert r.c.mode is FlightMode.OFFBOARD and r.said("mode OFFBOARD")


def test_offboard_stream_considered_alive_until_both_clocks_pass():
    r = Rig()
    r.c.on_position_target(pos_target((0.0, 0.0, 2.0)), 10.0, 100.0)
    assert r.c.offboard_streaming(10.5, 100.5)
    assert r.c.offboard_streaming(20.0, 100.4)  # vehicle time far ahead: wall still fresh
    assert r.c.offboard_streaming(10.4, 200.0)  # wall far ahead (sim paused): vehicle fresh
    assert not r.c.offboard_streaming(10.51, 100.51)


def test_takeoff_and_land_refused_when_disarmed():
    r = Rig()
    for mode in (FlightMode.TAKEOFF, FlightMode.LAND):
        outcome, text = r.c.set_mode(mode, 0.0, 0.0, state())
        assert outcome is Outcome.DENIED and "disarmed" in text
    assert r.c.takeoff(None, state())[0] is Outcome.DENIED


@pytest.mark.parametrize("alt", [0.1, -5.0, 1e4, math.nan, math.inf])
def test_takeoff_altitude_out_of_range_refused(alt):
    r = Rig()
    r.c.arm(0.0, state())
    outcome, text = r.c.takeoff(alt, state())
    assert outcome is Outcome.DENIED and "altitude" in text
    assert r.c.mode is FlightMode.HOLD


def test_set_mode_armed_without_state_is_temporarily_rejected():
    r = Rig()
    r.c.arm(0.0, state())
    assert r.c.set_mode(FlightMode.LAND, 0.0, 0.0, None)[0] is Outcome.TEMPORARILY_REJECTED


def test_offboard_arm_needs_a_target_and_tracks_it():
    r = Rig()
    target = PositionSetpoint((1.0, 2.0, 3.0), None, None, level_attitude_with_yaw(0.5))
    r.c.on_position_target(target, 0.0, 0.0)
    assert r.c.set_mode(FlightMode.OFFBOARD, 0.0, 0.0, state())[0] is Outcome.ACCEPTED
    assert r.c.arm(0.0, state())[0] is Outcome.ACCEPTED
    now, s = 0.0, state()
    for _ in range(60):  # keep the stream alive while flying 6 s
        r.c.on_position_target(target, now, now)
        now, s = r.fly(0.1, now, s)
    assert r.c.mode is FlightMode.OFFBOARD
    assert s[0:3] == pytest.approx([1.0, 2.0, 3.0], abs=1e-3)
    assert angle_between(tuple(s[6:10]), level_attitude_with_yaw(0.5)) < 1e-3
    assert r.c.landed_state is LandedState.IN_AIR


def test_newer_of_position_yaw_and_attitude_target_wins():
    r = Rig()
    r.c.on_position_target(pos_target((0.0, 0.0, 1.0)), 0.0, 0.0)
    r.c.set_mode(FlightMode.OFFBOARD, 0.0, 0.0, state())
    r.c.arm(0.0, state())
    q_att = axis_angle((1.0, 0.0, 0.0), 1.0)
    r.c.on_attitude_target(AttitudeSetpoint(q_att, None), 0.0, 0.0)
    assert angle_between(r.ref._q_target, q_att) < 1e-12
    # A position target without yaw keeps the attitude target ...
    r.c.on_position_target(pos_target((0.0, 0.0, 2.0)), 0.0, 0.0)
    assert angle_between(r.ref._q_target, q_att) < 1e-12
    # ... one with yaw is newer and replaces it.
    q_yaw = level_attitude_with_yaw(-1.0)
    r.c.on_position_target(PositionSetpoint((0.0, 0.0, 2.0), None, None, q_yaw), 0.0, 0.0)
    assert angle_between(r.ref._q_target, q_yaw) < 1e-12


# -- link-loss failsafes ------------------------------------------------------------------------


def _offboard_rig():
    r = Rig()
    r.c.on_position_target(pos_target((0.0, 0.0, 0.0)), 0.0, 0.0)
    r.c.set_mode(FlightMode.OFFBOARD, 0.0, 0.0, state())
    r.c.arm(0.0, state())
    assert r.c.mode is FlightMode.OFFBOARD
    return r


@pytest.mark.parametrize("vehicle_rate,wall_rate", [(10.0, 1.0), (1.0, 10.0), (1.0, 1.0)])
def test_offboard_loss_needs_timeout_in_both_clocks(vehicle_rate, wall_rate):
    r = _offboard_rig()
    timeout = r.params["COM_OF_LOSS_T"]
    s = state()
    # Both clocks run at their own rate from t = 0, the time of the last target.
    slow = min(vehicle_rate, wall_rate)
    for k in range(1, 2000):
        t = k * DT_S
        now, wall = t * vehicle_rate, t * wall_rate
        r.c.update(now, wall, s)
        if t * slow <= timeout:
            assert r.c.mode is FlightMode.OFFBOARD, (now, wall)
        else:
            assert r.c.mode is FlightMode.HOLD, (now, wall)
            break
    else:
        pytest.fail("offboard loss never fired")
    assert r.c.armed
    assert any(sev == 4 and "offboard stream lost" in text for sev, text in r.texts)


def test_offboard_loss_brakes_smoothly_and_holds_where_it_stops():
    """HOLD from motion: the reference starts at the vehicle's pose and velocity (no jump)
    and comes monotonically to rest pτ·V ahead, the prefilter's stopping distance."""
    r = _offboard_rig()
    s = state((1.0, 1.0, 3.0), vel=(0.5, 0.0, 0.0))
    r.c.update(1.0, 1.0, s)
    assert r.c.mode is FlightMode.HOLD
    assert r.ref.current.pos_enu_m == (1.0, 1.0, 3.0)
    assert r.ref.current.vel_enu_mps == (0.5, 0.0, 0.0)
    stop_x = 1.0 + 3 / (2 * math.pi * 1.0) * 0.5  # p = 3, f_c = 1 Hz
    xs = [r.ref.step().pos_enu_m[0] for _ in range(8000)]
    assert all(b >= a - 1e-12 for a, b in itertools.pairwise(xs))  # monotone: no overshoot and return
    assert xs[-1] == pytest.approx(stop_x, abs=1e-6)


def test_stream_kept_alive_by_accepted_targets_in_wall_time():
    r = _offboard_rig()
    s = state()
    # Vehicle 10× faster; MAVSDK resends at 20 Hz in wall time (every 0.05 s wall = 0.5 s vehicle).
    for k in range(1, 401):
        wall = k * 0.005
        now = 10.0 * wall
        if k % 10 == 0:
            r.c.on_position_target(pos_target((0.0, 0.0, 0.0)), now, wall)
        r.c.update(now, wall, s)
        assert r.c.mode is FlightMode.OFFBOARD


@pytest.mark.parametrize("vehicle_rate,wall_rate", [(10.0, 1.0), (1.0, 10.0)])
def test_gcs_heartbeat_loss_needs_timeout_in_both_clocks(vehicle_rate, wall_rate):
    r = _offboard_rig()
    r.params.set("COM_DL_LOSS_T", 2.0)
    r.c.on_gcs_heartbeat(0.0, 0.0)
    s = state()
    fired_at = None
    for k in range(1, 400):
        t = k * 0.01
        now, wall = t * vehicle_rate, t * wall_rate
        r.c.on_position_target(pos_target((0.0, 0.0, 0.0)), now, wall)  # stream stays alive
        r.c.update(now, wall, s)
        if r.c.mode is FlightMode.HOLD:
            fired_at = t
            break
    assert fired_at is not None
    # It fires once the slower clock passed 2 s: at t = 2 s of the slower one.
    assert fired_at * min(vehicle_rate, wall_rate) == pytest.approx(2.0, abs=0.011)
    assert r.said("GCS heartbeat lost for 2 s")


def test_gcs_heartbeat_loss_disabled_by_zero_and_silent_without_any_gcs():
    r = _offboard_rig()
    for k in range(1, 200):
        now = k * 1.0
        r.c.on_position_target(pos_target((0.0, 0.0, 0.0)), now, now)
        r.c.update(now, now, state())
    assert r.c.mode is FlightMode.OFFBOARD  # never heard a GCS: nothing to lose
    r.c.on_gcs_heartbeat(200.0, 200.0)
    r.params.set("COM_DL_LOSS_T", 0.0)
    r.c.on_position_target(pos_target((0.0, 0.0, 0.0)), 1000.0, 1000.0)
    r.c.update(1000.0, 1000.0, state())
    assert r.c.mode is FlightMode.OFFBOARD


# -- airborne, land, take-off -------------------------------------------------------------------


def test_disarm_while_airborne_refused_unless_forced():
    r = Rig()
    r.c.arm(0.0, state())
    assert r.c.disarm(False)[0] is Outcome.ACCEPTED  # on the ground: fine
    r.c.arm(0.0, state())
    r.c.update(0.1, 0.1, state((0.0, 0.0, 1.0)))
    assert r.c.landed_state is LandedState.IN_AIR and r.c.airborne
    outcome, text = r.c.disarm(False)
    assert outcome is Outcome.DENIED and "21196" in text and r.c.armed
    outcome, _ = r.c.disarm(True, "forced")
    assert outcome is Outcome.ACCEPTED and not r.c.armed
    assert (4, "forced") in r.texts


def test_land_descends_and_disarms_once_stopped():
    r = Rig()
    r.c.arm(0.0, state())
    s = state((2.0, 3.0, 5.0), axis_angle((0.0, 0.0, 1.0), 0.4))
    r.c.update(0.0, 0.0, s)
    assert r.c.landed_state is LandedState.IN_AIR
    assert r.c.set_mode(FlightMode.LAND, 0.0, 0.0, s)[0] is Outcome.ACCEPTED
    now, s = r.fly(5.0, 0.0, s, floor=0.0)
    assert r.c.armed and r.c.mode is FlightMode.LAND and r.c.landed_state is LandedState.LANDING
    assert s[5] == pytest.approx(-r.params["MPC_LAND_SPEED"], abs=1e-3)  # steady descent
    assert s[0:2] == pytest.approx([2.0, 3.0], abs=1e-9)
    # Level, heading kept
    assert rotate(tuple(s[6:10]), (0.0, 0.0, 1.0)) == pytest.approx((0.0, 0.0, 1.0), abs=1e-6)
    now, s = r.fly(10.0, now, s, floor=0.0)
    assert s[2] == 0.0
    assert not r.c.armed and r.c.mode is FlightMode.HOLD
    assert r.c.landed_state is LandedState.ON_GROUND
    assert r.said("landed, disarmed")
    assert r.c.rest_height_m == 0.0  # the landing told it the ground (arming does not)


def test_land_does_not_disarm_while_still_descending():
    """A hover-like pause (vehicle slow but the reference still above it) is not a landing."""
    r = Rig()
    r.c.arm(0.0, state())
    s = state((0.0, 0.0, 10.0))
    r.c.update(0.0, 0.0, s)
    r.c.set_mode(FlightMode.LAND, 0.0, 0.0, s)
    r.fly(3.0, 0.0, s)  # follows the reference: never blocked
    assert r.c.armed and r.c.mode is FlightMode.LAND


def test_takeoff_climbs_mis_takeoff_alt_then_holds():
    yaw_q = axis_angle((0.0, 0.0, 1.0), 2.0)
    s = state((1.0, -1.0, 0.3), yaw_q)
    r = Rig(s)
    r.c.arm(0.0, s)
    outcome, _ = r.c.takeoff(None, s)
    assert outcome is Outcome.ACCEPTED and r.c.mode is FlightMode.TAKEOFF
    assert r.c.landed_state is LandedState.TAKEOFF
    now, s = r.fly(1.0, 0.0, s)
    assert r.c.mode is FlightMode.TAKEOFF and 0.3 < s[2] < 2.8
    now, s = r.fly(5.0, now, s)
    assert r.c.mode is FlightMode.HOLD
    assert r.said("takeoff complete")
    assert s[2] == pytest.approx(0.3 + r.params["MIS_TAKEOFF_ALT"], abs=0.2)
    assert s[0:2] == pytest.approx([1.0, -1.0], abs=1e-9)
    assert angle_between(tuple(s[6:10]), yaw_q) < 1e-6
    now, s2 = r.fly(2.0, now, s)
    assert s2[0:3] == pytest.approx(s[0:3], abs=1e-9)  # holds where it finished


def test_takeoff_with_explicit_altitude():
    r = Rig()
    r.c.arm(0.0, state())
    r.c.takeoff(7.0, state())
    _, s = r.fly(6.0, 0.0, state())
    assert r.c.mode is FlightMode.HOLD and s[2] == pytest.approx(7.0, abs=0.2)


def test_landed_state_in_air_after_takeoff_complete():
    r = Rig()
    r.c.arm(0.0, state())
    r.c.takeoff(None, state())
    _, s = r.fly(6.0, 0.0, state())
    assert r.c.mode is FlightMode.HOLD
    r.fly(1.0, 6.0, s)
    assert r.c.landed_state is LandedState.IN_AIR and r.c.airborne
    assert r.c.disarm(False)[0] is Outcome.DENIED


def test_takeoff_mode_uses_mis_takeoff_alt_after_an_explicit_takeoff():
    r = Rig()
    r.c.arm(0.0, state())
    r.c.takeoff(7.0, state())
    r.c.set_mode(FlightMode.HOLD, 0.0, 0.0, state())
    r.c.set_mode(FlightMode.TAKEOFF, 0.0, 0.0, state())
    # Regression: an earlier NAV_TAKEOFF's altitude must not stick to later TAKEOFF modes.
    _, s = r.fly(6.0, 0.0, state())
    assert r.c.mode is FlightMode.HOLD
    assert s[2] == pytest.approx(r.params["MIS_TAKEOFF_ALT"], abs=0.2)


def test_notify_texts_for_events():
    r = _offboard_rig()
    assert r.said("mode OFFBOARD") and r.said("armed in OFFBOARD")
    r.c.update(5.0, 5.0, state())
    assert r.said("failsafe: offboard stream lost for 0.5 s, HOLD")
    r.c.disarm(False)
    assert r.said("disarmed")
    assert all(isinstance(sev, int) and 0 <= sev <= 7 for sev, _ in r.texts)


# -- what the FC knows of the ground (issue 12) ------------------------------------------------


def test_the_ground_is_where_the_vehicle_rested_disarmed_for_the_dwell_time():
    r = Rig()
    resting = state((0.0, 0.0, 0.2))
    for k in range(round(LANDED_DWELL_S / DT)):  # not yet: still for less than the dwell time
        r.c.update(k * DT, k * DT, resting)
        assert r.c.rest_height_m is None
    r.c.update(LANDED_DWELL_S + DT, LANDED_DWELL_S + DT, resting)
    assert r.c.rest_height_m == 0.2


def test_a_falling_vehicle_learns_no_ground():
    """Without a ground (fofro sim --scenario paper) a disarmed vehicle falls and never rests."""
    r = Rig()
    now, z, vz = 0.0, 0.0, 0.0
    for _ in range(round(5.0 / DT)):
        r.c.update(now, now, state((0.0, 0.0, z), vel=(0.0, 0.0, vz)))
        vz -= 9.807 * DT
        z += vz * DT
        now += DT
    assert r.c.rest_height_m is None
