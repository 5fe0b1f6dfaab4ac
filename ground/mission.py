"""The paper's Section VI mission flown over MAVLink: commands (73)-(74) as offboard targets.

Mission time is ``t = vehicle time − t0``, with ``t0`` the vehicle time at which OFFBOARD was
accepted; every target is computed from vehicle time, so the mission is the same at any speed
factor (DESIGN.md, "Time"). The position goes out position-only (the vehicle's prefilter makes
V_d and A_d), ENU → NED; the attitude as a SET_ATTITUDE_TARGET quaternion, Euler 1-2-3 in
ENU/FLU → quaternion → NED/FRD. Tracking errors come from the vehicle's own telemetry: the
state it reports against the targets it reports tracking.
"""

from __future__ import annotations

import bisect
import math
import queue
from collections.abc import Callable, Sequence
from contextlib import suppress
from typing import Any, TypedDict

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.modes import FlightMode
from fofro_core.quaternion import angle_between
from fofro_fc.paper import DURATION_S, euler_command_rad, position_command_enu_m
from ground.client import GroundClient, Telemetry
from ground.errors import GroundError
from ground.targets import AttitudeTarget, PositionTarget, Target

DEFAULT_RATE_HZ = 50.0
TELEMETRY_RATE_HZ = 50.0  # DESIGN.md: states and targets are reported at 50 Hz
READY_TIMEOUT_S = 10.0
SUMMARY_AFTER_S = 10.0  # as `fofro paper`: the second figure leaves out the initial transient
# A target sample this far from its state sample (a lost datagram) is not interpolated across.
_MAX_PAIR_GAP_US = 50_000

Sample = tuple[int, tuple[float, ...]]  # (vehicle time µs, value)
_STATE_TYPES = ("LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "ATTITUDE_QUATERNION", "ATTITUDE_TARGET")


def paper_targets(t_s: float) -> tuple[Target, Target]:
    """The offboard targets of mission time ``t_s`` (s): P_d of (73) and θ_d of (74)."""
    return (
        PositionTarget.from_enu(position_command_enu_m(t_s)),
        AttitudeTarget.from_euler123_enu(*euler_command_rad(t_s)),
    )


def _lerp(a: tuple[float, ...], b: tuple[float, ...], w: float) -> tuple[float, ...]:
    return tuple(x + w * (y - x) for x, y in zip(a, b))


def _nlerp(a: tuple[float, ...], b: tuple[float, ...], w: float) -> tuple[float, ...]:
    if sum(x * y for x, y in zip(a, b)) < 0.0:
        b = tuple(-y for y in b)  # Q and -Q are one attitude: take the short way
    q = _lerp(a, b, w)
    n = math.sqrt(sum(x * x for x in q))
    return tuple(x / n for x in q)


def _attitude_error_rad(q: tuple[float, ...], q_target: tuple[float, ...]) -> float:
    """:func:`angle_between` of two attitude samples (scalar-first quaternions)."""
    (w, x, y, z), (tw, tx, ty, tz) = q, q_target
    return angle_between((w, x, y, z), (tw, tx, ty, tz))


def value_at(
    samples: Sequence[Sample],
    t_us: int,
    interpolate: Callable[[tuple[float, ...], tuple[float, ...], float], tuple[float, ...]],
) -> tuple[float, ...] | None:
    """The value of time-sorted ``samples`` at ``t_us``: exact if stamped so, else interpolated
    between its neighbours when they are at most 50 ms apart, else None."""
    i = bisect.bisect_left(samples, t_us, key=lambda s: s[0])
    if i < len(samples) and samples[i][0] == t_us:
        return samples[i][1]
    if i == 0 or i == len(samples):
        return None
    (t0, v0), (t1, v1) = samples[i - 1], samples[i]
    if t1 - t0 > _MAX_PAIR_GAP_US:
        return None
    return interpolate(v0, v1, (t_us - t0) / (t1 - t0))


def tracking_errors(
    states: Sequence[Sample],
    targets: Sequence[Sample],
    error: Callable[[tuple[float, ...], tuple[float, ...]], float],
    interpolate: Callable[[tuple[float, ...], tuple[float, ...], float], tuple[float, ...]],
) -> list[tuple[int, float]]:
    """``(t_us, error(state, target at t_us))`` for each state sample that has a target."""
    ordered = sorted(targets, key=lambda s: s[0])
    out = []
    for t_us, state in sorted(states, key=lambda s: s[0]):
        target = value_at(ordered, t_us, interpolate)
        if target is not None:
            out.append((t_us, error(state, target)))
    return out


ErrorStats = dict[str, float | int | None]  # keys as error_stats() names them


class MissionSummary(TypedDict):
    """What :func:`fly_paper_mission` returns (and ``fofro sitl --out`` writes as JSON)."""

    mission: str
    duration_s: float
    rate_hz: float
    vehicle_time_start_s: float
    position_error_m: ErrorStats
    attitude_error_rad: ErrorStats
    disarmed: bool


def error_stats(errors: Sequence[tuple[float, float]], after_s: float = SUMMARY_AFTER_S) -> ErrorStats:
    """RMS and max of ``(t_s, error)`` pairs over all and over ``t ≥ after_s`` (keys as in
    ``fofro paper``'s summary.json); None where there are no samples."""

    def rms_max(values: list[float]) -> tuple[float | None, float | None]:
        if not values:
            return None, None
        return math.sqrt(sum(v * v for v in values) / len(values)), max(values)

    rms, peak = rms_max([e for _, e in errors])
    rms_late, peak_late = rms_max([e for t, e in errors if t >= after_s])
    return {
        "rms": rms,
        "max": peak,
        f"rms_after_{after_s:g}s": rms_late,
        f"max_after_{after_s:g}s": peak_late,
        "samples": len(errors),
    }


def _drain(inbox: queue.SimpleQueue[Any], t0_us: int) -> dict[str, list[Sample]]:
    """The mission's state and target samples, by message type, from ``t0_us`` on."""
    fields = {
        "LOCAL_POSITION_NED": lambda m: (m.x, m.y, m.z),
        "POSITION_TARGET_LOCAL_NED": lambda m: (m.x, m.y, m.z),
        "ATTITUDE_QUATERNION": lambda m: (m.q1, m.q2, m.q3, m.q4),
        "ATTITUDE_TARGET": lambda m: tuple(m.q),
    }
    out: dict[str, list[Sample]] = {name: [] for name in fields}
    while not inbox.empty():
        msg = inbox.get_nowait()
        t_us = msg.time_boot_ms * 1000
        if t_us >= t0_us:
            out[msg.get_type()].append((t_us, fields[msg.get_type()](msg)))
    return out


def fly_paper_mission(
    client: GroundClient,
    *,
    duration_s: float = DURATION_S,
    rate_hz: float = DEFAULT_RATE_HZ,
    disarm: bool = False,
    progress: Callable[[float], None] | None = None,
) -> MissionSummary:
    """Fly Section VI from HOLD at the origin and return the tracking summary.

    Arms if disarmed, streams the targets at ``rate_hz`` (vehicle time), switches to OFFBOARD,
    flies ``duration_s`` of mission time, then switches to HOLD (and force-disarms if
    ``disarm``: the paper scenario has no ground, so the vehicle is always airborne).
    ``progress(t)`` is called with mission time about twice a second. Raises
    :class:`~ground.errors.GroundError` if the vehicle refuses or leaves OFFBOARD.
    """
    t0_us: int | None = None

    def source(vehicle_time_s: float) -> tuple[Target, Target]:
        return paper_targets(0.0 if t0_us is None else max(0.0, vehicle_time_s - t0_us / 1e6))

    # A vehicle that has just started may have no state yet, and would refuse to arm.
    client.wait_until(
        lambda tel: tel.position_ned_m is not None,
        timeout_s=READY_TIMEOUT_S,
        wall_timeout_s=READY_TIMEOUT_S,
        what="vehicle state (LOCAL_POSITION_NED)",
    )
    if not client.telemetry().armed:
        client.arm()
    faster_clock = rate_hz > TELEMETRY_RATE_HZ
    if faster_clock:
        # The stream sees vehicle time advance only as fast as time-stamped telemetry comes.
        client.set_message_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate_hz)
    try:
        with client.subscribe(*_STATE_TYPES) as inbox:
            client.start_stream(rate_hz, source)
            client.set_mode(FlightMode.OFFBOARD)
            t0_us = round((client.vehicle_time_s or 0.0) * 1e6)
            _fly(client, t0_us / 1e6, duration_s, progress)
            client.set_mode(FlightMode.HOLD)  # while still streaming: no stream-loss failsafe
        client.stop_stream()
        if disarm:
            client.disarm(force=True)
    finally:
        client.stop_stream()
        if faster_clock:
            # Best effort: a failure here must not mask how the mission itself ended.
            with suppress(GroundError):
                client.set_message_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, TELEMETRY_RATE_HZ)

    samples = _drain(inbox, t0_us)
    position = tracking_errors(
        samples["LOCAL_POSITION_NED"], samples["POSITION_TARGET_LOCAL_NED"], math.dist, _lerp
    )
    attitude = tracking_errors(
        samples["ATTITUDE_QUATERNION"], samples["ATTITUDE_TARGET"], _attitude_error_rad, _nlerp
    )
    if not position or not attitude:
        raise GroundError(
            "no tracking samples: the vehicle sent no state/target telemetry during the mission"
        )

    def in_mission_s(errors: list[tuple[int, float]]) -> list[tuple[float, float]]:
        return [((t - t0_us) / 1e6, e) for t, e in errors]

    return {
        "mission": "paper",
        "duration_s": duration_s,
        "rate_hz": rate_hz,
        "vehicle_time_start_s": t0_us / 1e6,
        "position_error_m": error_stats(in_mission_s(position)),
        "attitude_error_rad": error_stats(in_mission_s(attitude)),
        "disarmed": disarm,
    }


def _fly(
    client: GroundClient, t0_s: float, duration_s: float, progress: Callable[[float], None] | None
) -> None:
    """Wait out the mission in vehicle time, failing fast if the vehicle leaves OFFBOARD."""
    seen_offboard = False
    mission_t = 0.0
    while mission_t < duration_s:
        until = min(duration_s, mission_t + 0.5)

        def done(tel: Telemetry, until: float = until, seen: bool = seen_offboard) -> bool:
            reached = (tel.vehicle_time_s or 0.0) - t0_s >= until
            return reached or (seen and tel.mode is not FlightMode.OFFBOARD)

        tel = client.wait_until(done, timeout_s=1.0, what=f"mission time {until:g} s")
        mission_t = (tel.vehicle_time_s or 0.0) - t0_s
        # Right after the switch a heartbeat may still show HOLD: count only from OFFBOARD on.
        if tel.mode is FlightMode.OFFBOARD:
            seen_offboard = True
        elif seen_offboard:
            reason = "; ".join(s.text for s in client.statustexts()[-3:])
            raise GroundError(
                f"vehicle left OFFBOARD at mission time {mission_t:.2f} s"
                + (f" ({reason})" if reason else "")
            )
        if progress is not None:
            progress(min(mission_t, duration_s))
