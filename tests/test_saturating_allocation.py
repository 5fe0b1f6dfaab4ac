"""Saturation-aware allocation (issue 10) against scipy's bounded least squares.

The allocator's answer to a wrench it cannot make is the lexicographic optimum over the pair
efforts c in their box: the best torque, then the best force given that torque. Both levels are
checked with ``lsq_linear`` (BVLS, an active-set method), independently of the allocator's
geometry:

1. Torque: ``lsq_linear`` on the torque rows of Γ over the box gives the best reachable torque
   error and the torque m* that achieves it (unique: the projection onto a convex set).
2. Force given m*: c is optimal for min |Fc − F*|² s.t. Tc = m*, c in the box (a convex QP) iff
   the KKT conditions hold: Fᵀ(Fc − F*) + Tᵀμ + ν = 0 with ν_i ≥ 0 where c_i is at its upper
   bound, ≤ 0 at its lower bound, 0 inside. ``nnls`` (Lawson-Hanson, with μ split into two
   non-negative parts) finds the best such (μ, ν); its residual must vanish. A penalty solve
   (``lsq_linear`` with the torque rows weighted by λ) cross-checks from below: its force error
   f_λ and torque residual r bound the optimum by convexity of the value function
   V(r) = min{|Fc − F*|² : Tc = m* + r}, whose subgradient at r is −2λ²r: V(0) ≥ f_λ² + 2λ²|r|².

Tolerances: the allocator forms c = Γ⁻¹w and Γc in double precision with κ(Γ) < 100, so each is
good to about 6κε ≈ 1.3e-13 of the largest magnitude involved (wrench or box, ``scale``).
Checks on wrenches use ``ROUND`` = 1e-11 of that scale, a bound is "active" within 1e-9 of it,
and the KKT residual must be below 1e-9 of the gradient's size.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear, nnls

from fofro_core import airframe
from fofro_core.airframe import ROTOR_PAIRS
from fofro_fc.allocation import AllocationError, ControlAllocator, PairwiseOptimalAllocator
from fofro_fc.rotor_limits import RotorIndexError
from fofro_fc.saturating_allocation import SaturatingPairAllocator

ROUND = 1e-11
PENALTY = 1e4  # λ

PAPER = airframe.paper()
REALISTIC = airframe.realistic()
# Parallel torque generators share zonotope edges: L1 = L2 pairs (1,3)-(5,7) and (2,4)-(6,8),
# C_M² = C_T² L1 L2 pairs (1,3)-(6,8) and (5,7)-(2,4).
SYMMETRIC_ARMS = replace(REALISTIC, name="L1=L2", arm_top_m=0.25, arm_bottom_m=0.25)
CROSS_PARALLEL = replace(REALISTIC, name="CM2=CT2L1L2", torque_coefficient=0.5 * math.sqrt(0.35 * 0.15))
AIRFRAMES = {af.name: af for af in (PAPER, REALISTIC, SYMMETRIC_ARMS, CROSS_PARALLEL)}


def wrench_of(speeds, af) -> np.ndarray:
    return af.gamma0() @ np.square(speeds)


def reduced(af, bounds, w):
    """Γ, bounds and wrench without the pairs fixed at 0 (both rotors failed): lsq_linear
    wants lo < hi."""
    lo, hi = np.array(bounds).T
    free = lo < hi
    gamma = af.gamma()
    return gamma[:, free], lo[free], hi[free], w - gamma[:, ~free] @ lo[~free], free


def best_torque(af, bounds, w):
    """(best torque error, the torque m* achieving it) over the box, by lsq_linear."""
    gamma, lo, hi, w, _ = reduced(af, bounds, w)
    res = lsq_linear(gamma[3:], w[3:], bounds=(lo, hi), method="bvls", tol=1e-15)
    m_star = gamma[3:] @ res.x
    return float(np.linalg.norm(m_star - w[3:])), m_star


def kkt_residual(af, bounds, w, c) -> tuple[float, float]:
    """Residual of the KKT conditions of min |Fc − F*|² s.t. Tc = Tc_given, c in the box, at c
    (module docstring), and the size of the gradient it is measured against."""
    gamma, lo, hi, w, free = reduced(af, bounds, w)
    c = np.asarray(c)[free]
    forces, torques = gamma[:3], gamma[3:]
    grad = forces.T @ (forces @ c - w[:3])
    near = 1e-9 * max(np.abs(w).max(), np.abs(hi).max(), 1.0)
    # Non-negative unknowns for NNLS: μ = μ⁺ − μ⁻, and ν_i = +ν⁺ at an upper bound, −ν⁻ at a
    # lower one.
    columns = [torques.T, -torques.T]
    for i in range(len(c)):
        for at_bound, sign in ((c[i] >= hi[i] - near, 1.0), (c[i] <= lo[i] + near, -1.0)):
            if at_bound:
                e = np.zeros((len(c), 1))
                e[i] = sign
                columns.append(e)
    matrix = np.hstack(columns)
    _, residual = nnls(matrix, -grad)
    return float(residual), float(np.linalg.norm(grad))


def penalty_lower_bound(af, bounds, w, m_star) -> float:
    """f_λ² + 2λ²|r|² ≤ the best force error² given m* (module docstring)."""
    gamma, lo, hi, w, _ = reduced(af, bounds, w)
    stacked = np.vstack([PENALTY * gamma[3:], gamma[:3]])
    target = np.concatenate([PENALTY * m_star, w[:3]])
    res = lsq_linear(stacked, target, bounds=(lo, hi), method="bvls", tol=1e-15)
    f2 = float(np.sum((gamma[:3] @ res.x - w[:3]) ** 2))
    r2 = float(np.sum((gamma[3:] @ res.x - m_star) ** 2))
    return f2 + 2.0 * PENALTY**2 * r2


def check_physical(alloc: SaturatingPairAllocator, result, af) -> None:
    speeds = np.array(result.rotor_speeds)
    assert np.all(np.isfinite(speeds))
    assert np.all(speeds <= af.rotor_speed_limit)  # never above the limit, not even by an ulp
    for rotor in range(1, 13):
        if rotor in alloc.failed_rotors:
            assert speeds[rotor - 1] == 0.0
        else:
            assert speeds[rotor - 1] >= af.omega_min
    # The wrench reported is the one the speeds make.
    achieved = np.array([*result.force_flu_n, *result.torque_flu_nm])
    scale = max(np.abs(achieved).max(), af.rotor_speed_limit**2)
    np.testing.assert_allclose(wrench_of(speeds, af), achieved, rtol=0, atol=ROUND * scale)


failure_sets = st.sampled_from([(), (11,), (9,), (1,), (4,), (6, 11), (2, 7, 12), (9, 11)])


# ---------------------------------------------------------------- the paper's limit-free case


def test_interface():
    alloc = SaturatingPairAllocator(REALISTIC)
    assert isinstance(alloc, ControlAllocator)
    res = alloc.allocate_wrench((0.0, 0.0, 52.0), (0.0, 0.0, 0.0))
    assert alloc.allocate((0.0, 0.0, 52.0), (0.0, 0.0, 0.0)) == res.rotor_speeds
    assert not res.saturated and res.force_flu_n == (0.0, 0.0, 52.0)


def test_paper_airframe_is_bit_identical_to_eq33_within_the_link_range():
    """No omega_max, idle 0: inside the link's full scale the allocator is (23) + (33)."""
    sat, paper = SaturatingPairAllocator(PAPER), PairwiseOptimalAllocator(PAPER)
    rng = np.random.default_rng(3)
    # The paper run peaks at |F| 1.2 kN, |M| 37 N·m, rotor speed 36.3 < 50.
    w = rng.uniform(-1.0, 1.0, (5000, 6)) * [1200.0, 1200.0, 1200.0, 40.0, 40.0, 40.0]
    for row in w:
        f, m = tuple(row[:3]), tuple(row[3:])
        res = sat.allocate_wrench(f, m)
        if max(paper.allocate(f, m)) <= PAPER.rotor_speed_max:
            assert res.rotor_speeds == paper.allocate(f, m)
            assert not res.saturated and res.force_flu_n == f and res.torque_flu_nm == m


# ---------------------------------------------------------------- feasible wrenches


@settings(max_examples=300, deadline=None)
@given(
    name=st.sampled_from(sorted(AIRFRAMES)),
    failed=failure_sets,
    unit=st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6),
)
def test_reachable_wrenches_are_reproduced_exactly(name, failed, unit):
    af = AIRFRAMES[name]
    alloc = SaturatingPairAllocator(af, failed)
    lo, hi = np.array(alloc.limits.bounds).T
    c = lo + np.array(unit) * (hi - lo)  # any point of the box
    w = af.gamma() @ c
    res = alloc.allocate_wrench(tuple(w[:3]), tuple(w[3:]))
    check_physical(alloc, res, af)
    scale = max(np.abs(w).max(), af.rotor_speed_limit**2)
    produced = wrench_of(res.rotor_speeds, af)
    np.testing.assert_allclose(produced, w, rtol=0, atol=ROUND * scale)
    if res.saturated:  # only a point on the box's boundary, pushed out by round-off
        assert np.min(np.minimum(c - lo, hi - c)) <= ROUND * scale


# ---------------------------------------------------------------- out of reach


def check_lexicographic(af, failed, w) -> bool:
    """The allocation of ``w`` is physical, and, if saturated, the torque is the best reachable
    and the force the best given that torque (module docstring). Returns ``saturated``."""
    alloc = SaturatingPairAllocator(af, failed)
    res = alloc.allocate_wrench(tuple(w[:3]), tuple(w[3:]))
    check_physical(alloc, res, af)
    if not res.saturated:
        return False
    best_torque_error, m_star = best_torque(af, alloc.limits.bounds, w)
    achieved = np.array([*res.force_flu_n, *res.torque_flu_nm])
    scale = max(np.abs(w).max(), np.abs(achieved).max(), af.rotor_speed_limit**2)
    # 1. Torque first: no worse than the best reachable (and so equal to it: m* is unique).
    torque_error = np.linalg.norm(achieved[3:] - w[3:])
    assert torque_error <= best_torque_error + ROUND * scale
    np.testing.assert_allclose(achieved[3:], m_star, rtol=0, atol=1e-9 * scale)
    # 2. Then the best force given that torque: a KKT certificate, and the penalty bound.
    efforts = np.linalg.solve(af.gamma(), achieved)
    residual, size = kkt_residual(af, alloc.limits.bounds, w, efforts)
    assert residual <= 1e-9 * max(size, 1.0)
    f2 = float(np.sum((achieved[:3] - w[:3]) ** 2))
    assert f2 >= penalty_lower_bound(af, alloc.limits.bounds, w, m_star) - ROUND * scale**2
    return True


@settings(max_examples=500, deadline=None)
@given(
    name=st.sampled_from(sorted(AIRFRAMES)),
    failed=failure_sets,
    direction=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    force_scale=st.floats(0.0, 5000.0),
    torque_scale=st.floats(0.0, 3000.0),
)
def test_out_of_reach_torque_first_then_force_as_lsq_linear(
    name, failed, direction, force_scale, torque_scale
):
    w = np.array(direction) * ([force_scale] * 3 + [torque_scale] * 3)
    assume(check_lexicographic(AIRFRAMES[name], failed, w))


@settings(max_examples=300, deadline=None)
@given(
    name=st.sampled_from(sorted(AIRFRAMES)),
    failed=failure_sets,
    normal_angle=st.floats(0.0, 2.0 * math.pi),
    inset_exponent=st.floats(-13.0, -5.0),
    outside=st.booleans(),
    force=st.lists(st.floats(-3000.0, 3000.0), min_size=3, max_size=3),
)
def test_torques_a_hair_from_the_reachable_boundary(
    name, failed, normal_angle, inset_exponent, outside, force
):
    """The thin cases: (M_x, M_y) just inside or just outside the torque zonotope, where the
    box points making it shrink to a sliver, with a force out of reach."""
    af = AIRFRAMES[name]
    bounds = np.array(SaturatingPairAllocator(af, failed).limits.bounds[:4])
    columns = af.gamma()[3:5, :4]
    normal = np.array([math.cos(normal_angle), math.sin(normal_angle)])
    support = np.where(normal @ columns > 0.0, bounds[:, 1], bounds[:, 0])  # extreme box vertex
    centre = columns @ bounds.mean(axis=1)
    edge = columns @ support
    factor = 1.0 + (1.0 if outside else -1.0) * 10.0**inset_exponent
    torque = centre + factor * (edge - centre)
    check_lexicographic(af, failed, np.array([*force, *torque, 0.0]))


def test_a_torque_out_of_reach_is_projected_and_the_force_follows():
    """Ask for 10× the yaw torque the z pairs can make: M_z goes to the end of its span, M_x and
    M_y are met exactly, and the force is the best the remaining freedom allows."""
    af = REALISTIC
    alloc = SaturatingPairAllocator(af)
    top = af.omega_max**2 - af.omega_min**2
    mz_max = 2.0 * af.torque_coefficient * top  # c5 = +top, c6 = −top
    res = alloc.allocate_wrench((0.0, 0.0, 0.0), (3.0, -2.0, 10.0 * mz_max))
    assert res.saturated
    assert res.torque_flu_nm[2] == pytest.approx(mz_max, rel=1e-12)
    assert res.torque_flu_nm[:2] == pytest.approx((3.0, -2.0), abs=1e-9)
    # At the end of the span c5 = −c6, so F_z = −C_T (c5 + c6) = 0: the commanded force.
    assert res.force_flu_n == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    speeds = res.rotor_speeds
    assert speeds[8] == speeds[11] == pytest.approx(af.omega_max, rel=1e-15)  # Ω9, Ω12 at the limit


def test_level_hover_needs_rotors_11_and_12_and_is_lost_with_11():
    af = REALISTIC
    mg = af.mass_kg * af.gravity_mps2
    alloc = SaturatingPairAllocator(af)
    res = alloc.allocate_wrench((0.0, 0.0, mg), (0.0, 0.0, 0.0))
    assert not res.saturated
    alloc.exclude_rotors({11})
    res = alloc.allocate_wrench((0.0, 0.0, mg), (0.0, 0.0, 0.0))
    assert res.saturated and res.rotor_speeds[10] == 0.0
    # Torque first: zero yaw torque holds, at the price of the lift: with rotor 9 at idle
    # (c5 = Ω²min) and c6 = c5 for M_z = 0, the body force is −2 C_T Ω²min, not +mg.
    assert res.torque_flu_nm == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert res.force_flu_n[2] == pytest.approx(-2.0 * af.thrust_coefficient * af.omega_min**2, rel=1e-12)
    alloc.exclude_rotors(())
    assert not alloc.allocate_wrench((0.0, 0.0, mg), (0.0, 0.0, 0.0)).saturated


@pytest.mark.parametrize("rotor", range(1, 13))
def test_a_failed_rotor_never_spins_and_its_pair_keeps_one_direction(rotor):
    af = REALISTIC
    alloc = SaturatingPairAllocator(af, {rotor})
    k = next(i for i, pair in enumerate(ROTOR_PAIRS) if rotor in pair)
    lo, hi = alloc.limits.bounds[k]
    top, floor = af.omega_max**2, af.omega_min**2
    assert (lo, hi) == ((floor, top) if rotor == ROTOR_PAIRS[k][1] else (-top, -floor))
    rng = np.random.default_rng(rotor)
    for w in rng.normal(size=(300, 6)) * [200.0, 200.0, 200.0, 30.0, 30.0, 30.0]:
        res = alloc.allocate_wrench(tuple(w[:3]), tuple(w[3:]))
        assert res.rotor_speeds[rotor - 1] == 0.0
        check_physical(alloc, res, af)


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize("bad", [0, 13, -1, 2.0, "3", True])
def test_unknown_rotor_is_refused_and_changes_nothing(bad):
    alloc = SaturatingPairAllocator(REALISTIC, {4})
    with pytest.raises(RotorIndexError, match=repr(bad).replace("(", r"\(")):
        alloc.exclude_rotors([1, bad])
    assert alloc.failed_rotors == {4}


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_wrench_is_refused(bad):
    alloc = SaturatingPairAllocator(REALISTIC)
    with pytest.raises(AllocationError, match="Mx"):
        alloc.allocate_wrench((0.0, 0.0, 50.0), (bad, 0.0, 0.0))
