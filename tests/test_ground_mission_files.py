"""Mission files: QGC .plan and QGC WPL 110 .waypoints, read and written."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pymavlink import mavwp

from fofro_fc import mission_items as mi
from fofro_fc.mission_items import MissionType, PlanLimits, check_plan
from ground.mission_plan import (
    Plan,
    PlanFileError,
    PlanItem,
    load_plan,
    orientation_item,
    plan_json,
    save_plan,
)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "missions"
ORIGIN = (47.397742, 8.545594, 488.0)
LIMITS = PlanLimits(ORIGIN, 10_000.0, 50.0)

# What QGroundControl 4.x writes for a PX4 plan: takeoff, two waypoints, a DO_JUMP back to the
# first waypoint (doJumpId 2), RTL; a geofence polygon and circle; one rally point.
QGC_PLAN = Path(__file__).parent / "data" / "qgc-px4.plan"


def test_reads_a_qgc_plan_with_its_fence_rally_and_jump_targets(tmp_path):
    plan = load_plan(QGC_PLAN)
    assert [i.command for i in plan.mission] == [22, 16, 16, 177, 20]
    assert math.isnan(plan.mission[0].param4) and plan.mission[2].params == (
        2,
        1.5,
        0,
        90,
        47.3979,
        8.5457,
        10,
    )
    assert plan.mission[3].param1 == 1.0  # doJumpId 2 is the item at index 1
    assert plan.home == (47.3977419, 8.5455938, 488.1)
    assert [i.command for i in plan.fence] == [5001] * 3 + [5004] and plan.fence[0].param1 == 3
    assert plan.fence[3].param1 == 25.5 and (plan.fence[3].x, plan.fence[3].y) == (47.3978, 8.5457)
    assert [(p.x, p.y, p.z) for p in plan.rally] == [(47.3976, 8.5454, 20)]
    # What the vehicle would get passes its own checks.
    for mission_type in MissionType:
        check_plan(plan.wire(mission_type), mission_type, LIMITS)
    wire = plan.wire(MissionType.MISSION)
    assert (wire[1].x, wire[1].y) == (473978000, 85456000) and wire[0].current == 1


def test_plan_written_then_read_is_the_same_plan(tmp_path):
    plan = load_plan(EXAMPLES / "fenced.plan")
    plan.mission.insert(1, orientation_item(180.0, 0.0, 45.0))
    plan.mission.append(PlanItem(mi.DO_JUMP, mi.FRAME_MISSION, 1.0, 2.0, 0, 0, 0, 0, 0))
    save_plan(plan, tmp_path / "again.plan")
    again = load_plan(tmp_path / "again.plan")
    assert same(again.mission, plan.mission) and same(again.fence, plan.fence) and again.home == plan.home
    doc = plan_json(again)
    assert doc["mission"]["items"][-1]["params"][0] == 2  # DO_JUMP written as the doJumpId


def same(a: list[PlanItem], b: list[PlanItem]) -> bool:
    def key(item: PlanItem) -> tuple:
        return tuple("nan" if math.isnan(v) else v for v in (item.command, item.frame, *item.params))

    return [key(i) for i in a] == [key(i) for i in b]


def test_waypoints_round_trip_and_pymavlink_reads_what_we_write(tmp_path):
    plan = load_plan(EXAMPLES / "square.plan")
    plan.mission.insert(2, PlanItem(mi.DO_JUMP, mi.FRAME_MISSION, 1.0, 3.0, 0, 0, 0, 0, 0))
    path = tmp_path / "square.waypoints"
    save_plan(plan, path)
    again = load_plan(path)
    assert same(again.mission, plan.mission) and again.home == plan.home
    # pymavlink's own WPL reader (what MAVProxy's `wp load` uses) sees the home line, then ours.
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    assert loader.count() == len(plan.mission) + 1
    first = loader.wp(1)
    assert (first.command, first.frame, first.x, first.y, first.z) == (22, 3, 47.397742, 8.545594, 5.0)
    assert loader.wp(3).command == mi.DO_JUMP and loader.wp(3).param1 == 2.0  # counted from the home line


def test_the_shipped_examples_pass_the_vehicles_checks():
    for path in sorted(EXAMPLES.glob("*")):
        plan = load_plan(path)
        assert plan.mission, path
        for mission_type in MissionType:
            check_plan(plan.wire(mission_type), mission_type, LIMITS)
    side = load_plan(EXAMPLES / "side-square.plan")
    assert [i.command for i in side.mission].count(mi.ORIENTATION) == 2 and side.mission[1].param1 == 90.0


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("{}", "not a QGC plan"),
        (
            '{"fileType": "Plan", "mission": {"items": '
            '[{"type": "ComplexItem", "complexItemType": "survey"}]}}',
            "survey",
        ),
        (
            '{"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "params": [1, 2]}]}}',
            "7 numbers",
        ),
        (
            '{"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "command": 16, "frame": 3, '
            '"params": [0, 0, 0, 0, "x", 8, 5]}]}}',
            "param5: 'x' is not a number",
        ),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\n", "expected 12 fields"),
        ("garbage", "neither a QGC .plan"),
    ],
)
def test_bad_files_name_the_problem(tmp_path, text, words):
    path = tmp_path / "bad.plan"
    path.write_text(text)
    with pytest.raises(PlanFileError, match=words.replace("(", r"\(").replace(".", r"\.")):
        load_plan(path)


def test_orientation_item_builder_refuses_what_the_vehicle_would():
    item = orientation_item(90.0, -30.0)
    assert (item.command, item.frame, item.param1, item.param2) == (31010, mi.FRAME_MISSION, 90.0, -30.0)
    assert math.isnan(item.param3)
    with pytest.raises(ValueError, match="pitch must be a number in"):
        orientation_item(0.0, 95.0)
    with pytest.raises(ValueError, match="roll"):
        orientation_item(math.nan, 0.0)
    assert Plan(mission=[item]).wire(MissionType.MISSION)[0].command == 31010
