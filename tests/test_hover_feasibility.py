"""Hover feasibility after rotor loss (issue 10): the closed form against the linear program over
Γ₀'s remaining columns, the issue's claims, and the re-orientation search against brute force."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from fofro_core import airframe
from fofro_core.quaternion import angle_between, exp_map, normalized
from fofro_fc.hover_feasibility import (
    AXIS_UP,
    FEASIBLE_TOL,
    body_up,
    feasibility_table,
    format_table,
    hover_margin,
    hover_margin_lp,
    nearest_hover_attitude,
)

PAPER = airframe.paper()
REALISTIC = airframe.realistic()
AIRFRAMES = {"paper": PAPER, "realistic": REALISTIC}
LEVEL, UPSIDE_DOWN = AXIS_UP["level (+z up)"], AXIS_UP["upside down (-z up)"]
SIDES = [AXIS_UP[k] for k in ("nose up (+x up)", "nose down (-x up)", "left side up (+y up)",
                              "right side up (-y up)")]  # fmt: skip

unit_vectors = (
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)
    .filter(lambda v: math.hypot(*v) > 0.1)
    .map(lambda v: tuple(np.array(v) / np.linalg.norm(v)))
)
failure_sets = st.sampled_from([(), *((r,) for r in range(1, 13)), (3, 8), (9, 12), (1, 3), (2, 6, 10)])


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(sorted(AIRFRAMES)), up=unit_vectors, failed=failure_sets)
def test_closed_form_margin_is_the_linear_program(name, up, failed):
    af = AIRFRAMES[name]
    lp, closed = hover_margin_lp(af, up, failed), hover_margin(af, up, failed)
    if lp == -math.inf:  # a pair lost entirely and the hover needs it
        assert closed == -math.inf
    else:
        assert closed == pytest.approx(lp, abs=1e-9)


def test_without_failures_every_attitude_hovers_with_a_wide_margin():
    for af in AIRFRAMES.values():
        for up in AXIS_UP.values():
            assert hover_margin_lp(af, up) > 0.4


@pytest.mark.parametrize("name", sorted(AIRFRAMES))
def test_losing_rotor_11_loses_level_hover_but_upside_down_stays(name):
    """Issue 10: with rotor 11 gone there is no body +z lift without yaw torque."""
    af = AIRFRAMES[name]
    assert hover_margin_lp(af, LEVEL, {11}) < -0.02
    assert hover_margin_lp(af, UPSIDE_DOWN, {11}) > 0.02
    # Hand check, closed form: upside down rotors 9 and 10 carry c5 = c6 = m g/(2 C_T) each,
    # rotor 9 alone in its pair: margin min(c5 − Ω²min, Ω²max − c5)/(Ω²max − Ω²min).
    c5 = af.mass_kg * af.gravity_mps2 / (2.0 * af.thrust_coefficient)
    lo, hi = af.omega_min**2, af.rotor_speed_limit**2
    assert hover_margin_lp(af, UPSIDE_DOWN, {11}) == pytest.approx(
        min(c5 - lo, hi - c5) / (hi - lo), rel=1e-9
    )


def test_paper_airframe_after_rotor_11_hovers_on_any_side():
    """With idle 0 (the paper), a side hover needs no z-pair effort: feasible, at margin 0
    (rotor 9 idles at 0, its limit). With the realistic idle rotor 9 must spin, so the vehicle
    must tip a little further over."""
    for up in SIDES:
        assert hover_margin_lp(PAPER, up, {11}) == pytest.approx(0.0, abs=FEASIBLE_TOL)
        assert hover_margin_lp(REALISTIC, up, {11}) < 0.0


@pytest.mark.parametrize("name", sorted(AIRFRAMES))
def test_losing_rotor_9_keeps_level_hover(name):
    af = AIRFRAMES[name]
    margin = hover_margin_lp(af, LEVEL, {9})
    assert margin > 0.02
    # Rotor 11 alone in its pair carries c5 = −m g/(2 C_T).
    c5 = af.mass_kg * af.gravity_mps2 / (2.0 * af.thrust_coefficient)
    lo, hi = af.omega_min**2, af.rotor_speed_limit**2
    assert margin == pytest.approx(min(c5 - lo, hi - c5) / (hi - lo), rel=1e-9)
    hover = nearest_hover_attitude(af, (1.0, 0.0, 0.0, 0.0), {9})
    assert hover is not None and hover.angle_rad == 0.0 and hover.attitude == (1.0, 0.0, 0.0, 0.0)


# ---------------------------------------------------------------- re-orientation


def fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


SPHERE = fibonacci_sphere(60_000)  # spacing about √(4π/n) = 0.014 rad
SPACING = math.sqrt(4.0 * math.pi / len(SPHERE))


def margins_on_sphere(af, rotor) -> np.ndarray:
    """:func:`hover_margin` for every point of :data:`SPHERE` with one rotor lost, vectorised
    (the closed form is checked against the LP above)."""
    from fofro_core.airframe import ROTOR_PAIRS

    c = SPHERE @ (af.mass_kg * af.gravity_mps2 * np.linalg.inv(af.gamma())[:, :3]).T
    lo, hi = af.omega_min**2, af.rotor_speed_limit**2
    slack = 0.5 * (hi - lo - np.abs(c))
    k = next(i for i, pair in enumerate(ROTOR_PAIRS) if rotor in pair)
    alone = c[:, k] if rotor == ROTOR_PAIRS[k][1] else -c[:, k]  # the partner's Ω²
    slack[:, k] = np.minimum(alone - lo, hi - alone)
    return slack.min(axis=1) / (hi - lo)


MARGIN_CACHE: dict = {}


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(sorted(AIRFRAMES)),
    rotor=st.integers(1, 12),
    rotvec=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    min_margin=st.sampled_from([0.0, 0.005, 0.02]),
)
# Found by a loaded suite run: a target 1.4e-6 rad from a boundary, where the step back below
# is 1.4e-10 rad and the margin there 1.2e-12, both below the tolerance of the checks.
@example(name="paper", rotor=5, rotvec=[1e-06, 1e-06, 0.0], min_margin=0.0)
def test_nearest_hover_attitude_against_brute_force(name, rotor, rotvec, min_margin):
    af = AIRFRAMES[name]
    target = normalized(exp_map(tuple(rotvec)))
    hover = nearest_hover_attitude(af, target, {rotor}, min_margin)
    key = (name, rotor)
    if key not in MARGIN_CACHE:
        MARGIN_CACHE[key] = margins_on_sphere(af, rotor)
    margins = MARGIN_CACHE[key]
    u_t = np.array(body_up(target))
    ok = margins >= min_margin
    if hover is None:
        assert not ok.any()
        return
    # What it returns is true: the angle is the geodesic one, the margin is the LP's, and both
    # meet the request.
    assert angle_between(target, hover.attitude) == pytest.approx(hover.angle_rad, abs=1e-9)
    np.testing.assert_allclose(body_up(hover.attitude), hover.up_flu, atol=1e-12)
    assert hover.margin >= min_margin - 1e-9
    assert hover_margin_lp(af, hover.up_flu, {rotor}) == pytest.approx(hover.margin, abs=1e-9)
    # Nothing on the sphere that hovers with that margin is nearer; the sphere's nearest is
    # within its spacing.
    if ok.any():
        brute = float(np.arccos(np.clip(SPHERE[ok] @ u_t, -1.0, 1.0)).min())
        assert hover.angle_rad <= brute + 1e-9
        assert brute - hover.angle_rad <= 2.0 * SPACING
    if hover.angle_rad > 0.0:
        # Just short of it, along the same geodesic, the margin is not there yet (to within the
        # 1e-9 it is met to above).
        nearer = np.array(hover.up_flu) + 1e-4 * (u_t - np.array(hover.up_flu))
        assert hover_margin(af, nearer / np.linalg.norm(nearer), {rotor}) < min_margin + 1e-9


def test_a_target_that_hovers_is_kept():
    target = normalized(exp_map((0.3, -0.2, 1.0)))
    hover = nearest_hover_attitude(REALISTIC, target, {9})
    assert hover is not None and hover.attitude == target and hover.angle_rad == 0.0


def test_rotor_11_from_level_tips_past_the_side():
    """Level hover needs rotor 11; the nearest hover with margin is tipped past 90°, body up
    below the horizon by exactly what gives rotor 9 its margin."""
    af = REALISTIC
    hover = nearest_hover_attitude(af, (1.0, 0.0, 0.0, 0.0), {11}, 0.005)
    assert hover is not None
    lo, hi = af.omega_min**2, af.omega_max**2
    c5 = lo + 0.005 * (hi - lo)  # rotor 9 at its margin; c5 = c6 = −m g u_z/(2 C_T)
    expected_uz = -2.0 * af.thrust_coefficient * c5 / (af.mass_kg * af.gravity_mps2)
    assert hover.up_flu[2] == pytest.approx(expected_uz, rel=1e-9)
    assert hover.angle_rad == pytest.approx(math.acos(expected_uz), rel=1e-9)
    assert hover.margin == pytest.approx(0.005, rel=1e-9)


def test_no_attitude_when_the_margin_asked_is_out_of_reach():
    assert nearest_hover_attitude(REALISTIC, (1.0, 0.0, 0.0, 0.0), {11}, 0.3) is None
    with pytest.raises(ValueError, match="min_margin"):
        nearest_hover_attitude(REALISTIC, (1.0, 0.0, 0.0, 0.0), {11}, math.nan)


def test_table_has_a_row_per_loss_and_prints():
    rows = feasibility_table(PAPER)
    assert [r.failed_rotor for r in rows] == [None, *range(1, 13)]
    row11 = rows[11]
    assert row11.margins["level (+z up)"] < 0.0 and row11.margins["upside down (-z up)"] > 0.0
    text = format_table(PAPER, rows, 0.005)
    assert len(text.splitlines()) == 2 + 13


def test_module_prints_the_table_and_refuses_a_bad_airframe():
    ok = subprocess.run([sys.executable, "-m", "fofro_fc.hover_feasibility", "--airframe", "realistic"],
                        capture_output=True, text=True, timeout=60)  # fmt: skip
    assert ok.returncode == 0, ok.stderr
    assert "fofro-realistic" in ok.stdout and len(ok.stdout.splitlines()) == 15
    bad = subprocess.run([sys.executable, "-m", "fofro_fc.hover_feasibility", "--airframe", "/no/such.toml"],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and "/no/such.toml" in bad.stderr and "Traceback" not in bad.stderr
