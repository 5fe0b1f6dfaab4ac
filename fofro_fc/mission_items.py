"""Mission items as the vehicle stores and checks them (mavlink.io "Mission Protocol").

An item is kept in the form MISSION_ITEM_INT carries it, so a download returns exactly what
was uploaded. The deprecated MISSION_ITEM (float x/y) is converted on arrival: latitude and
longitude ×1e7 in global frames, metres ×1e4 in local frames (the spec's encodings), as is
elsewhere. Every item of an upload is checked here before the upload is accepted:

- the command must be one the vehicle flies (or stores, for fences and rally points) and be
  of the upload's mission type;
- the frame must be one the command can use: GLOBAL, GLOBAL_RELATIVE_ALT (altitude above the
  FC's geodetic origin), their ``_INT`` forms and LOCAL_NED for positions, and any of those
  or MISSION for items without one;
- a parameter the command needs must be a finite number in its range; an optional one may
  be NaN ("use the default"); parameters the command does not use are not looked at.

A refusal is a :class:`MissionRefusal` with the MAV_MISSION_RESULT for the MISSION_ACK and a
text that names the item, the parameter and the value.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from fofro_core import frames
from fofro_core.quaternion import Vec3
from fofro_fc.setpoints import below_ground

# MAV_FRAME
FRAME_GLOBAL = 0
FRAME_LOCAL_NED = 1
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
GLOBAL_FRAMES = frozenset(
    {FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT}
)
POSITION_FRAMES = GLOBAL_FRAMES | {FRAME_LOCAL_NED}
ANY_FRAME = POSITION_FRAMES | {FRAME_MISSION}
_RELATIVE_FRAMES = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})
DEG_E7 = 1e7  # MISSION_ITEM_INT x/y in global frames: degrees × 1e7
LOCAL_E4 = 1e4  # MISSION_ITEM_INT x/y in local frames: metres × 1e4

# MAV_CMD
NAV_WAYPOINT = 16
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_DELAY = 93
CONDITION_YAW = 115
DO_JUMP = 177
DO_CHANGE_SPEED = 178
ORIENTATION = 31010  # MAV_CMD_USER_1: the project's full-orientation item
FENCE_POLYGON_INCLUSION = 5001
FENCE_POLYGON_EXCLUSION = 5002
FENCE_CIRCLE_INCLUSION = 5003
FENCE_CIRCLE_EXCLUSION = 5004
RALLY_POINT = 5100

# MAV_MISSION_RESULT
ACCEPTED = 0
ERROR = 1
UNSUPPORTED_FRAME = 2
UNSUPPORTED = 3
NO_SPACE = 4
INVALID = 5
INVALID_PARAM1 = 6
INVALID_PARAM2 = 7
INVALID_PARAM5_X = 10
INVALID_PARAM6_Y = 11
INVALID_PARAM7 = 12
INVALID_SEQUENCE = 13
DENIED = 14
OPERATION_CANCELLED = 15


class MissionType(IntEnum):
    """MAV_MISSION_TYPE; ALL (255) is only valid for MISSION_CLEAR_ALL."""

    MISSION = 0
    FENCE = 1
    RALLY = 2


MISSION_TYPE_ALL = 255
CAPACITY = {MissionType.MISSION: 1000, MissionType.FENCE: 256, MissionType.RALLY: 32}


class MissionRefusal(ValueError):
    """An upload (or request) refused: ``result`` is the MAV_MISSION_RESULT to answer with."""

    def __init__(self, result: int, text: str, seq: int | None = None) -> None:
        super().__init__(text)
        self.result = result
        self.seq = seq


@dataclass(frozen=True)
class MissionItem:
    """One item as MISSION_ITEM_INT carries it: ``x``/``y`` integers (degE7 in global frames,
    m×1e4 in LOCAL_NED, as-is otherwise), ``z`` a float (m; AMSL, above the origin or down)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MissionType.MISSION

    @property
    def params(self) -> tuple[float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4)

    @property
    def name(self) -> str:
        spec = COMMANDS.get(self.command)
        return spec.name if spec is not None else f"command {self.command}"

    def label(self) -> str:
        """How texts name the item: ``mission item 3 (NAV_WAYPOINT)``."""
        kind = (
            ("mission", "fence", "rally")[self.mission_type] if self.mission_type in (0, 1, 2) else "mission"
        )
        return f"{kind} item {self.seq} ({self.name})"


def xy_scale(frame: int) -> float:
    """What MISSION_ITEM_INT's x/y hold per unit: degrees ×1e7 in global frames, metres ×1e4
    in LOCAL_NED, the value itself otherwise (the spec's encodings)."""
    return DEG_E7 if frame in GLOBAL_FRAMES else LOCAL_E4 if frame == FRAME_LOCAL_NED else 1.0


def item_from_message(msg: Any) -> MissionItem:
    """A MISSION_ITEM_INT, or a MISSION_ITEM converted to one; MissionRefusal if a MISSION_ITEM's
    x or y cannot be encoded. (``msg`` is a pymavlink message, which has no type hints.)"""
    frame, command, seq = int(msg.frame), int(msg.command), int(msg.seq)
    mission_type = int(getattr(msg, "mission_type", 0))
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        x = _encode(x, xy_scale(frame), seq, command, "x", INVALID_PARAM5_X)
        y = _encode(y, xy_scale(frame), seq, command, "y", INVALID_PARAM6_Y)
    return MissionItem(
        seq, frame, command, int(msg.current), int(msg.autocontinue),
        float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
        int(x), int(y), float(msg.z), mission_type,
    )  # fmt: skip


def _encode(value: float, scale: float, seq: int, command: int, field: str, result: int) -> int:
    scaled = value * scale
    if not math.isfinite(scaled) or abs(scaled) >= 2**31:
        spec = COMMANDS.get(command)
        name = spec.name if spec is not None else f"command {command}"
        raise MissionRefusal(result, f"mission item {seq} ({name}): {field} = {value} cannot be encoded", seq)
    return round(scaled)


# -- positions --------------------------------------------------------------------------------


def position_ned_m(item: MissionItem, origin: tuple[float, float, float]) -> Vec3:
    """The item's position in the local NED frame about ``origin`` (lat, lon, alt AMSL)."""
    if item.frame == FRAME_LOCAL_NED:
        return (item.x / LOCAL_E4, item.y / LOCAL_E4, item.z)
    alt = origin[2] + item.z if item.frame in _RELATIVE_FRAMES else item.z
    return frames.geodetic_to_ned(item.x / DEG_E7, item.y / DEG_E7, alt, origin)


def has_horizontal_position(item: MissionItem) -> bool:
    """False for a LAND whose latitude and longitude are both 0: it lands where it is."""
    return not (item.command == NAV_LAND and item.frame in GLOBAL_FRAMES and item.x == 0 and item.y == 0)


# -- the command table ------------------------------------------------------------------------

ANY, OPTIONAL, REQUIRED = "any", "optional", "required"
Check = Callable[[float], str | None]  # None if the value is fine, else why not


def _at_least(low: float) -> Check:
    return lambda v: None if v >= low else f"must be ≥ {low:g}"


def _within(low: float, high: float) -> Check:
    return lambda v: None if low <= v <= high else f"must be in [{low:g}, {high:g}]"


def _one_of(*values: float) -> Check:
    return lambda v: None if v in values else "must be one of " + ", ".join(f"{x:g}" for x in values)


def _positive(v: float) -> str | None:
    return None if v > 0.0 else "must be > 0"


def _whole_at_least(low: int) -> Check:
    return lambda v: None if v == int(v) and v >= low else f"must be a whole number ≥ {low}"


@dataclass(frozen=True)
class Param:
    """How a command uses one of param1-4 or param7 (z)."""

    label: str
    use: str = ANY
    check: Check | None = None


_UNUSED = Param("")


@dataclass(frozen=True)
class CommandSpec:
    name: str
    mission_type: MissionType
    positional: bool  # x and y are a position
    params: tuple[Param, Param, Param, Param]
    z: Param = _UNUSED


def _spec(
    name: str, mission_type: MissionType, positional: bool, *params: Param, z: Param = _UNUSED
) -> CommandSpec:
    p1, p2, p3, p4 = (*params, _UNUSED, _UNUSED, _UNUSED, _UNUSED)[:4]
    return CommandSpec(name, mission_type, positional, (p1, p2, p3, p4), z)


_M, _F, _R = MissionType.MISSION, MissionType.FENCE, MissionType.RALLY
_ALTITUDE = Param("altitude", REQUIRED)
_YAW = Param("yaw", OPTIONAL, _within(-360.0, 360.0))
COMMANDS: dict[int, CommandSpec] = {
    NAV_WAYPOINT: _spec(
        "NAV_WAYPOINT", _M, True,
        Param("hold time", OPTIONAL, _at_least(0.0)), Param("acceptance radius", OPTIONAL, _at_least(0.0)),
        _UNUSED, _YAW, z=_ALTITUDE,
    ),
    NAV_LOITER_TIME: _spec("NAV_LOITER_TIME", _M, True, Param("time", REQUIRED, _at_least(0.0)), z=_ALTITUDE),
    NAV_RETURN_TO_LAUNCH: _spec("NAV_RETURN_TO_LAUNCH", _M, False),
    NAV_LAND: _spec("NAV_LAND", _M, True, _UNUSED, _UNUSED, _UNUSED, _YAW),
    NAV_TAKEOFF: _spec("NAV_TAKEOFF", _M, False, _UNUSED, _UNUSED, _UNUSED, _YAW, z=_ALTITUDE),
    NAV_DELAY: _spec("NAV_DELAY", _M, False, Param("delay", REQUIRED, _at_least(0.0))),
    CONDITION_YAW: _spec(
        "CONDITION_YAW", _M, False,
        Param("angle", REQUIRED, _within(-360.0, 360.0)), _UNUSED,
        Param("direction", OPTIONAL, _one_of(-1.0, 0.0, 1.0)), Param("relative", OPTIONAL, _one_of(0.0, 1.0)),
    ),
    DO_JUMP: _spec(
        "DO_JUMP", _M, False, Param("target item", REQUIRED, _whole_at_least(0)),
        Param("repeat count", REQUIRED, _whole_at_least(-1)),
    ),
    DO_CHANGE_SPEED: _spec(
        "DO_CHANGE_SPEED", _M, False, Param("speed type", OPTIONAL, _one_of(0.0, 1.0, 2.0, 3.0)),
        Param("speed", REQUIRED, lambda v: None if v > 0.0 or v in (-1.0, -2.0) else "must be > 0, -1 or -2"),
    ),
    ORIENTATION: _spec(
        "ORIENTATION", _M, False, Param("roll", REQUIRED, _within(-180.0, 180.0)),
        Param("pitch", REQUIRED, _within(-90.0, 90.0)), Param("yaw", OPTIONAL, _within(-360.0, 360.0)),
    ),
    FENCE_POLYGON_INCLUSION: _spec(
        "FENCE_POLYGON_VERTEX_INCLUSION", _F, True, Param("vertex count", REQUIRED, _whole_at_least(3))
    ),
    FENCE_POLYGON_EXCLUSION: _spec(
        "FENCE_POLYGON_VERTEX_EXCLUSION", _F, True, Param("vertex count", REQUIRED, _whole_at_least(3))
    ),
    FENCE_CIRCLE_INCLUSION: _spec("FENCE_CIRCLE_INCLUSION", _F, True, Param("radius", REQUIRED, _positive)),
    FENCE_CIRCLE_EXCLUSION: _spec("FENCE_CIRCLE_EXCLUSION", _F, True, Param("radius", REQUIRED, _positive)),
    RALLY_POINT: _spec("NAV_RALLY_POINT", _R, True, z=_ALTITUDE),
}  # fmt: skip
NAVIGATION_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF})
# Items during which the vehicle spends time: a DO_JUMP loop must contain one.
TIMED_COMMANDS = NAVIGATION_COMMANDS | {NAV_DELAY, CONDITION_YAW}


@dataclass(frozen=True)
class PlanLimits:
    """What the vehicle can fly, for the checks: its origin, the TGT_* limits, and the ground
    once the vehicle knows it (as in :class:`fofro_fc.setpoints.Limits`)."""

    origin: tuple[float, float, float]
    max_distance_m: float
    max_speed_mps: float
    rest_height_m: float | None = None
    ground_depth_m: float = 0.0


def check_item(item: MissionItem, mission_type: MissionType, count: int, limits: PlanLimits) -> None:
    """MissionRefusal unless ``item`` is one the vehicle accepts in an upload of ``count``
    items of ``mission_type``."""
    spec = COMMANDS.get(item.command)
    label = item.label()

    def refuse(result: int, why: str) -> MissionRefusal:
        return MissionRefusal(result, f"{label}: {why}", item.seq)

    if item.mission_type != mission_type:
        raise refuse(INVALID, f"mission_type {item.mission_type} in an upload of type {int(mission_type)}")
    if spec is None or spec.mission_type != mission_type:
        raise refuse(UNSUPPORTED, f"command {item.command} is not supported in a {mission_type.name} upload")
    allowed = POSITION_FRAMES if spec.positional or spec.z.use != ANY else ANY_FRAME
    if item.frame not in allowed:
        raise refuse(UNSUPPORTED_FRAME, f"frame {item.frame} is not supported for this command")
    for index, (param, value) in enumerate(zip(spec.params, item.params)):
        _check_param(param, value, f"param{index + 1}", INVALID_PARAM1 + index, refuse)
    _check_param(spec.z, item.z, "param7", INVALID_PARAM7, refuse)
    if item.command == DO_JUMP and not item.param1 < count:
        raise refuse(INVALID_PARAM1, f"param1 (target item) = {item.param1:g} is not an item of this mission")
    if item.command == DO_CHANGE_SPEED and item.param2 > limits.max_speed_mps:
        raise refuse(
            INVALID_PARAM2,
            f"param2 (speed) = {item.param2:g} m/s exceeds TGT_MAX_VEL {limits.max_speed_mps:g}",
        )
    if spec.positional:
        _check_position(item, limits, refuse)


def _check_param(
    param: Param, value: float, field: str, result: int, refuse: Callable[[int, str], MissionRefusal]
) -> None:
    if param.use == ANY:
        return
    if math.isnan(value):
        if param.use == REQUIRED:
            raise refuse(result, f"{field} ({param.label}) = nan: a number is needed")
        return
    if not math.isfinite(value):
        raise refuse(result, f"{field} ({param.label}) = {value} is not finite")
    why = param.check(value) if param.check is not None else None
    if why is not None:
        raise refuse(result, f"{field} ({param.label}) = {value:g} {why}")


def _check_position(
    item: MissionItem, limits: PlanLimits, refuse: Callable[[int, str], MissionRefusal]
) -> None:
    if item.frame in GLOBAL_FRAMES:
        if not -90.0 <= item.x / DEG_E7 <= 90.0:
            raise refuse(INVALID_PARAM5_X, f"latitude {item.x / DEG_E7:g}° is out of range")
        if not -180.0 <= item.y / DEG_E7 <= 180.0:
            raise refuse(INVALID_PARAM6_Y, f"longitude {item.y / DEG_E7:g}° is out of range")
    if not has_horizontal_position(item):
        return
    z_used = COMMANDS[item.command].z.use != ANY
    north, east, down = position_ned_m(item, limits.origin)
    distance = math.sqrt(north * north + east * east + (down * down if z_used else 0.0))
    if distance > limits.max_distance_m:
        raise refuse(
            INVALID_PARAM5_X,
            f"position is {distance:.0f} m from the origin, beyond TGT_MAX_DIST {limits.max_distance_m:g} m",
        )
    if z_used:
        why = below_ground(-down, limits.rest_height_m, limits.ground_depth_m)
        if why is not None:
            raise refuse(INVALID_PARAM7, why)


def check_plan(items: Sequence[MissionItem], mission_type: MissionType, limits: PlanLimits) -> None:
    """Every item with :func:`check_item`, then what only the whole plan shows: DO_JUMP loops
    that would spin without flying, and fence polygons whose vertices do not add up."""
    for item in items:
        check_item(item, mission_type, len(items), limits)
    if mission_type is MissionType.MISSION:
        _check_jumps(items)
    elif mission_type is MissionType.FENCE:
        _check_polygons(items)


def _check_jumps(items: Sequence[MissionItem]) -> None:
    for item in items:
        if item.command != DO_JUMP:
            continue
        target = int(item.param1)
        if target <= item.seq and not any(i.command in TIMED_COMMANDS for i in items[target : item.seq]):
            raise MissionRefusal(
                INVALID_PARAM1,
                f"{item.label()}: the jump to item {target} loops without a navigation item in between",
                item.seq,
            )


def _check_polygons(items: Sequence[MissionItem]) -> None:
    index = 0
    while index < len(items):
        first = items[index]
        if first.command not in (FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION):
            index += 1
            continue
        count = int(first.param1)
        group = items[index : index + count]
        if len(group) < count or any(v.command != first.command or v.param1 != first.param1 for v in group):
            raise MissionRefusal(
                INVALID_PARAM1,
                f"{first.label()}: a polygon of {count} vertices needs {count} consecutive vertex items",
                first.seq,
            )
        index += count
