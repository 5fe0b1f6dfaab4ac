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
from typing import TypedDict

from fofro_core.quaternion import Quat, Vec3, axis_angle, multiply, rotate, rotate_inverse
from fofro_core.state import Q0, Q1, Q2, Q3, VX, VY, VZ, WX, WY, WZ, X, Y, Z
from fofro_core.state import make as make_state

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


def wind_axes_to_ned(v_wind_axes: Vec3, heading_rad: float) -> Vec3:
    """Turbulence axes → NED: x horizontal along ``heading_rad`` (from north, clockwise: the
    mean wind's direction of travel), y horizontal 90° to its right, z down (MIL-F-8785C's
    low-altitude axes)."""
    u, v, w = v_wind_axes
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return (u * c - v * s, u * s + v * c, w)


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


def level_attitude_with_yaw(yaw_ned_rad: float) -> Quat:
    """Level attitude with heading ``yaw_ned_rad`` (clockwise from north), body FLU → ENU."""
    return quat_ned_frd_to_enu_flu((math.cos(0.5 * yaw_ned_rad), 0.0, 0.0, math.sin(0.5 * yaw_ned_rad)))


def heading_ned_rad(q_enu_flu: Quat) -> float:
    """Heading (rad, clockwise from north) of the body x axis projected on the ground, for
    ``q_enu_flu`` body FLU → ENU: the yaw that :func:`level_attitude_with_yaw` takes."""
    w, x, y, z = q_enu_flu
    east, north = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z)
    return math.atan2(east, north)


def quat_ned_frd_from_euler_deg(roll_deg: float, pitch_deg: float, yaw_deg: float) -> Quat:
    """q NED←FRD of MAVLink's ATTITUDE convention (aerospace yaw, then pitch, then roll, in
    degrees): ``q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)``, the inverse of
    :func:`fofro_core.quaternion.to_euler321`."""
    r, p, y = (math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg))
    return multiply(multiply(axis_angle((0.0, 0.0, 1.0), y), axis_angle((0.0, 1.0, 0.0), p)),
                    axis_angle((1.0, 0.0, 0.0), r))  # fmt: skip


def scalar_last(q: Sequence[float]) -> tuple[float, float, float, float]:
    """``(q0, q1, q2, q3)`` → ``(x, y, z, w)`` for Foxglove and scipy."""
    return (q[1], q[2], q[3], q[0])


def scalar_first(q_xyzw: tuple[float, float, float, float]) -> Quat:
    """``(x, y, z, w)`` → ``(q0, q1, q2, q3)``."""
    return (q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2])


class Odometry(TypedDict):
    """ODOMETRY's pose and twist fields (DESIGN.md): NED position (m), q body FRD → NED, FRD
    velocity (m/s) and body rates (rad/s)."""

    x: float
    y: float
    z: float
    q: Quat
    vx: float
    vy: float
    vz: float
    rollspeed: float
    pitchspeed: float
    yawspeed: float


def state_to_odometry(state: Sequence[float]) -> Odometry:
    """A 13-element state (ENU/FLU, :mod:`fofro_core.state`) → ODOMETRY fields.

    Per DESIGN.md: position NED, quaternion body FRD → NED, velocity and body rates in FRD
    (the child frame). ``time_usec`` and the covariances are the caller's.
    """
    pos_ned = enu_to_ned((state[X], state[Y], state[Z]))
    q_enu_flu = (state[Q0], state[Q1], state[Q2], state[Q3])
    vel_frd = flu_to_frd(rotate_inverse(q_enu_flu, (state[VX], state[VY], state[VZ])))
    rates_frd = flu_to_frd((state[WX], state[WY], state[WZ]))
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
    return make_state(ned_to_enu(pos_ned_m), vel_enu, q, frd_to_flu(rates_frd_radps))


def odometry_values_to_state(f: Sequence[float]) -> list[float]:
    """:func:`odometry_to_state` of ODOMETRY's leading wire-order values ``(time_usec, x, y, z,
    q[4], vx, vy, vz, rollspeed, pitchspeed, yawspeed)`` (values after these are ignored),
    written out for the 1 kHz loop: the same operations in the same order, so the same bits
    (``tests/test_frames.py``)."""
    _, n, e, d, w, x, y, z, u, v, wd, p, q, r = f[:14]
    q0, q1, q2, q3 = _S * (w + z), _S * (x + y), _S * (x - y), _S * (w - z)
    v, wd = -v, -wd  # FRD → FLU
    tx = 2.0 * (q2 * wd - q3 * v)
    ty = 2.0 * (q3 * u - q1 * wd)
    tz = 2.0 * (q1 * v - q2 * u)
    return [
        e, n, -d,
        u + q0 * tx + q2 * tz - q3 * ty, v + q0 * ty + q3 * tx - q1 * tz, wd + q0 * tz + q1 * ty - q2 * tx,
        q0, q1, q2, q3,
        p, -q, -r,
    ]  # fmt: skip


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


def geodetic_to_ned(
    lat_deg: float, lon_deg: float, alt_amsl_m: float, origin: tuple[float, float, float]
) -> Vec3:
    """(lat deg, lon deg, alt m AMSL) → local NED (m) about ``origin``: the inverse of
    :func:`ned_to_geodetic`, PX4's ``map_projection_project``. Mission items and fences in
    global frames are placed in the local frame with it."""
    lat0, lon0 = math.radians(origin[0]), math.radians(origin[1])
    lat, d_lon = math.radians(lat_deg), math.radians(lon_deg) - lon0
    sin_lat, cos_lat, cos_d_lon = math.sin(lat), math.cos(lat), math.cos(d_lon)
    sin_lat0, cos_lat0 = math.sin(lat0), math.cos(lat0)
    c = math.acos(max(-1.0, min(1.0, sin_lat0 * sin_lat + cos_lat0 * cos_lat * cos_d_lon)))
    k = c / math.sin(c) if c > 1e-15 else 1.0
    north = k * (cos_lat0 * sin_lat - sin_lat0 * cos_lat * cos_d_lon) * EARTH_RADIUS_M
    east = k * cos_lat * math.sin(d_lon) * EARTH_RADIUS_M
    return (north, east, origin[2] - alt_amsl_m)
