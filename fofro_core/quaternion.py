"""Unit-quaternion algebra on plain float tuples, scalar first ``(q0, q1, q2, q3)``.

The paper's convention (Section II-A): ``Q`` rotates a vector from the body frame to the
global frame, ``v_global = C(Q) v_body`` with the DCM of eq. (1), and kinematics (14)-(15).
Everything here works on Python floats because the 1 kHz loop calls it every step and numpy
costs microseconds per call on 3-vectors.
"""

from __future__ import annotations

import math
from typing import Any

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


def multiply(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a ⊗ b``."""
    a0, a1, a2, a3 = a
    b0, b1, b2, b3 = b
    return (
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    )


def conjugate(q: Quat) -> Quat:
    """Inverse of a unit quaternion."""
    return (q[0], -q[1], -q[2], -q[3])


def norm(q: Quat) -> float:
    return math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])


def normalized(q: Quat) -> Quat:
    n = norm(q)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"cannot normalize quaternion {q}: norm is {n}")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def to_dcm(q: Quat) -> tuple[Vec3, Vec3, Vec3]:
    """DCM ``C(Q)`` of eq. (1), rows first: ``v_out = C @ v_in``."""
    q0, q1, q2, q3 = q
    return (
        (q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3, 2.0 * (q1 * q2 - q0 * q3), 2.0 * (q1 * q3 + q0 * q2)),
        (2.0 * (q1 * q2 + q0 * q3), q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3, 2.0 * (q2 * q3 - q0 * q1)),
        (2.0 * (q1 * q3 - q0 * q2), 2.0 * (q2 * q3 + q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3),
    )


def rotate(q: Quat, v: Vec3) -> Vec3:
    """``C(Q) v`` of eq. (1) without building the matrix: ``v + 2 q0 (q×v) + 2 q×(q×v)``."""
    q0, q1, q2, q3 = q
    x, y, z = v
    tx = 2.0 * (q2 * z - q3 * y)
    ty = 2.0 * (q3 * x - q1 * z)
    tz = 2.0 * (q1 * y - q2 * x)
    return (
        x + q0 * tx + q2 * tz - q3 * ty,
        y + q0 * ty + q3 * tx - q1 * tz,
        z + q0 * tz + q1 * ty - q2 * tx,
    )


def rotate_inverse(q: Quat, v: Vec3) -> Vec3:
    """``C(Q)ᵀ v``: global → body for the paper's ``Q`` (:func:`rotate` with q⁻¹, inlined)."""
    q0, q1, q2, q3 = q
    x, y, z = v
    tx = 2.0 * (q3 * y - q2 * z)
    ty = 2.0 * (q1 * z - q3 * x)
    tz = 2.0 * (q2 * x - q1 * y)
    return (
        x + q0 * tx - q2 * tz + q3 * ty,
        y + q0 * ty - q3 * tx + q1 * tz,
        z + q0 * tz - q1 * ty + q2 * tx,
    )


def axis_angle(axis: Vec3, angle_rad: float) -> Quat:
    """Rotation of ``angle_rad`` about the unit vector ``axis``."""
    s = math.sin(0.5 * angle_rad)
    return (math.cos(0.5 * angle_rad), axis[0] * s, axis[1] * s, axis[2] * s)


def euler123_to_quat(phi: float, theta: float, psi: float, trig: Any = math) -> Quat:
    """Eq. (63) in its expanded form, ``q_x(φ) ⊗ q_y(θ) ⊗ q_z(ψ)`` (ERRATA 7).

    ``trig`` provides ``cos`` and ``sin``: ``math`` for floats, ``numpy`` for arrays of
    angles (a batch of vehicles), which then gets the same arithmetic element by element.
    """
    cf, sf = trig.cos(0.5 * phi), trig.sin(0.5 * phi)
    ct, st = trig.cos(0.5 * theta), trig.sin(0.5 * theta)
    cp, sp = trig.cos(0.5 * psi), trig.sin(0.5 * psi)
    return (
        cf * cp * ct - sf * sp * st,
        cp * ct * sf + cf * sp * st,
        cf * cp * st - ct * sf * sp,
        cf * ct * sp + cp * sf * st,
    )


def quat_to_euler123(q: Quat) -> Vec3:
    """Inverse of :func:`euler123_to_quat`: ``(φ, θ, ψ)`` with θ in [-π/2, π/2]."""
    r = to_dcm(q)
    # For R = Rx(φ) Ry(θ) Rz(ψ): R[0][2] = sθ, R[0][0] = cθcψ, R[0][1] = -cθsψ,
    # R[1][2] = -sφcθ, R[2][2] = cφcθ.
    theta = math.asin(max(-1.0, min(1.0, r[0][2])))
    return (math.atan2(-r[1][2], r[2][2]), theta, math.atan2(-r[0][1], r[0][0]))


def angle_between(a: Quat, b: Quat) -> float:
    """Rotation angle (rad, in [0, π]) of ``a⁻¹ ⊗ b``; sign-insensitive (Q ≡ -Q).

    Uses ``2·atan2(|vec|, |w|)`` rather than ``2·acos(|w|)``: near identity acos loses half
    the digits, which for float32 telemetry puts a false floor of ~5e-4 rad under the angle.
    """
    w, x, y, z = multiply(conjugate(a), b)
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))


def exp_map(rotvec: Vec3) -> Quat:
    """Unit quaternion of the rotation vector ``rotvec`` (axis × angle, rad)."""
    x, y, z = rotvec
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        # Second-order series keeps the result unit-norm to round-off for tiny steps.
        return normalized((1.0, 0.5 * x, 0.5 * y, 0.5 * z))
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), x * s, y * s, z * s)


def log_map(q: Quat) -> Vec3:
    """Rotation vector (rad) of ``q`` on the short way round: the angle is in [0, π]."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(s, w) / s
    return (x * k, y * k, z * k)


def to_euler321(q: Quat) -> Vec3:
    """Roll, pitch, yaw (rad) of the z-y-x (3-2-1) sequence: what MAVLink's ATTITUDE reports."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)
