"""The FOFRO ground side: a synchronous MAVLink client library, the paper mission, ``fofro gcs``.

>>> from ground import GroundClient, FlightMode
>>> with GroundClient.connect("udpin:127.0.0.1:14550") as vehicle:   # doctest: +SKIP
...     vehicle.arm()
...     vehicle.goto_ned(0.0, 0.0, -5.0)   # NED metres: 5 m up
"""

from fofro_fc.modes import FlightMode
from ground.client import DEFAULT_CONNECT, GroundClient, StatusText, Telemetry
from ground.errors import CommandRefused, GroundError, LinkLost, ParamError, VehicleTimeout
from ground.targets import AttitudeTarget, PositionTarget

__all__ = [
    "DEFAULT_CONNECT",
    "AttitudeTarget",
    "CommandRefused",
    "FlightMode",
    "GroundClient",
    "GroundError",
    "LinkLost",
    "ParamError",
    "PositionTarget",
    "StatusText",
    "Telemetry",
    "VehicleTimeout",
]
