"""The paper's optimal allocation (23) + (33), against Γ₀ and an independent LP solve.

Γ₀ and Γ are built here from the printed (3), (4) and (17) (``tests/paper_model.py``), never
taken from the airframe under test: an error in the airframe's Γ₀ would otherwise sit on both
sides of every comparison and cancel.
"""

from __future__ import annotations

import math

import numpy as np
import paper_model
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from fofro_core import airframe
from fofro_core.airframe import ROTOR_PAIRS
from fofro_fc.allocation import AllocationError, ControlAllocator, PairwiseOptimalAllocator

AF = airframe.paper()
G0 = paper_model.GAMMA0
ALLOC = PairwiseOptimalAllocator(AF)
# Wrench scale: the paper run peaks near 1.2 kN and 37 N·m (Fig. 6), so span beyond that.
SCALE = np.array([1500.0, 1500.0, 1500.0, 60.0, 60.0, 60.0])


def allocate(w) -> np.ndarray:
    return np.array(ALLOC.allocate((w[0], w[1], w[2]), (w[3], w[4], w[5])))


def random_wrenches(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w = rng.uniform(-1.0, 1.0, (n, 6)) * SCALE
    # Mix in small and sparse wrenches too: single components, near-zero ones.
    w[: n // 10] *= 1e-6
    for i in range(6):
        w[n // 10 + i :: 37, [k for k in range(6) if k != i]] = 0.0
    return w


def test_allocator_interface():
    assert isinstance(ALLOC, ControlAllocator)
    assert ALLOC.airframe is AF


def test_zero_wrench_gives_all_rotors_off():
    assert allocate(np.zeros(6)).tolist() == [0.0] * 12


def test_batch_reproduces_wrench_pairs_and_signs():
    w = random_wrenches(4000, seed=7)
    omega = np.array([allocate(row) for row in w])
    assert omega.shape == (4000, 12)
    assert np.all(np.isfinite(omega))
    assert np.all(omega >= 0.0)
    produced = (G0 @ (omega**2).T).T
    # Round-off: relative to the wrench magnitude (and never worse than 1e-12 N absolute).
    err = np.abs(produced - w).max(axis=1) / np.maximum(np.abs(w).max(axis=1), 1e-9)
    assert err.max() < 1e-13, err.max()
    # At most one rotor of each opposed pair spins (33).
    for j, k in ROTOR_PAIRS:
        assert np.all(omega[:, j - 1] * omega[:, k - 1] == 0.0), (j, k)


@settings(max_examples=500, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=6, max_size=6), st.integers(-6, 3))
def test_hypothesis_reproduces_wrench(unit, exponent):
    w = np.array(unit) * SCALE * 10.0**exponent
    omega = allocate(w)
    assert np.all(np.isfinite(omega)) and np.all(omega >= 0.0)
    produced = G0 @ omega**2
    # (+1e-300: squaring a subnormal √c loses relative precision; nothing physical is that small)
    np.testing.assert_allclose(produced, w, rtol=0, atol=1e-13 * np.abs(w).max() + 1e-300)
    for j, k in ROTOR_PAIRS:
        assert omega[j - 1] == 0.0 or omega[k - 1] == 0.0


def test_equals_independent_minimum_energy_linprog():
    """min Σ u_i with u_i = Ω_i² ≥ 0 subject to Γ₀ u = w (HiGHS), on random wrenches."""
    w = random_wrenches(300, seed=11)
    for row in w:
        res = linprog(
            np.ones(12),
            A_eq=G0,
            b_eq=row,
            bounds=[(0.0, None)] * 12,
            method="highs",
            options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
        )
        assert res.status == 0, res.message
        omega_lp = np.sqrt(np.maximum(res.x, 0.0))
        omega = allocate(row)
        np.testing.assert_allclose(omega, omega_lp, rtol=1e-6, atol=1e-6 * omega.max())
        # The energy Σ Ω² is the LP optimum.
        assert np.sum(omega**2) == pytest.approx(res.fun, rel=1e-9)


def test_pair_differences_are_eq23():
    rng = np.random.default_rng(5)
    gamma_inv = np.linalg.inv(paper_model.GAMMA)
    for _ in range(200):
        w = rng.uniform(-1.0, 1.0, 6) * SCALE
        c = ALLOC.pair_differences(tuple(w[:3]), tuple(w[3:]))
        np.testing.assert_allclose(c, gamma_inv @ w, atol=1e-12 * np.abs(w).max())
        omega = allocate(w)
        for kk, (j, k) in enumerate(ROTOR_PAIRS):
            # (33): Ω_j = √c_k if c_k ≥ 0 else Ω_{j+2} = √−c_k.
            if c[kk] >= 0.0:
                assert omega[j - 1] == math.sqrt(c[kk]) and omega[k - 1] == 0.0
            else:
                assert omega[j - 1] == 0.0 and omega[k - 1] == math.sqrt(-c[kk])


def test_hover_wrench_spins_the_upward_rotors():
    """Level hover: F = (0, 0, mg). From (3), +Fz comes from rotors 11 and 12 only."""
    mg = AF.mass_kg * AF.gravity_mps2
    omega = allocate([0.0, 0.0, mg, 0.0, 0.0, 0.0])
    expected = math.sqrt(mg / (2.0 * AF.thrust_coefficient))
    assert omega[10] == pytest.approx(expected, rel=1e-14)
    assert omega[11] == pytest.approx(expected, rel=1e-14)
    assert omega[10] == pytest.approx(7.20951455, rel=1e-8)  # as in the paper run's first row
    assert np.all(np.delete(omega, [10, 11]) == 0.0)


@pytest.mark.parametrize("index,name", list(enumerate(["Fx", "Fy", "Fz", "Mx", "My", "Mz"])))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_wrench_is_refused_naming_the_component(index, name, bad):
    w = [10.0, -5.0, 40.0, 1.0, -2.0, 0.5]
    w[index] = bad
    with pytest.raises(AllocationError, match=rf"\b{name}\b") as info:
        ALLOC.allocate(tuple(w[:3]), tuple(w[3:]))
    assert str(bad) in str(info.value)


def test_overflowing_finite_wrench_is_refused_not_nan():
    w = (1e308, -1e308, 1e308)
    with pytest.raises(AllocationError):
        ALLOC.allocate(w, (1e308, 1e308, -1e308))
