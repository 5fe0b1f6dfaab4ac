"""Mission plans on the ground side: items in readable units, QGC ``.plan`` (JSON) and QGC
WPL 110 ``.waypoints`` files, read and written, and the orientation item.

A :class:`PlanItem` holds what a planner shows: latitude and longitude in degrees (or north
and east in metres in LOCAL_NED), altitude in metres, NaN for a parameter left at its
default. :meth:`PlanItem.to_wire` encodes it as MISSION_ITEM_INT carries it (degE7 in global
frames, m×1e4 in LOCAL_NED) and :meth:`PlanItem.from_wire` decodes a downloaded item.

File conventions, as QGroundControl writes them:

- ``.plan``: ``mission.items`` are ``SimpleItem``\\ s with ``params`` [p1..p7] (``null`` is
  NaN); a DO_JUMP's param1 is the target's ``doJumpId`` (1-based), mapped to the item's
  index here. ``geoFence`` polygons and circles become fence items 5001-5004,
  ``rallyPoints`` become rally items 5100. Complex items (surveys) are not read;
- ``.waypoints`` (QGC WPL 110): tab-separated lines ``seq current frame command p1 p2 p3 p4
  x y z autocontinue``; line 0 is the planned home, not a mission item, so the items are
  lines 1..n and a DO_JUMP's param1 counts from that home line.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from fofro_fc import mission_items as mi
from fofro_fc.mission_items import MissionItem, MissionType

NAN = math.nan
DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's home and the FC's default origin


class PlanFileError(ValueError):
    """A plan file that cannot be read; the message names the file, the item and the field."""


@dataclass(frozen=True)
class PlanItem:
    """One item in planner units: ``x``/``y`` latitude/longitude (deg) in global frames,
    north/east (m) in LOCAL_NED, the raw param5/param6 otherwise; ``z`` is param7 (m)."""

    command: int
    frame: int = mi.FRAME_GLOBAL_RELATIVE_ALT
    param1: float = NAN
    param2: float = NAN
    param3: float = NAN
    param4: float = NAN
    x: float = 0.0
    y: float = 0.0
    z: float = NAN
    autocontinue: bool = True

    @property
    def params(self) -> tuple[float, float, float, float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z)

    def to_wire(
        self, seq: int, mission_type: MissionType = MissionType.MISSION, current: bool = False
    ) -> MissionItem:
        scale = mi.xy_scale(self.frame)
        try:
            x, y = round(self.x * scale), round(self.y * scale)
        except (ValueError, OverflowError):
            raise ValueError(f"item {seq}: x = {self.x}, y = {self.y} cannot be encoded") from None
        return MissionItem(
            seq, self.frame, self.command, int(current), int(self.autocontinue),
            self.param1, self.param2, self.param3, self.param4, x, y, self.z, int(mission_type),
        )  # fmt: skip

    @classmethod
    def from_wire(cls, item: MissionItem) -> PlanItem:
        scale = mi.xy_scale(item.frame)
        return cls(
            item.command, item.frame, item.param1, item.param2, item.param3, item.param4,
            item.x / scale, item.y / scale, item.z, bool(item.autocontinue),
        )  # fmt: skip


def orientation_item(roll_deg: float, pitch_deg: float, yaw_deg: float = NAN) -> PlanItem:
    """The project's orientation item (MAV_CMD_USER_1 = 31010): the navigation items after it
    are flown at roll, pitch and yaw (deg; aerospace Z-Y-X, body FRD in NED). A NaN yaw
    keeps the heading the following items ask for. Roll 180 flies upside down."""
    for name, value, limit in (("roll", roll_deg, 180.0), ("pitch", pitch_deg, 90.0)):
        if not (math.isfinite(value) and abs(value) <= limit):
            raise ValueError(
                f"orientation {name} must be a number in [-{limit:g}, {limit:g}] deg, got {value}"
            )
    if not (math.isnan(yaw_deg) or (math.isfinite(yaw_deg) and abs(yaw_deg) <= 360.0)):
        raise ValueError(f"orientation yaw must be NaN or in [-360, 360] deg, got {yaw_deg}")
    return PlanItem(mi.ORIENTATION, mi.FRAME_MISSION, float(roll_deg), float(pitch_deg), float(yaw_deg))


@dataclass
class Plan:
    """A mission with its fence and rally points; ``home`` is the planned home (lat, lon, alt)."""

    mission: list[PlanItem] = field(default_factory=list)
    fence: list[PlanItem] = field(default_factory=list)
    rally: list[PlanItem] = field(default_factory=list)
    home: tuple[float, float, float] = DEFAULT_HOME

    def wire(self, mission_type: MissionType) -> list[MissionItem]:
        """The items of one type, numbered, as they go to the vehicle."""
        items = {
            MissionType.MISSION: self.mission,
            MissionType.FENCE: self.fence,
            MissionType.RALLY: self.rally,
        }
        return [item.to_wire(i, mission_type, current=i == 0) for i, item in enumerate(items[mission_type])]


def load_plan(path: str | Path) -> Plan:
    """Read a ``.plan`` or ``.waypoints`` file (by its content, not its name)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise PlanFileError(f"{path}: cannot read: {exc.strerror}") from None
    if text.lstrip().startswith("{"):
        return _read_plan_json(path, text)
    if text.startswith("QGC WPL"):
        home, items = _read_waypoints(path, text)
        return Plan(mission=items, home=home)
    raise PlanFileError(f"{path}: neither a QGC .plan (JSON) nor a QGC WPL 110 .waypoints file")


def save_plan(plan: Plan, path: str | Path) -> None:
    """Write ``plan`` as ``.waypoints`` if the name ends so (mission only), else as ``.plan``."""
    path = Path(path)
    if path.suffix == ".waypoints":
        if plan.fence or plan.rally:
            raise PlanFileError(f"{path}: a .waypoints file holds no fence or rally points; use .plan")
        path.write_text(waypoints_text(plan.mission, plan.home))
    else:
        path.write_text(json.dumps(plan_json(plan), indent=4) + "\n")


# -- .plan (JSON) -------------------------------------------------------------------------------


def _number(value: Any, where: str) -> float:
    if value is None:
        return NAN
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlanFileError(f"{where}: {value!r} is not a number")
    return float(value)


def _read_plan_json(path: Path, text: str) -> Plan:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise PlanFileError(f"{path}: not a QGC plan (fileType is not 'Plan')")
    mission = doc.get("mission") or {}
    home_raw = mission.get("plannedHomePosition") or DEFAULT_HOME
    home = tuple(_number(v, f"{path}: plannedHomePosition") for v in home_raw[:3])
    raw_items = mission.get("items") or []
    jump_ids: dict[int, int] = {}
    items: list[PlanItem] = []
    for index, raw in enumerate(raw_items):
        where = f"{path}: mission item {index}"
        if not isinstance(raw, dict) or raw.get("type") != "SimpleItem":
            kind = (
                raw.get("complexItemType", raw.get("type")) if isinstance(raw, dict) else type(raw).__name__
            )
            raise PlanFileError(f"{where} is a {kind!r}: only SimpleItem mission items are read")
        params = raw.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise PlanFileError(f"{where}: 'params' must be a list of 7 numbers")
        p = [_number(v, f"{where} param{i + 1}") for i, v in enumerate(params)]
        command, frame = (
            int(_number(raw.get("command"), f"{where} command")),
            int(_number(raw.get("frame"), where)),
        )
        autocontinue = bool(raw.get("autoContinue", True))
        items.append(PlanItem(command, frame, p[0], p[1], p[2], p[3], p[4], p[5], p[6], autocontinue))
        jump_ids[int(raw.get("doJumpId", index + 1))] = index
    for index, item in enumerate(items):
        if item.command == mi.DO_JUMP:
            if int(item.param1) not in jump_ids:
                raise PlanFileError(
                    f"{path}: mission item {index}: DO_JUMP to doJumpId {item.param1:g}, which no item has"
                )
            items[index] = replace(item, param1=float(jump_ids[int(item.param1)]))
    fence = _read_fence(path, doc.get("geoFence") or {})
    rally = _read_rally(path, doc.get("rallyPoints") or {})
    if len(home) != 3:
        raise PlanFileError(f"{path}: plannedHomePosition must be [lat, lon, alt]")
    return Plan(items, fence, rally, (home[0], home[1], home[2]))


def _read_fence(path: Path, fence: dict[str, Any]) -> list[PlanItem]:
    items: list[PlanItem] = []
    for n, poly in enumerate(fence.get("polygons") or []):
        vertices = poly.get("polygon") or []
        if len(vertices) < 3:
            raise PlanFileError(
                f"{path}: fence polygon {n} has {len(vertices)} vertices; at least 3 are needed"
            )
        command = mi.FENCE_POLYGON_INCLUSION if poly.get("inclusion", True) else mi.FENCE_POLYGON_EXCLUSION
        for lat, lon in vertices:
            items.append(
                PlanItem(command, mi.FRAME_GLOBAL, float(len(vertices)), x=float(lat), y=float(lon), z=0.0)
            )
    for n, entry in enumerate(fence.get("circles") or []):
        circle = entry.get("circle") or {}
        lat, lon = circle.get("center") or (NAN, NAN)
        radius = _number(circle.get("radius"), f"{path}: fence circle {n}")
        command = mi.FENCE_CIRCLE_INCLUSION if entry.get("inclusion", True) else mi.FENCE_CIRCLE_EXCLUSION
        items.append(PlanItem(command, mi.FRAME_GLOBAL, radius, x=float(lat), y=float(lon), z=0.0))
    return items


def _read_rally(path: Path, rally: dict[str, Any]) -> list[PlanItem]:
    return [
        PlanItem(mi.RALLY_POINT, mi.FRAME_GLOBAL_RELATIVE_ALT, x=float(p[0]), y=float(p[1]), z=float(p[2]))
        for p in rally.get("points") or []
    ]


def _json_number(value: float) -> float | None:
    return None if math.isnan(value) else value


def plan_json(plan: Plan) -> dict[str, Any]:
    """``plan`` as QGroundControl's plan document (file version 1, mission version 2)."""
    items = []
    for index, item in enumerate(plan.mission):
        params = list(item.params)
        if item.command == mi.DO_JUMP:
            params[0] = params[0] + 1  # doJumpId of the target
        entry: dict[str, Any] = {
            "autoContinue": item.autocontinue, "command": item.command, "doJumpId": index + 1,
            "frame": item.frame, "params": [_json_number(v) for v in params], "type": "SimpleItem",
        }  # fmt: skip
        if item.frame in (mi.FRAME_GLOBAL, mi.FRAME_GLOBAL_RELATIVE_ALT) and not math.isnan(item.z):
            entry |= {
                "AMSLAltAboveTerrain": None,
                "Altitude": item.z,
                "AltitudeMode": 1 if item.frame == 3 else 2,
            }
        items.append(entry)
    polygons: list[dict[str, Any]] = []
    circles: list[dict[str, Any]] = []
    index = 0
    while index < len(plan.fence):
        item = plan.fence[index]
        if item.command in (mi.FENCE_CIRCLE_INCLUSION, mi.FENCE_CIRCLE_EXCLUSION):
            inclusion = item.command == mi.FENCE_CIRCLE_INCLUSION
            circle = {"center": [item.x, item.y], "radius": item.param1}
            circles.append({"circle": circle, "inclusion": inclusion, "version": 1})
            index += 1
            continue
        count = int(item.param1)
        vertices = [[v.x, v.y] for v in plan.fence[index : index + count]]
        polygons.append(
            {"inclusion": item.command == mi.FENCE_POLYGON_INCLUSION, "polygon": vertices, "version": 1}
        )
        index += count
    return {
        "fileType": "Plan",
        "geoFence": {"circles": circles, "polygons": polygons, "version": 2},
        "groundStation": "FOFRO",
        "mission": {
            "cruiseSpeed": 5,
            "firmwareType": 0,
            "hoverSpeed": 5,
            "items": items,
            "plannedHomePosition": list(plan.home),
            "vehicleType": 29,
            "version": 2,
        },
        "rallyPoints": {"points": [[p.x, p.y, p.z] for p in plan.rally], "version": 2},
        "version": 1,
    }


# -- QGC WPL 110 ----------------------------------------------------------------------------------


def _read_waypoints(path: Path, text: str) -> tuple[tuple[float, float, float], list[PlanItem]]:
    lines = [line for line in text.splitlines()[1:] if line.strip() and not line.startswith("#")]
    if not text.startswith("QGC WPL 110"):
        raise PlanFileError(f"{path}: only QGC WPL 110 is read, got {text.splitlines()[0]!r}")
    rows = []
    for number, line in enumerate(lines, start=2):
        fields = line.split()
        if len(fields) != 12:
            raise PlanFileError(f"{path}:{number}: expected 12 fields, got {len(fields)}")
        try:
            rows.append([float(v) for v in fields])
        except ValueError as exc:
            raise PlanFileError(f"{path}:{number}: {exc}") from None
    if not rows:
        return DEFAULT_HOME, []
    home = (rows[0][8], rows[0][9], rows[0][10])
    items = []
    for row in rows[1:]:
        _seq, _current, frame, command, p1, p2, p3, p4, x, y, z, auto = row
        if command == mi.DO_JUMP:
            p1 -= 1.0  # the file counts the home line
        items.append(PlanItem(int(command), int(frame), p1, p2, p3, p4, x, y, z, bool(auto)))
    return home, items


def waypoints_text(items: Sequence[PlanItem], home: tuple[float, float, float] = DEFAULT_HOME) -> str:
    """QGC WPL 110 text: the home line, then the items from seq 1."""

    def row(seq: int, current: int, item: PlanItem) -> str:
        p1 = item.param1 + 1.0 if item.command == mi.DO_JUMP else item.param1
        values = (p1, item.param2, item.param3, item.param4, item.x, item.y, item.z)
        text = "\t".join(_wpl_number(v) for v in values)
        return f"{seq}\t{current}\t{item.frame}\t{item.command}\t{text}\t{int(item.autocontinue)}"

    home_item = PlanItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL, 0.0, 0.0, 0.0, 0.0, *home)
    lines = ["QGC WPL 110", row(0, 1, home_item)] + [row(i + 1, 0, item) for i, item in enumerate(items)]
    return "\n".join(lines) + "\n"


def _wpl_number(value: float) -> str:
    return "nan" if math.isnan(value) else repr(float(value))
