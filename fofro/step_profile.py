"""Where the FC's control step spends its time: the bench's per-step breakdown.

The FC of ``fofro fc`` runs in this process on its real UDP sockets, with the onboard logger
process when ``logged``, and this process plays the simulator and the ground station: it sends
the inputs of a flight log (the ODOMETRY states and GCS datagrams of the bench's user's-case
run, in their logged order) to the FC's sockets and times (in CPU time of the thread) each
pass of :meth:`Onboard.poll <fofro_fc.onboard.Onboard.poll>` that runs a control step, from
the ODOMETRY in to the HIL_ACTUATOR_CONTROLS out and the telemetry and records after it. With
no other process in the loop, this is the FC's own cost; it excludes only the hand-over to the
simulator.

Two passes over the same inputs:

- untimed phases: the step as it runs (``total``);
- timed phases: the components are wrapped in timers (their self time, nested timers
  subtracted, less the calibrated cost of a timer), so the phases sum to the step:
  ``receive`` (select, recvfrom, decode, admission, the rest of the loop), ``commander``,
  ``reference``, ``control`` (both STSMC laws), ``allocation``, ``pack and send``
  (HIL_ACTUATOR_CONTROLS), ``telemetry`` (due streams, building, packing, sending) and
  ``record`` (packing records, the pipe to the logger).
"""

from __future__ import annotations

import socket
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fofro_core import airframe as airframe_mod
from fofro_core.constants import LOCALHOST
from fofro_fc.onboard import Onboard, OnboardConfig
from fofro_fc.recording import LOG_PROFILES, Kind, Recorder, unpack_address
from logs.mcap_log import FlightLog
from logs.recorder import LoggerProcess
from logs.replay import logged_parameters

PHASES = (
    "receive",
    "commander",
    "reference",
    "control",
    "allocation",
    "pack and send",
    "telemetry",
    "record",
)
_ns = time.perf_counter_ns


@dataclass(frozen=True)
class StepBreakdown:
    """Per-step times, µs: ``total`` untimed, ``phases[name]`` with timers (see the module)."""

    total_us: tuple[float, ...]
    phases_us: dict[str, tuple[float, ...]]

    HEADER = f"  {'FC step phase':<20}{'median':>9}{'p90':>9}{'mean99':>9}  µs (CPU time)"

    def lines(self) -> Iterator[str]:
        """The bench's rows: median, 90th percentile and the mean of the fastest 99 % of steps
        of each phase and of the step. The slowest 1 % are left out of the mean: on a loaded
        machine they are the scheduler's, not the FC's (measured: hits of 1-20 ms of thread CPU
        time every ~4 ms of wall time, the kernel's tick, with or without the logger)."""
        rows = [(name, self.phases_us[name]) for name in PHASES] + [("step (untimed)", self.total_us)]
        for name, values in rows:
            ordered = sorted(values)
            p90 = ordered[int(0.9 * (len(ordered) - 1))]
            mean99 = statistics.fmean(ordered[: max(1, int(0.99 * len(ordered)))])
            yield f"  {name:<20}{statistics.median(values):>9.2f}{p90:>9.2f}{mean99:>9.2f}"


class _PhaseTimers:
    """Self time and calls per phase of wrapped callables; :meth:`take` reads and resets."""

    def __init__(self) -> None:
        self.times = dict.fromkeys(PHASES, 0)
        self.calls = dict.fromkeys(PHASES, 0)
        self._open: list[int] = []  # per open timer: the time its nested timers took

    def wrap(self, owner: Any, name: str, phase: str) -> None:
        """Replace ``owner.name`` (an instance attribute now) by a timed call."""
        inner: Callable[..., Any] = getattr(owner, name)
        times, calls, opened = self.times, self.calls, self._open

        def timed(*args: Any, **kwargs: Any) -> Any:
            start = _ns()
            opened.append(0)
            try:
                return inner(*args, **kwargs)
            finally:
                nested = opened.pop()
                elapsed = _ns() - start
                times[phase] += elapsed - nested
                calls[phase] += 1
                if opened:
                    opened[-1] += elapsed

        setattr(owner, name, timed)

    def take(self) -> tuple[dict[str, int], dict[str, int]]:
        out = dict(self.times), dict(self.calls)
        for phase in PHASES:
            self.times[phase] = self.calls[phase] = 0
        return out


def _timer_cost_ns() -> tuple[float, float]:
    """(self time a timer adds to its phase, time it adds outside) for one call, ns."""
    timers = _PhaseTimers()

    class Probe:
        def nothing(self) -> None:
            return None

    probe = Probe()
    timers.wrap(probe, "nothing", "record")
    n = 20000
    start = _ns()
    for _ in range(n):
        probe.nothing()
    wrapped = (_ns() - start) / n
    bare = Probe().nothing
    start = _ns()
    for _ in range(n):
        bare()
    plain = (_ns() - start) / n
    inside = timers.take()[0]["record"] / n
    return inside, max(0.0, wrapped - plain - inside)


def _instrument(fc: Onboard, recorder: Recorder) -> _PhaseTimers:
    timers = _PhaseTimers()
    ctl = fc.controller
    for owner, name, phase in (
        (fc.commander, "update", "commander"),
        (fc.reference, "step", "reference"),
        (ctl.position, "update", "control"),
        (ctl.attitude, "update", "control"),
        (ctl.allocator, "allocate_wrench", "allocation"),
        (fc.session, "send_actuators", "pack and send"),
        (fc.telemetry, "due", "telemetry"),
        (fc.gcs_out, "broadcast", "telemetry"),
        (fc, "_record_step", "record"),
        (recorder, "record", "record"),
        (recorder, "maybe_flush", "record"),
    ):
        timers.wrap(owner, name, phase)
    return timers


def _inputs(log: FlightLog) -> list[tuple[Kind, bytes, tuple[str, int] | None]]:
    out: list[tuple[Kind, bytes, tuple[str, int] | None]] = []
    for rec in log.of(Kind.SIM_IN, Kind.GCS_IN):
        if rec.kind == Kind.SIM_IN:
            out.append((rec.kind, rec.payload, None))
        else:
            addr, data = unpack_address(rec.payload)
            out.append((rec.kind, data, addr))
    return out


@contextmanager
def _fc_on_sockets(log: FlightLog, logged: bool) -> Iterator[tuple[Onboard, socket.socket, socket.socket]]:
    """The log's FC (airframe, parameters) on fresh loopback sockets, with its logger if
    ``logged``; yields it with this process's simulator and ground-station sockets."""
    logged_airframe = log.metadata.get("airframe")
    if not isinstance(logged_airframe, dict):
        raise ValueError(f"{log.path}: no airframe in the log's metadata")
    airframe = airframe_mod.from_mapping(logged_airframe, source=f"{log.path} metadata")
    sim_sock, gcs_sock = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    with tempfile.TemporaryDirectory() as tmp, sim_sock, gcs_sock:
        for sock in (sim_sock, gcs_sock):
            sock.bind((LOCALHOST, 0))
            sock.setblocking(False)
        config = OnboardConfig(
            sim_address=sim_sock.getsockname(),
            gcs_bind=(LOCALHOST, 0),
            gcs_outputs=(gcs_sock.getsockname(),),
            step_record_every=LOG_PROFILES["lean"].step_record_every,
        )
        logger = LoggerProcess(Path(tmp) / "profile.mcap") if logged else None
        fc = Onboard(airframe, logged_parameters(log), config, recorder=logger.recorder if logger else None)
        try:
            yield fc, sim_sock, gcs_sock
        finally:
            fc.close()
            if logger is not None:
                logger.close()


def _drain(sock: socket.socket) -> None:
    while True:
        try:
            sock.recv(65535)
        except BlockingIOError:
            return


def _run(
    log: FlightLog, logged: bool, timed: bool, max_steps: int
) -> list[tuple[int, dict[str, int], dict[str, int]]]:
    """(pass ns, phase self times ns, timer calls per phase) of each pass that ran a step."""
    results = []
    with _fc_on_sockets(log, logged) as (fc, sim_sock, gcs_sock):
        timers = _instrument(fc, fc.recorder) if timed else None
        fc_sim, fc_gcs = fc.sim.address, fc.gcs.address
        for kind, data, _ in _inputs(log):
            if kind == Kind.GCS_IN:
                gcs_sock.sendto(data, fc_gcs)  # served in the pass of the next state
                continue
            sim_sock.sendto(data, fc_sim)
            steps = fc.steps
            start = _ns()
            fc.poll(0.1)
            elapsed = _ns() - start
            times, calls = timers.take() if timers is not None else ({}, {})
            if fc.steps != steps:
                results.append((elapsed, times, calls))
                if len(results) >= max_steps:
                    break
            _drain(sim_sock)
            _drain(gcs_sock)
    return results


def profile_steps(log: FlightLog, logged: bool = True, max_steps: int = 20000) -> StepBreakdown:
    """The breakdown of the FC's step on the inputs of ``log`` (see the module docstring)."""
    untimed = _run(log, logged, timed=False, max_steps=max_steps)
    timed = _run(log, logged, timed=True, max_steps=max_steps)
    inside_ns, outside_ns = _timer_cost_ns()
    phases: dict[str, list[float]] = {name: [] for name in PHASES}
    for elapsed, times, calls in timed:
        spent = 0.0
        for name in PHASES[1:]:
            own = max(0.0, times[name] - inside_ns * calls[name])
            phases[name].append(own / 1000)
            spent += own
        overhead = (inside_ns + outside_ns) * sum(calls.values())
        phases["receive"].append(max(0.0, elapsed - spent - overhead) / 1000)
    return StepBreakdown(
        tuple(elapsed / 1000 for elapsed, _, _ in untimed), {name: tuple(v) for name, v in phases.items()}
    )
