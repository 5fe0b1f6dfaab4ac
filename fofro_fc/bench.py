"""``fofro bench``: real-time factors of the closed loop. Figures, not pass/fail tests."""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

from fofro_fc import paper

HEADER = f"{'row':<44}{'best':>9}{'median':>9}  unit"


def _row(name: str, values: list[float], unit: str, best=max) -> None:
    print(f"{name:<44}{best(values):>9.2f}{statistics.median(values):>9.2f}  {unit}", flush=True)


def _time_in_process(duration_s: float) -> float:
    from sim_bridge.inprocess import run_paper_scenario

    start = time.perf_counter()
    run_paper_scenario(duration_s=duration_s)
    return time.perf_counter() - start


def _lockstep_rtf(window_s: float, log_dir: str | None = None) -> float:
    """Real-time factor of ``fofro sim`` + ``fofro fc`` over UDP in lockstep, armed and
    holding a hover with all telemetry on, measured by vehicle time over a wall window;
    with ``log_dir`` the onboard logger runs too."""
    from fofro_fc.sitl import Stack, free_udp_port
    from ground.client import GroundClient

    port = free_udp_port()
    stack = Stack(speed="max", scenario="paper", gcs_outputs=(f"127.0.0.1:{port}",), log_dir=log_dir)
    with stack, GroundClient.connect(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=20.0) as gcs:
        gcs.wait_until(lambda t: t.position_ned_m is not None, 5.0, what="first state")
        gcs.arm()
        t0, w0 = gcs.telemetry().vehicle_time_s, time.monotonic()
        time.sleep(window_s)
        t1, w1 = gcs.telemetry().vehicle_time_s, time.monotonic()
    return (t1 - t0) / (w1 - w0)


def _realtime_period_stats(duration_s: float) -> dict[str, float]:
    """p50/p99 of |step period - 1 ms| in real-time mode, from the simulator's statistics."""
    from fofro_fc.sitl import Stack, free_udp_port

    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "stats.json"
        stack = Stack(
            speed="1",
            scenario="paper",
            gcs_outputs=(f"127.0.0.1:{free_udp_port()}",),
            extra_sim_args=("--duration", f"{duration_s:g}", "--stats", str(stats)),
        )
        with stack:
            stack.processes["sim"].wait(duration_s + 30.0)
        return json.loads(stats.read_text())["period"]


def run_benchmarks(repeats: int = 5, lockstep_window_s: float = 3.0, rows: str = "all") -> int:
    duration = paper.DURATION_S
    steps = round(duration / paper.DT_S)
    print(f"{repeats} runs per row; real-time factor = simulated s / wall s")
    print(HEADER)
    times = [_time_in_process(duration) for _ in range(repeats)]
    _row(
        f"in process, paper {duration:g} s (ref+STSMC+alloc+RK4)",
        [duration / t for t in times],
        "× real time",
    )
    _row("  steps per second", [steps / t for t in times], "steps/s")
    if rows == "in-process":
        return 0
    rtfs = [_lockstep_rtf(lockstep_window_s) for _ in range(repeats)]
    _row("sim + FC over UDP, lockstep, telemetry on", rtfs, "× real time")
    with tempfile.TemporaryDirectory() as tmp:
        logged = [_lockstep_rtf(lockstep_window_s, tmp) for _ in range(repeats)]
    _row("  the same with the onboard MCAP logger", logged, "× real time")
    cost = 100.0 * (1.0 - statistics.median(logged) / statistics.median(rtfs))
    print(f"{'  logging cost (median)':<44}{cost:>9.1f} %")
    period = _realtime_period_stats(5.0)
    print(
        f"{'real time (--speed 1), |period - 1 ms|':<44}"
        f"p50 {period['p50_abs_dev_us']:.0f} µs, p99 {period['p99_abs_dev_us']:.0f} µs",
        flush=True,
    )
    return 0
