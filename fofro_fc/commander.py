"""Commander: arming, flight modes, the land detector and failsafes.

Pure logic, no sockets. It decides what the reference generator is asked to track; the
onboard loop feeds it time, state, commands and targets and relays its STATUSTEXTs. In
AUTO.MISSION it steps the mission navigator, in RTL a return flight; with a geofence it
checks it and takes the GF_ACTION on a breach.
Link-loss timeouts fire only once their duration has passed in *both* vehicle time and
wall time (DESIGN.md), so a vehicle running faster than real time does not declare a
wall-clock-paced ground station lost.

It is longer than most modules because it is PX4's commander in one place: every mode
transition, its pre-arm checks and each failsafe read and write the same few fields (mode,
armed, the active targets), and splitting them would spread one state machine over files.
The navigation itself (missions, RTL, fence geometry) lives in the modules it calls.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from enum import Enum

from fofro_core.constants import FORCE_DISARM_MAGIC
from fofro_core.frames import heading_ned_rad, level_attitude_with_yaw
from fofro_core.modes import FlightMode
from fofro_core.quaternion import Quat, angle_between
from fofro_core.state import VX, VY, VZ, X, Y, Z, attitude, position_enu_m
from fofro_fc.missions import Missions
from fofro_fc.nav_tasks import Return
from fofro_fc.navigator import HOME_ENU_M
from fofro_fc.params import Parameters
from fofro_fc.pose_reference import PoseReferenceGenerator
from fofro_fc.setpoints import AttitudeSetpoint, PositionSetpoint

# Pre-arm: the last state must be this fresh, in wall time (vehicle time stands still while the
# sim is away); COM_SIM_LOSS_T's default. At 0.1 s, a loaded machine that held the sim off for
# a tenth of a second would have refused arming.
STATE_MAX_AGE_S = 0.5
UPRIGHT_MAX_TILT_RAD = math.radians(45.0)
COMMANDED_ATTITUDE_TOLERANCE_RAD = math.radians(10.0)
AIRBORNE_CLIMB_M = 0.5  # above the last landed height: the vehicle is flying
LANDED_SPEED_MPS = 0.1
LANDED_DWELL_S = 1.0
TAKEOFF_DONE_TOLERANCE_M = 0.2
# MAV_SEVERITY numbering, for notify()
CRITICAL, WARNING, NOTICE, INFO = 2, 4, 5, 6
FENCE_CHECK_PERIOD_S = 0.02  # the breach test runs at 50 Hz of vehicle time
# GF_ACTION (PX4's numbering): 0 none, 1 warning, 2 hold, 3 return, 5 land
FENCE_ACTIONS: dict[int, FlightMode | None] = {
    0: None, 1: None, 2: FlightMode.HOLD, 3: FlightMode.RTL, 5: FlightMode.LAND,
}  # fmt: skip


class Outcome(Enum):
    ACCEPTED = "accepted"
    DENIED = "denied"
    TEMPORARILY_REJECTED = "temporarily rejected"


class LandedState(Enum):
    """MAV_LANDED_STATE numbering."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


def _tilt(q: Quat) -> float:
    """Angle (rad) between the body z axis and ENU up: acos of C(Q)[2][2]."""
    x, y = q[1], q[2]
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


class Commander:
    """The vehicle's mode and arming state machine.

    Args:
        params: the live parameter table.
        reference: the generator whose targets the commander sets.
        notify: ``notify(severity, text)`` for STATUSTEXT (MAV_SEVERITY numbering).
        missions: the mission store, navigator and fence (none: no MISSION mode, no fence).
    """

    def __init__(
        self,
        params: Parameters,
        reference: PoseReferenceGenerator,
        notify: Callable[[int, str], None],
        missions: Missions | None = None,
    ) -> None:
        self.params = params
        self.reference = reference
        self.notify = notify
        self.missions = missions
        self._failsafe: str | None = None
        self._new_vehicle()

    def _new_vehicle(self) -> None:
        """The vehicle as at boot: disarmed in HOLD, on the ground, no targets, no stamps."""
        self.armed = False
        self.mode = FlightMode.HOLD
        self.intended_mode = FlightMode.HOLD  # the mode last asked for (CURRENT_MODE)
        self.fence_breach: str | None = None  # why the vehicle is outside its fence, if it is
        self._next_fence_check_s = -math.inf
        self._return: Return | None = None
        self._return_started = False
        self._state: Sequence[float] | None = None
        self.landed_state = LandedState.ON_GROUND
        self._ground_height_m = 0.0
        # The centre-of-mass height (ENU Z, m) at which the land detector last saw the vehicle
        # at rest on the ground, or None before that (and for ever without a ground): what the
        # FC knows of the ground (docs/interfaces.md, "Targets").
        self.rest_height_m: float | None = None
        self._slow_since_s: float | None = None
        self._takeoff_target: tuple[float, float, float] | None = None
        self._last_target_s = -math.inf
        self._last_target_wall = -math.inf
        self._last_gcs_s: float | None = None
        self._last_gcs_wall = -math.inf
        self._position_target: PositionSetpoint | None = None
        self._attitude_target: AttitudeSetpoint | None = None
        self._attitude_is_newer = False
        self._takeoff_height_m: float | None = None

    # -- queries ---------------------------------------------------------------------------

    @property
    def airborne(self) -> bool:
        return self.armed and self.landed_state is not LandedState.ON_GROUND

    @property
    def failsafe(self) -> str | None:
        """Why a failsafe is pending (it blocks arming), or None."""
        return self._failsafe

    def offboard_streaming(self, now_s: float, wall_s: float) -> bool:
        """Accepted targets arrived recently: the stream is lost only once COM_OF_LOSS_T
        has passed in both vehicle and wall time."""
        timeout = self.params["COM_OF_LOSS_T"]
        return now_s - self._last_target_s <= timeout or wall_s - self._last_target_wall <= timeout

    def prearm_problem(self, state_age_s: float, state: Sequence[float] | None) -> str | None:
        """Why arming would be refused now, or None. ``state_age_s`` is wall time."""
        if state is None:
            return "no vehicle state from the simulator"
        if state_age_s > STATE_MAX_AGE_S:
            return f"vehicle state is {state_age_s:.2f} s old"
        if not all(math.isfinite(v) for v in state):
            return "vehicle state is not finite"
        if self.failsafe is not None:
            return f"failsafe pending: {self.failsafe}"
        q = attitude(state)
        if _tilt(q) > UPRIGHT_MAX_TILT_RAD:
            # FOFRO may arm in any attitude, but only one it is told to hold.
            target = self._attitude_target
            if (
                target is None
                or target.q is None
                or angle_between(q, target.q) > COMMANDED_ATTITUDE_TOLERANCE_RAD
            ):
                return f"vehicle tilted {math.degrees(_tilt(q)):.0f}° and no matching attitude target"
        return None

    # -- commands -----------------------------------------------------------------------------

    def arm(self, state_age_s: float, state: Sequence[float] | None) -> tuple[Outcome, str]:
        if self.armed:
            return Outcome.ACCEPTED, "already armed"
        problem = self.prearm_problem(state_age_s, state)
        if problem is not None:
            return Outcome.DENIED, f"arming refused: {problem}"
        assert state is not None
        if self.mode is FlightMode.OFFBOARD and not self._targets_ready():
            return Outcome.DENIED, "arming refused: OFFBOARD without a target"
        self.armed = True
        self._ground_height_m = (
            state[Z] if self.landed_state is LandedState.ON_GROUND else self._ground_height_m
        )
        self._enter(self.mode, state)
        self.notify(INFO, f"armed in {self.mode.name}")
        return Outcome.ACCEPTED, "armed"

    def disarm(self, force: bool, reason: str = "disarmed") -> tuple[Outcome, str]:
        if not self.armed:
            return Outcome.ACCEPTED, "already disarmed"
        if self.airborne and not force:
            return Outcome.DENIED, (
                f"disarm refused: vehicle is airborne (force with param2={FORCE_DISARM_MAGIC})"
            )
        self.armed = False
        self.notify(INFO if not force else WARNING, reason)
        return Outcome.ACCEPTED, reason

    def set_mode(
        self, mode: FlightMode, now_s: float, wall_s: float, state: Sequence[float] | None
    ) -> tuple[Outcome, str]:
        if mode is self.mode:
            return Outcome.ACCEPTED, f"already in {mode.name}"
        if mode is FlightMode.OFFBOARD and not self.offboard_streaming(now_s, wall_s):
            return Outcome.DENIED, "OFFBOARD refused: no target stream (send targets first)"
        if mode in (FlightMode.TAKEOFF, FlightMode.LAND, FlightMode.RTL) and not self.armed:
            return Outcome.DENIED, f"{mode.name} refused: vehicle is disarmed"
        if mode is FlightMode.MISSION and (self.missions is None or not self.missions.navigator.items):
            return Outcome.DENIED, "MISSION refused: no mission uploaded"
        if self.armed:
            if state is None:
                return Outcome.TEMPORARILY_REJECTED, f"{mode.name} refused: no vehicle state"
            self._enter(mode, state)
        else:
            self.mode = mode
        self.intended_mode = mode
        self.notify(INFO, f"mode {mode.name}")
        return Outcome.ACCEPTED, f"mode {mode.name}"

    def takeoff(self, altitude_m: float | None, state: Sequence[float] | None) -> tuple[Outcome, str]:
        """MAV_CMD_NAV_TAKEOFF; ``altitude_m`` above the take-off point, None for MIS_TAKEOFF_ALT."""
        if altitude_m is not None and not (math.isfinite(altitude_m) and 0.2 <= altitude_m <= 1000.0):
            return Outcome.DENIED, f"takeoff refused: altitude {altitude_m} m outside [0.2, 1000]"
        if not self.armed or state is None:
            return Outcome.DENIED, "takeoff refused: vehicle is disarmed"
        self._takeoff_height_m = altitude_m
        self._enter(FlightMode.TAKEOFF, state)
        self.intended_mode = FlightMode.TAKEOFF
        self.notify(INFO, "mode TAKEOFF")
        return Outcome.ACCEPTED, "taking off"

    # -- inputs ------------------------------------------------------------------------------

    def on_position_target(self, target: PositionSetpoint, now_s: float, wall_s: float) -> None:
        self._position_target = target
        if target.q_level is not None:
            self._attitude_is_newer = False
        self._mark_target(now_s, wall_s)
        if self.armed and self.mode is FlightMode.OFFBOARD:
            self._apply_position(target)

    def on_attitude_target(self, target: AttitudeSetpoint, now_s: float, wall_s: float) -> None:
        self._attitude_target = target
        self._attitude_is_newer = True
        self._mark_target(now_s, wall_s)
        if self.armed and self.mode is FlightMode.OFFBOARD:
            self._apply_attitude(target)

    def on_gcs_heartbeat(self, now_s: float, wall_s: float) -> None:
        self._last_gcs_s, self._last_gcs_wall = now_s, wall_s

    def on_sim_link_lost(self) -> None:
        """No state from the simulator for COM_SIM_LOSS_T of wall time: the outputs go to zero
        and a failsafe is pending until the link is back."""
        self._failsafe = "simulator link lost"
        if self.armed:
            self.disarm(force=True, reason="simulator link lost: outputs zero, disarmed")
        else:
            self.notify(CRITICAL, "simulator link lost")

    def on_new_vehicle(self, reason: str) -> None:
        """The simulator restarted (a new session): the vehicle is a new one, at a new vehicle
        time. Disarm (said with ``reason``) and start as at boot, so that no target, timer or
        landed state of the old timeline survives; the failsafe stays the simulator link's,
        and an uploaded mission stays."""
        if self.armed:
            self.notify(WARNING, reason)
        self._new_vehicle()

    def on_sim_link_restored(self) -> None:
        self._failsafe = None
        self.notify(NOTICE, "simulator link restored")

    def _mark_target(self, now_s: float, wall_s: float) -> None:
        self._last_target_s, self._last_target_wall = now_s, wall_s

    def _targets_ready(self) -> bool:
        return self._position_target is not None or self._attitude_target is not None

    # -- per control step ----------------------------------------------------------------------

    def update(self, now_s: float, wall_s: float, state: Sequence[float]) -> None:
        """Run timeouts, mode progress and the land detector for one control step."""
        self._state = state
        self._detect_landing(now_s, state)
        if not self.armed:
            self.reference.hold(state)
            return
        self._check_fence(now_s, state)
        mode = self.mode
        if mode is FlightMode.OFFBOARD and not self.offboard_streaming(now_s, wall_s):
            self._failsafe_hold(state, f"offboard stream lost for {self.params['COM_OF_LOSS_T']:g} s")
        elif self._gcs_lost(now_s, wall_s) and mode not in (FlightMode.HOLD, FlightMode.LAND, FlightMode.RTL):
            self._failsafe_hold(state, f"GCS heartbeat lost for {self.params['COM_DL_LOSS_T']:g} s")
        elif mode is FlightMode.TAKEOFF and self._takeoff_reached(state):
            self.notify(INFO, "takeoff complete")
            self._enter(FlightMode.HOLD, state)
        elif mode is FlightMode.MISSION:
            self._fly_mission(now_s, state)
        elif mode is FlightMode.RTL:
            self._fly_return(now_s, state)

    def _fly_mission(self, now_s: float, state: Sequence[float]) -> None:
        if self.missions is None:
            return  # set_mode refuses MISSION without missions
        navigator = self.missions.navigator
        if navigator.step(now_s, position_enu_m(state)) and not navigator.ends_on_ground:
            self.notify(INFO, "mission complete, HOLD")
            self._enter(FlightMode.HOLD, state)

    def _fly_return(self, now_s: float, state: Sequence[float]) -> None:
        task = self._return
        if task is None or self.missions is None:
            return
        pilot = self.missions.navigator.pilot
        pos = position_enu_m(state)
        if not self._return_started:
            self._return_started = True
            pilot.resume()
            task.start(pilot, now_s, pos)
        task.step(pilot, now_s, pos)

    @property
    def _descending(self) -> bool:
        """A landing descent is under way: LAND, or the last leg of RTL or of a mission item."""
        if self.mode is FlightMode.LAND:
            return True
        if self.mode is FlightMode.RTL:
            return self._return is not None and self._return.landing
        return (
            self.mode is FlightMode.MISSION and self.missions is not None and self.missions.navigator.landing
        )

    def _check_fence(self, now_s: float, state: Sequence[float]) -> None:
        """PX4's geofence: on a breach, report it and take the GF_ACTION once; report the return."""
        fence = self.missions.fence if self.missions is not None else None
        if not fence or now_s < self._next_fence_check_s:
            return
        self._next_fence_check_s = now_s + FENCE_CHECK_PERIOD_S
        why = fence.breach(state[Y], state[X])  # (north, east)
        if why is None:
            if self.fence_breach is not None:
                self.notify(NOTICE, "geofence: back inside")
            self.fence_breach = None
            return
        if self.fence_breach is not None or not self.airborne:
            return
        self.fence_breach = why
        action = int(self.params["GF_ACTION"])
        target = FENCE_ACTIONS.get(action)
        if action == 0:
            return
        self.notify(
            CRITICAL, f"geofence breached: {why}" + (f": {target.name}" if target is not None else "")
        )
        if target is not None and self.mode not in (target, FlightMode.LAND):
            self._enter(target, state)

    def on_mission_replaced(self) -> None:
        """A new mission (or none) replaced the one being flown: hold."""
        if self.armed and self.mode is FlightMode.MISSION and self._state is not None:
            self.notify(WARNING, "mission replaced while flying it: HOLD")
            self._enter(FlightMode.HOLD, self._state)

    def _takeoff_reached(self, state: Sequence[float]) -> bool:
        target = self._takeoff_target
        return (
            target is not None
            and abs(state[Z] - target[2]) < TAKEOFF_DONE_TOLERANCE_M
            and abs(state[VZ]) < 0.3
        )

    def _gcs_lost(self, now_s: float, wall_s: float) -> bool:
        timeout = self.params["COM_DL_LOSS_T"]
        if timeout <= 0.0 or self._last_gcs_s is None:
            return False
        return now_s - self._last_gcs_s > timeout and wall_s - self._last_gcs_wall > timeout

    def _failsafe_hold(self, state: Sequence[float], why: str) -> None:
        self.notify(WARNING, f"failsafe: {why}, HOLD")
        self._enter(FlightMode.HOLD, state)

    def _detect_landing(self, now_s: float, state: Sequence[float]) -> None:
        height = state[Z] - self._ground_height_m
        speed = math.sqrt(state[VX] ** 2 + state[VY] ** 2 + state[VZ] ** 2)
        if not self.armed:
            # A vehicle disarmed in the air falls; it is on the ground once it has come to rest.
            # Without a ground it never comes to rest, so the ground stays unknown.
            if self._still(now_s, speed):
                self.landed_state = LandedState.ON_GROUND
                self._ground_height_m = self.rest_height_m = state[Z]
            return
        if self.mode is FlightMode.TAKEOFF:
            self.landed_state = LandedState.TAKEOFF
        elif self._descending:
            self.landed_state = LandedState.LANDING
            # The descent target runs on below a vehicle that has stopped: it is on the ground.
            blocked = self.reference.current.pos_enu_m[2] < state[Z] - 0.3
            if self._still(now_s, speed if blocked else math.inf):
                self.landed_state = LandedState.ON_GROUND
                self._ground_height_m = self.rest_height_m = state[Z]
                self.armed = False
                if self.mode is FlightMode.MISSION and self.missions is not None:
                    self.missions.navigator.landed()
                self.mode = FlightMode.HOLD
                self._return = None
                self.notify(INFO, "landed, disarmed")
        elif self.landed_state is not LandedState.ON_GROUND or height > AIRBORNE_CLIMB_M:
            self.landed_state = LandedState.IN_AIR

    def _still(self, now_s: float, speed_mps: float) -> bool:
        """True once the speed has stayed below LANDED_SPEED_MPS for LANDED_DWELL_S."""
        if speed_mps >= LANDED_SPEED_MPS:
            self._slow_since_s = None
            return False
        if self._slow_since_s is None:
            self._slow_since_s = now_s
        return now_s - self._slow_since_s >= LANDED_DWELL_S

    # -- mode entry ---------------------------------------------------------------------------

    def _enter(self, mode: FlightMode, state: Sequence[float]) -> None:
        if self.missions is not None and self.mode is FlightMode.MISSION and mode is not FlightMode.MISSION:
            self.missions.navigator.pause()
        self._return = None
        self.mode = mode
        self._slow_since_s = None
        ref = self.reference
        q = attitude(state)
        level = level_attitude_with_yaw(heading_ned_rad(q))
        if mode is FlightMode.HOLD:
            ref.hold(state)
        elif mode is FlightMode.TAKEOFF:
            height = self._takeoff_height_m or self.params["MIS_TAKEOFF_ALT"]
            self._takeoff_height_m = None
            self._takeoff_target = (state[X], state[Y], state[Z] + height)
            self.landed_state = LandedState.TAKEOFF
            ref.hold(state)
            ref.set_position(self._takeoff_target)
            ref.set_attitude(level)
        elif mode is FlightMode.LAND:
            ref.hold(state)
            ref.set_velocity((0.0, 0.0, -self.params["MPC_LAND_SPEED"]))
            ref.set_attitude(level)
        elif mode is FlightMode.MISSION:
            ref.hold(state)  # from where the vehicle stops; the navigator flies on from there
            if self.missions is not None:  # set_mode refuses MISSION without missions
                self.missions.navigator.start()
        elif mode is FlightMode.RTL:
            ref.hold(state)
            self._return = Return(HOME_ENU_M, self.params["NAV_ACC_RAD"])
            self._return_started = False
        elif mode is FlightMode.OFFBOARD:
            ref.hold(state)
            if self._position_target is not None:
                self._apply_position(self._position_target)
            if self._attitude_target is not None and self._attitude_is_newer:
                self._apply_attitude(self._attitude_target)

    def _apply_position(self, target: PositionSetpoint) -> None:
        ref = self.reference
        pos, vel = target.pos_enu_m, target.vel_enu_mps  # never both None (setpoints.py)
        if pos is None:
            if vel is not None:
                ref.set_velocity(vel)
        elif vel is None:
            ref.set_position(pos)
        else:
            ref.set_trajectory(pos, vel, target.acc_enu_mps2 or (0.0, 0.0, 0.0))
        if target.q_level is not None and not self._attitude_is_newer:
            ref.set_attitude(target.q_level)

    def _apply_attitude(self, target: AttitudeSetpoint) -> None:
        ref = self.reference
        if target.omega_flu_radps is None:
            if target.q is not None:  # never both None (setpoints.py)
                ref.set_attitude(target.q)
        else:
            q = target.q if target.q is not None else ref.current.q_d
            ref.set_attitude_with_rates(q, target.omega_flu_radps)
