"""The geofence: inclusion and exclusion polygons and circles, and the breach test.

Fence items (MAV_CMD_NAV_FENCE_* 5001-5004) are placed in the local frame once, when the fence
is uploaded; the test then runs on plain floats in the horizontal plane (fences are 2-D, as
in PX4). PX4's rule decides a breach: with any inclusion areas, the vehicle must be inside at
least one of them, and it must be outside every exclusion area.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from fofro_fc.mission_items import (
    FENCE_CIRCLE_EXCLUSION,
    FENCE_CIRCLE_INCLUSION,
    FENCE_POLYGON_INCLUSION,
    MissionItem,
    position_ned_m,
)

Point = tuple[float, float]  # (north m, east m) in the local frame


@dataclass(frozen=True)
class Area:
    """One fence area: a polygon (``vertices``) or a circle (``centre``, ``radius_m``)."""

    inclusion: bool
    first_seq: int
    vertices: tuple[Point, ...] = ()
    centre: Point = (0.0, 0.0)
    radius_m: float = 0.0

    @property
    def kind(self) -> str:
        shape = "polygon" if self.vertices else "circle"
        return f"{'inclusion' if self.inclusion else 'exclusion'} {shape} (item {self.first_seq})"

    def contains(self, p: Point) -> bool:
        if not self.vertices:
            return math.hypot(p[0] - self.centre[0], p[1] - self.centre[1]) <= self.radius_m
        return _inside_polygon(p, self.vertices)


def _inside_polygon(p: Point, vertices: Sequence[Point]) -> bool:
    """Even-odd ray casting along +east from ``p``."""
    north, east = p
    inside = False
    j = len(vertices) - 1
    for i in range(len(vertices)):
        (ni, ei), (nj, ej) = vertices[i], vertices[j]
        if (ni > north) != (nj > north):
            crossing_east = ei + (north - ni) * (ej - ei) / (nj - ni)
            if east < crossing_east:
                inside = not inside
        j = i
    return inside


def _horizontal(ned: tuple[float, float, float]) -> Point:
    return (ned[0], ned[1])


class Fence:
    """The uploaded fence in the local frame; empty means no fence."""

    def __init__(self, areas: Sequence[Area] = ()) -> None:
        self.areas = tuple(areas)
        self._inclusions = tuple(a for a in self.areas if a.inclusion)
        self._exclusions = tuple(a for a in self.areas if not a.inclusion)

    @classmethod
    def from_items(cls, items: Sequence[MissionItem], origin: tuple[float, float, float]) -> Fence:
        """Areas from a checked fence upload (polygons as consecutive vertex items)."""
        areas: list[Area] = []
        index = 0
        while index < len(items):
            item = items[index]
            north, east, _ = position_ned_m(item, origin)
            if item.command in (FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION):
                inclusion = item.command == FENCE_CIRCLE_INCLUSION
                areas.append(Area(inclusion, item.seq, centre=(north, east), radius_m=item.param1))
                index += 1
                continue
            count = int(item.param1)
            vertices = tuple(_horizontal(position_ned_m(v, origin)) for v in items[index : index + count])
            areas.append(Area(item.command == FENCE_POLYGON_INCLUSION, item.seq, vertices=vertices))
            index += count
        return cls(areas)

    def __bool__(self) -> bool:
        return bool(self.areas)

    def breach(self, north_m: float, east_m: float) -> str | None:
        """Why the position breaches the fence, or None if it does not."""
        p = (north_m, east_m)
        if self._inclusions and not any(a.contains(p) for a in self._inclusions):
            names = ", ".join(a.kind for a in self._inclusions)
            return f"outside the inclusion area{'s' if len(self._inclusions) > 1 else ''} ({names})"
        for area in self._exclusions:
            if area.contains(p):
                return f"inside the {area.kind}"
        return None
