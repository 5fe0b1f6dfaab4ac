"""What-if runs on a flight log: ``fofro log replay FILE --param NAME=VALUE`` (open loop) and
``fofro log replay FILE --closed-loop [--param ...]``.

**Open loop** (:func:`write_what_if`): the FC ran again on the original flight's inputs with
changed parameters (:func:`logs.replay.replay`). The vehicle states it saw are the logged ones,
so only the FC's outputs change: F_a and M_a (N, N·m, body FLU), the rotor speeds (airframe
unit) and the sliding variables S (45) and S' (56). Written: a new MCAP log of the replayed run
and a PNG of original against replayed outputs.

**Closed loop** (:func:`closed_loop`): the logged GCS command stream flies again against the
simulator, with the changed parameters, and the trajectories are compared. The simulator starts
in lockstep at speed ``max`` from the logged initial state (see :func:`sim_start` for the rule);
the FC gets every logged start parameter, overridden, in a parameter file, and writes its own
log, whose per-step records give the new trajectory.

Pacing: each logged GCS datagram is handed to the FC between the same two control steps as in
the original flight. The replayer relays the FC ↔ simulator link (the FC's ``--sim`` points at
the relay), so the new run's vehicle time is the ``time_usec`` of the ODOMETRY relayed, and the
simulator (in lockstep) cannot send the next state before the relay passes the FC's answer on.
When the FC has answered the state of step n − 1, the relay sends it every logged datagram
tagged with step ≤ n (the tag is the step the datagram took effect at), then a PING, and holds
the answer until the FC's PING reply shows that it has read them all; only then can state n
come. Whichever socket the FC serves first, the datagrams take effect at step n, as they did.
(Pacing on telemetry instead, i.e. sending once a LOCAL_POSITION_NED stamp reaches the logged
time, lagged by up to 40 steps at speed ``max`` on a loaded 2-core machine: a listener's
wall-clock latency is multiplied by the speed-up.) The FC's telemetry goes to the replayer's
GCS socket, which collects COMMAND_ACK and STATUSTEXT and sends a GCS HEARTBEAT every
wall-clock second (the GCS-loss failsafe counts wall time too); the logged heartbeats are
replayed as well.
"""

from __future__ import annotations

import bisect
import json
import math
import select
import shutil
import signal
import socket
import sys
import tempfile
import time
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from fofro_fc import airframe as airframe_mod
from fofro_fc.cliutil import EXIT_FAILED, EXIT_OK, CliError, progress_printer
from fofro_fc.frames import enu_to_ned, quat_enu_flu_to_ned_frd
from fofro_fc.quaternion import to_euler321
from fofro_fc.sitl import Stack
from logs.mcap_log import McapLogWriter, read_log
from logs.plot import (
    TIME_LABEL,
    StepTable,
    attitude_angle,
    mode_intervals,
    plot_stride,
    quaternion_error,
    same_hemisphere,
    save_figure,
    shade_modes,
    step_table,
)
from logs.records import Kind, encode_json, unpack_address
from logs.replay import ReplayResult, _parameters

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from logs.mcap_log import FlightLog
    from logs.plot import ModeInterval

M = mavlink
WHATIF_PNG = "whatif_outputs.png"
CLOSED_LOOP_PNG = "closedloop_trajectories.png"
PARAMS_FILE = "params.txt"
AIRFRAME_FILE = "airframe.toml"

# Closed loop -----------------------------------------------------------------------------
HEARTBEAT_PERIOD_S = 1.0  # wall time
PROBE_TIMEOUT_S = 2.0  # wall time for the FC to answer a PING probe
STEP_US = 1000  # control step past the log's last one (paper.DT_S)
WALL_BUDGET_BASE_S = 30.0  # the run may take this long plus WALL_BUDGET_PER_VEHICLE_S per vehicle s
WALL_BUDGET_PER_VEHICLE_S = 3.0
# The sim-start rule (sim_start): "at rest" and "at the origin, level" thresholds.
REST_SPEED_MPS = 1e-3
REST_RATE_RADPS = 1e-3
ORIGIN_TOLERANCE_M = 1e-3
LEVEL_TOLERANCE_RAD = 1e-3
CONTACT_TOLERANCE_M = 0.02
_ACCEPTED = (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS)


def default_out_dir(log: FlightLog, suffix: str) -> Path:
    """Next to the log: ``<log stem>-<suffix>/``."""
    return log.path.with_name(f"{log.path.stem}-{suffix}")


# -- comparison helpers -------------------------------------------------------------------


def aligned(a: StepTable, b: StepTable) -> tuple[StepTable, StepTable]:
    """The rows of both tables at the control steps they share, in step order."""
    _, ia, ib = np.intersect1d(a.step, b.step, assume_unique=False, return_indices=True)
    return a.subset(ia), b.subset(ib)


@dataclass(frozen=True)
class Extreme:
    """The largest absolute difference of a group of signals and when it happened."""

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


def _overlay(
    ax: plt.Axes,
    t: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    names: Sequence[str],
    ylabel: str,
    labels: tuple[str, str],
) -> None:
    """Columns of ``a`` (solid) and ``b`` (dashed, same colour), shape (n, k)."""
    for i, name in enumerate(names):
        ax.plot(
            t, a[:, i], color=f"C{i % 10}", lw=1.1, label=f"{name} {labels[0]}" if len(names) <= 4 else None
        )
        ax.plot(
            t,
            b[:, i],
            color=f"C{i % 10}",
            lw=1.0,
            ls="--",
            label=f"{name} {labels[1]}" if len(names) <= 4 else None,
        )
    if len(names) > 4:  # too many for one legend entry each: say which style is which
        ax.plot([], [], color="k", lw=1.1, label=labels[0])
        ax.plot([], [], color="k", lw=1.0, ls="--", label=labels[1])
    ax.set_ylabel(ylabel)
    ax.legend(loc="upper right", fontsize="x-small", ncol=2)
    ax.grid(True, alpha=0.3)


def _difference(ax: plt.Axes, t: np.ndarray, diff: np.ndarray, names: Sequence[str], ylabel: str) -> None:
    for i, name in enumerate(names):
        ax.plot(t, diff[:, i], color=f"C{i % 10}", lw=1.0, label=name if len(names) <= 6 else None)
    ax.set_ylabel(ylabel)
    if len(names) <= 6:
        ax.legend(loc="upper right", fontsize="x-small", ncol=3)
    ax.grid(True, alpha=0.3)


def _finish_comparison(
    fig: Figure, axes: np.ndarray, title: str, modes: Sequence[ModeInterval], path: Path
) -> Path:
    """Label the bottom row's time axes, title the figure, shade the modes and save it."""
    for ax in axes[-1]:
        ax.set_xlabel(TIME_LABEL)
    fig.suptitle(title)
    shade_modes(fig, modes)
    return save_figure(fig, path, legend_space=True)


def _decimated(*tables: StepTable) -> list[StepTable]:
    stride = plot_stride(len(tables[0]))
    return [t.subset(stride) for t in tables]


# -- open loop ----------------------------------------------------------------------------

_OUTPUT_GROUPS = (  # (title, StepTable accessor, component names, unit)
    ("F_a (FLU)", StepTable.force, ("Fx", "Fy", "Fz"), "N"),
    ("M_a (FLU)", StepTable.torque, ("Mx", "My", "Mz"), "N·m"),
    ("rotor speeds", StepTable.rotor_speeds, tuple(f"Ω{i}" for i in range(1, 13)), "airframe unit"),
    ("S (45)", lambda tb: tb.sliding()[:, :3], ("S1", "S2", "S3"), "rad/s"),
    ("S' (56)", lambda tb: tb.sliding()[:, 3:], ("S'1", "S'2", "S'3"), "m/s"),
)


def output_differences(original: StepTable, replayed: StepTable) -> dict[str, Extreme]:
    """Per output group (F_a, M_a, rotor speeds, S, S'), the largest |replayed − original|."""
    a, b = aligned(original, replayed)
    return {title: Extreme.of(a.t_s, get(b) - get(a)) for title, get, _, _ in _OUTPUT_GROUPS}


def plot_output_comparison(original: StepTable, replayed: StepTable, path: Path, title: str) -> Path:
    """Original against replayed outputs (left) and their difference (right), modes shaded."""
    a, b = aligned(original, replayed)
    modes = mode_intervals(a)
    a, b = _decimated(a, b)
    fig, axes = plt.subplots(len(_OUTPUT_GROUPS), 2, figsize=(14, 13), sharex=True)
    for row, (name, get, names, unit) in zip(axes, _OUTPUT_GROUPS):
        _overlay(row[0], a.t_s, get(a), get(b), names, f"{name} [{unit}]", ("log", "replay"))
        _difference(row[1], a.t_s, get(b) - get(a), names, f"Δ{name} [{unit}]")
    axes[0, 0].set_title("original (solid) and replayed (dashed)")
    axes[0, 1].set_title("replayed − original")
    return _finish_comparison(fig, axes, title, modes, path)


def whatif_metadata(log: FlightLog, overrides: dict[str, float]) -> dict[str, object]:
    """The original metadata with the parameters overridden, and where it came from."""
    meta = dict(log.metadata)
    params = dict(meta.get("parameters") or {})  # type: ignore[call-overload]
    params.update(overrides)
    meta["parameters"] = params
    meta["replay_of"] = str(log.path)
    meta["overrides"] = dict(overrides)
    meta["note"] = "open-loop what-if: the original flight's inputs replayed with changed parameters"
    return meta


def write_replayed_log(log: FlightLog, result: ReplayResult, overrides: dict[str, float], path: Path) -> Path:
    """A new MCAP log: META (:func:`whatif_metadata`) then every replayed record, in order."""
    writer = McapLogWriter(path)
    try:
        writer.write(Kind.META, 0, 0, encode_json(whatif_metadata(log, overrides)))
        for rec in result.replayed:
            writer.write(rec.kind, rec.step, rec.time_us, rec.payload)
    finally:
        writer.close()
    return path


def _overrides_text(overrides: dict[str, float]) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in overrides.items()) or "none"


def write_what_if(
    log: FlightLog, result: ReplayResult, overrides: dict[str, float], out_dir: Path | None = None
) -> None:
    """Write the replayed run's log and the output comparison PNG into ``out_dir`` (default:
    ``<log stem>-whatif/`` next to the log) and print where they are, the first divergence
    and the largest F_a / M_a differences on stdout."""
    out_dir = out_dir or default_out_dir(log, "whatif")
    out_dir.mkdir(parents=True, exist_ok=True)
    new_log = write_replayed_log(log, result, overrides, out_dir / f"{log.path.stem}-whatif.mcap")
    original, replayed = step_table(log.records), step_table(result.replayed)
    print(f"what-if log: {new_log}")
    if len(original) and len(replayed):
        png = plot_output_comparison(
            original, replayed, out_dir / WHATIF_PNG, f"open-loop what-if: {_overrides_text(overrides)}"
        )
        print(f"comparison plot: {png}")
    else:
        print("comparison plot: none (no control-step records to compare)")
    d = result.divergence
    if d is None:
        print(f"no divergence: {result.outputs_compared} outputs identical to the log")
    else:
        print(f"first divergence: step {d.step} (t = {d.time_s:.3f} s): {d.what}")
    diffs = output_differences(original, replayed)
    for name, unit in (("F_a (FLU)", "N"), ("M_a (FLU)", "N·m")):
        e = diffs[name]
        print(f"max |Δ{name.split()[0]}| = {e.max_abs:.6g} {unit} at t = {e.time_s:.3f} s")


# -- closed loop --------------------------------------------------------------------------


@dataclass(frozen=True)
class SimStart:
    """How to start the simulator: ``fofro sim`` options and why."""

    scenario: str | None
    args: tuple[str, ...]
    reason: str


def sim_start(state: Sequence[float], airframe: airframe_mod.Airframe) -> SimStart:
    """The simulator start for a logged first state (X..wz of :data:`STEP_FIELDS`, ENU/FLU).

    - At rest (speed < 1 mm/s, rates < 1 mrad/s) at the origin (< 1 mm), level (the
      identity Q of body FLU in ENU, < 1 mrad): ``--scenario paper``, the paper's initial
      condition (free flight, disturbances (76) on).
    - Otherwise the logged pose with ``--init-ned`` / ``--init-euler``; with the ground plane
      if the vehicle rests on it (at rest, Z within 2 cm of the contact model's resting height
      for that attitude; Z is then set to exactly that height), else ``--no-ground``.

    The sim cannot start with a velocity: a moving first state starts at rest, and the reason
    says so.
    """
    pos, vel, q, rates = state[0:3], state[3:6], tuple(state[6:10]), state[10:13]
    at_rest = math.hypot(*vel) < REST_SPEED_MPS and math.hypot(*rates) < REST_RATE_RADPS
    tilt = float(attitude_angle(np.array([q]))[0])
    if at_rest and math.hypot(*pos) < ORIGIN_TOLERANCE_M and tilt < LEVEL_TOLERANCE_RAD:
        why = "the first logged state is at rest at the origin, level: the paper's initial condition"
        return SimStart("paper", (), why)
    from sim_bridge.contact import ContactModel

    q_ned_frd = quat_enu_flu_to_ned_frd(q)  # type: ignore[arg-type]
    euler = ",".join(f"{math.degrees(a):.9g}" for a in to_euler321(q_ned_frd))
    north, east, down = enu_to_ned((pos[0], pos[1], pos[2]))
    resting = ContactModel.for_airframe(airframe).resting_height_m(q)  # type: ignore[arg-type]
    if at_rest and abs(pos[2] - resting) < CONTACT_TOLERANCE_M:
        args = ("--init-ned", f"{north!r},{east!r},{-resting!r}", "--init-euler", euler)
        return SimStart(None, args, "the first logged state rests on the ground: logged pose, ground on")
    args = ("--init-ned", f"{north!r},{east!r},{down!r}", "--init-euler", euler, "--no-ground")
    why = "the first logged state is off the ground: logged pose, --no-ground"
    if not at_rest:
        why += " (the sim starts at rest: the logged initial velocity and rates are not reproduced)"
    return SimStart(None, args, why)


def _toml(mapping: dict[str, object]) -> str:
    """The airframe mapping as TOML (strings, numbers and arrays of them are JSON-compatible)."""
    return "".join(f"{key} = {json.dumps(value)}\n" for key, value in mapping.items())


def _command_acks(log: FlightLog) -> Counter[tuple[int, int]]:
    """(command, result) of every COMMAND_ACK the original FC sent."""
    out: Counter[tuple[int, int]] = Counter()
    mav = M.MAVLink(None)
    for rec in log.of(Kind.GCS_OUT):
        _, frame = unpack_address(rec.payload)
        if len(frame) > 9 and int.from_bytes(frame[7:10], "little") == M.MAVLINK_MSG_ID_COMMAND_ACK:
            try:
                msg = mav.decode(bytearray(frame))
            except Exception:
                continue
            out[(msg.command, msg.result)] += 1
    return out


def _frames(data: bytes) -> list[tuple[int, bytes]]:
    """(message id, whole frame) of each MAVLink 2 frame in a datagram."""
    out, i = [], 0
    while i + 10 <= len(data) and data[i] == 0xFD:
        length = data[i + 1]
        size = 12 + length + (13 if data[i + 2] & 0x01 else 0)
        out.append((int.from_bytes(data[i + 7 : i + 10], "little"), data[i : i + size]))
        i += size
    return out


def _odometry_time_us(data: bytes) -> int | None:
    """``time_usec`` of the last ODOMETRY frame in a simulator datagram, or None."""
    out = None
    for msg_id, frame in _frames(data):
        if msg_id == M.MAVLINK_MSG_ID_ODOMETRY:
            out = int.from_bytes((frame[10 : 10 + frame[1]] + bytes(8))[:8], "little")
    return out


def _receive(sock: socket.socket) -> tuple[bytes, tuple[str, int]] | None:
    """One datagram from a non-blocking socket, or None if there is none."""
    try:
        return sock.recvfrom(65535)
    except BlockingIOError:
        return None


class CommandReplayer:
    """Relays the FC ↔ simulator link and hands the log's GCS datagrams to the FC between the
    control steps the original handled them between (see the module docstring).

    Args:
        gcs_sock: bound UDP socket the FC sends its telemetry to; the datagrams go out from it.
        sim_sock: bound UDP socket the FC takes for the simulator.
        fc_gcs: the FC's GCS link address.
        sim: the simulator's address.
        datagrams: (vehicle time µs of the state that runs the step a datagram is tagged
            with, datagram), in log order (:func:`due_datagrams`).
        step_times_us: vehicle times of the logged control steps, ascending.
        gcs_system, gcs_component: the logged ground station's MAVLink ids; the replayer's own
            heartbeats and PING probes come from that system, component + 1.
    """

    def __init__(self, gcs_sock: socket.socket, sim_sock: socket.socket, fc_gcs: tuple[str, int],
                 sim: tuple[str, int], datagrams: Sequence[tuple[int, bytes]],
                 step_times_us: Sequence[int], gcs_system: int, gcs_component: int) -> None:  # fmt: skip
        self.gcs_sock, self.sim_sock = gcs_sock, sim_sock
        for sock in (gcs_sock, sim_sock):
            sock.setblocking(False)
        self.fc_gcs, self.sim = fc_gcs, sim
        self.fc_sim: tuple[str, int] | None = None  # where the FC's simulator link sends from
        self.datagrams = datagrams
        self.step_times_us = step_times_us
        self.sent = 0
        self.vehicle_time_us = -1  # of the last state relayed to the FC
        self.acks: Counter[tuple[int, int]] = Counter()
        self.texts: list[str] = []
        self.probe_timeouts = 0
        self._component = (gcs_component + 1) % 256  # never byte-equal to a logged frame
        self._own = M.MAVLink(None, srcSystem=gcs_system, srcComponent=self._component)
        self._decoder = M.MAVLink(None)
        self._ping_seq = 0

    def _heartbeat(self) -> None:
        msg = M.MAVLink_heartbeat_message(
            M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3
        )
        self.gcs_sock.sendto(msg.pack(self._own), self.fc_gcs)

    def _telemetry(self, data: bytes) -> bool:
        """Collect COMMAND_ACK and STATUSTEXT; True if ``data`` answers the current probe."""
        answered = False
        for msg_id, frame in _frames(data):
            if msg_id not in (
                M.MAVLINK_MSG_ID_COMMAND_ACK,
                M.MAVLINK_MSG_ID_STATUSTEXT,
                M.MAVLINK_MSG_ID_PING,
            ):
                continue
            try:
                msg = self._decoder.decode(bytearray(frame))
            except Exception:
                continue
            if msg_id == M.MAVLINK_MSG_ID_STATUSTEXT:
                self.texts.append(msg.text)
            elif msg_id == M.MAVLINK_MSG_ID_PING:
                answered |= msg.seq == self._ping_seq and msg.target_component == self._component
            else:
                self.acks[(msg.command, msg.result)] += 1
        return answered

    def _next_state_us(self) -> int:
        """Vehicle time of the state the simulator sends next (the logged step times)."""
        times = self.step_times_us
        if self.vehicle_time_us < 0:
            return times[0] if times else 0
        i = bisect.bisect_right(times, self.vehicle_time_us)
        return times[i] if i < len(times) else self.vehicle_time_us + STEP_US

    def _deliver_due(self) -> None:
        """Send the datagrams due before the next state, then wait until the FC has read
        them: it answers a PING only after every datagram that preceded it."""
        limit, first = self._next_state_us(), self.sent
        while self.sent < len(self.datagrams) and self.datagrams[self.sent][0] <= limit:
            self.gcs_sock.sendto(self.datagrams[self.sent][1], self.fc_gcs)
            self.sent += 1
        if self.sent == first:
            return
        self._ping_seq = (self._ping_seq + 1) & 0xFFFFFFFF
        self.gcs_sock.sendto(M.MAVLink_ping_message(0, self._ping_seq, 0, 0).pack(self._own), self.fc_gcs)
        deadline = time.monotonic() + PROBE_TIMEOUT_S
        while (left := deadline - time.monotonic()) > 0:
            select.select([self.gcs_sock], [], [], left)
            got = _receive(self.gcs_sock)
            if got is not None and self._telemetry(got[0]):
                return
        self.probe_timeouts += 1

    def _relay(self, data: bytes, addr: tuple[str, int]) -> None:
        if addr != self.sim:  # the FC's answer (or hello): the next state follows it
            self.fc_sim = addr
            self._deliver_due()
            self.sim_sock.sendto(data, self.sim)
            return
        t_us = _odometry_time_us(data)
        if t_us is not None:
            self.vehicle_time_us = max(self.vehicle_time_us, t_us)
        if self.fc_sim is not None:
            self.sim_sock.sendto(data, self.fc_sim)

    def run(self, end_us: int, stack: Stack, wall_budget_s: float) -> str | None:
        """Relay and replay until every datagram is sent and the simulator reached ``end_us``;
        None, or why the run failed."""
        progress = progress_printer(end_us * 1e-6, unit="vehicle s")
        start = time.monotonic()
        next_heartbeat = start
        shown = -1.0
        while self.sent < len(self.datagrams) or self.vehicle_time_us < end_us:
            now = time.monotonic()
            if now - start > wall_budget_s:
                t = max(self.vehicle_time_us, 0) * 1e-6
                return f"timed out after {wall_budget_s:.0f} s wall time at vehicle time {t:.3f} s"
            if now >= next_heartbeat and self.fc_sim is not None:
                self._heartbeat()
                next_heartbeat += HEARTBEAT_PERIOD_S
            failed = stack.failed()
            if failed:
                return "; ".join(failed)
            select.select([self.sim_sock, self.gcs_sock], [], [], 0.05)
            # Non-blocking reads: relaying may have drained a socket select found readable.
            if (got := _receive(self.sim_sock)) is not None:
                self._relay(*got)
            if (got := _receive(self.gcs_sock)) is not None:
                self._telemetry(got[0])
            if progress is not None and self.vehicle_time_us * 1e-6 >= shown + 0.1:
                shown = self.vehicle_time_us * 1e-6
                progress(shown)
        if progress is not None:
            print(file=sys.stderr)
        return None


def _gcs_ids(datagrams: Sequence[tuple[int, bytes]]) -> tuple[int, int]:
    for _, data in datagrams:
        frames = _frames(data)
        if frames:
            frame = frames[0][1]
            return frame[5], frame[6]
    return 255, 190  # MAVProxy-style defaults


@dataclass(frozen=True)
class TrajectoryDifference:
    """Closed loop against the log, at the control steps both have.

    Attributes:
        steps: number of steps compared; t0_s, t1_s: their time span (vehicle s).
        position: ‖P_new − P_log‖ (m, ENU).
        attitude: rotation angle between Q_new and Q_log (rad).
    """

    steps: int
    t0_s: float
    t1_s: float
    position: Extreme
    attitude: Extreme
    identical: bool = False  # every state field (X..wz) equal bit for bit


def compare_trajectories(original: StepTable, new: StepTable) -> TrajectoryDifference:
    a, b = aligned(original, new)
    if len(a) == 0:
        nan = Extreme(float("nan"), float("nan"), float("nan"))
        return TrajectoryDifference(0, float("nan"), float("nan"), nan, nan)
    dp = np.linalg.norm(b.position() - a.position(), axis=1)
    da = attitude_angle(quaternion_error(b.attitude(), a.attitude()))
    same = bool(np.array_equal(a.values[:, -13:], b.values[:, -13:]))
    return TrajectoryDifference(
        len(a), float(a.t_s[0]), float(a.t_s[-1]), Extreme.of(a.t_s, dp), Extreme.of(a.t_s, da), same
    )


def plot_trajectory_comparison(original: StepTable, new: StepTable, path: Path, title: str) -> Path:
    """Position and attitude, log (solid) against closed loop (dashed), and their differences."""
    a, b = aligned(original, new)
    modes = mode_intervals(a)
    dp = np.linalg.norm(b.position() - a.position(), axis=1)
    da = attitude_angle(quaternion_error(b.attitude(), a.attitude()))
    stride = plot_stride(len(a))
    a, b, dp, da = a.subset(stride), b.subset(stride), dp[stride], da[stride]
    t = a.t_s
    fig, axes = plt.subplots(5, 2, figsize=(14, 13), sharex=True)
    labels = ("log", "closed loop")
    qa = same_hemisphere(a.attitude(), a.attitude_ref())
    qb = same_hemisphere(b.attitude(), qa)
    for i, (name, unit) in enumerate((("X east", "m"), ("Y north", "m"), ("Z up", "m"))):
        _overlay(
            axes[i, 0],
            t,
            a.position()[:, i : i + 1],
            b.position()[:, i : i + 1],
            (name.split()[0],),
            f"{name} [{unit}]",
            labels,
        )
    for i in range(4):
        _overlay(axes[i, 1], t, qa[:, i : i + 1], qb[:, i : i + 1], (f"q{i}",), f"q{i} [-]", labels)
    _difference(axes[3, 0], t, dp[:, None], ("|ΔP|",), "|P_new - P_log| [m]")
    _difference(axes[4, 1], t, da[:, None], ("Δθ",), "attitude difference [rad]")
    _difference(axes[4, 0], t, b.position() - a.position(), ("ΔX", "ΔY", "ΔZ"), "P_new - P_log (ENU) [m]")
    axes[0, 0].set_title("position P (ENU)")
    axes[0, 1].set_title("attitude Q (body FLU → ENU)")
    return _finish_comparison(fig, axes, title, modes, path)


def _mode_sequence(log: FlightLog) -> list[str]:
    out = []
    for rec in log.of(Kind.EVENT):
        event = json.loads(rec.payload)
        if event.get("type") == "mode":
            failsafe = f" (failsafe: {event['failsafe']})" if event.get("failsafe") else ""
            out.append(f"{event.get('mode')}{failsafe}")
    return out


def due_datagrams(log: FlightLog) -> list[tuple[int, bytes]]:
    """The logged GCS datagrams, each with the vehicle time (µs) of the state that ran the
    control step it is tagged with (beyond the last STEP record: 1 ms per step)."""
    step_time = {r.step: r.time_us for r in log.of(Kind.STEP)}
    last_step = max(step_time, default=0)
    last_us = step_time.get(last_step, 0)
    return [
        (step_time.get(r.step, last_us + 1000 * (r.step - last_step)), unpack_address(r.payload)[1])
        for r in log.of(Kind.GCS_IN)
    ]


def delivery_lags(original: FlightLog, new: FlightLog) -> list[int]:
    """Per replayed datagram, the step it was consumed at in ``new`` less the logged one."""
    pending: dict[bytes, deque[int]] = {}
    for rec in original.of(Kind.GCS_IN):
        pending.setdefault(unpack_address(rec.payload)[1], deque()).append(rec.step)
    lags = []
    for rec in new.of(Kind.GCS_IN):
        queue = pending.get(unpack_address(rec.payload)[1])
        if queue:
            lags.append(rec.step - queue.popleft())
    return lags


def _fail(text: str) -> int:
    print(f"fofro log replay --closed-loop: {text}", file=sys.stderr)
    return EXIT_FAILED


def closed_loop(log: FlightLog, overrides: dict[str, float], out_dir: Path | None = None) -> int:
    """Fly the log's GCS command stream again against the simulator with ``overrides`` and
    compare the trajectories (see the module docstring). Writes the new FC's log, its
    parameter file and a comparison PNG into ``out_dir`` (default ``<log stem>-closedloop/``
    next to the log), prints the RMS / max position and attitude differences, and returns 0,
    or 1 if the run failed (a part died, it timed out, or the FC refused commands the
    original accepted). Raises CliError for a log with no state or no GCS command stream."""
    original = step_table(log.records)
    if len(original) == 0:
        raise CliError(f"{log.path}: no control-step records: no initial state to start from")
    if not any(r.kind == Kind.GCS_IN for r in log.records):
        source = log.metadata.get("source", "no ground station talked to the FC")
        raise CliError(f"{log.path}: nothing to fly again: the log has no GCS command stream ({source})")
    out_dir = out_dir or default_out_dir(log, "closedloop")
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = log.metadata
    params = _parameters(log, overrides).as_dict()  # the logged start values, overridden
    params_file = out_dir / PARAMS_FILE
    params_file.write_text("".join(f"{name} {value!r}\n" for name, value in params.items()))
    fc_args = ["--params", str(params_file)]
    sim_args: list[str] = []
    airframe = airframe_mod.from_mapping(meta["airframe"], source=f"{log.path} metadata")  # type: ignore[arg-type]
    if airframe.to_dict() != airframe_mod.paper().to_dict():
        af_file = out_dir / AIRFRAME_FILE
        af_file.write_text(_toml(airframe.to_dict()))
        fc_args += ["--airframe", str(af_file)]
        sim_args += ["--airframe", str(af_file)]
    origin = (meta.get("config") or {}).get("origin")  # type: ignore[union-attr]
    if origin:
        fc_args += ["--origin", ",".join(repr(float(v)) for v in origin)]
    start = sim_start(tuple(original.values[0, -13:]), airframe)
    sim_args += start.args

    datagrams = due_datagrams(log)
    end_us = round(original.t_s[-1] * 1e6)
    log_dir = Path(tempfile.mkdtemp(prefix=".fc-log-", dir=out_dir))
    gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sim_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    wall_start = time.monotonic()
    try:
        gcs_sock.bind(("127.0.0.1", 0))
        sim_sock.bind(("127.0.0.1", 0))
        stack = Stack(
            speed="max",
            scenario=start.scenario,
            gcs_outputs=(f"127.0.0.1:{gcs_sock.getsockname()[1]}",),
            log_dir=str(log_dir),
            extra_sim_args=sim_args,
            extra_fc_args=fc_args,
            fc_sim_address=f"127.0.0.1:{sim_sock.getsockname()[1]}",  # the FC talks to the relay
        )
        replayer = CommandReplayer(
            gcs_sock,
            sim_sock,
            ("127.0.0.1", stack.gcs_bind_port),
            ("127.0.0.1", stack.sim_port),
            datagrams,
            sorted(r.time_us for r in log.of(Kind.STEP)),
            *_gcs_ids(datagrams),
        )
        stack.start()
        try:
            budget_s = WALL_BUDGET_BASE_S + WALL_BUDGET_PER_VEHICLE_S * end_us * 1e-6
            failure = replayer.run(end_us, stack, budget_s)
        finally:
            problems = stack.failed()
            codes = stack.stop()
    finally:
        gcs_sock.close()
        sim_sock.close()
    wall_s = time.monotonic() - wall_start
    new_logs = sorted(log_dir.glob("*.mcap"))
    new_path = out_dir / f"{log.path.stem}-closedloop.mcap"
    if new_logs:
        shutil.move(str(new_logs[-1]), new_path)
    shutil.rmtree(log_dir, ignore_errors=True)
    if failure is None and problems:
        failure = "; ".join(problems)
    if failure is None and any(c not in (0, -signal.SIGTERM) for c in codes.values()):
        failure = f"unclean exit of the stack: {codes}"
    if failure is not None:
        return _fail(f"the run failed: {failure}")
    if not new_logs:
        return _fail("the FC wrote no flight log")
    new = read_log(new_path)
    refused = replayer.acks - _command_acks(log)
    refused = Counter({k: n for k, n in refused.items() if k[1] not in _ACCEPTED})
    new_table = step_table(new.records)
    diff = compare_trajectories(original, new_table)
    title = f"closed loop: parameters {_overrides_text(overrides)}"
    png = (
        plot_trajectory_comparison(original, new_table, out_dir / CLOSED_LOOP_PNG, title)
        if diff.steps
        else None
    )

    print(f"closed-loop log: {new_path}")
    print(f"comparison plot: {png or 'none (no common control steps)'}")
    print(f"parameter file: {params_file} (changed: {_overrides_text(overrides)})")
    sim_options = ("--scenario", start.scenario) if start.scenario else start.args
    print(f"sim start: {' '.join(sim_options)} ({start.reason})")
    lags = delivery_lags(log, new)
    on_step = sum(1 for x in lags if x == 0)
    lag_text = f"; {on_step} consumed at the logged step, max lag {max(lags, key=abs)} steps" if lags else ""
    probes = f", {replayer.probe_timeouts} PING probes unanswered" if replayer.probe_timeouts else ""
    print(f"GCS datagrams: {replayer.sent} of {len(datagrams)} sent{lag_text}{probes}")
    print(f"compared {diff.steps} steps, t = {diff.t0_s:.3f} .. {diff.t1_s:.3f} s ({wall_s:.1f} s wall)")
    p, a = diff.position, diff.attitude
    print(f"position difference: RMS {p.rms:.6g} m, max {p.max_abs:.6g} m at t = {p.time_s:.3f} s")
    print(f"attitude difference: RMS {a.rms:.6g} rad, max {a.max_abs:.6g} rad at t = {a.time_s:.3f} s")
    if diff.identical:
        print("the closed loop reproduced every logged state (X..wz) bit for bit")
    modes_log, modes_new = _mode_sequence(log), _mode_sequence(new)
    if modes_log == modes_new:
        print(f"modes: {' → '.join(modes_new) or 'none'} (as in the log)")
    else:
        print(f"modes differ: log {' → '.join(modes_log)}; closed loop {' → '.join(modes_new)}")
    if refused:
        what = ", ".join(f"command {c} result {r} ×{n}" for (c, r), n in refused.items())
        return _fail(f"the FC refused commands the original flight had accepted: {what}")
    return EXIT_OK
