"""``fofro bench``: real-time factors of the closed loop. Figures, not pass/fail tests."""

from __future__ import annotations

import statistics
import time

from fofro_fc import paper


def _time_in_process(duration_s: float) -> float:
    from sim_bridge.inprocess import run_paper_scenario

    start = time.perf_counter()
    run_paper_scenario(duration_s=duration_s)
    return time.perf_counter() - start


def run_benchmarks(repeats: int = 5) -> int:
    duration = paper.DURATION_S
    steps = round(duration / paper.DT_S)
    print(f"paper scenario, {duration:g} s of flight, {steps} steps of {paper.DT_S * 1e3:g} ms, "
          f"{repeats} runs per row")
    print(f"{'row':<34}{'best s':>9}{'median s':>10}{'steps/s':>11}{'RTF best':>10}{'RTF med':>9}")
    times = [_time_in_process(duration) for _ in range(max(1, repeats))]
    best, med = min(times), statistics.median(times)
    print(f"{'in process (ref+STSMC+alloc+RK4)':<34}{best:>9.3f}{med:>10.3f}{steps / best:>11.0f}"
          f"{duration / best:>9.1f}×{duration / med:>8.1f}×")
    return 0
