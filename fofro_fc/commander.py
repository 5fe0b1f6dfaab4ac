"""Commander: arming, flight modes, the land detector and failsafes.

Pure logic, no sockets. It decides what the reference generator is asked to track; the
onboard loop feeds it time, state, commands and targets and relays its STATUSTEXTs.
Link-loss timeouts fire only once their duration has passed in *both* vehicle time and
wall time (DESIGN.md), so a vehicle running faster than real time does not declare a
wall-clock-paced ground station lost.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from enum import Enum

from fofro_fc.modes import FlightMode
from fofro_fc.params import Parameters
from fofro_fc.pose_reference import PoseReferenceGenerator
from fofro_fc.quaternion import Quat, angle_between
from fofro_fc.setpoints import AttitudeTarget, PositionTarget, level_attitude_with_yaw

STATE_MAX_AGE_S = 0.1  # pre-arm: state must be this fresh (vehicle time)
UPRIGHT_MAX_TILT_RAD = math.radians(45.0)
COMMANDED_ATTITUDE_TOLERANCE_RAD = math.radians(10.0)
AIRBORNE_CLIMB_M = 0.5  # above the last landed height: the vehicle is flying
LANDED_SPEED_MPS = 0.1
LANDED_DWELL_S = 1.0
TAKEOFF_DONE_TOLERANCE_M = 0.2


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


def _heading_ned(q: Quat) -> float:
    """Heading (rad, clockwise from north) of the body x axis projected on the ground."""
    w, x, y, z = q
    east, north = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z)
    return math.atan2(east, north)


class Commander:
    """The vehicle's mode and arming state machine.

    Args:
        params: the live parameter table.
        reference: the generator whose targets the commander sets.
        notify: ``notify(severity, text)`` for STATUSTEXT (MAV_SEVERITY numbering).
    """

    def __init__(
        self, params: Parameters, reference: PoseReferenceGenerator, notify: Callable[[int, str], None]
    ) -> None:
        self.params = params
        self.reference = reference
        self.notify = notify
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed_state = LandedState.ON_GROUND
        self.failsafe: str | None = None
        self._ground_height_m = 0.0
        self._slow_since_s: float | None = None
        self._takeoff_target: tuple[float, float, float] | None = None
        self._last_target_s = -math.inf
        self._last_target_wall = -math.inf
        self._last_gcs_s: float | None = None
        self._last_gcs_wall = -math.inf
        self._position_target: PositionTarget | None = None
        self._attitude_target: AttitudeTarget | None = None
        self._attitude_is_newer = False
        self._takeoff_height_m: float | None = None

    # -- queries ---------------------------------------------------------------------------

    @property
    def airborne(self) -> bool:
        return self.armed and self.landed_state is not LandedState.ON_GROUND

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
        q = (state[6], state[7], state[8], state[9])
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
            state[2] if self.landed_state is LandedState.ON_GROUND else self._ground_height_m
        )
        self._enter(self.mode, state)
        self.notify(6, f"armed in {self.mode.name}")
        return Outcome.ACCEPTED, "armed"

    def disarm(self, force: bool, reason: str = "disarmed") -> tuple[Outcome, str]:
        if not self.armed:
            return Outcome.ACCEPTED, "already disarmed"
        if self.airborne and not force:
            return Outcome.DENIED, "disarm refused: vehicle is airborne (force with param2=21196)"
        self.armed = False
        self.notify(6 if not force else 4, reason)
        return Outcome.ACCEPTED, reason

    def set_mode(
        self, mode: FlightMode, now_s: float, wall_s: float, state: Sequence[float] | None
    ) -> tuple[Outcome, str]:
        if mode is self.mode:
            return Outcome.ACCEPTED, f"already in {mode.name}"
        if mode is FlightMode.OFFBOARD and not self.offboard_streaming(now_s, wall_s):
            return Outcome.DENIED, "OFFBOARD refused: no target stream (send targets first)"
        if mode in (FlightMode.TAKEOFF, FlightMode.LAND) and not self.armed:
            return Outcome.DENIED, f"{mode.name} refused: vehicle is disarmed"
        if self.armed and state is None:
            return Outcome.TEMPORARILY_REJECTED, f"{mode.name} refused: no vehicle state"
        if self.armed:
            self._enter(mode, state)  # type: ignore[arg-type]
        else:
            self.mode = mode
        self.notify(6, f"mode {mode.name}")
        return Outcome.ACCEPTED, f"mode {mode.name}"

    def takeoff(self, altitude_m: float | None, state: Sequence[float] | None) -> tuple[Outcome, str]:
        """MAV_CMD_NAV_TAKEOFF; ``altitude_m`` above the take-off point, None for MIS_TAKEOFF_ALT."""
        if altitude_m is not None and not (math.isfinite(altitude_m) and 0.2 <= altitude_m <= 1000.0):
            return Outcome.DENIED, f"takeoff refused: altitude {altitude_m} m outside [0.2, 1000]"
        if not self.armed or state is None:
            return Outcome.DENIED, "takeoff refused: vehicle is disarmed"
        self._takeoff_height_m = altitude_m
        self._enter(FlightMode.TAKEOFF, state)
        self.notify(6, "mode TAKEOFF")
        return Outcome.ACCEPTED, "taking off"

    # -- inputs ------------------------------------------------------------------------------

    def on_position_target(self, target: PositionTarget, now_s: float, wall_s: float) -> None:
        self._position_target = target
        if target.q_level is not None:
            self._attitude_is_newer = False
        self._mark_target(now_s, wall_s)
        if self.armed and self.mode is FlightMode.OFFBOARD:
            self._apply_position(target)

    def on_attitude_target(self, target: AttitudeTarget, now_s: float, wall_s: float) -> None:
        self._attitude_target = target
        self._attitude_is_newer = True
        self._mark_target(now_s, wall_s)
        if self.armed and self.mode is FlightMode.OFFBOARD:
            self._apply_attitude(target)

    def on_gcs_heartbeat(self, now_s: float, wall_s: float) -> None:
        self._last_gcs_s, self._last_gcs_wall = now_s, wall_s

    def _mark_target(self, now_s: float, wall_s: float) -> None:
        self._last_target_s, self._last_target_wall = now_s, wall_s

    def _targets_ready(self) -> bool:
        return self._position_target is not None or self._attitude_target is not None

    # -- per control step ----------------------------------------------------------------------

    def update(self, now_s: float, wall_s: float, state: Sequence[float]) -> None:
        """Run timeouts, mode progress and the land detector for one control step."""
        self._detect_landing(now_s, state)
        if not self.armed:
            self.reference.hold(state)
            return
        mode = self.mode
        if mode is FlightMode.OFFBOARD and not self.offboard_streaming(now_s, wall_s):
            self._failsafe_hold(state, f"offboard stream lost for {self.params['COM_OF_LOSS_T']:g} s")
        elif self._gcs_lost(now_s, wall_s) and mode not in (FlightMode.HOLD, FlightMode.LAND):
            self._failsafe_hold(state, f"GCS heartbeat lost for {self.params['COM_DL_LOSS_T']:g} s")
        elif mode is FlightMode.TAKEOFF and self._takeoff_reached(state):
            self.notify(6, "takeoff complete")
            self._enter(FlightMode.HOLD, state)

    def _takeoff_reached(self, state: Sequence[float]) -> bool:
        target = self._takeoff_target
        return (
            target is not None
            and abs(state[2] - target[2]) < TAKEOFF_DONE_TOLERANCE_M
            and abs(state[5]) < 0.3
        )

    def _gcs_lost(self, now_s: float, wall_s: float) -> bool:
        timeout = self.params["COM_DL_LOSS_T"]
        if timeout <= 0.0 or self._last_gcs_s is None:
            return False
        return now_s - self._last_gcs_s > timeout and wall_s - self._last_gcs_wall > timeout

    def _failsafe_hold(self, state: Sequence[float], why: str) -> None:
        self.notify(4, f"failsafe: {why}, HOLD")
        self._enter(FlightMode.HOLD, state)

    def _detect_landing(self, now_s: float, state: Sequence[float]) -> None:
        height = state[2] - self._ground_height_m
        speed = math.sqrt(state[3] ** 2 + state[4] ** 2 + state[5] ** 2)
        if not self.armed:
            # A vehicle disarmed in the air falls; it is on the ground once it has come to rest.
            if self.landed_state is not LandedState.ON_GROUND and self._still(now_s, speed):
                self.landed_state = LandedState.ON_GROUND
                self._ground_height_m = state[2]
            return
        if self.mode is FlightMode.TAKEOFF:
            self.landed_state = LandedState.TAKEOFF
        elif self.mode is FlightMode.LAND:
            self.landed_state = LandedState.LANDING
            # The descent target runs on below a vehicle that has stopped: it is on the ground.
            blocked = self.reference.current.pos_enu_m[2] < state[2] - 0.3
            if self._still(now_s, speed if blocked else math.inf):
                self.landed_state = LandedState.ON_GROUND
                self._ground_height_m = state[2]
                self.armed = False
                self.mode = FlightMode.HOLD
                self.notify(6, "landed, disarmed")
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
        self.mode = mode
        self._slow_since_s = None
        ref = self.reference
        q = (state[6], state[7], state[8], state[9])
        level = level_attitude_with_yaw(_heading_ned(q))
        if mode is FlightMode.HOLD:
            ref.hold(state)
        elif mode is FlightMode.TAKEOFF:
            height = self._takeoff_height_m or self.params["MIS_TAKEOFF_ALT"]
            self._takeoff_height_m = None
            self._takeoff_target = (state[0], state[1], state[2] + height)
            self.landed_state = LandedState.TAKEOFF
            ref.hold(state)
            ref.set_position(self._takeoff_target)
            ref.set_attitude(level)
        elif mode is FlightMode.LAND:
            ref.hold(state)
            ref.set_velocity((0.0, 0.0, -self.params["MPC_LAND_SPEED"]))
            ref.set_attitude(level)
        elif mode is FlightMode.OFFBOARD:
            ref.hold(state)
            if self._position_target is not None:
                self._apply_position(self._position_target)
            if self._attitude_target is not None and self._attitude_is_newer:
                self._apply_attitude(self._attitude_target)

    def _apply_position(self, target: PositionTarget) -> None:
        ref = self.reference
        if target.pos_enu_m is None:
            ref.set_velocity(target.vel_enu_mps)  # type: ignore[arg-type]
        elif target.vel_enu_mps is None:
            ref.set_position(target.pos_enu_m)
        else:
            ref.set_trajectory(target.pos_enu_m, target.vel_enu_mps, target.acc_enu_mps2 or (0.0, 0.0, 0.0))
        if target.q_level is not None and not self._attitude_is_newer:
            ref.set_attitude(target.q_level)

    def _apply_attitude(self, target: AttitudeTarget) -> None:
        ref = self.reference
        if target.omega_flu_radps is None:
            ref.set_attitude(target.q)  # type: ignore[arg-type]
        else:
            q = target.q if target.q is not None else ref.current.q_d
            ref.set_attitude_with_rates(q, target.omega_flu_radps)
