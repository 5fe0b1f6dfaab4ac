"""`fofro paper` and `fofro bench` through the real console entry point (subprocess).

What the command writes is checked against the same flight run in process (``section_vi`` in
conftest.py, whose numbers test_paper_scenario.py checks against the paper): the CSV to its 9
significant digits, summary.json exactly.
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from fofro.inprocess import run_paper_scenario
from fofro.paper_report import summary as paper_summary

ISSUE_COLUMNS = [
    "t", "X", "Y", "Z", "Xd", "Yd", "Zd", "q0", "q1", "q2", "q3", "q0d", "q1d", "q2d", "q3d",
    "Fx", "Fy", "Fz", "Mx", "My", "Mz", *[f"Omega{i}" for i in range(1, 13)],
]  # fmt: skip
FIGURES = ("fig5_tracking_errors.png", "fig6_control.png", "fig7_rotor_speeds.png", "fig8_flight_pose.png")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory, fofro):
    out = tmp_path_factory.mktemp("paper") / "out"  # not there yet: the command creates it
    proc = fofro("paper", "--out", str(out), "--duration", "12", "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out, proc


@pytest.fixture(scope="module")
def table(paper_out):
    out, _ = paper_out
    with (out / "timeseries.csv").open() as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def test_stdout_reports_the_run(paper_out):
    _, proc = paper_out
    assert "Traceback" not in proc.stderr
    assert "12000 steps" in proc.stdout
    assert "position error" in proc.stdout and "attitude error" in proc.stdout


def test_csv_has_exactly_the_issue_columns(table):
    header, data = table
    assert header == ISSUE_COLUMNS
    assert data.shape == (1201, len(ISSUE_COLUMNS))  # one row per 10 ms over 12 s
    np.testing.assert_allclose(np.diff(data[:, 0]), 0.01, atol=1e-9)
    assert np.all(np.isfinite(data))


def test_csv_rotor_speeds_and_quaternions(table):
    _, data = table
    omega = data[:, ISSUE_COLUMNS.index("Omega1") :]
    assert omega.min() >= 0.0
    # Unit quaternions, to the CSV's 9 significant digits.
    for first in (7, 11):
        np.testing.assert_allclose(np.linalg.norm(data[:, first : first + 4], axis=1), 1.0, atol=1e-8)


def test_csv_is_the_in_process_run(table, section_vi):
    """Every number of the 12-s run, printed with %.9g: within half a unit of the 9th digit."""
    _, data = table
    run, _ = section_vi
    np.testing.assert_allclose(data, run.table, rtol=5e-9, atol=1e-300)


def test_four_figures_are_non_empty_pngs(paper_out):
    out, _ = paper_out
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC, name
        assert len(data) > 20_000, (name, len(data))  # a drawn figure, not a blank canvas


def test_summary_has_the_documented_keys_and_is_the_in_process_runs(paper_out, table, section_vi):
    out, _ = paper_out
    summary = json.loads((out / "summary.json").read_text())
    for group in ("position_error_m", "attitude_error_rad"):
        assert set(summary[group]) == {"rms", "max", "rms_after_10s", "max_after_10s"}
        assert all(math.isfinite(v) and v >= 0.0 for v in summary[group].values())
    assert set(summary["rotor_speed_peak"]) == {f"Omega{i}" for i in range(1, 13)}
    assert set(summary["force_peak_n"]) == {"Fx", "Fy", "Fz"}
    assert set(summary["torque_peak_nm"]) == {"Mx", "My", "Mz"}
    assert summary["duration_s"] == pytest.approx(12.0)
    assert summary["rotor_speed_min"] >= 0.0
    assert summary["max_nose_elevation_deg"] > 85.0

    run, _ = section_vi
    assert summary == paper_summary(run)  # JSON floats round-trip: the same numbers, exactly
    _, data = table
    omega = data[:, ISSUE_COLUMNS.index("Omega1") :]
    for i in range(12):
        assert summary["rotor_speed_peak"][f"Omega{i + 1}"] == pytest.approx(omega[:, i].max(), rel=1e-8)


def test_short_run_works_and_reports_the_90_degree_pitch(tmp_path, fofro):
    """5 s is the pitch phase only: nothing after 10 s to summarise, which must not crash."""
    proc = fofro("paper", "--out", str(tmp_path), "--duration", "5", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["max_nose_elevation_deg"] > 85.0
    assert summary["position_error_m"]["max_after_10s"] is None
    assert summary == paper_summary(run_paper_scenario(duration_s=5.0))


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "abc"])
def test_bad_duration_is_a_one_line_error_exit_2(tmp_path, value, fofro):
    out = tmp_path / "never"
    proc = fofro("paper", "--out", str(out), f"--duration={value}")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "error" in line]
    assert len(errors) == 1, proc.stderr
    assert errors[0].startswith("fofro paper: error:")
    assert "--duration" in errors[0] and value in errors[0]
    assert not out.exists()  # nothing written


def test_bench_prints_a_real_time_factor(fofro):
    proc = fofro("bench", "--repeats", "1", "--rows", "in-process")
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stdout.splitlines() if "in process" in line]
    assert len(lines) == 1, proc.stdout
    # Best and median real-time factors, then a steps/s row; no speed is asserted.
    numbers = [float(tok) for tok in lines[0].split() if tok.replace(".", "", 1).isdigit()]
    assert len(numbers) >= 2 and all(n > 0 for n in numbers[-2:])
    assert "× real time" in lines[0] and "steps/s" in proc.stdout
