"""What-if comparisons: a run of the FC with changed parameters against the log it came from.

Two runs are compared, both driven by ``fofro log replay FILE --param NAME=VALUE``:

- **open loop**: the FC ran again on the original flight's inputs (:func:`logs.replay.replay`).
  The states it saw are the logged ones, so only its outputs change: F_a and M_a (N, N·m,
  body FLU), the rotor speeds (airframe unit) and the sliding variables S (45) and S' (56)
  (:func:`output_differences`). The replayed run is itself a log (:func:`write_replayed_log`).
- **closed loop**: the logged GCS command stream flew again against the simulator
  (:mod:`fofro.closed_loop`), so the trajectory changes: position (m, ENU) and attitude (rad)
  (:func:`compare_trajectories`), plus what the command stream did in both runs (its timing,
  the modes, the commands refused).

Everything here is computation on logs and step tables; the figures are in
:mod:`logs.whatif_plot`, the processes in :mod:`fofro.closed_loop`.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from fofro_core.constants import DT_US  # one control step, for datagrams past the last STEP record
from fofro_fc.recording import Kind, encode_json, unpack_address
from logs.export import mavlink_frames
from logs.info import mode_timeline, start_parameters
from logs.mcap_log import FlightLog, McapLogWriter
from logs.plot import StepTable, attitude_angle, quaternion_error
from logs.replay import Output, ReplayResult
from logs.signing_log import unsigned_commands

ACCEPTED_RESULTS = (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS)


def default_out_dir(log: FlightLog, suffix: str) -> Path:
    """Next to the log: ``<log stem>-<suffix>/``."""
    return log.path.with_name(f"{log.path.stem}-{suffix}")


def overrides_text(overrides: Mapping[str, float]) -> str:
    """``NAME=VALUE, ...``, or "none"."""
    return ", ".join(f"{k}={v:g}" for k, v in overrides.items()) or "none"


def aligned(a: StepTable, b: StepTable) -> tuple[StepTable, StepTable]:
    """The rows of both tables at the control steps they share, in step order."""
    _, ia, ib = np.intersect1d(a.step, b.step, assume_unique=False, return_indices=True)
    return a.subset(ia), b.subset(ib)


@dataclass(frozen=True)
class Extreme:
    """The largest absolute difference of a group of signals, when it happened, and the RMS
    of its norm over the steps compared."""

    max_abs: float
    time_s: float
    rms: float

    @classmethod
    def of(cls, t: np.ndarray, diff: np.ndarray) -> Extreme:
        """``diff`` of shape (n,) or (n, k): max over components of |diff|, RMS of its norm."""
        d = np.abs(diff if diff.ndim == 2 else diff[:, None])
        if d.size == 0 or np.all(np.isnan(d)):
            return cls(float("nan"), float("nan"), float("nan"))
        per_step = np.nanmax(d, axis=1)
        i = int(np.nanargmax(per_step))
        norm = np.sqrt(np.nansum(d**2, axis=1))
        return cls(float(per_step[i]), float(t[i]), float(np.sqrt(np.mean(norm**2))))


# -- open loop ----------------------------------------------------------------------------


@dataclass(frozen=True)
class OutputGroup:
    """A group of FC outputs compared together: its title, how to read it from a step table
    (shape (n, len(components))), its component names and unit."""

    title: str
    get: Callable[[StepTable], np.ndarray]
    components: tuple[str, ...]
    unit: str


OUTPUT_GROUPS = (
    OutputGroup("F_a (FLU)", StepTable.force, ("Fx", "Fy", "Fz"), "N"),
    OutputGroup("M_a (FLU)", StepTable.torque, ("Mx", "My", "Mz"), "N·m"),
    OutputGroup(
        "rotor speeds", StepTable.rotor_speeds, tuple(f"Ω{i}" for i in range(1, 13)), "airframe unit"
    ),
    OutputGroup("S (45)", lambda tb: tb.sliding()[:, :3], ("S1", "S2", "S3"), "rad/s"),
    OutputGroup("S' (56)", lambda tb: tb.sliding()[:, 3:], ("S'1", "S'2", "S'3"), "m/s"),
)


def output_differences(original: StepTable, replayed: StepTable) -> dict[str, Extreme]:
    """Per output group (:data:`OUTPUT_GROUPS`, by title), the largest |replayed − original|."""
    a, b = aligned(original, replayed)
    return {g.title: Extreme.of(a.t_s, g.get(b) - g.get(a)) for g in OUTPUT_GROUPS}


def whatif_metadata(log: FlightLog, overrides: Mapping[str, float]) -> dict[str, object]:
    """The original metadata with the parameters overridden, and where it came from."""
    meta = dict(log.metadata)
    meta["parameters"] = start_parameters(log) | dict(overrides)
    meta["replay_of"] = str(log.path)
    meta["overrides"] = dict(overrides)
    meta["note"] = "open-loop what-if: the original flight's inputs replayed with changed parameters"
    return meta


def write_replayed_log(
    log: FlightLog, replayed: list[Output], overrides: Mapping[str, float], path: Path
) -> Path:
    """A new MCAP log: META (:func:`whatif_metadata`) then every replayed record, in order."""
    writer = McapLogWriter(path)
    try:
        writer.write(Kind.META, 0, 0, encode_json(whatif_metadata(log, overrides)))
        for rec in replayed:
            writer.write(rec.kind, rec.step, rec.time_us, rec.payload)
    finally:
        writer.close()
    return path


def open_loop_summary(result: ReplayResult, original: StepTable, replayed: StepTable) -> list[str]:
    """The first divergence and the largest F_a / M_a differences, as lines of text."""
    d = result.divergence
    if d is None:
        lines = [f"no divergence: {result.outputs_compared} outputs identical to the log"]
    else:
        lines = [f"first divergence: step {d.step} (t = {d.time_s:.3f} s): {d.what}"]
    diffs = output_differences(original, replayed)
    for name, unit in (("F_a (FLU)", "N"), ("M_a (FLU)", "N·m")):
        e = diffs[name]
        lines.append(f"max |Δ{name.split()[0]}| = {e.max_abs:.6g} {unit} at t = {e.time_s:.3f} s")
    return lines


# -- closed loop --------------------------------------------------------------------------


@dataclass(frozen=True)
class TrajectoryDifference:
    """Closed loop against the log, at the control steps both have.

    Attributes:
        steps: number of steps compared; t0_s, t1_s: their time span (vehicle s).
        position: ‖P_new − P_log‖ (m, ENU).
        attitude: rotation angle between Q_new and Q_log (rad).
        identical: every state field (X..wz) equal bit for bit.
    """

    steps: int
    t0_s: float
    t1_s: float
    position: Extreme
    attitude: Extreme
    identical: bool = False


def position_difference(original: StepTable, new: StepTable) -> np.ndarray:
    """‖P_new − P_log‖ per row of two aligned tables (m, ENU), shape (n,)."""
    return np.linalg.norm(new.position() - original.position(), axis=1)


def attitude_difference(original: StepTable, new: StepTable) -> np.ndarray:
    """Rotation angle between Q_new and Q_log per row of two aligned tables (rad), shape (n,)."""
    return attitude_angle(quaternion_error(new.attitude(), original.attitude()))


def compare_trajectories(original: StepTable, new: StepTable) -> TrajectoryDifference:
    a, b = aligned(original, new)
    if len(a) == 0:
        nan = Extreme(float("nan"), float("nan"), float("nan"))
        return TrajectoryDifference(0, float("nan"), float("nan"), nan, nan)
    same = bool(np.array_equal(a.state(), b.state()))
    return TrajectoryDifference(
        len(a), float(a.t_s[0]), float(a.t_s[-1]),
        Extreme.of(a.t_s, position_difference(a, b)), Extreme.of(a.t_s, attitude_difference(a, b)), same,
    )  # fmt: skip


def mode_sequence(log: FlightLog) -> list[str]:
    """The flight modes in log order, with the failsafe that caused a change."""
    return [m.mode + (f" (failsafe: {m.failsafe})" if m.failsafe else "") for m in mode_timeline(log)]


def command_acks(log: FlightLog) -> Counter[tuple[int, int]]:
    """(command, result) of every COMMAND_ACK the logged FC sent."""
    return Counter(
        (f.message.command, f.message.result)
        for f in mavlink_frames(log, (Kind.GCS_OUT,))
        if isinstance(f.message, mavlink.MAVLink_command_ack_message)
    )


def refused_commands(log: FlightLog, acks: Counter[tuple[int, int]]) -> Counter[tuple[int, int]]:
    """(command, result) answers of a new run, beyond those the logged FC gave, that refused
    the command."""
    extra = acks - command_acks(log)
    return Counter({key: n for key, n in extra.items() if key[1] not in ACCEPTED_RESULTS})


def due_datagrams(log: FlightLog) -> list[tuple[int, bytes]]:
    """The logged GCS datagrams, each with the vehicle time (µs) of the state that ran the
    control step it is tagged with (beyond the last step: one step period per step).
    From a signed flight, as the new FC (which signs nothing) must get them to act alike
    (:func:`logs.signing_log.unsigned_commands`)."""
    step_time = log.step_times()
    last_step = max(step_time, default=0)
    last_us = step_time.get(last_step, 0)
    return [
        (step_time.get(r.step, last_us + DT_US * (r.step - last_step)), datagram)
        for r, datagram in unsigned_commands(log)
        if datagram
    ]


def delivery_lags(original: FlightLog, new: FlightLog) -> list[int]:
    """Per replayed datagram, the step it was consumed at in ``new`` less the logged one."""
    pending: dict[bytes, deque[int]] = {}
    for rec, datagram in unsigned_commands(original):
        pending.setdefault(datagram, deque()).append(rec.step)
    lags = []
    for rec in new.of(Kind.GCS_IN):
        queue = pending.get(unpack_address(rec.payload)[1])
        if queue:
            lags.append(rec.step - queue.popleft())
    return lags
