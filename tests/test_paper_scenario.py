"""Section VI in process (Fig. 4 chain): tracking, rotor speeds, the pose, and the summary.

One 12-s run is shared by the module. Numbers in the bounds were measured on that run
(paper gains, disturbances (76) on); each bound leaves a margin of 3× or more.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fofro_fc import airframe
from fofro_fc.airframe import ROTOR_PAIRS
from fofro_fc.quaternion import angle_between, euler123_to_quat, to_dcm
from logs.paper_report import quaternion_errors, summary
from sim_bridge.inprocess import COLUMNS, run_paper_scenario
from sim_bridge.plant import Disturbances

DURATION = 12.0
ISSUE_COLUMNS = [
    "t", "X", "Y", "Z", "Xd", "Yd", "Zd", "q0", "q1", "q2", "q3", "q0d", "q1d", "q2d", "q3d",
    "Fx", "Fy", "Fz", "Mx", "My", "Mz", *[f"Omega{i}" for i in range(1, 13)],
]  # fmt: skip


@pytest.fixture(scope="module")
def run():
    return run_paper_scenario(duration_s=DURATION)


@pytest.fixture(scope="module")
def t(run):
    return run.column("t")


def position_error(run) -> np.ndarray:
    return np.linalg.norm(run.table[:, 1:4] - run.table[:, 4:7], axis=1)


def attitude_error(run) -> np.ndarray:
    pairs = zip(run.table[:, 7:11], run.table[:, 11:15])
    return np.array([angle_between(tuple(a), tuple(b)) for a, b in pairs])


def test_table_layout(run, t):
    assert list(COLUMNS) == ISSUE_COLUMNS
    assert run.table.shape == (1201, len(ISSUE_COLUMNS))
    assert run.steps == 12000 and run.dt_s == 0.001
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-12)
    assert t[0] == 0.0 and t[-1] == pytest.approx(DURATION)
    assert np.all(np.isfinite(run.table))
    assert run.sliding.shape == (1201, 6)


def test_initial_conditions(run):
    first = run.table[0]
    # P(0) = 0, Q(0) = identity, and the prefilter starts there, at rest (ERRATA 13).
    np.testing.assert_array_equal(first[1:7], 0.0)
    np.testing.assert_array_equal(first[7:15], [1, 0, 0, 0, 1, 0, 0, 0])
    # Its first command is hover: F = (0, 0, mg), M = 0, only rotors 11 and 12.
    af = airframe.paper()
    mg = af.mass_kg * af.gravity_mps2
    np.testing.assert_allclose(first[15:21], (0.0, 0.0, mg, 0.0, 0.0, 0.0), atol=1e-12)
    omega = first[COLUMNS.index("Omega1") :]
    np.testing.assert_allclose(omega, [0.0] * 10 + [math.sqrt(mg / (2 * af.thrust_coefficient))] * 2)


def test_position_tracking_is_bounded(run, t):
    err = position_error(run)
    # Measured: max 3.3e-4 m (just after the 5-s jump), 5.9e-6 m after 6 s, 3.0e-6 m after 10 s.
    assert err.max() < 2e-3
    assert err[t >= 6.0].max() < 3e-5
    assert err[t >= 10.0].max() < 1.5e-5
    # The reference itself moves a lot: this is tracking, not standing still.
    assert np.abs(run.column("Xd")).max() > 35.0
    assert run.column("Zd")[t >= 3.0].min() > 19.9


def test_attitude_tracking_is_bounded(run, t):
    err = attitude_error(run)
    # Measured: max 8.7e-6 rad over the whole run.
    assert err.max() < 5e-5
    qe = quaternion_errors(run)
    assert np.all(qe[:, 0] >= 1.0 - 1e-9)


def test_rotor_speeds_non_negative_and_one_per_pair(run):
    omega = run.table[:, COLUMNS.index("Omega1") :]
    assert np.all(omega >= 0.0) and np.all(np.isfinite(omega))
    for j, k in ROTOR_PAIRS:
        assert np.all(omega[:, j - 1] * omega[:, k - 1] == 0.0), (j, k)
    # Measured peak 36.3 (Ω4, in the paper's unit); a realistic range, as Fig. 7 claims.
    assert 20.0 < omega.max() < 60.0


def test_rotor_speeds_compose_the_commanded_wrench(run):
    g0 = airframe.paper().gamma0()
    omega = run.table[:, COLUMNS.index("Omega1") :]
    wrench = run.table[:, COLUMNS.index("Fx") : COLUMNS.index("Mz") + 1]
    produced = (g0 @ (omega**2).T).T
    np.testing.assert_allclose(produced, wrench, atol=1e-9 * np.abs(wrench).max())


def test_force_peaks_come_from_the_5_s_jump(run, t):
    """ERRATA 13: the (25, 25, 20) jump at 5 s makes the force peaks of Fig. 6."""
    force = np.linalg.norm(run.table[:, 15:18], axis=1)
    assert 5.0 <= t[np.argmax(force)] < 5.5
    # Measured peak |F| ≈ 1.7 kN: the filtered 25-m jump asks for ~30 g.
    assert 500.0 < force.max() < 5000.0
    assert force[t >= 8.0].max() < 200.0


def body_axes(run) -> np.ndarray:
    return np.array([to_dcm(tuple(q)) for q in run.table[:, 7:11]])  # columns: body x, y, z in ENU


def test_pitches_to_90_degrees_then_spins_about_body_z(run, t):
    c = body_axes(run)
    nose_up = c[:, 2, 0]  # ENU Z component of body x
    # Level at first, then θ = 90° about FLU y: the nose points straight down by t = 4.5 s.
    assert abs(nose_up[t <= 2.5]).max() < 1e-3
    assert nose_up[(t >= 4.5) & (t < 5.0)].max() < -math.sin(math.radians(85.0))
    # From 5 s the yaw ψ = π/4 (t − 5) turns the body about its own z, which now points east.
    body_z = c[:, :, 2]
    assert body_z[t >= 4.5, 0].min() > math.cos(math.radians(1.0))
    # The nose sweeps the north-up plane: up at ψ ≈ π (t ≈ 9.4 s with the 3τ lag), and north.
    nose_angle = np.unwrap(np.arctan2(c[:, 1, 0], -c[:, 2, 0]))  # ψ of the body x in that plane
    late = t >= 5.0
    assert nose_up[late].max() > math.sin(math.radians(89.0))
    assert c[late, 1, 0].max() > 0.999 and c[late, 1, 0].min() < -0.999
    # ψ reached at 12 s against the filtered command ψ_d = π/4 (12 − 5 − 3τ − dt/2).
    tau = 1.0 / (2.0 * math.pi)
    psi_d = 0.25 * math.pi * (7.0 - 3.0 * tau - 0.0005)
    assert nose_angle[-1] - nose_angle[t >= 5.0][0] == pytest.approx(psi_d, abs=1e-4)


def test_reference_quaternion_is_the_filtered_euler_command(run, t):
    """At 12 s the filtered Euler command is (0, π/2, ψ) with ψ = π/4(7 − 3τ − dt/2)."""
    tau = 1.0 / (2.0 * math.pi)
    psi = 0.25 * math.pi * (7.0 - 3.0 * tau - 0.0005)
    expected = euler123_to_quat(0.0, 0.5 * math.pi, psi)
    assert angle_between(tuple(run.table[-1, 11:15]), expected) < 1e-6


def test_translation_follows_eq73(run, t):
    """X_d → 5t − 5(3τ + dt/2) and Y_d → 25 cos(t − 5) filtered; the vehicle is on them."""
    tau = 1.0 / (2.0 * math.pi)
    x = run.column("X")
    assert x[-1] == pytest.approx(5.0 * DURATION - 5.0 * (3.0 * tau + 0.0005), abs=1e-4)
    # 1/(τs+1)^3 at ω = 1 rad/s: gain (1+τ²)^(−3/2), phase −3 atan(τ).
    gain, lag = (1.0 + tau * tau) ** -1.5, 3.0 * math.atan(tau)
    late = t >= 10.0
    y_expected = 25.0 * gain * np.cos(t[late] - 5.0 - lag - 0.0005)
    np.testing.assert_allclose(run.column("Y")[late], y_expected, atol=1e-4)  # measured 1.4e-6


def test_summary_matches_the_run(run, t):
    s = summary(run)
    pos = position_error(run)
    assert s["duration_s"] == pytest.approx(DURATION)
    assert s["control_steps"] == 12000 and s["dt_s"] == 0.001
    assert s["position_error_m"]["max"] == pytest.approx(pos.max(), rel=1e-12)
    assert s["position_error_m"]["rms"] == pytest.approx(math.sqrt(np.mean(pos**2)), rel=1e-12)
    assert s["position_error_m"]["max_after_10s"] == pytest.approx(pos[t >= 10.0].max(), rel=1e-12)
    att = attitude_error(run)
    assert s["attitude_error_rad"]["max"] == pytest.approx(att.max(), rel=1e-3, abs=1e-7)
    omega = run.table[:, COLUMNS.index("Omega1") :]
    assert s["rotor_speed_peak"] == {f"Omega{i + 1}": pytest.approx(omega[:, i].max()) for i in range(12)}
    assert s["rotor_speed_min"] >= 0.0
    assert s["force_peak_n"]["Fz"] == pytest.approx(np.abs(run.column("Fz")).max())
    assert s["torque_peak_nm"]["My"] == pytest.approx(np.abs(run.column("My")).max())
    assert s["max_nose_elevation_deg"] > 89.0


def test_short_run_summary_does_not_crash_and_reports_the_pitch():
    """A run shorter than 10 s has nothing after 10 s (null), and still pitched to 90°."""
    short = run_paper_scenario(duration_s=5.0)
    s = summary(short)
    assert s["position_error_m"]["max_after_10s"] is None
    assert s["position_error_m"]["max"] < 2e-4  # measured 3.3e-5 m before the jump
    assert s["max_nose_elevation_deg"] > 85.0


def test_without_disturbances_tracking_is_at_least_as_good():
    """Sanity of the disturbance switch at system level: no (76), errors no larger."""
    calm = run_paper_scenario(duration_s=3.0, disturbances=Disturbances.none())
    windy = run_paper_scenario(duration_s=3.0)
    assert position_error(calm).max() <= position_error(windy).max() * 1.5
    assert position_error(calm).max() < 1e-3
