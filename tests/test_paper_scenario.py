"""Section VI in process (Fig. 4 chain): tracking, rotor speeds, the pose, and the summary.

One 12-s run is shared by the session (``section_vi`` in conftest.py): its 10-ms table and
the record of every 1-ms step. Nothing here is a number measured on a run. The run is checked
step by step against the independent implementation of the paper in ``tests/paper_model.py``,
which catches any change to an equation or to the order of the loop; the tracking figures
are checked against bounds that follow from the equations: the sliding surfaces (56)/(45)
make the errors first-order filters of S' and S (62), the discrete-time super-twisting law
chatters at the scale (k₁ dt)², and the prefilter (71)-(72) has a closed-form response to
the commands (73)-(74).
"""

from __future__ import annotations

import math

import numpy as np
import paper_model
import pytest

from fofro.inprocess import COLUMNS, run_paper_scenario
from fofro.paper_report import summary
from fofro_core.airframe import ROTOR_PAIRS
from fofro_core.disturbances import Disturbances
from fofro_core.quaternion import angle_between, euler123_to_quat, to_dcm

DURATION = 12.0
DT = paper_model.DT_S
TAU = paper_model.TAU_S
C = paper_model.SLIDING[0]  # c = 7 on every axis, both laws
CHATTER = paper_model.CHATTER  # (k1 dt)² per axis, see paper_model
ROUND_OFF = 1e-12  # relative to a quantity's size over the run (assert_steps_are_the_papers)
ISSUE_COLUMNS = [
    "t", "X", "Y", "Z", "Xd", "Yd", "Zd", "q0", "q1", "q2", "q3", "q0d", "q1d", "q2d", "q3d",
    "Fx", "Fy", "Fz", "Mx", "My", "Mz", *[f"Omega{i}" for i in range(1, 13)],
]  # fmt: skip


@pytest.fixture(scope="module")
def run(section_vi):
    return section_vi[0]


@pytest.fixture(scope="module")
def steps(section_vi):
    return section_vi[1]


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


def test_table_rows_are_the_step_records(run, steps):
    """The 10-ms table is every 10th step of the run (the same numbers Fig. 5-8 show)."""
    every10 = steps.values[::10]
    np.testing.assert_array_equal(run.table[:, 1:4], steps.col("X", "Y", "Z")[::10])
    np.testing.assert_array_equal(run.table[:, 4:7], steps.col("pos_d_x", "pos_d_y", "pos_d_z")[::10])
    np.testing.assert_array_equal(run.table[:, 15:21], steps.wrench()[::10])
    np.testing.assert_array_equal(run.sliding, steps.sliding()[::10])
    assert len(every10) == len(run.table)


def test_initial_conditions(run):
    first = run.table[0]
    # P(0) = 0, Q(0) = identity, and the prefilter starts there, at rest (ERRATA 13).
    np.testing.assert_array_equal(first[1:7], 0.0)
    np.testing.assert_array_equal(first[7:15], [1, 0, 0, 0, 1, 0, 0, 0])
    # Its first command is hover: F = (0, 0, mg), M = 0, only rotors 11 and 12 (+Fz in (3)).
    mg = paper_model.MASS_KG * paper_model.GRAVITY_MPS2
    np.testing.assert_allclose(first[15:21], (0.0, 0.0, mg, 0.0, 0.0, 0.0), atol=1e-12)
    omega = first[COLUMNS.index("Omega1") :]
    np.testing.assert_allclose(omega, [0.0] * 10 + [math.sqrt(mg / (2 * paper_model.C_T))] * 2)


def close(actual: np.ndarray, expected: np.ndarray, atol: float) -> None:
    np.testing.assert_allclose(actual, expected, rtol=0, atol=atol)


def assert_steps_are_the_papers(steps, disturbances: bool = True) -> None:
    """Every step against the independent model, each from its own recorded state.

    Round-off bounds. One step is arithmetic at 2⁻⁵² relative on values up to 60 m, 60 m/s,
    230 m/s² and 1.2 kN, so the references, S, S', Γ₀Ω² and the next state agree to ~1e-14 of
    their size (ROUND_OFF allows 100×). Only the laws (47)/(58) magnify: K₁ S/‖S‖^½ has the
    slope k₁/‖S‖^½, so a ΔS ≈ c·ΔP_d + ΔV_d ≈ 1e-11 on the S' ≥ 1e-6 of the chatter band
    moves F_a by m·k₁·ΔS/‖S‖^½ ≤ 5.3·25·1e-11/1e-3 ≈ 1.3e-6 N, and the ΔS ≈ 1e-13 of S moves
    M_a by J·k₁·ΔS/‖S‖^½ ≈ 6e-9 N·m. Any change to an equation, a gain, a frame, the
    prefilter or the order of the loop (reference, control, ∫sgn update, allocation, plant)
    moves these by far more: by the tracking error at the least (µm, µrad).
    """
    model = paper_model.replay_steps(
        steps.state(), steps.sliding(), steps.wrench(), steps.rotor_speeds(), disturbances
    )
    ref = model.ref

    def same(actual: np.ndarray, expected: np.ndarray) -> None:
        close(actual, expected, ROUND_OFF * np.abs(expected).max())

    same(steps.col("pos_d_x", "pos_d_y", "pos_d_z"), ref.p_d)
    same(steps.col("vel_d_x", "vel_d_y", "vel_d_z"), ref.v_d)
    same(steps.col("acc_d_x", "acc_d_y", "acc_d_z"), ref.a_d)
    q_d = steps.col("q_d_0", "q_d_1", "q_d_2", "q_d_3")
    same(q_d * np.sign((q_d * ref.q_d).sum(1))[:, None], ref.q_d)  # Q and −Q: one attitude
    same(steps.col("omega_d_x", "omega_d_y", "omega_d_z"), ref.omega_d)
    same(steps.col("omega_dot_d_x", "omega_dot_d_y", "omega_dot_d_z"), ref.omega_dot_d)
    close(steps.sliding(), model.sliding, 1e-11)
    close(steps.wrench()[:, :3], model.wrench[:, :3], 2e-6)
    close(steps.wrench()[:, 3:], model.wrench[:, 3:], 1e-7)
    same(paper_model.C_T * steps.rotor_speeds() ** 2, model.thrust_n)
    state = steps.state()
    for block in (slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13)):  # P, V, Q, ω
        same(state[1:, block], model.next_state[:, block])


def test_every_step_is_the_papers_closed_loop(steps):
    assert_steps_are_the_papers(steps)


def test_disturbance_switch_at_system_level(fly_section_vi):
    """Without (76) every step is the paper's calm loop, and not its windy one: the switch
    reaches the plant, and nothing of (76) is left on."""
    _, calm = fly_section_vi(1.0, Disturbances.none())
    assert_steps_are_the_papers(calm, disturbances=False)
    with pytest.raises(AssertionError):
        assert_steps_are_the_papers(calm, disturbances=True)


def test_sliding_variables_settle_at_the_chatter_scale(steps):
    """|S_i| and |S'_i| ≤ (k1_i dt)² once settled (see CHATTER): from 50 ms after the start
    from rest, except the 0.2 s after the 5-s jump; within 0.2 s of the jump its filtered
    acceleration (228 m/s², 1/τ² of a 25-m step) is met in a few steps, at most by |S'| of
    a few times m·a·dt·dt/m (0.23 m/s) worth of error: bounded by 0.05 here."""
    t, s = np.arange(len(steps.values)) * DT, np.abs(steps.sliding())
    settled = (t >= 0.05) & ~((t >= 5.0) & (t < 5.2))
    assert np.all(s[settled] <= np.concatenate([CHATTER, CHATTER]))
    assert s[: round(0.005 / DT), 3:].max() > 1e-3  # reaching: S' starts off the surface
    assert s[(t >= 5.0) & (t < 5.2), 3:].max() > CHATTER.max()  # the jump throws it off


def test_position_error_is_the_first_order_filter_of_s_prime(steps):
    """(56) S' = Ṗ_e + C P_e, so on each axis P_e obeys Ṗ_e = −c P_e + S' (62), and
    |P_e(t)| ≤ e^{−c(t−t0)}|P_e(t0)| + sup|S'|/c. With S' held to the chatter scale after the
    jump, the error is within (k1 dt)²/c, 4.5e-5 m (X, Y) and 9.3e-5 m (Z), from 6 s on."""
    t = np.arange(len(steps.values)) * DT
    p_e = steps.col("X", "Y", "Z") - steps.col("pos_d_x", "pos_d_y", "pos_d_z")
    s_p = steps.sliding()[:, 3:]
    for t0 in (0.0, 5.2):
        bound = paper_model.first_order_bound(p_e, s_p, C, t, t0)
        assert np.all(np.abs(p_e[t >= t0]) <= bound + 1e-12), t0
    left_of_the_jump = math.exp(-C * (6.0 - 5.2)) * np.abs(p_e[t >= 5.2][0])
    assert np.all(np.abs(p_e[t >= 6.0]) <= left_of_the_jump + CHATTER / C)


def test_attitude_error_is_the_first_order_filter_of_s(steps):
    """(45) S = ω_e + c q_e and q̇_e = ½(q0e I + q_e×) ω_e give d|q_e|/dt = ½ q0e (q_eᵀS/|q_e|
    − c|q_e|) ≤ ½|S| − (c q0e,min/2)|q_e|, so |q_e(t)| ≤ e^{−(c q0e,min/2) t}|q_e(0)| +
    sup|S|/(c q0e,min); Q starts on Q_d, and the angle is 2 asin|q_e|."""
    t = np.arange(len(steps.values)) * DT
    q = steps.col("q0", "q1", "q2", "q3")
    q_d = steps.col("q_d_0", "q_d_1", "q_d_2", "q_d_3")
    angle = np.array([angle_between(tuple(a), tuple(b)) for a, b in zip(q, q_d)])
    q0e_min = math.cos(angle.max() / 2)
    vec_norm = np.sin(angle / 2)[:, None]
    s_norm = np.linalg.norm(steps.sliding()[:, :3], axis=1)[:, None]
    bound = paper_model.first_order_bound(vec_norm, s_norm / 2, C * q0e_min / 2, t, 0.0)
    assert np.all(vec_norm <= bound + 1e-12)
    assert angle.max() <= 2.0 * math.asin(np.linalg.norm(CHATTER) / (C * q0e_min))


def test_rotor_speeds_non_negative_and_one_per_pair(run):
    omega = run.table[:, COLUMNS.index("Omega1") :]
    assert np.all(omega >= 0.0) and np.all(np.isfinite(omega))
    for j, k in ROTOR_PAIRS:
        assert np.all(omega[:, j - 1] * omega[:, k - 1] == 0.0), (j, k)


def test_rotor_speeds_compose_the_commanded_wrench(run):
    """Γ₀ Ω² (19), Γ₀ built from (3)-(4) and (17) independently, is the commanded wrench."""
    omega = run.table[:, COLUMNS.index("Omega1") :]
    wrench = run.table[:, COLUMNS.index("Fx") : COLUMNS.index("Mz") + 1]
    produced = (paper_model.GAMMA0 @ (omega**2).T).T
    np.testing.assert_allclose(produced, wrench, atol=1e-12 * np.abs(wrench).max())


def test_force_peaks_come_from_the_5_s_jump(run, t):
    """ERRATA 13: the (25, 25, 20) jump at 5 s makes the force peaks of Fig. 6.

    Through 1/(τs+1)³ a unit step gives the velocity r² e^{−r}/(2τ) and the acceleration
    r e^{−r}(1 − r/2)/τ², r = (t − 5)/τ, largest at r = 2 − √2. X gets a 25-m step and the
    5 m/s ramp (its acceleration is 5× the step's velocity), Y a 25-m step, and the force is
    m·|(a_x, a_y, g)|. Budget for the rest, at the peak: the curvature of 25 cos(t − 5) adds
    25·x_step(r) < 0.6 m/s² (3 N), drag 0.25·|V_d| ≈ 4 N per axis, (76) 1 N per axis, and the
    STSMC terms m k₁ ‖S'‖^½ ≈ 13 N with ‖S'‖ ≲ 0.02 at the jump: 25 N, 1.5 % of the peak.
    """
    force = np.linalg.norm(run.table[:, 15:18], axis=1)
    r = 2.0 - math.sqrt(2.0)
    step_velocity = r * r * math.exp(-r) / (2.0 * TAU)
    step_acceleration = r * math.exp(-r) * (1.0 - r / 2.0) / TAU**2
    a_x, a_y = 25.0 * step_acceleration + 5.0 * step_velocity, 25.0 * step_acceleration
    expected_n = paper_model.MASS_KG * math.sqrt(a_x**2 + a_y**2 + paper_model.GRAVITY_MPS2**2)
    assert force.max() == pytest.approx(expected_n, rel=0.015)
    assert t[np.argmax(force)] == pytest.approx(5.0 + r * TAU, abs=0.01)  # rows are 10 ms apart
    # Long after the jump only the ramp, the cosine and gravity remain: m·|(0, 25, g)| at most.
    assert force[t >= 8.0].max() < paper_model.MASS_KG * math.hypot(25.0, paper_model.GRAVITY_MPS2)


def body_axes(run) -> np.ndarray:
    return np.array([to_dcm(tuple(q)) for q in run.table[:, 7:11]])  # columns: body x, y, z in ENU


def test_pitches_to_90_degrees_then_spins_about_body_z(run, t):
    """The pose of Fig. 8, against the filtered command; the angles the body reaches differ
    from the reference's by at most the attitude tracking error."""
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
    # ψ reached at 12 s against the filtered command ψ_d = π/4 (12 − 5 − 3τ − dt/2), both ends
    # off by at most the attitude error.
    psi_d = 0.25 * math.pi * (7.0 - 3.0 * TAU - DT / 2)
    assert nose_angle[-1] - nose_angle[t >= 5.0][0] == pytest.approx(psi_d, abs=2 * attitude_error(run).max())


def test_reference_quaternion_is_the_filtered_euler_command(run):
    """At 12 s the filtered Euler command is (0, π/2, ψ) with ψ = π/4(7 − 3τ − dt/2): a ramp
    through 1/(τs+1)³ lags by 3τ, the held samples by dt/2, and what is left of the steps of
    (74) has decayed as e^{−r}r² with r ≥ 7/τ = 44 (below 1e-15)."""
    psi = 0.25 * math.pi * (7.0 - 3.0 * TAU - DT / 2)
    expected = euler123_to_quat(0.0, 0.5 * math.pi, psi)
    assert angle_between(tuple(run.table[-1, 11:15]), expected) < 1e-10


def test_translation_follows_eq73(run, t):
    """X_d → 5t − 5(3τ + dt/2) and Y_d → 25 cos(t − 5) filtered; the vehicle is on them.

    Error budget, late in the run: the filter's transient from the 5-s jump has decayed as
    e^{−r} r² with r = 5/τ ≈ 31 (< 1e-10 m); holding each 1-ms command sample (ZOH) is a
    dt/2 delay times sinc(ω dt/2), an amplitude error of 25 (ω dt)²/24 ≈ 1e-6 m at ω = 1; and
    the vehicle is off its reference by its own tracking error.
    """
    x = run.column("X")
    tracking_m = position_error(run)[t >= 10.0].max()
    assert x[-1] == pytest.approx(5.0 * DURATION - 5.0 * (3.0 * TAU + DT / 2), abs=tracking_m + 1e-10)
    # 1/(τs+1)^3 at ω = 1 rad/s: gain (1+τ²)^(−3/2), phase −3 atan(τ).
    gain, lag = (1.0 + TAU * TAU) ** -1.5, 3.0 * math.atan(TAU)
    late = t >= 10.0
    y_expected = 25.0 * gain * np.cos(t[late] - 5.0 - lag - DT / 2)
    zoh_m = 25.0 * DT**2 / 24.0
    np.testing.assert_allclose(run.column("Y")[late], y_expected, rtol=0, atol=tracking_m + zoh_m + 1e-10)
    np.testing.assert_allclose(run.column("Yd")[late], y_expected, rtol=0, atol=zoh_m + 1e-10)


def test_summary_matches_the_run(run, t):
    s = summary(run)
    pos = position_error(run)
    assert s["duration_s"] == pytest.approx(DURATION)
    assert s["control_steps"] == 12000 and s["dt_s"] == 0.001
    assert s["position_error_m"]["max"] == pytest.approx(pos.max(), rel=1e-12)
    assert s["position_error_m"]["rms"] == pytest.approx(math.sqrt(np.mean(pos**2)), rel=1e-12)
    assert s["position_error_m"]["max_after_10s"] == pytest.approx(pos[t >= 10.0].max(), rel=1e-12)
    att = attitude_error(run)
    # summary.json's 2·acos(q0e) resolves ~3e-8 rad near zero (√(2·2⁻⁵²)·2).
    assert s["attitude_error_rad"]["max"] == pytest.approx(att.max(), abs=1e-7)
    omega = run.table[:, COLUMNS.index("Omega1") :]
    assert s["rotor_speed_peak"] == {f"Omega{i + 1}": pytest.approx(omega[:, i].max()) for i in range(12)}
    assert s["rotor_speed_min"] >= 0.0
    assert s["force_peak_n"]["Fz"] == pytest.approx(np.abs(run.column("Fz")).max())
    assert s["torque_peak_nm"]["My"] == pytest.approx(np.abs(run.column("My")).max())
    assert s["max_nose_elevation_deg"] > 89.0


def test_short_run_is_the_start_of_the_long_one(run):
    """A run shorter than 10 s has nothing after 10 s (null), and still pitched to 90°; it
    is the first 5 s of the 12-s run, bit for bit (the loop never looks ahead)."""
    short = run_paper_scenario(duration_s=5.0)
    np.testing.assert_array_equal(short.table, run.table[: len(short.table)])
    s = summary(short)
    assert s["position_error_m"]["max_after_10s"] is None
    assert s["position_error_m"]["max"] == position_error(run)[: len(short.table)].max()
    assert s["max_nose_elevation_deg"] > 85.0
