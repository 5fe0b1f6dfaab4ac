"""A level hover held over MAVLink, the flight on which issue 10's rotor failures are judged.

From the ground (or wherever the vehicle is), arm, climb in OFFBOARD to ``altitude_m`` ENU above
the local origin at the start's east/north, wait until within :data:`SETTLED_M` of that point,
then hold it for ``duration_s`` of vehicle time, streaming the position target (no attitude:
the vehicle keeps the level attitude it armed in, unless a rotor loss makes it re-orient).
The summary describes the hold phase from the vehicle's own telemetry: the position error
against the hover point, the lowest altitude, and when the error was last above 0.5 m and
0.05 m, in vehicle time; the STATUSTEXTs are listed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypedDict

from fofro_core.modes import FlightMode
from ground.client import GroundClient, Telemetry
from ground.mission import ErrorStats, error_stats

SETTLED_M = 0.02
CLIMB_TIMEOUT_S = 30.0  # vehicle time
READY_TIMEOUT_S = 10.0
ERROR_MARKS_M = (0.5, 0.05)


class HoverSummary(TypedDict):
    """What :func:`fly_hover_mission` returns (and ``fofro sitl --out`` writes as JSON)."""

    mission: str
    altitude_m: float
    duration_s: float
    vehicle_time_start_s: float
    position_error_m: ErrorStats
    lowest_altitude_m: float
    last_error_above_m: dict[str, float | None]
    statustexts: list[str]


def fly_hover_mission(
    client: GroundClient,
    *,
    altitude_m: float = 5.0,
    duration_s: float = 10.0,
    rate_hz: float = 20.0,
    progress: Callable[[float], None] | None = None,
) -> HoverSummary:
    """Climb to and hold the hover point (module docstring); ends in HOLD, still armed.
    Raises :class:`~ground.errors.GroundError` if the vehicle refuses or never settles."""
    start = client.wait_until(
        lambda tel: tel.position_ned_m is not None,
        timeout_s=READY_TIMEOUT_S,
        wall_timeout_s=READY_TIMEOUT_S,
        what="vehicle state (LOCAL_POSITION_NED)",
    ).position_ned_m
    assert start is not None
    goal_ned = (start[0], start[1], -altitude_m)
    if not client.telemetry().armed:
        client.arm()
    client.goto_ned(*goal_ned, tolerance_m=SETTLED_M, timeout_s=CLIMB_TIMEOUT_S, rate_hz=rate_hz)
    t0 = client.vehicle_time_s or 0.0
    errors: list[tuple[float, float]] = []
    lowest = [math.inf]
    last_above: dict[float, float | None] = dict.fromkeys(ERROR_MARKS_M)
    next_progress = [t0]
    last_sample_ms = [-1]

    def watch(tel: Telemetry) -> bool:
        now = client.vehicle_time_s or t0
        sample = tel.get("LOCAL_POSITION_NED")
        if sample is not None and sample.time_boot_ms != last_sample_ms[0]:  # each sample once
            last_sample_ms[0] = sample.time_boot_ms
            t_s = sample.time_boot_ms * 1e-3
            error = math.dist((sample.x, sample.y, sample.z), goal_ned)
            errors.append((t_s - t0, error))
            lowest[0] = min(lowest[0], -sample.z)
            for mark in ERROR_MARKS_M:
                if error > mark:
                    last_above[mark] = t_s
        if progress is not None and now >= next_progress[0]:
            progress(now - t0)
            next_progress[0] = now + 0.5
        return now - t0 >= duration_s

    texts_before = len(client.statustexts())
    client.wait_until(watch, duration_s + 5.0, what="the end of the hover")
    client.set_mode(FlightMode.HOLD)  # while still streaming: no stream-loss failsafe
    client.stop_stream()
    return {
        "mission": "hover",
        "altitude_m": altitude_m,
        "duration_s": duration_s,
        "vehicle_time_start_s": t0,
        "position_error_m": {k: v for k, v in error_stats(errors).items() if "after" not in k},
        "lowest_altitude_m": lowest[0],
        "last_error_above_m": {f"{mark:g}": t for mark, t in last_above.items()},
        "statustexts": [s.text for s in client.statustexts()[texts_before:]],
    }
