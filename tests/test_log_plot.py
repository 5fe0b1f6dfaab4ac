"""`fofro log plot` on a real paper-mission log: the PNGs, the tracking-error data behind
Fig. 5, the mode intervals, and the helpers `fofro paper` shares."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import paper_model
import pytest

from fofro_core.modes import FlightMode
from fofro_core.quaternion import conjugate, multiply, normalized
from fofro_fc.recording import DEFAULT_LOG_PROFILE, LOG_PROFILES, Kind
from logs.mcap_log import FlightLog, read_log
from logs.plot import (
    MAX_PLOT_POINTS,
    PLOT_FILES,
    PlotError,
    attitude_angle,
    mode_intervals,
    plot_log,
    plot_stride,
    quaternion_error,
    step_table,
    tracking_errors,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def flight(short_flight_log: Path) -> FlightLog:
    return read_log(short_flight_log)


def test_cli_writes_the_flight_review_pngs(short_flight_log: Path, tmp_path: Path, fofro) -> None:
    out = tmp_path / "plots"
    proc = fofro("log", "plot", str(short_flight_log), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    listed = [Path(line) for line in proc.stdout.split()]
    assert [p.name for p in listed] == list(PLOT_FILES)
    for path in listed:
        data = path.read_bytes()
        assert data[:8] == PNG_MAGIC, path
        assert len(data) > 20_000, (path, len(data))  # drawn panels, not a blank canvas


def test_paper_mission_tracking_errors_are_small(flight: FlightLog) -> None:
    """The data behind the Fig. 5 panel: every recorded step (50 Hz in the default profile),
    errors against the smoothed references."""
    table = step_table(flight.records)
    assert len(table) == sum(1 for r in flight.records if r.kind == Kind.STEP)
    assert table.t_s[-1] > 5.9  # a 6-s mission
    errors = tracking_errors(table)
    offboard = (table.col("mode") == FlightMode.OFFBOARD.custom_mode) & (table.col("armed") == 1.0)
    assert offboard.sum() > 5000 // LOG_PROFILES[DEFAULT_LOG_PROFILE].step_record_every
    # The errors are those the controller's sliding variables allow (see paper_model's
    # first_order_bound): P_e per axis within the filtered S' (56)/(62), |q_e| within the
    # filtered |S| (45); against a wrong reference (the raw command, a step late, another
    # frame) the error would be off by the reference's own motion, up to tens of metres.
    t, start = table.t_s[offboard], table.t_s[offboard][0]
    sliding = table.sliding()[offboard]
    bound = paper_model.first_order_bound(
        errors.position_m[offboard], sliding[:, 3:], paper_model.C, t, start
    )
    assert np.all(np.abs(errors.position_m[offboard]) <= bound + 1e-9)
    q0e_min = float(errors.quaternion[offboard, 0].min())
    vec = np.linalg.norm(errors.quaternion[offboard, 1:], axis=1)[:, None]
    s_norm = np.linalg.norm(sliding[:, :3], axis=1)[:, None]
    bound = paper_model.first_order_bound(vec, s_norm / 2, paper_model.C * q0e_min / 2, t, start)
    assert np.all(vec <= bound + 1e-9)
    np.testing.assert_allclose(
        errors.position_norm_m, np.linalg.norm(table.position() - table.position_ref(), axis=1)
    )
    assert np.all(errors.quaternion[:, 0] >= 0.0)
    stats = errors.stats()
    assert math.isclose(stats["position_error_m"]["max"], float(errors.position_norm_m.max()))


def test_mode_intervals_follow_the_mission(flight: FlightLog) -> None:
    intervals = mode_intervals(step_table(flight.records))
    labels = [i.label for i in intervals]
    assert labels[0] == "HOLD (disarmed)"
    assert "OFFBOARD" in labels
    # The mission hands back to HOLD at its end (the log's mode events say so). The lean log
    # keeps every 20th step record, so a HOLD that lasted fewer steps before the stack stopped
    # (a loaded machine stops it sooner after the hand-back) has no step record to shade.
    modes = [(r.step, json.loads(r.payload)) for r in flight.of(Kind.EVENT)]
    hold_step = [step for step, e in modes if e.get("type") == "mode"][-1]
    assert [e for _, e in modes if e.get("type") == "mode"][-1]["mode"] == "HOLD"
    last_step = max(flight.step_times())
    assert labels[-1] == "HOLD" or (labels[-1] == "OFFBOARD" and last_step - hold_step < 20)
    for a, b in itertools.pairwise(intervals):
        assert a.end_s == b.start_s  # contiguous, in time order
    offboard = next(i for i in intervals if i.label == "OFFBOARD")
    assert offboard.end_s - offboard.start_s > 5.0


def test_vectorised_quaternion_error_matches_the_scalar_code() -> None:
    rng = np.random.default_rng(7)
    q = np.array([normalized(tuple(v)) for v in rng.normal(size=(200, 4))])
    qd = np.array([normalized(tuple(v)) for v in rng.normal(size=(200, 4))])
    expected = np.array([multiply(conjugate(tuple(d)), tuple(a)) for a, d in zip(q, qd)])
    expected[expected[:, 0] < 0.0] *= -1.0
    assert np.array_equal(quaternion_error(q, qd), expected)  # bit for bit
    angle = attitude_angle(expected)
    np.testing.assert_allclose(angle, 2.0 * np.arccos(np.clip(expected[:, 0], -1, 1)), atol=1e-7)


def test_attitude_angle_has_no_float32_floor() -> None:
    """Logged quaternions come through float32: |Q|² ≠ 1 must not read as an error."""
    q = np.array([[np.float32(0.999999982885729), 0.0, 0.0, 0.0]], dtype=float)
    assert attitude_angle(quaternion_error(q, q))[0] == 0.0


def test_decimation_bounds_the_points() -> None:
    for n in (1, 10, MAX_PLOT_POINTS, MAX_PLOT_POINTS + 1, 3_600_000):
        kept = len(range(n)[plot_stride(n)])
        assert 1 <= kept <= MAX_PLOT_POINTS
        assert kept >= min(n, MAX_PLOT_POINTS // 2)


def test_a_log_without_steps_is_a_clean_error(flight: FlightLog, tmp_path: Path) -> None:
    empty = FlightLog(flight.path, flight.metadata, [r for r in flight.records if r.kind != Kind.STEP])
    with pytest.raises(PlotError, match="nothing to plot"):
        plot_log(empty, tmp_path)


def test_a_two_step_log_still_plots(flight: FlightLog, tmp_path: Path) -> None:
    """What a log truncated right after start leaves."""
    steps = [r for r in flight.records if r.kind == Kind.STEP][:2]
    paths = plot_log(FlightLog(flight.path, flight.metadata, steps), tmp_path)
    assert [p.name for p in paths] == list(PLOT_FILES)
    assert all(p.read_bytes()[:8] == PNG_MAGIC for p in paths)
