"""Closed-loop what-if: ``fofro log replay FILE --closed-loop [--param NAME=VALUE ...]``.

The logged GCS command stream flies again against the simulator, with the changed parameters,
and the trajectories are compared (:mod:`logs.whatif`, :mod:`logs.whatif_plot`). The simulator
starts in lockstep at speed ``max`` from the logged initial state (see :func:`sim_start` for
the rule); the FC gets every logged start parameter, overridden, in a parameter file, and
writes its own log, whose per-step records give the new trajectory.

The new run's GCS commands and states are paced by :class:`fofro.command_relay.CommandReplayer`,
which relays the FC ↔ simulator link: each logged GCS datagram takes effect at the control step
it did in the original flight.
"""

from __future__ import annotations

import json
import math
import shutil
import signal
import socket
import tempfile
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fofro.command_relay import CommandReplayer, gcs_ids
from fofro.stack import Stack
from fofro_core import airframe as airframe_mod
from fofro_core.cliutil import CliError, output_directory
from fofro_core.constants import LOCALHOST
from fofro_core.frames import enu_to_ned, quat_enu_flu_to_ned_frd
from fofro_core.quaternion import to_euler321
from fofro_core.state import attitude, body_rates_flu_radps, position_enu_m, velocity_enu_mps
from fofro_fc.recording import Kind
from logs.mcap_log import FlightLog, read_log
from logs.plot import attitude_angle, step_table
from logs.replay import logged_parameters
from logs.whatif import (
    TrajectoryDifference,
    compare_trajectories,
    default_out_dir,
    delivery_lags,
    due_datagrams,
    mode_sequence,
    overrides_text,
    refused_commands,
)
from logs.whatif_plot import CLOSED_LOOP_PNG, plot_trajectory_comparison

PARAMS_FILE = "params.txt"
AIRFRAME_FILE = "airframe.toml"

WALL_BUDGET_BASE_S = 30.0  # the run may take this long plus WALL_BUDGET_PER_VEHICLE_S per vehicle s
WALL_BUDGET_PER_VEHICLE_S = 3.0
# The sim-start rule (sim_start): "at rest" and "at the origin, level" thresholds.
REST_SPEED_MPS = 1e-3
REST_RATE_RADPS = 1e-3
ORIGIN_TOLERANCE_M = 1e-3
LEVEL_TOLERANCE_RAD = 1e-3
CONTACT_TOLERANCE_M = 0.02


class ClosedLoopError(Exception):
    """The closed-loop run failed (a part died, it timed out, no log): exit code 1."""


# -- the simulator's start ----------------------------------------------------------------


@dataclass(frozen=True)
class SimStart:
    """How to start the simulator: ``fofro sim`` options and why."""

    scenario: str | None
    args: tuple[str, ...]
    reason: str

    def options(self) -> tuple[str, ...]:
        return ("--scenario", self.scenario) if self.scenario else self.args


def sim_start(state: Sequence[float], airframe: airframe_mod.Airframe) -> SimStart:
    """The simulator start for a logged first state (X..wz of the STEP record, ENU/FLU).

    - At rest (speed < 1 mm/s, rates < 1 mrad/s) at the origin (< 1 mm), level (the
      identity Q of body FLU in ENU, < 1 mrad): ``--scenario paper``, the paper's initial
      condition (free flight, disturbances (76) on).
    - Otherwise the logged pose with ``--init-ned`` / ``--init-euler``; with the ground plane
      if the vehicle rests on it (at rest, Z within 2 cm of the contact model's resting height
      for that attitude; Z is then set to exactly that height), else ``--no-ground``.

    The sim cannot start with a velocity: a moving first state starts at rest, and the reason
    says so.
    """
    (x, y, z), (vx, vy, vz) = position_enu_m(state), velocity_enu_mps(state)
    q, (wx, wy, wz) = attitude(state), body_rates_flu_radps(state)
    at_rest = math.hypot(vx, vy, vz) < REST_SPEED_MPS and math.hypot(wx, wy, wz) < REST_RATE_RADPS
    tilt = float(attitude_angle(np.array([q]))[0])
    if at_rest and math.hypot(x, y, z) < ORIGIN_TOLERANCE_M and tilt < LEVEL_TOLERANCE_RAD:
        why = "the first logged state is at rest at the origin, level: the paper's initial condition"
        return SimStart("paper", (), why)
    from sim_bridge.contact import ContactModel

    euler = ",".join(f"{math.degrees(a):.9g}" for a in to_euler321(quat_enu_flu_to_ned_frd(q)))
    north, east, down = enu_to_ned((x, y, z))
    resting = ContactModel.for_airframe(airframe).resting_height_m(q)
    args: tuple[str, ...]
    if at_rest and abs(z - resting) < CONTACT_TOLERANCE_M:
        args = ("--init-ned", f"{north!r},{east!r},{-resting!r}", "--init-euler", euler)
        return SimStart(None, args, "the first logged state rests on the ground: logged pose, ground on")
    args = ("--init-ned", f"{north!r},{east!r},{down!r}", "--init-euler", euler, "--no-ground")
    why = "the first logged state is off the ground: logged pose, --no-ground"
    if not at_rest:
        why += " (the sim starts at rest: the logged initial velocity and rates are not reproduced)"
    return SimStart(None, args, why)


def _toml(mapping: Mapping[str, object]) -> str:
    """The airframe mapping as TOML (strings, numbers and arrays of them are JSON-compatible)."""
    return "".join(f"{key} = {json.dumps(value)}\n" for key, value in mapping.items())


# -- the run ------------------------------------------------------------------------------


@dataclass(frozen=True)
class ClosedLoopResult:
    """What a closed-loop run wrote and how it compares with the log."""

    new_log: Path
    plot: Path | None  # None when the runs share no control step
    params_file: Path
    overrides: Mapping[str, float]
    start: SimStart
    datagrams_sent: int
    datagrams_total: int
    probe_timeouts: int
    lags: list[int]  # per replayed datagram: consumed step − logged step
    wall_s: float
    difference: TrajectoryDifference
    modes_log: list[str]
    modes_new: list[str]
    refused: Counter[tuple[int, int]]  # (command, result) refused that the original accepted

    def summary(self) -> list[str]:
        """The report ``fofro log replay --closed-loop`` prints, as lines."""
        lags = self.lags
        on_step = sum(1 for x in lags if x == 0)
        lag_text = (
            f"; {on_step} consumed at the logged step, max lag {max(lags, key=abs)} steps" if lags else ""
        )
        probes = f", {self.probe_timeouts} PING probes unanswered" if self.probe_timeouts else ""
        diff, p, a = self.difference, self.difference.position, self.difference.attitude
        lines = [
            f"closed-loop log: {self.new_log}",
            f"comparison plot: {self.plot or 'none (no common control steps)'}",
            f"parameter file: {self.params_file} (changed: {overrides_text(self.overrides)})",
            f"sim start: {' '.join(self.start.options())} ({self.start.reason})",
            f"GCS datagrams: {self.datagrams_sent} of {self.datagrams_total} sent{lag_text}{probes}",
            f"compared {diff.steps} steps, t = {diff.t0_s:.3f} .. {diff.t1_s:.3f} s "
            f"({self.wall_s:.1f} s wall)",
            f"position difference: RMS {p.rms:.6g} m, max {p.max_abs:.6g} m at t = {p.time_s:.3f} s",
            f"attitude difference: RMS {a.rms:.6g} rad, max {a.max_abs:.6g} rad at t = {a.time_s:.3f} s",
        ]
        if diff.identical:
            lines.append("the closed loop reproduced every logged state (X..wz) bit for bit")
        if self.modes_log == self.modes_new:
            lines.append(f"modes: {' → '.join(self.modes_new) or 'none'} (as in the log)")
        else:
            lines.append(
                f"modes differ: log {' → '.join(self.modes_log)}; closed loop {' → '.join(self.modes_new)}"
            )
        return lines

    def refused_text(self) -> str | None:
        """Why the run failed its purpose, if the FC refused commands the original accepted."""
        if not self.refused:
            return None
        what = ", ".join(f"command {c} result {r} ×{n}" for (c, r), n in self.refused.items())
        return f"the FC refused commands the original flight had accepted: {what}"


@dataclass(frozen=True)
class _Setup:
    fc_args: list[str]
    sim_args: list[str]
    params_file: Path
    start: SimStart


def _setup(
    log: FlightLog, overrides: Mapping[str, float], out_dir: Path, first_state: Sequence[float]
) -> _Setup:
    """Write the parameter (and, for another airframe, the airframe) file; the FC and sim options."""
    meta = log.metadata
    params_file = out_dir / PARAMS_FILE
    params = logged_parameters(log, overrides).as_dict()  # the logged start values, overridden
    params_file.write_text("".join(f"{name} {value!r}\n" for name, value in params.items()))
    fc_args, sim_args = ["--params", str(params_file)], []
    logged_airframe = meta.get("airframe")
    if not isinstance(logged_airframe, dict):
        raise CliError(f"{log.path}: the log's metadata has no airframe")
    airframe = airframe_mod.from_mapping(logged_airframe, source=f"{log.path} metadata")
    if airframe.to_dict() != airframe_mod.paper().to_dict():
        af_file = out_dir / AIRFRAME_FILE
        af_file.write_text(_toml(airframe.to_dict()))
        fc_args += ["--airframe", str(af_file)]
        sim_args += ["--airframe", str(af_file)]
    config = meta.get("config")
    origin = config.get("origin") if isinstance(config, dict) else None
    if origin:
        fc_args += ["--origin", ",".join(repr(float(v)) for v in origin)]
    start = sim_start(first_state, airframe)
    return _Setup(fc_args, sim_args + list(start.args), params_file, start)


def closed_loop(
    log: FlightLog, overrides: Mapping[str, float], out_dir: Path | None = None
) -> ClosedLoopResult:
    """Fly the log's GCS command stream again against the simulator with ``overrides`` and
    compare the trajectories (see the module docstring). Writes the new FC's log, its
    parameter file and a comparison PNG into ``out_dir`` (default ``<log stem>-closedloop/``
    next to the log).

    Raises CliError for a log with no state or no GCS command stream, or an ``out_dir`` that
    cannot be a directory; ClosedLoopError if the run failed (a part died, it timed out, the FC
    wrote no log).
    """
    original = step_table(log.records)
    if len(original) == 0:
        raise CliError(f"{log.path}: no control-step records: no initial state to start from")
    if not any(r.kind == Kind.GCS_IN for r in log.records):
        source = log.metadata.get("source", "no ground station talked to the FC")
        raise CliError(f"{log.path}: nothing to fly again: the log has no GCS command stream ({source})")
    out_dir = output_directory(out_dir or default_out_dir(log, "closedloop"))
    setup = _setup(log, overrides, out_dir, tuple(original.state()[0]))
    datagrams = due_datagrams(log)
    end_us = round(original.t_s[-1] * 1e6)
    log_dir = Path(tempfile.mkdtemp(prefix=".fc-log-", dir=out_dir))
    gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sim_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    wall_start = time.monotonic()
    try:
        gcs_sock.bind((LOCALHOST, 0))
        sim_sock.bind((LOCALHOST, 0))
        stack = Stack(
            speed="max",
            scenario=setup.start.scenario,
            gcs_outputs=(f"{LOCALHOST}:{gcs_sock.getsockname()[1]}",),
            log_dir=str(log_dir),
            extra_sim_args=setup.sim_args,
            extra_fc_args=setup.fc_args,
            fc_sim_address=f"{LOCALHOST}:{sim_sock.getsockname()[1]}",  # the FC talks to the relay
        )
        replayer = CommandReplayer(
            gcs_sock, sim_sock, (LOCALHOST, stack.gcs_bind_port), (LOCALHOST, stack.sim_port), datagrams,
            sorted(log.step_times().values()), *gcs_ids(datagrams),
        )  # fmt: skip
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
        raise ClosedLoopError(f"the run failed: {failure}")
    if not new_logs:
        raise ClosedLoopError("the FC wrote no flight log")
    new = read_log(new_path)
    new_table = step_table(new.records)
    diff = compare_trajectories(original, new_table)
    title = f"closed loop: parameters {overrides_text(overrides)}"
    png = (
        plot_trajectory_comparison(original, new_table, out_dir / CLOSED_LOOP_PNG, title)
        if diff.steps
        else None
    )
    return ClosedLoopResult(
        new_log=new_path,
        plot=png,
        params_file=setup.params_file,
        overrides=dict(overrides),
        start=setup.start,
        datagrams_sent=replayer.sent,
        datagrams_total=len(datagrams),
        probe_timeouts=replayer.probe_timeouts,
        lags=delivery_lags(log, new),
        wall_s=wall_s,
        difference=diff,
        modes_log=mode_sequence(log),
        modes_new=mode_sequence(new),
        refused=refused_commands(log, replayer.acks),
    )
