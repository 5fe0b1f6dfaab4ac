"""``fofro bench``: real-time factors of the closed loop. Figures, not pass/fail tests.

The logging cost is measured in pairs: each run with the logger sits right next to one
without it, the two in alternating order, so that a change in the machine's load (other
processes on a shared 2-core machine) hits both runs of a pair alike. The cost reported is
the median of the per-pair costs; when the pairs disagree on whether the logger costs
anything at all, the cost is below what the machine can resolve and is reported as such.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from fofro_core.constants import DT_S
from fofro_fc import paper

if TYPE_CHECKING:
    from fofro.stack import Stack

HEADER = f"{'row':<44}{'best':>9}{'median':>9}  unit"
T = TypeVar("T")
USER_CASE_WINDOW_S = 20.0  # vehicle seconds of OFFBOARD flight measured per run


def _row(name: str, values: list[float], unit: str, best=max) -> None:
    print(f"{name:<44}{best(values):>9.2f}{statistics.median(values):>9.2f}  {unit}", flush=True)


def _time_in_process(duration_s: float) -> float:
    from fofro.inprocess import run_paper_scenario

    start = time.perf_counter()
    run_paper_scenario(duration_s=duration_s)
    return time.perf_counter() - start


def _campaign_rtf(members: int, duration_s: float) -> float:
    """Aggregate real-time factor (vehicle-seconds per wall second) of the batched campaign
    engine flying ``members`` unvaried paper vehicles in this process."""
    from fofro.campaign.engine import Vehicle, fly_paper_batch

    start = time.perf_counter()
    fly_paper_batch([Vehicle()] * members, duration_s)
    return members * duration_s / (time.perf_counter() - start)


CAMPAIGN_SIZES = (64, 256, 1024)
CAMPAIGN_DURATION_S = 5.0


def _lockstep_rtf(window_s: float, log_dir: str | None = None) -> float:
    """Real-time factor of ``fofro sim`` + ``fofro fc`` over UDP in lockstep, armed and
    holding a hover with all telemetry on, measured by vehicle time over a wall window;
    with ``log_dir`` the onboard logger runs too."""
    return _lockstep_run(window_s, log_dir)[0]


def _lockstep_run(
    window_s: float,
    log_dir: str | None = None,
    link_impairment: Sequence[str] | None = None,
    sim_args: Sequence[str] = (),
) -> tuple[float, dict[str, float]]:
    """:func:`_lockstep_rtf`, optionally through a ``fofro link-proxy`` with ``link_impairment``;
    returns the real-time factor and the sim's counters over the whole run."""
    from fofro.stack import free_udp_port
    from ground.client import GroundClient

    port = free_udp_port()
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "sim.json"
        stack = _paper_stack("max", port, stats, sim_args, log_dir=log_dir, link_impairment=link_impairment)
        with stack, GroundClient.connect(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=20.0) as gcs:
            gcs.wait_until(lambda t: t.position_ned_m is not None, 5.0, what="first state")
            gcs.arm()
            t0, w0 = gcs.telemetry().vehicle_time_s, time.monotonic()
            time.sleep(window_s)
            t1, w1 = gcs.telemetry().vehicle_time_s, time.monotonic()
        counters = json.loads(stats.read_text())
    if t0 is None or t1 is None:
        raise RuntimeError("no vehicle time in the telemetry")
    return (t1 - t0) / (w1 - w0), counters


LOSS_PCTS = (0.0, 5.0, 10.0, 20.0)


def run_loss_benchmarks(repeats: int, window_s: float = 3.0, sim_args: Sequence[str] = ()) -> int:
    """Lockstep real-time factor through ``fofro link-proxy`` at each of :data:`LOSS_PCTS`
    (each direction), with the resends per step, and each as a share of the lossless factor
    through the same proxy. Runs are interleaved, so a change in the machine's load spreads
    over all rows."""
    results: dict[float, list[tuple[float, dict[str, float]]]] = {pct: [] for pct in LOSS_PCTS}
    direct = []
    for run in range(repeats):
        print(f"run {run + 1} of {repeats}: direct", end="", file=sys.stderr, flush=True)
        direct.append(_lockstep_run(window_s, sim_args=sim_args)[0])
        for pct in LOSS_PCTS:
            print(f", {pct:g} %", end="", file=sys.stderr, flush=True)
            impairment = ("--loss", f"{pct:g}", "--seed", str(run))
            results[pct].append(_lockstep_run(window_s, link_impairment=impairment, sim_args=sim_args))
        print(file=sys.stderr, flush=True)
    print(f"{repeats} runs per row; lockstep real-time factor, link-proxy between FC and sim")
    print(HEADER)
    _row("direct link (no proxy)", direct, "× real time")
    lossless = statistics.median(r for r, _ in results[0.0])
    for pct, runs in results.items():
        rtfs = [r for r, _ in runs]
        resends = [1000.0 * c["resends"] / max(1.0, c["steps"]) for _, c in runs]
        _row(f"{pct:g} % loss each way", rtfs, "× real time")
        _row("  resends per 1000 steps", resends, "", best=min)
        share = 100.0 * statistics.median(rtfs) / lossless
        print(f"{'  median share of the lossless factor':<44}{share:>9.1f} %")
    return 0


@dataclass(frozen=True)
class UserCaseRun:
    """One run of the user's case: ``fofro sitl --speed max`` with a ground station in its own
    process (:mod:`fofro.bench_client`) streaming targets at 50 Hz of vehicle time in OFFBOARD
    and parsing all default telemetry.

    Attributes:
        rtf: vehicle seconds per wall second over the measured window.
        cpu_ms_per_vehicle_s: CPU time (user + system, ms) each process used per vehicle second
            of the window ("fc", "sim", "logger", "ground"): what wall-clock noise on a shared
            machine does not change.
        load_average: the 1-minute load average at the window's end.
        log_bytes, log_vehicle_s: the flight log's size and the vehicle time it covers (None
            without the logger).
    """

    rtf: float
    cpu_ms_per_vehicle_s: dict[str, float]
    load_average: float
    log_bytes: int | None = None
    log_vehicle_s: float | None = None

    @property
    def log_mib_per_vehicle_minute(self) -> float | None:
        if self.log_bytes is None or not self.log_vehicle_s:
            return None
        return self.log_bytes / 2**20 / (self.log_vehicle_s / 60.0)

    @property
    def cpu_rtf(self) -> float:
        """The real-time factor an otherwise idle lockstep core would give: 1000 ms over the
        FC's and the simulator's CPU per vehicle second (they alternate on one core)."""
        return 1000.0 / (self.cpu_ms_per_vehicle_s["fc"] + self.cpu_ms_per_vehicle_s["sim"])


_CLOCK_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 0.01


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (Linux /proc), 0.0 if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) * _CLOCK_TICK_S  # utime, stime (fields 14, 15)


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as fh:
            return [int(p) for p in fh.read().split()]
    except OSError:
        return []


def _user_case_run(window_s: float, log_dir: str | None = None) -> UserCaseRun:
    """One :class:`UserCaseRun` over ``window_s`` of vehicle time (see the class)."""
    from fofro.stack import Stack, free_udp_port

    port = free_udp_port()
    before = set(os.listdir(log_dir)) if log_dir else set()
    stack = Stack(speed="max", scenario="paper", gcs_outputs=(f"127.0.0.1:{port}",), log_dir=log_dir)
    client = subprocess.Popen(
        [sys.executable, "-m", "fofro.bench_client", f"udpin:127.0.0.1:{port}", f"{window_s:g}"],
        stdout=subprocess.PIPE,
        text=True,
    )
    marks: dict[str, tuple[dict, dict[str, float]]] = {}
    try:
        assert client.stdout is not None
        if json.loads(client.stdout.readline() or "{}").get("event") != "ready":
            raise RuntimeError(f"the bench's ground station did not start (exit {client.wait()})")
        with stack:
            fc = stack.processes["fc"].pid
            pids = {"fc": fc, "sim": stack.processes["sim"].pid, "ground": client.pid}
            for line in client.stdout:
                event = json.loads(line)
                if log_dir and "logger" not in pids:
                    pids["logger"] = _children(fc)[0]  # the FC has started it by now
                marks[event["event"]] = (event, {name: _cpu_s(pid) for name, pid in pids.items()})
            if client.wait(30.0) != 0 or "end" not in marks:
                raise RuntimeError(f"the bench's ground station failed (exit {client.returncode})")
            load = os.getloadavg()[0]
    finally:
        if client.poll() is None:
            client.kill()
            client.wait()
    (start, cpu0), (end, cpu1) = marks["start"], marks["end"]
    vehicle_s = end["vehicle_s"] - start["vehicle_s"]
    cpu = {name: 1000.0 * (cpu1[name] - cpu0[name]) / vehicle_s for name in pids}
    result = UserCaseRun(vehicle_s / (end["wall_s"] - start["wall_s"]), cpu, load)
    if log_dir:
        (log,) = set(os.listdir(log_dir)) - before
        size = (Path(log_dir) / log).stat().st_size
        result = UserCaseRun(result.rtf, cpu, load, size, marks["done"][0]["vehicle_s"])
    return result


def paired_runs(measure: Callable[[bool], T], pairs: int) -> list[tuple[T, T]]:
    """``pairs`` (unlogged, logged) results of ``measure(logged)``, the two runs of a pair back
    to back, the unlogged one first in even pairs and second in odd ones (so neither side
    always runs on a machine the other has just warmed up or loaded)."""
    results = []
    for index in range(pairs):
        if index % 2 == 0:
            unlogged = measure(False)
            logged = measure(True)
        else:
            logged = measure(True)
            unlogged = measure(False)
        results.append((unlogged, logged))
    return results


@dataclass(frozen=True)
class LoggingCost:
    """The logger's cost in per cent of the unlogged real-time factor, from paired runs."""

    per_pair_pct: tuple[float, ...]

    @classmethod
    def from_pairs(cls, pairs: Sequence[tuple[float, float]]) -> LoggingCost:
        """From (unlogged, logged) real-time factors: each pair costs 100 (1 − logged/unlogged) %."""
        if not pairs:
            raise ValueError("the logging cost needs at least one pair of runs")
        for unlogged, logged in pairs:
            if not (unlogged > 0.0 and logged > 0.0):
                raise ValueError(f"real-time factors must be positive, got ({unlogged}, {logged})")
        return cls(tuple(100.0 * (1.0 - logged / unlogged) for unlogged, logged in pairs))

    @property
    def median_pct(self) -> float:
        return statistics.median(self.per_pair_pct)

    @property
    def resolved(self) -> bool:
        """Every pair saw the logged run slower: the cost is larger than the noise. Pairs
        that disagree in sign (or a logged run that is never slower, which no logger can
        make true) say only that the cost is below what these runs resolve."""
        return all(cost > 0.0 for cost in self.per_pair_pct)

    def describe(self) -> str:
        low, high = min(self.per_pair_pct), max(self.per_pair_pct)
        spread = f"pairs {low:+.1f} … {high:+.1f} %" if len(self.per_pair_pct) > 1 else "1 pair"
        if self.resolved:
            return f"{self.median_pct:.1f} % (median of {len(self.per_pair_pct)} pairs; {spread})"
        return f"within noise ({spread})"


def _paper_stack(speed: str, gcs_port: int, stats: Path, sim_args: Sequence[str], **options: Any) -> Stack:
    """A stack flying the paper scenario whose sim writes its statistics to ``stats``."""
    from fofro.stack import Stack

    return Stack(
        speed=speed,
        scenario="paper",
        gcs_outputs=(f"127.0.0.1:{gcs_port}",),
        extra_sim_args=("--stats", str(stats), *sim_args),
        **options,
    )


def _realtime_period_stats(duration_s: float) -> dict[str, float]:
    """p50/p99 of |step period - 1 ms| in real-time mode, from the simulator's statistics."""
    from fofro.stack import free_udp_port

    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "stats.json"
        stack = _paper_stack("1", free_udp_port(), stats, ("--duration", f"{duration_s:g}"))
        with stack:
            stack.processes["sim"].wait(duration_s + 30.0)
        return json.loads(stats.read_text())["period"]


def _user_case_rows(repeats: int, window_s: float) -> None:
    """The user's case, paired logged and unlogged runs, then the FC's step breakdown on the
    inputs of the last logged run."""
    from fofro.step_profile import StepBreakdown, profile_steps
    from logs.mcap_log import read_log

    with tempfile.TemporaryDirectory() as tmp:
        runs = paired_runs(lambda logged: _user_case_run(window_s, tmp if logged else None), repeats)
        last_log = max(Path(tmp).glob("*.mcap"), key=lambda p: p.stat().st_mtime)
        unlogged, logged = [u for u, _ in runs], [g for _, g in runs]
        title = f"user's case: sitl --speed max, ground client at 50 Hz, {window_s:g} s"
        print(title)
        for name, group in (("  logger off", unlogged), ("  logger on (the default)", logged)):
            _row(f"{name}: wall", [r.rtf for r in group], "× real time")
            _row("    CPU (FC + sim on one core)", [r.cpu_rtf for r in group], "× real time")
            for part in ("fc", "sim", "logger", "ground"):
                if part in group[0].cpu_ms_per_vehicle_s:
                    values = [r.cpu_ms_per_vehicle_s[part] for r in group]
                    _row(f"    CPU of {part}", values, "ms per vehicle s", best=min)
        load = statistics.median(r.load_average for r in logged + unlogged)
        print(f"{'  load average (1 min) during the runs':<44}{load:>9.2f}  (2 cores, shared)")
        wall = LoggingCost.from_pairs([(u.rtf, g.rtf) for u, g in runs])
        cpu = LoggingCost.from_pairs([(u.cpu_rtf, g.cpu_rtf) for u, g in runs])
        print(f"{'  logging cost, wall (paired runs)':<44}  {wall.describe()}", flush=True)
        print(f"{'  logging cost, CPU of FC + sim (paired)':<44}  {cpu.describe()}", flush=True)
        sizes = [
            r.log_bytes / 2**20 / (r.log_vehicle_s / 60.0) for r in logged if r.log_bytes and r.log_vehicle_s
        ]
        _row("  log size (lean profile)", sizes, "MiB per vehicle-minute", best=min)
        breakdown: StepBreakdown = profile_steps(read_log(last_log))
    print(StepBreakdown.HEADER)
    for line in breakdown.lines():
        print(line, flush=True)


def run_benchmarks(repeats: int = 5, lockstep_window_s: float = 3.0, rows: str = "all") -> int:
    duration = paper.DURATION_S
    steps = round(duration / DT_S)
    print(f"{repeats} runs per row; real-time factor = simulated s / wall s")
    print(HEADER)
    if rows == "user":
        _user_case_rows(repeats, USER_CASE_WINDOW_S)
        return 0
    times = [_time_in_process(duration) for _ in range(repeats)]
    _row(
        f"in process, paper {duration:g} s (ref+STSMC+alloc+RK4)",
        [duration / t for t in times],
        "× real time",
    )
    _row("  steps per second", [steps / t for t in times], "steps/s")
    if rows == "in-process":
        return 0
    for n in CAMPAIGN_SIZES:
        values = [_campaign_rtf(n, CAMPAIGN_DURATION_S) for _ in range(min(repeats, 3))]
        _row(f"campaign engine, {n} vehicles, 1 process", values, "× real time, aggregate")
    if rows == "campaign":
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        pairs = paired_runs(lambda logged: _lockstep_rtf(lockstep_window_s, tmp if logged else None), repeats)
    _row("sim + FC over UDP, lockstep, telemetry on", [u for u, _ in pairs], "× real time")
    _row("  the same with the onboard MCAP logger", [g for _, g in pairs], "× real time")
    print(f"{'  logging cost (paired runs)':<44}  {LoggingCost.from_pairs(pairs).describe()}", flush=True)
    _user_case_rows(repeats, USER_CASE_WINDOW_S)
    period = _realtime_period_stats(5.0)
    print(
        f"{'real time (--speed 1), |period - 1 ms|':<44}"
        f"p50 {period['p50_abs_dev_us']:.0f} µs, p99 {period['p99_abs_dev_us']:.0f} µs",
        flush=True,
    )
    return 0
