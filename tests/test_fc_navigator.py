"""The mission navigator on a vehicle that tracks its reference perfectly (position = P_d),
so that what is checked is the navigator and the prefilter, not the controller."""

from __future__ import annotations

import math

import pytest

from fofro_core import frames
from fofro_core.quaternion import angle_between, to_euler321
from fofro_fc import mission_items as mi
from fofro_fc.mission_items import MissionItem
from fofro_fc.navigator import MissionNavigator, MissionState
from fofro_fc.params import Parameters
from fofro_fc.pose_reference import PoseReferenceGenerator

ORIGIN = (47.397742, 8.545594, 488.0)
DT = 0.001
REST = [0.0] * 13
REST[6] = 1.0


def local(
    seq: int, command: int, north: float = 0.0, east: float = 0.0, up: float = 0.0, **params
) -> MissionItem:
    p = [params.get(f"p{i}", math.nan) for i in range(1, 5)]
    frame = (
        mi.FRAME_LOCAL_NED if command in mi.COMMANDS and mi.COMMANDS[command].positional else mi.FRAME_MISSION
    )
    if command == mi.NAV_TAKEOFF:
        frame = mi.FRAME_LOCAL_NED
    return MissionItem(seq, frame, command, 0, 1, *p, round(north * 1e4), round(east * 1e4), -up)


def plan(*specs) -> list[MissionItem]:
    return [
        local(i, *spec[:-1], **spec[-1]) if isinstance(spec[-1], dict) else local(i, *spec)
        for i, spec in enumerate(specs)
    ]


class Flight:
    def __init__(self, items: list[MissionItem], params: Parameters | None = None) -> None:
        self.params = params or Parameters()
        p = self.params
        self.ref = PoseReferenceGenerator(
            int(p["REF_ORDER"]), p["REF_POS_FC_HZ"], p["REF_ATT_FC_HZ"], DT, REST
        )
        self.reached: list[tuple[int, float]] = []
        self.reached_at: list[float] = []
        self.currents: list[int] = []
        self.nav = MissionNavigator(p, self.ref, ORIGIN, self._reached, self.currents.append)
        self.nav.load(items)
        self.t = 0.0
        self.max_speed_xy = 0.0
        self.max_climb = 0.0

    def _reached(self, seq: int) -> None:
        item = self.nav.items[seq]
        distance = math.nan
        if item.command in (mi.NAV_WAYPOINT, mi.NAV_LOITER_TIME):
            target = frames.ned_to_enu(mi.position_ned_m(item, ORIGIN))
            distance = math.dist(self.ref.current.pos_enu_m, target)
        self.reached.append((seq, distance))
        self.reached_at.append(self.t)

    def run(self, seconds: float) -> bool:
        for _ in range(round(seconds / DT)):
            ended = self.nav.step(self.t, self.ref.current.pos_enu_m)
            ref = self.ref.step()
            self.max_speed_xy = max(self.max_speed_xy, math.hypot(ref.vel_enu_mps[0], ref.vel_enu_mps[1]))
            self.max_climb = max(self.max_climb, ref.vel_enu_mps[2])
            self.t += DT
            if ended:
                return True
        return False

    def state(self) -> list[float]:
        r = self.ref.current
        return [*r.pos_enu_m, *r.vel_enu_mps, *r.q_d, *r.omega_d_radps]


SQUARE = (
    (mi.NAV_TAKEOFF, 0.0, 0.0, 5.0),
    (mi.NAV_WAYPOINT, 10.0, 0.0, 5.0),
    (mi.NAV_WAYPOINT, 10.0, 10.0, 5.0, {"p2": 0.5}),
    (mi.NAV_WAYPOINT, 0.0, 10.0, 5.0, {"p4": 90.0}),
    (mi.NAV_WAYPOINT, 0.0, 0.0, 5.0),
)


def test_square_reaches_every_item_in_order_within_its_radius_and_at_the_speed_limits():
    f = Flight(plan(*SQUARE))
    assert f.nav.start() is None
    assert f.run(60.0), "the mission did not end"
    assert [s for s, _ in f.reached] == [0, 1, 2, 3, 4]
    radius = {1: 1.0, 2: 0.5, 3: 1.0, 4: 1.0}  # NAV_ACC_RAD unless param2 gives one
    for seq, distance in f.reached[1:]:
        assert distance <= radius[seq]
    # The prefilter's output velocity is a convex combination of its input's (non-negative
    # impulse response of unit area): it never exceeds the legs' speeds.
    assert f.max_speed_xy <= f.params["MPC_XY_CRUISE"] * 1.01
    assert f.max_climb <= f.params["MPC_Z_V_AUTO_UP"] * 1.01
    assert f.nav.state is MissionState.COMPLETE and not f.nav.ends_on_ground
    yaw = math.degrees(to_euler321(frames.quat_enu_flu_to_ned_frd(f.ref.current.q_d))[2])
    assert yaw == pytest.approx(90.0, abs=0.5)  # item 3's param4 holds for the items after it


def test_change_speed_and_hold_time():
    items = plan(
        (mi.DO_CHANGE_SPEED, {"p1": 1.0, "p2": 2.0}),
        (mi.NAV_WAYPOINT, 6.0, 0.0, 0.0, {"p1": 3.0}),
        (mi.NAV_WAYPOINT, 6.0, 0.0, 0.0),
    )
    f = Flight(items)
    f.nav.start()
    assert f.run(30.0)
    assert f.max_speed_xy <= 2.0 * 1.01 and f.max_speed_xy > 1.9
    assert [s for s, _ in f.reached] == [0, 1, 2]
    # Item 2 is where item 1 is: it is reached as soon as item 1's 3 s hold is over.
    assert f.reached_at[2] - f.reached_at[1] == pytest.approx(3.0, abs=2 * DT)


def prefilter_step_residual(t_s: float, cutoff_hz: float) -> float:
    """1 - step response of 1/(τs+1)³ at t: the part of a step the prefilter has yet to make."""
    x = t_s * 2.0 * math.pi * cutoff_hz
    return math.exp(-x) * (1.0 + x + 0.5 * x * x)


def test_orientation_item_holds_its_attitude_along_the_following_legs():
    items = plan(
        (mi.NAV_TAKEOFF, 0.0, 0.0, 5.0),
        (mi.ORIENTATION, {"p1": 90.0, "p2": 0.0, "p3": 0.0}),
        (mi.NAV_WAYPOINT, 8.0, 0.0, 5.0),
        (mi.NAV_WAYPOINT, 8.0, 8.0, 5.0),
        (mi.ORIENTATION, {"p1": 180.0, "p2": 0.0, "p3": 45.0}),
        (mi.NAV_WAYPOINT, 0.0, 0.0, 5.0),
    )
    f = Flight(items)
    f.nav.start()
    on_side = frames.quat_ned_frd_to_enu_flu(frames.quat_ned_frd_from_euler_deg(90.0, 0.0, 0.0))
    upside_down = frames.quat_ned_frd_to_enu_flu(frames.quat_ned_frd_from_euler_deg(180.0, 0.0, 45.0))
    while f.nav.current < 2:
        f.run(DT)
    # From rest, about one axis, the SO(3) prefilter is the scalar one: the attitude error
    # along the legs is the step residual of 1/(τs+1)³ times the initial error, exactly.
    t0, error0 = f.t - DT, angle_between(f.ref.current.q_d, on_side)
    assert error0 == pytest.approx(math.radians(120.0), abs=1e-6)  # level at yaw 90° → roll 90°, yaw 0°
    while f.nav.current < 4:
        f.run(DT)
        bound = error0 * prefilter_step_residual(f.t - t0 - DT, f.params["REF_ATT_FC_HZ"])
        assert angle_between(f.ref.current.q_d, on_side) <= bound * (1 + 1e-6) + 1e-9
    assert f.run(60.0)
    f.run(3.0)  # the mission is over; the last attitude target stays
    assert angle_between(f.ref.current.q_d, upside_down) < 1e-6


def test_do_jump_repeats_then_goes_on():
    items = plan(
        (mi.NAV_WAYPOINT, 2.0, 0.0, 0.0),
        (mi.NAV_WAYPOINT, 0.0, 0.0, 0.0),
        (mi.DO_JUMP, {"p1": 0.0, "p2": 2.0}),
        (mi.NAV_DELAY, {"p1": 0.5}),
    )
    f = Flight(items)
    f.nav.start()
    assert f.run(60.0)
    assert [s for s, _ in f.reached] == [0, 1, 2, 0, 1, 2, 0, 1, 2, 3]


def test_pause_and_resume_continue_the_current_item_from_where_the_vehicle_is():
    f = Flight(plan((mi.NAV_WAYPOINT, 20.0, 0.0, 0.0), (mi.NAV_WAYPOINT, 20.0, 5.0, 0.0)))
    f.nav.start()
    f.run(2.0)
    f.nav.pause()
    f.ref.hold(f.state())  # what the commander's HOLD does
    f.run(3.0)
    held = f.ref.current.pos_enu_m
    assert f.nav.state is MissionState.PAUSED and f.nav.current == 0 and 5.0 < held[1] < 15.0
    f.nav.start()
    assert f.run(30.0)
    assert [s for s, _ in f.reached] == [0, 1]


def test_land_and_rtl_descend_until_the_land_detector_says_so():
    f = Flight(
        plan((mi.NAV_TAKEOFF, 0.0, 0.0, 3.0), (mi.NAV_WAYPOINT, 4.0, 0.0, 3.0), (mi.NAV_RETURN_TO_LAUNCH,))
    )
    f.nav.start()
    while not f.nav.landing:
        f.run(0.01)
    pos = f.ref.current.pos_enu_m
    # RTL climbed to RTL_RETURN_ALT above home, then flew home, then started down.
    assert math.hypot(pos[0], pos[1]) < 1.0 and pos[2] == pytest.approx(10.0, abs=0.5)
    assert f.nav.ends_on_ground
    f.nav.landed()
    assert f.nav.state is MissionState.COMPLETE and [s for s, _ in f.reached] == [0, 1, 2]


def test_condition_yaw_turns_the_long_way_when_told():
    f = Flight(plan((mi.CONDITION_YAW, {"p1": 270.0, "p3": 1.0, "p4": 1.0}), (mi.NAV_DELAY, {"p1": 0.0})))
    f.nav.start()
    yaws = []
    for _ in range(3000):
        f.run(0.01)
        yaws.append(math.degrees(to_euler321(frames.quat_enu_flu_to_ned_frd(f.ref.current.q_d))[2]))
        if f.nav.state is MissionState.COMPLETE:
            break
    assert f.nav.state is MissionState.COMPLETE
    # At rest the body x axis points east (yaw 90° in NED). 270° clockwise from there goes
    # through 180° and 270° (= -90°) to 360° = 0°, not the short way back through 0°.
    assert any(abs(y) > 170.0 for y in yaws) and any(-100.0 < y < -80.0 for y in yaws)
    assert yaws[-1] == pytest.approx(0.0, abs=f.params["MIS_YAW_ERR"])


def test_set_current_takes_the_settings_of_the_items_before_it():
    items = plan(
        (mi.DO_CHANGE_SPEED, {"p1": 1.0, "p2": 1.5}),
        (mi.NAV_WAYPOINT, 3.0, 0.0, 0.0),
        (mi.NAV_WAYPOINT, 3.0, 6.0, 0.0),
    )
    f = Flight(items)
    assert f.nav.set_current(2) is None and f.nav.set_current(3) == "item 3 does not exist (3 items)"
    f.nav.start()
    assert f.run(30.0)
    assert [s for s, _ in f.reached] == [2] and f.max_speed_xy <= 1.5 * 1.01
