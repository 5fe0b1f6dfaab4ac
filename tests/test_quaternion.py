"""Quaternion algebra (fofro_core.quaternion) against eq. (1), (63) and scipy.

scipy's Rotation is scalar-last ``(x, y, z, w)``; the project is scalar-first (DESIGN.md), so
every comparison below reorders explicitly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fofro_core import quaternion as qt

angles = st.floats(-4.0 * math.pi, 4.0 * math.pi, allow_nan=False, allow_infinity=False)
components = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
vectors = st.tuples(*(st.floats(-100.0, 100.0, allow_nan=False) for _ in range(3)))


@st.composite
def unit_quaternions(draw):
    q = [draw(components) for _ in range(4)]
    n = math.sqrt(sum(x * x for x in q))
    if n < 1e-3:
        q, n = [1.0, 0.0, 0.0, 0.0], 1.0
    return tuple(x / n for x in q)


def to_scipy(q):
    """Scalar-first → scipy Rotation (scalar-last)."""
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def dcm_eq1(q) -> np.ndarray:
    """Eq. (1) written out: (q0² − qᵀq) I + 2 q qᵀ + 2 q0 q×, with q× from (2)."""
    q0 = q[0]
    v = np.array(q[1:])
    cross = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return (q0 * q0 - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) + 2.0 * q0 * cross


def same_rotation(a, b, tol=1e-12) -> bool:
    """Q and −Q are one attitude (ERRATA 15)."""
    a, b = np.asarray(a), np.asarray(b)
    return min(np.max(np.abs(a - b)), np.max(np.abs(a + b))) < tol


@settings(max_examples=200, deadline=None)
@given(unit_quaternions(), vectors)
def test_dcm_is_eq1_and_matches_scipy_and_rotate(q, v):
    c = np.array(qt.to_dcm(q))
    np.testing.assert_allclose(c, dcm_eq1(q), atol=1e-14)
    np.testing.assert_allclose(c, to_scipy(q).as_matrix(), atol=1e-14)
    # C is a rotation: orthonormal with det +1.
    np.testing.assert_allclose(c @ c.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(c) == pytest.approx(1.0, abs=1e-13)
    scale = 1.0 + max(abs(x) for x in v)
    np.testing.assert_allclose(qt.rotate(q, v), c @ np.array(v), atol=1e-13 * scale)
    np.testing.assert_allclose(qt.rotate_inverse(q, v), c.T @ np.array(v), atol=1e-13 * scale)


@settings(max_examples=200, deadline=None)
@given(unit_quaternions(), unit_quaternions())
def test_hamilton_product_composes_rotations(a, b):
    ab = qt.multiply(a, b)
    # C(a ⊗ b) = C(a) C(b): the body→global convention of Section II-A.
    np.testing.assert_allclose(
        np.array(qt.to_dcm(ab)), np.array(qt.to_dcm(a)) @ np.array(qt.to_dcm(b)), atol=1e-13
    )
    assert same_rotation(ab, np.roll((to_scipy(a) * to_scipy(b)).as_quat(), 1), 1e-13)
    assert qt.norm(ab) == pytest.approx(1.0, abs=1e-14)


def test_hamilton_product_basis_table():
    i, j, k = (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0)
    assert qt.multiply(i, j) == k
    assert qt.multiply(j, k) == i
    assert qt.multiply(k, i) == j
    assert qt.multiply(j, i) == (0.0, 0.0, 0.0, -1.0)
    assert qt.multiply(i, i) == (-1.0, 0.0, 0.0, 0.0)


@settings(max_examples=100, deadline=None)
@given(unit_quaternions())
def test_conjugate_is_inverse(q):
    e = qt.multiply(q, qt.conjugate(q))
    np.testing.assert_allclose(e, qt.IDENTITY, atol=1e-14)
    e = qt.multiply(qt.conjugate(q), q)
    np.testing.assert_allclose(e, qt.IDENTITY, atol=1e-14)


def test_normalized():
    assert qt.normalized((2.0, 0.0, 0.0, 0.0)) == (1.0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(qt.normalized((1.0, 1.0, 1.0, 1.0)), (0.5, 0.5, 0.5, 0.5))
    for bad in ((0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0), (math.inf, 0.0, 0.0, 0.0)):
        with pytest.raises(ValueError, match="cannot normalize"):
            qt.normalized(bad)


@settings(max_examples=100, deadline=None)
@given(st.tuples(components, components, components), angles)
def test_axis_angle_matches_scipy_rotvec(axis, angle):
    n = math.sqrt(sum(a * a for a in axis))
    if n < 1e-3:
        axis, n = (0.0, 0.0, 1.0), 1.0
    u = tuple(a / n for a in axis)
    q = qt.axis_angle(u, angle)
    expected = Rotation.from_rotvec(np.array(u) * angle).as_matrix()
    np.testing.assert_allclose(np.array(qt.to_dcm(q)), expected, atol=1e-13)


def q_x(a):
    return (math.cos(a / 2), math.sin(a / 2), 0.0, 0.0)


def q_y(a):
    return (math.cos(a / 2), 0.0, math.sin(a / 2), 0.0)


def q_z(a):
    return (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))


@settings(max_examples=300, deadline=None)
@given(angles, angles, angles)
def test_euler123_is_product_of_elementary_quaternions(phi, theta, psi):
    """ERRATA 7: (63) expanded is q_x(φ) ⊗ q_y(θ) ⊗ q_z(ψ); identical, not just equivalent."""
    q = qt.euler123_to_quat(phi, theta, psi)
    product = qt.multiply(qt.multiply(q_x(phi), q_y(theta)), q_z(psi))
    np.testing.assert_allclose(q, product, atol=1e-14)
    # scipy "XYZ" (upper case) is intrinsic x → y → z; scipy is scalar-last.
    expected = Rotation.from_euler("XYZ", [phi, theta, psi]).as_quat()
    assert same_rotation(q, [expected[3], *expected[:3]], 1e-13)


def test_euler123_printed_factor_order_is_not_the_expansion():
    """The factors as printed in (63) (about z, y, x) give a different rotation (ERRATA 7)."""
    phi, theta, psi = 0.3, -0.7, 1.1
    printed = qt.multiply(qt.multiply(q_z(phi), q_y(theta)), q_x(psi))
    assert not same_rotation(qt.euler123_to_quat(phi, theta, psi), printed, 1e-3)


def test_euler123_known_values():
    s = math.sqrt(0.5)
    np.testing.assert_allclose(qt.euler123_to_quat(0.0, 0.5 * math.pi, 0.0), (s, 0.0, s, 0.0), atol=1e-15)
    np.testing.assert_allclose(qt.euler123_to_quat(0.5 * math.pi, 0.0, 0.0), (s, s, 0.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(qt.euler123_to_quat(0.0, 0.0, 0.5 * math.pi), (s, 0.0, 0.0, s), atol=1e-15)
    # Body FLU, +90° about y: the nose (body x) points down, −Z of ENU.
    np.testing.assert_allclose(
        qt.rotate(qt.euler123_to_quat(0.0, 0.5 * math.pi, 0.0), (1.0, 0.0, 0.0)),
        (0.0, 0.0, -1.0),
        atol=1e-15,
    )


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-3.1, 3.1),
    st.floats(-1.5, 1.5),
    st.floats(-3.1, 3.1),
)
def test_quat_to_euler123_round_trip(phi, theta, psi):
    back = qt.quat_to_euler123(qt.euler123_to_quat(phi, theta, psi))
    np.testing.assert_allclose(back, (phi, theta, psi), atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(unit_quaternions(), unit_quaternions())
def test_angle_between_matches_scipy_and_is_sign_insensitive(a, b):
    expected = (to_scipy(a).inv() * to_scipy(b)).magnitude()
    assert qt.angle_between(a, b) == pytest.approx(expected, abs=2e-7)
    neg_b = tuple(-x for x in b)
    assert qt.angle_between(a, neg_b) == pytest.approx(qt.angle_between(a, b), abs=1e-12)
    assert qt.angle_between(a, a) == pytest.approx(0.0, abs=2e-7)
