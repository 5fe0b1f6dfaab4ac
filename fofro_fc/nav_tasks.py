"""What the vehicle does for one mission item or for RTL: straight legs, holds, landings.

The :class:`Pilot` moves the input of the existing prefilter (71)-(72): a point (the
"carrot") that runs along the straight leg to the next position at the mission speeds and
stops there. The prefilter turns that ramp into P_d, V_d and A_d; its impulse response is
non-negative, so the reference never overshoots the end of a leg. Attitudes go to the SO(3)
prefilter as targets. Every position here is ENU (m), every attitude body FLU → ENU.

A task is stepped once per control step until it is done; ``reached`` turns True at the
moment the item counts as reached (MISSION_ITEM_REACHED), which for a waypoint is when the
vehicle is within the acceptance radius of it, even if it then holds there for a while.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from fofro_core.frames import heading_ned_rad, level_attitude_with_yaw
from fofro_core.quaternion import Quat, Vec3, angle_between
from fofro_fc.params import Parameters
from fofro_fc.pose_reference import PoseReferenceGenerator


class Pilot:
    """Drives the reference generator's targets for the navigator."""

    def __init__(self, reference: PoseReferenceGenerator, params: Parameters) -> None:
        self.reference = reference
        self.params = params
        self.carrot: Vec3 = reference.position_target_enu_m
        self._start: Vec3 = self.carrot
        self._end: Vec3 = self.carrot
        self._t0_s = 0.0
        self._duration_s = 0.0
        self.speed_xy_mps: float | None = None  # None: MPC_XY_CRUISE
        self.speed_up_mps: float | None = None  # None: MPC_Z_V_AUTO_UP
        self.speed_down_mps: float | None = None  # None: MPC_Z_V_AUTO_DN

    def resume(self) -> None:
        """Continue from wherever the reference's position target is now (after a HOLD or
        another mode moved it)."""
        self.carrot = self._start = self._end = self.reference.position_target_enu_m
        self._duration_s = 0.0

    def fly_to(self, target_enu_m: Vec3, now_s: float) -> None:
        """A straight leg from the carrot to ``target_enu_m``, timed so that neither the
        horizontal nor the vertical speed exceeds its limit."""
        p = self.params
        v_xy = self.speed_xy_mps or p["MPC_XY_CRUISE"]
        v_up = self.speed_up_mps or p["MPC_Z_V_AUTO_UP"]
        v_down = self.speed_down_mps or p["MPC_Z_V_AUTO_DN"]
        sx, sy, sz = self.carrot
        dx, dy, dz = target_enu_m[0] - sx, target_enu_m[1] - sy, target_enu_m[2] - sz
        vertical_s = dz / v_up if dz > 0.0 else -dz / v_down
        self._start, self._end, self._t0_s = self.carrot, target_enu_m, now_s
        self._duration_s = max(math.hypot(dx, dy) / v_xy, vertical_s)

    def leg_done(self, now_s: float) -> bool:
        return now_s - self._t0_s >= self._duration_s

    def step(self, now_s: float) -> None:
        """Move the carrot to where the leg puts it at ``now_s`` and hand it to the prefilter."""
        if self._duration_s <= 0.0 or now_s - self._t0_s >= self._duration_s:
            self.carrot = self._end
        else:
            s = (now_s - self._t0_s) / self._duration_s
            a, b = self._start, self._end
            self.carrot = (a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), a[2] + s * (b[2] - a[2]))
        self.reference.set_position(self.carrot)

    def descend(self) -> None:
        """Down at MPC_LAND_SPEED until the ground stops the vehicle (the land detector ends it)."""
        self.reference.set_velocity((0.0, 0.0, -self.params["MPC_LAND_SPEED"]))

    def attitude(self, q_enu_flu: Quat) -> None:
        self.reference.set_attitude(q_enu_flu)

    def level(self, yaw_ned_rad: float | None = None) -> None:
        """Level, at ``yaw_ned_rad`` or at the heading the reference has now."""
        if yaw_ned_rad is None:
            yaw_ned_rad = heading_ned_rad(self.reference.current.q_d)
        self.reference.set_attitude(level_attitude_with_yaw(yaw_ned_rad))


def _distance(a: Sequence[float], b: Sequence[float]) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


class Task:
    """One item's work. ``landing`` tells the land detector a descent is under way."""

    reached = False

    @property
    def landing(self) -> bool:
        return False

    def start(self, pilot: Pilot, now_s: float, pos_enu_m: Vec3) -> None:
        """Begin the task from the vehicle's position."""

    def step(self, pilot: Pilot, now_s: float, pos_enu_m: Vec3) -> bool:
        """One control step; True once the task is done."""
        raise NotImplementedError

    def landed(self) -> None:
        """The land detector saw the vehicle come to rest on the ground."""


class Goto(Task):
    """Fly a leg to ``target``; reached within ``radius_m``; done ``hold_s`` later."""

    def __init__(self, target_enu_m: Vec3, radius_m: float, hold_s: float = 0.0) -> None:
        self.target = target_enu_m
        self.radius_m = radius_m
        self.hold_s = hold_s
        self._reached_at_s = 0.0

    def start(self, pilot: Pilot, now_s: float, pos_enu_m: Vec3) -> None:
        pilot.fly_to(self.target, now_s)

    def step(self, pilot: Pilot, now_s: float, pos_enu_m: Vec3) -> bool:
        pilot.step(now_s)
        if not self.reached and _distance(pos_enu_m, self.target) <= self.radius_m:
            self.reached, self._reached_at_s = True, now_s
        return self.reached and now_s - self._reached_at_s >= self.hold_s


class Wait(Task):
    """Hold where the carrot is for ``duration_s`` (NAV_DELAY)."""

    def __init__(self, duration_s: float) -> None:
        self.duration_s = duration_s
        self._t0_s = 0.0

    def start(self, pilot: Pilot, now_s: float, pos_enu_m: Vec3) -> None:
        self._t0_s = now_s
        pilot.fly_to(pilot.carrot, now_s)

    def step(self, pilot: Pilot, now_s: float, pos_enu_m: Vec3) -> bool:
        pilot.step(now_s)
        self.reached = now_s - self._t0_s >= self.duration_s
        return self.reached


class TurnTo(Task):
    """Turn to an attitude in place (CONDITION_YAW); done within ``tolerance_rad`` of it.

    ``via`` is an intermediate attitude: the SO(3) prefilter turns the short way, so a turn
    asked for the long way round goes through its half-way attitude first.
    """

    def __init__(self, q_enu_flu: Quat, tolerance_rad: float, via: Quat | None = None) -> None:
        self.q = q_enu_flu
        self.via = via
        self.tolerance_rad = tolerance_rad

    def start(self, pilot: Pilot, now_s: float, pos_enu_m: Vec3) -> None:
        pilot.fly_to(pilot.carrot, now_s)
        pilot.attitude(self.via if self.via is not None else self.q)

    def step(self, pilot: Pilot, now_s: float, pos_enu_m: Vec3) -> bool:
        pilot.step(now_s)
        q_d = pilot.reference.current.q_d
        if self.via is not None:
            if angle_between(q_d, self.via) <= self.tolerance_rad:
                self.via = None
                pilot.attitude(self.q)
            return False
        self.reached = angle_between(q_d, self.q) <= self.tolerance_rad
        return self.reached


class Land(Task):
    """Fly level to above ``target`` (if given), then descend until landed."""

    def __init__(self, target_enu_m: Vec3 | None, radius_m: float, yaw_ned_rad: float | None) -> None:
        self.target = target_enu_m
        self.radius_m = radius_m
        self.yaw_ned_rad = yaw_ned_rad
        self._done = False
        self._descending = False

    @property
    def landing(self) -> bool:
        return self._descending

    def start(self, pilot: Pilot, now_s: float, pos_enu_m: Vec3) -> None:
        pilot.level(self.yaw_ned_rad)
        if self.target is None:
            self._descend(pilot)
        else:
            pilot.fly_to((self.target[0], self.target[1], pilot.carrot[2]), now_s)

    def _descend(self, pilot: Pilot) -> None:
        self._descending = True
        pilot.descend()

    def step(self, pilot: Pilot, now_s: float, pos_enu_m: Vec3) -> bool:
        if not self.landing:
            pilot.step(now_s)
            above = (
                self.target is not None
                and math.hypot(pos_enu_m[0] - self.target[0], pos_enu_m[1] - self.target[1]) <= self.radius_m
            )
            if above and pilot.leg_done(now_s):
                self._descend(pilot)
        return self._done

    def landed(self) -> None:
        self.reached = self._done = True


class Return(Task):
    """RTL: climb to RTL_RETURN_ALT above home if lower, fly level to above home, land."""

    def __init__(self, home_enu_m: Vec3, radius_m: float) -> None:
        self.home = home_enu_m
        self.radius_m = radius_m
        self._phase: Task | None = None
        self._land = Land((home_enu_m[0], home_enu_m[1], home_enu_m[2]), radius_m, None)

    @property
    def landing(self) -> bool:
        return self._land.landing

    def start(self, pilot: Pilot, now_s: float, pos_enu_m: Vec3) -> None:
        pilot.level()
        altitude = max(pilot.carrot[2], self.home[2] + pilot.params["RTL_RETURN_ALT"])
        climb = (pilot.carrot[0], pilot.carrot[1], altitude)
        self._phase = Goto(climb, self.radius_m)
        self._phase.start(pilot, now_s, pos_enu_m)

    def step(self, pilot: Pilot, now_s: float, pos_enu_m: Vec3) -> bool:
        phase = self._phase
        if phase is not None and phase.step(pilot, now_s, pos_enu_m):
            self._phase = None
            self._land.start(pilot, now_s, pos_enu_m)
        elif phase is None:
            self._land.step(pilot, now_s, pos_enu_m)
        self.reached = self._land.reached
        return self.reached

    def landed(self) -> None:
        self._land.landed()
        self.reached = True
