"""The bench's user's-case row and its FC step breakdown run end to end and report every part
(issue 11). Invariants only: the figures themselves depend on the machine's load."""

from __future__ import annotations

import math
from pathlib import Path

from fofro.bench import _user_case_run
from fofro.step_profile import PHASES, profile_steps
from logs.mcap_log import read_log


def test_the_users_case_row_measures_every_process(tmp_path: Path) -> None:
    run = _user_case_run(2.0, str(tmp_path))
    assert run.rtf > 0.0 and run.cpu_rtf > 0.0 and run.load_average >= 0.0
    assert set(run.cpu_ms_per_vehicle_s) == {"fc", "sim", "ground", "logger"}
    assert all(v >= 0.0 for v in run.cpu_ms_per_vehicle_s.values())
    (log,) = tmp_path.glob("fofro-*.mcap")
    assert run.log_bytes is not None and 0 < run.log_bytes <= log.stat().st_size
    assert run.log_vehicle_s is not None and run.log_vehicle_s >= 2.0  # the window, flown in OFFBOARD
    assert run.log_mib_per_vehicle_minute is not None and run.log_mib_per_vehicle_minute > 0.0
    unlogged = _user_case_run(1.0)
    assert "logger" not in unlogged.cpu_ms_per_vehicle_s and unlogged.log_bytes is None


def test_the_step_breakdown_times_every_step_and_every_phase(short_flight_log: Path) -> None:
    breakdown = profile_steps(read_log(short_flight_log), logged=True, max_steps=300)
    assert len(breakdown.total_us) == 300
    assert set(breakdown.phases_us) == set(PHASES)
    for name, values in breakdown.phases_us.items():
        assert len(values) == 300, name
        assert all(math.isfinite(v) and v >= 0.0 for v in values), name
        # Each phase's function was found and wrapped: it took time in some step (allocation
        # read 0 while the profiler wrapped a method the controller no longer calls).
        assert max(values) > 0.0, name
    lines = list(breakdown.lines())
    assert [line.split()[0] for line in lines[:2]] == ["receive", "commander"]
    assert len(lines) == len(PHASES) + 1 and lines[-1].lstrip().startswith("step (untimed)")
