"""The one module for frame conversions (DESIGN.md, "Frames and units").

Inside the controller and the plant the paper's frames are used: global G = ENU
(X east, Y north, Z up) and body B = FLU (x forward, y left, z up). At the MAVLink boundary
the frames are NED and FRD: ``N = Y, E = X, D = -Z`` and ``x_frd = x, y_frd = -y,
z_frd = -z``. Quaternions are scalar first; Foxglove and scipy want scalar last, so
:func:`scalar_last` / :func:`scalar_first` are used at those borders only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from fofro_fc.quaternion import Quat, Vec3, rotate, rotate_inverse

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


def state_to_odometry(state: Sequence[float]) -> dict[str, object]:
    """A 13-element plant state (ENU/FLU, see ``sim_bridge.plant``) → ODOMETRY fields.

    Per DESIGN.md: position NED, quaternion body FRD → NED, velocity and body rates in FRD
    (the child frame). ``time_usec`` and the covariances are the caller's.
    """
    pos_ned = enu_to_ned((state[0], state[1], state[2]))
    q_enu_flu = (state[6], state[7], state[8], state[9])
    vel_frd = flu_to_frd(rotate_inverse(q_enu_flu, (state[3], state[4], state[5])))
    rates_frd = flu_to_frd((state[10], state[11], state[12]))
    return {
        "x": pos_ned[0], "y": pos_ned[1], "z": pos_ned[2],
        "q": quat_enu_flu_to_ned_frd(q_enu_flu),
        "vx": vel_frd[0], "vy": vel_frd[1], "vz": vel_frd[2],
        "rollspeed": rates_frd[0], "pitchspeed": rates_frd[1], "yawspeed": rates_frd[2],
    }  # fmt: skip


def odometry_to_state(
    pos_ned_m: Vec3, q_ned_frd: Quat, vel_frd_mps: Vec3, rates_frd_radps: Vec3
) -> list[float]:
    """ODOMETRY fields (NED / FRD, as in :func:`state_to_odometry`) → 13-element ENU/FLU state."""
    q = quat_ned_frd_to_enu_flu(q_ned_frd)
    vel_enu = rotate(q, frd_to_flu(vel_frd_mps))
    return [*ned_to_enu(pos_ned_m), *vel_enu, *q, *frd_to_flu(rates_frd_radps)]


EARTH_RADIUS_M = 6371000.0  # mean radius, as PX4's map projection uses


def ned_to_geodetic(pos_ned_m: Vec3, origin: tuple[float, float, float]) -> tuple[float, float, float]:
    """Local NED (m) → (lat deg, lon deg, alt m AMSL) about ``origin`` = (lat deg, lon deg,
    alt m), by the azimuthal equidistant projection PX4 uses for its local frame."""
    lat0, lon0 = math.radians(origin[0]), math.radians(origin[1])
    x, y = pos_ned_m[0] / EARTH_RADIUS_M, pos_ned_m[1] / EARTH_RADIUS_M
    c = math.sqrt(x * x + y * y)
    if c < 1e-15:
        return (origin[0], origin[1], origin[2] - pos_ned_m[2])
    sin_c, cos_c = math.sin(c), math.cos(c)
    sin_lat0, cos_lat0 = math.sin(lat0), math.cos(lat0)
    lat = math.asin(cos_c * sin_lat0 + x * sin_c * cos_lat0 / c)
    lon = lon0 + math.atan2(y * sin_c, c * cos_lat0 * cos_c - x * sin_lat0 * sin_c)
    return (math.degrees(lat), math.degrees(lon), origin[2] - pos_ned_m[2])
