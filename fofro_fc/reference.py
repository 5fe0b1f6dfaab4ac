"""Reference generation: the command prefilter (71)-(72) and the Euler 1-2-3 attitude
command generation (63)-(70), with ERRATA 7-9 applied.

The prefilter smooths a raw command ``x(t)`` into ``x_f``, ``v_f = ẋ_f`` and ``a_f = ẍ_f``
through ``1/(τs+1)^p``. It is discretised exactly with a zero-order hold on the input at the
control period, so the FC and any offline run of it agree bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from math import comb
from typing import Any, NamedTuple

import numpy as np
from scipy.linalg import expm

from fofro_core.quaternion import Quat, Vec3, euler123_to_quat


class ReferenceError(ValueError):
    """Invalid prefilter settings or commands."""


class Reference(NamedTuple):
    """One sample of the smoothed reference the controller tracks.

    Attributes:
        pos_enu_m: P_d, global ENU, m.
        vel_enu_mps: V_d = Ṗ_d, m/s.
        acc_enu_mps2: A_d = P̈_d, m/s².
        q_d: Q_d, desired frame → global ENU, scalar first.
        omega_d_radps: ω_d in the desired frame, rad/s.
        omega_dot_d_radps2: ω̇_d in the desired frame, rad/s².
    """

    pos_enu_m: Vec3
    vel_enu_mps: Vec3
    acc_enu_mps2: Vec3
    q_d: Quat
    omega_d_radps: Vec3
    omega_dot_d_radps2: Vec3


def prefilter_matrices(order: int, cutoff_hz: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation ``z⁺ = A z + B u`` of ``1/(τs+1)^p`` (71).

    The state is ``z = [x_f, ẋ_f, …, x_f^(p-1)]``, so ``x_f, v_f, a_f`` are ``z[0:3]``.
    """
    if isinstance(order, bool) or not isinstance(order, int) or order < 3:
        raise ReferenceError(f"prefilter order p must be an integer ≥ 3 (eq. 72), got {order!r}")
    if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
        raise ReferenceError(f"prefilter cut-off f_c must be a positive frequency, got {cutoff_hz}")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ReferenceError(f"prefilter step dt must be positive, got {dt_s}")
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    # (τs+1)^p = Σ C(p,k) τ^k s^k; companion form of x_f^(p) = (u - Σ_{k<p} C(p,k) τ^k x_f^(k)) / τ^p
    a = np.zeros((order, order))
    a[:-1, 1:] = np.eye(order - 1)
    a[-1, :] = [-comb(order, k) * tau**k / tau**order for k in range(order)]
    b = np.zeros(order)
    b[-1] = 1.0 / tau**order
    aug = np.zeros((order + 1, order + 1))
    aug[:order, :order] = a * dt_s
    aug[:order, order] = b * dt_s
    phi = expm(aug)
    return phi[:order, :order], phi[:order, order]


class Prefilter:
    """Per-channel command prefilter (71)-(72) run at a fixed step.

    Args:
        initial: the value each channel starts from (the vehicle's state, at rest: ERRATA 13).
        order: p ≥ 3.
        cutoff_hz: f_c, with τ = 1/(2π f_c).
        dt_s: the control period.
    """

    def __init__(self, initial: Sequence[float], order: int, cutoff_hz: float, dt_s: float) -> None:
        a, b = prefilter_matrices(order, cutoff_hz, dt_s)
        self.order = order
        self.cutoff_hz = cutoff_hz
        # One matrix product advances all channels: z⁺ = [A | B] · [z; u]. numpy wins here
        # (≈2 µs for six channels against ≈13 µs for the same sums in Python floats).
        self._step_matrix = np.hstack([a, b[:, None]])
        self.reset(initial)

    def reset(
        self,
        initial: Sequence[float],
        rate: Sequence[float] | None = None,
        acceleration: Sequence[float] | None = None,
    ) -> None:
        """Restart every channel at ``initial`` with the given first and second derivatives
        (at rest by default) and higher derivatives zero."""
        for i, v in enumerate(initial):
            if not math.isfinite(v):
                raise ReferenceError(f"prefilter initial value of channel {i} is {v}")
        self._z = np.zeros((self.order + 1, len(initial)))
        self._z[0] = initial
        if rate is not None:
            self._z[1] = rate
        if acceleration is not None:
            self._z[2] = acceleration

    def recentre(self) -> list[float]:
        """The channels' current values, then subtracted from them, keeping the derivatives:
        a change of origin to the current value, used to run the filter in coordinates local
        to a moving reference (one array operation: this runs at every step)."""
        value = self._z[0]
        out = value.tolist()
        value -= value  # x - x of each element, as subtracting the list of values would
        return out

    def step(self, command: Sequence[float]) -> list[list[float]]:
        """Sample the outputs at the current time, then advance one step holding ``command``.

        Returns three lists over the channels, ``[x_f, v_f, a_f]``, at the current time, so
        the output is causal: it depends on earlier steps' commands only, as a continuous
        filter sampled at t_k.
        """
        z = self._z
        out = z[:3].tolist()
        z[-1] = command
        z[:-1] = self._step_matrix @ z
        return out


def attitude_from_euler123(
    euler_rad: Vec3, euler_rate_radps: Vec3, euler_acc_radps2: Vec3, trig: Any = math
) -> tuple[Quat, Vec3, Vec3]:
    """Q_d, ω_d and ω̇_d from Euler 1-2-3 angles and their derivatives, eqs. (68)-(70).

    ω_d and ω̇_d are in the desired frame. Uses the corrected (68) (ERRATA 8) and
    ``T(θ_d, ψ_d)`` in (70) (ERRATA 9). ``trig`` is ``math`` for floats or ``numpy`` for
    arrays over a batch of vehicles (see :func:`~fofro_core.quaternion.euler123_to_quat`).
    """
    phi, theta, psi = euler_rad
    dphi, dtheta, dpsi = euler_rate_radps
    ddphi, ddtheta, ddpsi = euler_acc_radps2
    q_d = euler123_to_quat(phi, theta, psi, trig)  # (68) == (63), expanded form (ERRATA 7, 8)
    ct, st = trig.cos(theta), trig.sin(theta)
    cp, sp = trig.cos(psi), trig.sin(psi)
    # (65): T(θ, ψ) = [[cψcθ, sψ, 0], [-cθsψ, cψ, 0], [sθ, 0, 1]]
    omega = (
        cp * ct * dphi + sp * dtheta,
        -ct * sp * dphi + cp * dtheta,
        st * dphi + dpsi,
    )  # (69)
    # (67) Ṫ times the rates, plus T times the accelerations (70)
    omega_dot = (
        (-dpsi * ct * sp - dtheta * cp * st) * dphi + dpsi * cp * dtheta + cp * ct * ddphi + sp * ddtheta,
        (dtheta * sp * st - dpsi * cp * ct) * dphi - dpsi * sp * dtheta - ct * sp * ddphi + cp * ddtheta,
        dtheta * ct * dphi + st * ddphi + ddpsi,
    )
    return q_d, omega, omega_dot


class EulerReferenceGenerator:
    """The paper's command path (Fig. 4, Section V): raw P_d and θ_d → prefilter → (68)-(70).

    Six prefilter channels: X, Y, Z (ENU, m) then φ, θ, ψ (rad, Euler 1-2-3).
    """

    def __init__(
        self,
        initial_pos_enu_m: Vec3,
        initial_euler_rad: Vec3,
        order: int,
        cutoff_hz: float,
        dt_s: float,
    ) -> None:
        self.prefilter = Prefilter((*initial_pos_enu_m, *initial_euler_rad), order, cutoff_hz, dt_s)

    def step(self, pos_cmd_enu_m: Vec3, euler_cmd_rad: Vec3) -> Reference:
        """The reference at the current step; the raw commands are then held over the step."""
        p, v, a = self.prefilter.step((*pos_cmd_enu_m, *euler_cmd_rad))
        q_d, omega_d, omega_dot_d = attitude_from_euler123(
            (p[3], p[4], p[5]), (v[3], v[4], v[5]), (a[3], a[4], a[5])
        )
        return Reference(
            (p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2]), q_d, omega_d, omega_dot_d
        )
