"""Exceptions of the ground client. Every message names what was asked and why it failed."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink


class GroundError(Exception):
    """Base class: the vehicle refused, failed or did not answer."""


class VehicleTimeout(GroundError, TimeoutError):
    """No answer, or a condition not reached, within the timeout."""


class LinkLost(VehicleTimeout):
    """Nothing arrived from the vehicle for longer than the client's link timeout."""


class CommandRefused(GroundError):
    """A COMMAND_ACK with a result other than MAV_RESULT_ACCEPTED.

    ``str()`` reads e.g. ``arm refused: MAV_RESULT_DENIED: pre-arm check failed: state not fresh``.
    """

    def __init__(self, what: str, result: int, reason: str | None) -> None:
        self.what = what
        self.result = result
        self.reason = reason
        text = f"{what} refused: {result_name(result)}"
        super().__init__(f"{text}: {reason}" if reason else text)


class TargetRefused(GroundError):
    """The vehicle refused a target this client streamed; ``str()`` is the vehicle's own
    STATUSTEXT, e.g. ``position target refused: position magnitude 1e+09 m exceeds the limit
    10000 m``. It is what a goto or an attitude command fails with, rather than the OFFBOARD
    refusal ("no target stream") that follows from it."""


class ParamError(GroundError):
    """A parameter was unknown, or a PARAM_SET came back with a value other than the one sent."""


def result_name(result: int) -> str:
    """``MAV_RESULT_DENIED`` for 2, or the number for values the dialect does not know."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"
