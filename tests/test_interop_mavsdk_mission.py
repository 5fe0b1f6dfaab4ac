"""Interop: MAVSDK-Python's mission plugins fly missions (bundled ``mavsdk_server``).

- the mission plugin: a MissionPlan (takeoff action, four waypoints, RTL after the mission)
  with ``upload_mission``, ``start_mission`` and ``is_mission_finished``, which MAVSDK reads
  from MISSION_CURRENT's ``mission_state``;
- the raw plugin: the shipped PX4-style ``square.plan`` imported with
  ``import_qgroundcontrol_mission``, uploaded, downloaded back and flown to the end.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import warnings
from pathlib import Path

import pytest
from test_interop_mavsdk import _connect, _first, run_with_mavsdk

from fofro_core import frames

with warnings.catch_warnings():  # "the 'mavsdk' package has been renamed to 'mavsdk-grpc'"
    warnings.simplefilter("ignore", FutureWarning)
    from mavsdk.mission import MissionItem, MissionPlan
    from mavsdk.telemetry import FlightMode

pytestmark = pytest.mark.timeout(180)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "missions"
ORIGIN = (47.397742, 8.545594, 488.0)
STEP_TIMEOUT_S = 30.0
FLIGHT_TIMEOUT_S = 90.0


def _item(north_m: float, east_m: float, alt_m: float, action) -> MissionItem:
    lat, lon, _ = frames.ned_to_geodetic((north_m, east_m, 0.0), ORIGIN)
    return MissionItem(
        lat, lon, alt_m, 4.0, False, math.nan, math.nan, MissionItem.CameraAction.NONE, math.nan,
        math.nan, 1.0, math.nan, math.nan, action,
    )  # fmt: skip


async def _until_finished(drone, plugin, texts: list[str]) -> None:
    async def poll() -> None:
        while not await plugin.is_mission_finished():
            await asyncio.sleep(0.2)

    try:
        await asyncio.wait_for(poll(), FLIGHT_TIMEOUT_S)
    except TimeoutError:
        pytest.fail(f"mission not finished within {FLIGHT_TIMEOUT_S} s; vehicle said: {texts[-5:]}")


async def _fly(grpc_port: int, texts: list[str]) -> dict[str, object]:
    drone, collector = await _connect(grpc_port, texts)
    try:
        await _first(drone.telemetry.position(), lambda p: True, "a position (GLOBAL_POSITION_INT)")
        Action = MissionItem.VehicleAction
        plan = MissionPlan([
            _item(0, 0, 4.0, Action.TAKEOFF), _item(8, 0, 4.0, Action.NONE), _item(8, 8, 4.0, Action.NONE),
            _item(0, 8, 4.0, Action.NONE), _item(0, 0, 4.0, Action.NONE),
        ])  # fmt: skip
        await drone.mission.set_return_to_launch_after_mission(True)
        await asyncio.wait_for(drone.mission.upload_mission(plan), STEP_TIMEOUT_S)
        downloaded = await asyncio.wait_for(drone.mission.download_mission(), STEP_TIMEOUT_S)
        assert len(downloaded.mission_items) == len(plan.mission_items)
        await asyncio.wait_for(drone.action.arm(), STEP_TIMEOUT_S)
        await asyncio.wait_for(drone.mission.start_mission(), STEP_TIMEOUT_S)
        await _first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.MISSION, "MISSION")
        await _until_finished(drone, drone.mission, texts)
        progress = await _first(drone.mission.mission_progress(), lambda p: True, "mission progress")
        assert progress.current == progress.total == len(plan.mission_items)
        await _first(drone.telemetry.armed(), lambda a: not a, "disarmed after RTL", STEP_TIMEOUT_S)

        # The shipped PX4-style plan, through the raw plugin, as QGroundControl users have it.
        imported = await drone.mission_raw.import_qgroundcontrol_mission(str(EXAMPLES / "square.plan"))
        items = imported.mission_items
        assert [i.command for i in items] == [22, 16, 16, 16, 16, 20]
        await asyncio.wait_for(drone.mission_raw.upload_mission(items), STEP_TIMEOUT_S)
        back = await asyncio.wait_for(drone.mission_raw.download_mission(), STEP_TIMEOUT_S)
        assert [(i.command, i.x, i.y, i.z) for i in back] == [(i.command, i.x, i.y, i.z) for i in items]
        await asyncio.wait_for(drone.action.arm(), STEP_TIMEOUT_S)
        await asyncio.wait_for(drone.mission_raw.start_mission(), STEP_TIMEOUT_S)
        await _until_finished(drone, drone.mission_raw, texts)
        await _first(
            drone.telemetry.armed(), lambda a: not a, "disarmed after the plan's RTL", STEP_TIMEOUT_S
        )
        return {"items": len(items)}
    finally:
        collector.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await collector


def test_mavsdk_mission_plugins_fly_to_the_end(sitl_stack, tmp_path):
    _, gcs_port = sitl_stack
    result = run_with_mavsdk(gcs_port, tmp_path, _fly, 170.0)
    assert result == {"items": 6}
