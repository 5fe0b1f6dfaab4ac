"""The mission navigator: which item is current, what it asks of the vehicle, and when it is
done. Pure logic that the commander steps in AUTO.MISSION (mavlink.io "Mission Protocol",
PX4's mission semantics where MAVLink leaves them open).

- Navigation items (NAV_WAYPOINT, NAV_TAKEOFF, NAV_LOITER_TIME, NAV_LAND,
  NAV_RETURN_TO_LAUNCH) and the timed ones (NAV_DELAY, CONDITION_YAW) are flown as
  :mod:`fofro_fc.nav_tasks`; DO items (DO_CHANGE_SPEED, DO_JUMP) and the orientation item
  take effect at once and the mission goes on in the same control step.
- ``MAV_CMD_USER_1`` (31010) is the project's orientation item: param1-3 are roll, pitch and
  yaw in degrees (aerospace Z-Y-X, body FRD in NED); the navigation items that follow are
  flown at that attitude until the next such item. A NaN yaw keeps the heading the items
  ask for (their param4) or the one the vehicle has. Without one, the vehicle flies level.
  LAND and RTL always fly level.
- The mission resumes at its current item after an interruption: :meth:`pause`, then
  :meth:`start` flies the current item again from where the vehicle is. A mission that ran
  to its end starts again from item 0.
- DO_JUMP counts its repeats from the start of the mission; -1 repeats forever.

Events go out through ``on_reached(seq)`` (MISSION_ITEM_REACHED) and ``on_current(seq)``
(MISSION_CURRENT). Positions are ENU (m) inside; items are converted through
:mod:`fofro_core.frames` against the FC's geodetic origin.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from enum import IntEnum

from fofro_core import frames
from fofro_core.quaternion import Quat, Vec3, to_euler321
from fofro_fc import mission_items as mi
from fofro_fc.mission_items import MissionItem
from fofro_fc.nav_tasks import Goto, Land, Pilot, Return, Task, TurnTo, Wait
from fofro_fc.params import Parameters
from fofro_fc.pose_reference import PoseReferenceGenerator

HOME_ENU_M: Vec3 = (0.0, 0.0, 0.0)  # RTL returns to the local origin, which HOME_POSITION reports


class MissionState(IntEnum):
    """MISSION_STATE numbering (MISSION_CURRENT.mission_state)."""

    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


class MissionNavigator:
    """Sequences the uploaded mission and flies its items through a :class:`Pilot`."""

    def __init__(
        self,
        params: Parameters,
        reference: PoseReferenceGenerator,
        origin: tuple[float, float, float],
        on_reached: Callable[[int], None],
        on_current: Callable[[int], None],
    ) -> None:
        self.params = params
        self.origin = origin
        self.pilot = Pilot(reference, params)
        self._on_reached = on_reached
        self._on_current = on_current
        self.items: tuple[MissionItem, ...] = ()
        self.current = 0
        self.state = MissionState.NO_MISSION
        self._task: Task | None = None
        self._reported = False
        self._jumps_left: dict[int, int] = {}
        self._roll_deg = 0.0
        self._pitch_deg = 0.0
        self._yaw_deg: float | None = None

    # -- the plan --------------------------------------------------------------------------------

    def load(self, items: Sequence[MissionItem]) -> None:
        """A new plan (already checked): current item 0, not started."""
        self.items = tuple(items)
        self.state = MissionState.NOT_STARTED if self.items else MissionState.NO_MISSION
        self._restart_at(0)

    def set_current(self, seq: int) -> str | None:
        """Make ``seq`` current (MISSION_SET_CURRENT); None, or why not. Speed and attitude
        are those the items before ``seq`` set, as if the mission had flown to it."""
        if not 0 <= seq < len(self.items):
            return f"item {seq} does not exist ({len(self.items)} items)"
        if self.state is MissionState.COMPLETE:
            self.state = MissionState.NOT_STARTED
        self._restart_at(seq)
        if self.state is MissionState.ACTIVE:
            self.pilot.resume()
            self._apply_attitude()
        return None

    def reset_progress(self) -> None:
        """DO_SET_MISSION_CURRENT's reset: jump counters back to their start, and a completed
        mission can be flown again."""
        self._jumps_left = {}
        if self.state is MissionState.COMPLETE:
            self.state = MissionState.NOT_STARTED

    def _restart_at(self, seq: int) -> None:
        self._task = None
        self._jumps_left = {}
        self.current = seq
        self._settings_before(seq)
        self._on_current(seq)

    def _settings_before(self, seq: int) -> None:
        pilot = self.pilot
        pilot.speed_xy_mps = pilot.speed_up_mps = pilot.speed_down_mps = None
        self._roll_deg = self._pitch_deg = 0.0
        self._yaw_deg = None
        for item in self.items[:seq]:
            if item.command in (mi.DO_CHANGE_SPEED, mi.ORIENTATION):
                self._do(item)

    # -- flying ------------------------------------------------------------------------------

    @property
    def landing(self) -> bool:
        """The current item is descending to land: the land detector should watch."""
        return self._task is not None and self._task.landing

    @property
    def ends_on_ground(self) -> bool:
        """The mission's last item lands (NAV_LAND or NAV_RETURN_TO_LAUNCH)."""
        return bool(self.items) and self.items[-1].command in (mi.NAV_LAND, mi.NAV_RETURN_TO_LAUNCH)

    def start(self) -> str | None:
        """Fly (or resume) the mission from its current item; None, or why it cannot."""
        if not self.items:
            return "no mission uploaded"
        if self.state is MissionState.COMPLETE:
            self._restart_at(0)
        self.state = MissionState.ACTIVE
        self._task = None
        self.pilot.resume()
        self._apply_attitude()
        return None

    def pause(self) -> None:
        """The vehicle left AUTO.MISSION: the current item is flown again on :meth:`start`."""
        if self.state is MissionState.ACTIVE:
            self.state = MissionState.PAUSED
            self._task = None

    def step(self, now_s: float, pos_enu_m: Vec3) -> bool:
        """One control step in AUTO.MISSION; True when the mission has just ended."""
        if self.state is not MissionState.ACTIVE:
            return False
        # Items that finish at once (DO items, a waypoint already reached) are chained within
        # the step, but never more than the plan can hold without flying: see check_plan.
        for _ in range(2 * len(self.items) + 2):
            if self._task is None and not self._begin(now_s, pos_enu_m):
                return self._finish() if self.current >= len(self.items) else False
            task = self._task
            assert task is not None
            done = task.step(self.pilot, now_s, pos_enu_m)
            if task.reached and not self._reported:
                self._reported = True
                self._on_reached(self.current)
            if not done:
                return False
            self._task = None
            self._advance(self.current + 1)
            if self.current >= len(self.items):
                return self._finish()
        return False

    def landed(self) -> None:
        """The land detector: the vehicle is down. A landing item is then reached and done."""
        task = self._task
        if task is None or not task.landing:
            return
        task.landed()
        if not self._reported:
            self._on_reached(self.current)
        self._task = None
        self._advance(self.current + 1)
        if self.current >= len(self.items):
            self._finish()
        else:
            self.state = MissionState.PAUSED

    def _finish(self) -> bool:
        self.state = MissionState.COMPLETE
        self.current = len(self.items) - 1
        return True

    def _advance(self, seq: int) -> None:
        self.current = seq
        self._reported = False
        if seq < len(self.items):
            self._on_current(seq)

    def _begin(self, now_s: float, pos_enu_m: Vec3) -> bool:
        """Start the current item, running DO items on the way; False past the end."""
        for _ in range(2 * len(self.items) + 2):
            if self.current >= len(self.items):
                return False
            item = self.items[self.current]
            task = self._task_for(item)
            if task is not None:
                self._task, self._reported = task, False
                task.start(self.pilot, now_s, pos_enu_m)
                return True
            self._on_reached(item.seq)
            jump = self._do(item)
            self._advance(self.current + 1 if jump is None else jump)
        return False

    def _task_for(self, item: MissionItem) -> Task | None:
        """The task that flies ``item``, or None for an item that takes effect at once."""
        p = self.params
        radius = p["NAV_ACC_RAD"]
        command = item.command
        if command in (mi.NAV_WAYPOINT, mi.NAV_TAKEOFF, mi.NAV_LAND) and math.isfinite(item.param4):
            self._yaw_deg = item.param4
        if command == mi.NAV_WAYPOINT:
            if item.param2 > 0.0:
                radius = item.param2
            self._apply_attitude()
            return Goto(self._enu(item), radius, item.param1 if math.isfinite(item.param1) else 0.0)
        if command == mi.NAV_LOITER_TIME:
            self._apply_attitude()
            return Goto(self._enu(item), radius, item.param1)
        if command == mi.NAV_TAKEOFF:
            self._apply_attitude()
            x, y, _ = self.pilot.carrot
            return Goto((x, y, self._enu(item)[2]), radius)
        if command == mi.NAV_LAND:
            target = self._enu(item) if mi.has_horizontal_position(item) else None
            yaw = None if self._yaw_deg is None else math.radians(self._yaw_deg)
            return Land(target, radius, yaw)
        if command == mi.NAV_RETURN_TO_LAUNCH:
            return Return(HOME_ENU_M, radius)
        if command == mi.NAV_DELAY:
            return Wait(item.param1)
        if command == mi.CONDITION_YAW:
            return self._turn(item)
        return None

    def _do(self, item: MissionItem) -> int | None:
        """Run a DO item or the orientation item; the item to jump to, if any."""
        pilot = self.pilot
        if item.command == mi.DO_CHANGE_SPEED:
            kind = 1 if math.isnan(item.param1) else int(item.param1)
            speed = None if item.param2 == -2.0 else item.param2
            if item.param2 != -1.0:
                if kind in (0, 1):
                    pilot.speed_xy_mps = speed
                elif kind == 2:
                    pilot.speed_up_mps = speed
                else:
                    pilot.speed_down_mps = speed
        elif item.command == mi.ORIENTATION:
            self._roll_deg, self._pitch_deg = item.param1, item.param2
            if math.isfinite(item.param3):
                self._yaw_deg = item.param3
            if self.state is MissionState.ACTIVE:
                self._apply_attitude()
        elif item.command == mi.DO_JUMP:
            left = self._jumps_left.get(item.seq, int(item.param2))
            if left != 0:
                self._jumps_left[item.seq] = left - 1 if left > 0 else left
                return int(item.param1)
        return None

    def _turn(self, item: MissionItem) -> Task:
        """CONDITION_YAW: param1 angle (deg), param3 direction (-1 counter-clockwise, 1
        clockwise, 0 the short way), param4 1 for an offset from the current heading."""
        now_deg = self._current_yaw_deg()
        angle = item.param1
        direction = 0.0 if math.isnan(item.param3) else item.param3
        if not math.isnan(item.param4) and item.param4 == 1.0:
            delta = angle * direction if direction else angle
        elif direction > 0.0:
            delta = (angle - now_deg) % 360.0
        elif direction < 0.0:
            delta = -((now_deg - angle) % 360.0)
        else:
            delta = (angle - now_deg + 180.0) % 360.0 - 180.0
        self._yaw_deg = now_deg + delta
        via = self._attitude_q(now_deg + 0.5 * delta) if abs(delta) > 180.0 else None
        return TurnTo(self._attitude_q(self._yaw_deg), math.radians(self.params["MIS_YAW_ERR"]), via)

    # -- attitude ------------------------------------------------------------------------------

    def _current_yaw_deg(self) -> float:
        q_ned = frames.quat_enu_flu_to_ned_frd(self.pilot.reference.current.q_d)
        return math.degrees(to_euler321(q_ned)[2])

    def _attitude_q(self, yaw_deg: float) -> Quat:
        q_ned = frames.quat_ned_frd_from_euler_deg(self._roll_deg, self._pitch_deg, yaw_deg)
        return frames.quat_ned_frd_to_enu_flu(q_ned)

    def _apply_attitude(self) -> None:
        yaw = self._current_yaw_deg() if self._yaw_deg is None else self._yaw_deg
        self.pilot.attitude(self._attitude_q(yaw))

    def _enu(self, item: MissionItem) -> Vec3:
        return frames.ned_to_enu(mi.position_ned_m(item, self.origin))
