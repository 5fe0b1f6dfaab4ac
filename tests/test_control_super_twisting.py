"""The one super-twisting core (fofro_fc.control.super_twisting, integrate_sign) against (47)/(58)
and ERRATA 10, computed here independently with numpy."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fofro_fc.control import integrate_sign, super_twisting

values = st.floats(-50.0, 50.0, allow_nan=False)
gains = st.floats(0.0, 200.0, allow_nan=False)
vec = st.tuples(values, values, values)


@given(vec, st.tuples(gains, gains, gains), st.tuples(gains, gains, gains), vec)
@settings(max_examples=300, deadline=None)
def test_terms_and_integral_step(s, k1, k2, integral0):
    dt = 1e-3
    integral = list(integral0)
    out = super_twisting(s, k1, k2, integral)
    integrate_sign(integral, s, dt)
    s_, k1_, k2_, i_ = (np.array(v) for v in (s, k1, k2, integral0))
    norm = np.linalg.norm(s_)  # ERRATA 10: the norm of the whole vector
    root_term = -k1_ * s_ / np.sqrt(norm) if norm > 0.0 else np.zeros(3)
    np.testing.assert_allclose(out[:3], root_term, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out[3:], k2_ * i_, rtol=1e-15)  # the integral before the step
    np.testing.assert_allclose(integral, i_ + np.sign(s_) * dt, rtol=1e-15)  # sgn(0) = 0


def test_zero_sliding_variable_is_finite_and_leaves_the_integral():
    integral = [0.25, -0.5, 0.0]
    out = super_twisting((0.0, 0.0, 0.0), (1.0, 2.0, 3.0), (4.0, 5.0, 6.0), integral)
    integrate_sign(integral, (0.0, 0.0, 0.0), 1e-3)
    assert out == (-0.0, -0.0, -0.0, 1.0, -2.5, 0.0)
    assert integral == [0.25, -0.5, 0.0]


@given(vec, vec, st.tuples(st.booleans(), st.booleans(), st.booleans()))
@settings(max_examples=200, deadline=None)
def test_held_axes_keep_their_integral_and_the_others_step(s, integral0, hold):
    """Conditional integration: a held axis keeps its value exactly, the others take the same
    step as without any hold, bit for bit."""
    held, free = list(integral0), list(integral0)
    integrate_sign(held, s, 1e-3, hold)
    integrate_sign(free, s, 1e-3)
    for i in range(3):
        assert held[i] == (integral0[i] if hold[i] else free[i])
