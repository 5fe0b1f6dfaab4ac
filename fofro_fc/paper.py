"""The Section VI scenario of the paper: commands (73)-(74) and its settings (its 1 ms step is
:data:`fofro_core.constants.DT_S`)."""

from __future__ import annotations

import math

from fofro_core.quaternion import Vec3

PREFILTER_ORDER = 3  # p of (71)
PREFILTER_CUTOFF_HZ = 1.0  # f_c of (71)
DURATION_S = 30.0


def position_command_enu_m(t_s: float) -> Vec3:
    """Raw P_d of eq. (73), ENU, m. Jumps from (0, 0, 20) to (25, 25, 20) at t = 5 s."""
    if t_s < 5.0:
        return (0.0, 0.0, 20.0)
    return (5.0 * t_s, 25.0 * math.cos(t_s - 5.0), 20.0)


def euler_command_rad(t_s: float) -> Vec3:
    """Raw θ_d of eq. (74): Euler 1-2-3 angles (φ, θ, ψ), rad."""
    if t_s < 2.5:
        return (0.0, 0.0, 0.0)
    if t_s < 5.0:
        return (0.0, 0.5 * math.pi, 0.0)
    return (0.0, 0.5 * math.pi, 0.25 * math.pi * (t_s - 5.0))
