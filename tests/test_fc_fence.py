"""Fence geometry and PX4's breach rule, against matplotlib's independent point-in-polygon."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path

from fofro_core import frames
from fofro_fc import mission_items as mi
from fofro_fc.fence import Area, Fence
from fofro_fc.mission_items import MissionItem

ORIGIN = (47.397742, 8.545594, 488.0)
coords = st.floats(-50.0, 50.0, allow_nan=False)


def item(seq: int, command: int, north: float, east: float, param1: float) -> MissionItem:
    lat, lon, _ = frames.ned_to_geodetic((north, east, 0.0), ORIGIN)
    return MissionItem(seq, mi.FRAME_GLOBAL_INT, command, 0, 1, param1, 0, 0, 0,
                       round(lat * 1e7), round(lon * 1e7), 0.0, 1)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(coords, coords), min_size=3, max_size=8), coords, coords)
def test_polygon_containment_matches_matplotlib(vertices, north, east):
    area = Area(True, 0, vertices=tuple(vertices))
    path = Path(vertices, closed=False)
    # A point on an edge is either inside or out; only points clear of every edge are compared.
    edges = zip(vertices, vertices[1:] + vertices[:1])
    if min(distance_to_segment((north, east), a, b) for a, b in edges) > 1e-6:
        assert area.contains((north, east)) == path.contains_point((north, east))


def distance_to_segment(p, a, b) -> float:
    ab = (b[0] - a[0], b[1] - a[1])
    length2 = ab[0] ** 2 + ab[1] ** 2
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / length2))
    return math.hypot(p[0] - a[0] - t * ab[0], p[1] - a[1] - t * ab[1])


def test_px4_rule_inside_one_inclusion_and_outside_every_exclusion():
    square = [item(i, mi.FENCE_POLYGON_INCLUSION, n, e, 4) for i, (n, e) in enumerate(
        [(-20, -20), (-20, 20), (20, 20), (20, -20)])]  # fmt: skip
    items = [
        *square,
        item(4, mi.FENCE_CIRCLE_INCLUSION, 40, 0, 8.0),
        item(5, mi.FENCE_CIRCLE_EXCLUSION, 5, 5, 3.0),
    ]
    fence = Fence.from_items(items, ORIGIN)
    assert fence.breach(0.0, 0.0) is None
    assert fence.breach(40.0, 0.0) is None  # outside the square but inside the other inclusion
    assert "outside the inclusion areas" in fence.breach(30.0, 0.0)
    assert fence.breach(5.0, 6.5) == "inside the exclusion circle (item 5)"
    # The circle's 3 m radius is metres on the ground; its centre is stored to 1e-7° (1 cm).
    assert fence.breach(5.0, 5.0 + 3.0 + 0.05) is None and fence.breach(5.0, 5.0 + 3.0 - 0.05) is not None


def test_no_inclusion_areas_means_anywhere_outside_the_exclusions():
    fence = Fence.from_items([item(0, mi.FENCE_CIRCLE_EXCLUSION, 0, 0, 10.0)], ORIGIN)
    assert fence.breach(100.0, 100.0) is None and fence.breach(math.sqrt(50), math.sqrt(49)) is not None
    assert not Fence() and Fence().breach(0, 0) is None
