"""The vehicle's 13-element state vector, by name.

Plant, controller, telemetry and log all pass the state as one flat list of floats (the 1 kHz
loop cannot afford an object per step), in the paper's frames: global ENU (m, m/s), body FLU
(rad/s), the quaternion body → ENU, scalar first:

``[X, Y, Z, Vx, Vy, Vz, q0, q1, q2, q3, wx, wy, wz]``

Code reads it through the index constants, slices and accessors here, never by number.
"""

from __future__ import annotations

from collections.abc import Sequence

from fofro_core.quaternion import Quat, Vec3

FIELDS: tuple[str, ...] = ("X", "Y", "Z", "Vx", "Vy", "Vz", "q0", "q1", "q2", "q3", "wx", "wy", "wz")
SIZE = len(FIELDS)

X, Y, Z = 0, 1, 2  # position P, ENU, m
VX, VY, VZ = 3, 4, 5  # velocity Ṗ, ENU, m/s
Q0, Q1, Q2, Q3 = 6, 7, 8, 9  # attitude Q, body FLU → ENU, scalar first
WX, WY, WZ = 10, 11, 12  # body rates ω, FLU, rad/s

POSITION = slice(X, Z + 1)
VELOCITY = slice(VX, VZ + 1)
ATTITUDE = slice(Q0, Q3 + 1)
BODY_RATES = slice(WX, WZ + 1)


def position_enu_m(state: Sequence[float]) -> Vec3:
    return (state[X], state[Y], state[Z])


def velocity_enu_mps(state: Sequence[float]) -> Vec3:
    return (state[VX], state[VY], state[VZ])


def attitude(state: Sequence[float]) -> Quat:
    """Q, body FLU → ENU."""
    return (state[Q0], state[Q1], state[Q2], state[Q3])


def body_rates_flu_radps(state: Sequence[float]) -> Vec3:
    return (state[WX], state[WY], state[WZ])


def make(pos_enu_m: Vec3, vel_enu_mps: Vec3, q: Quat, omega_flu_radps: Vec3) -> list[float]:
    """A state vector from its parts (the inverse of the four accessors)."""
    return [*pos_enu_m, *vel_enu_mps, *q, *omega_flu_radps]


REST: tuple[float, ...] = tuple(make((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
"""At rest at the origin, body axes along ENU."""
