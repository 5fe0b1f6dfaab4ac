"""The FOFRO ground side: a synchronous MAVLink client library, the paper mission, ``fofro gcs``.

>>> from ground import GroundClient, FlightMode
>>> with GroundClient.connect("udpin:127.0.0.1:14550") as vehicle:   # doctest: +SKIP
...     vehicle.arm()
...     vehicle.goto_ned(0.0, 0.0, -5.0)   # NED metres: 5 m up

Missions: ``vehicle.upload_mission("square.plan")``, ``vehicle.start_mission()``,
``vehicle.wait_mission_finished(120)``; plans in code with :class:`PlanItem` and
:func:`orientation_item` (see docs/missions.md).
"""

from fofro_core.modes import FlightMode
from ground.client import DEFAULT_CONNECT, GroundClient, StatusText, Telemetry
from ground.errors import CommandRefused, GroundError, LinkLost, ParamError, TargetRefused, VehicleTimeout
from ground.mission_client import MissionRefused, Reached
from ground.mission_plan import Plan, PlanFileError, PlanItem, load_plan, orientation_item, save_plan
from ground.targets import AttitudeTarget, PositionTarget

__all__ = [
    "DEFAULT_CONNECT",
    "AttitudeTarget",
    "CommandRefused",
    "FlightMode",
    "GroundClient",
    "GroundError",
    "LinkLost",
    "MissionRefused",
    "ParamError",
    "Plan",
    "PlanFileError",
    "PlanItem",
    "PositionTarget",
    "Reached",
    "StatusText",
    "TargetRefused",
    "Telemetry",
    "VehicleTimeout",
    "load_plan",
    "orientation_item",
    "save_plan",
]
