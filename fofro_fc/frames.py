"""The one module for frame conversions (DESIGN.md, "Frames and units").

Inside the controller and the plant the paper's frames are used: global G = ENU
(X east, Y north, Z up) and body B = FLU (x forward, y left, z up). At the MAVLink boundary
the frames are NED and FRD: ``N = Y, E = X, D = -Z`` and ``x_frd = x, y_frd = -y,
z_frd = -z``. Quaternions are scalar first; Foxglove and scipy want scalar last, so
:func:`scalar_last` / :func:`scalar_first` are used at those borders only.
"""

from __future__ import annotations

import math

from fofro_fc.quaternion import Quat, Vec3

_S = math.sqrt(0.5)


def enu_to_ned(v_enu: Vec3) -> Vec3:
    """Global vector ENU → NED."""
    return (v_enu[1], v_enu[0], -v_enu[2])


def ned_to_enu(v_ned: Vec3) -> Vec3:
    """Global vector NED → ENU."""
    return (v_ned[1], v_ned[0], -v_ned[2])


def flu_to_frd(v_flu: Vec3) -> Vec3:
    """Body vector FLU → FRD."""
    return (v_flu[0], -v_flu[1], -v_flu[2])


def frd_to_flu(v_frd: Vec3) -> Vec3:
    """Body vector FRD → FLU."""
    return (v_frd[0], -v_frd[1], -v_frd[2])


def quat_enu_flu_to_ned_frd(q_enu_flu: Quat) -> Quat:
    """``q_NED←FRD = q_NED←ENU ⊗ q_ENU←FLU ⊗ q_FLU←FRD``.

    ``q_NED←ENU`` is a half turn about (1, 1, 0)/√2 and ``q_FLU←FRD`` a half turn about x;
    the product expands to the expression below, negated once (Q and -Q are one attitude)
    so that the identity ENU/FLU attitude maps to a +90° yaw with q0 > 0.
    """
    w, x, y, z = q_enu_flu
    return (_S * (w + z), _S * (x + y), _S * (x - y), _S * (w - z))


def quat_ned_frd_to_enu_flu(q_ned_frd: Quat) -> Quat:
    """Inverse of :func:`quat_enu_flu_to_ned_frd` (the map is its own inverse)."""
    return quat_enu_flu_to_ned_frd(q_ned_frd)


def scalar_last(q: Quat) -> tuple[float, float, float, float]:
    """``(q0, q1, q2, q3)`` → ``(x, y, z, w)`` for Foxglove and scipy."""
    return (q[1], q[2], q[3], q[0])


def scalar_first(q_xyzw: tuple[float, float, float, float]) -> Quat:
    """``(x, y, z, w)`` → ``(q0, q1, q2, q3)``."""
    return (q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2])
