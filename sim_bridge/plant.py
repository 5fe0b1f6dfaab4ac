"""The 6-DoF FOFRO plant: rigid body (13)-(16), rotor model (17), disturbances (76), RK4.

The plant takes 12 rotor speeds and forms the body wrench itself from (3), (4) and (17)
through Γ₀ of its *own* airframe copy, so allocation is always in the loop and the plant can
be mismatched from the controller's model. The wrench is held over the step (ZOH, ERRATA 16)
and the state is integrated with classic RK4 (Section VI).

State, global frame ENU (m, m/s), body frame FLU (rad/s):
``[X, Y, Z, Ẋ, Ẏ, Ż, q0, q1, q2, q3, ωx, ωy, ωz]`` with ``Q`` body → ENU.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from fofro_fc.airframe import ROTOR_PAIRS, Airframe, float_rows, matvec6
from fofro_fc.quaternion import Quat, Vec3

STATE_SIZE = 13


@dataclass(frozen=True)
class Disturbances:
    """Disturbance model (76) with each part switchable (ERRATA 11).

    Attributes:
        sinusoids: add ``[sin t, cos t, -sin t]`` to D_F (N, ENU) and D_M (N·m, FLU).
        drag: add ``-[C_DX Ẋ, C_DY Ẏ, C_DZ Ż]`` to D_F (N, ENU).
        drag_coefficients: C_DX, C_DY, C_DZ in N·s/m.
    """

    sinusoids: bool = True
    drag: bool = True
    drag_coefficients: Vec3 = (0.25, 0.25, 0.75)

    @classmethod
    def none(cls) -> Disturbances:
        return cls(sinusoids=False, drag=False)


def initial_state(
    pos_enu_m: Vec3 = (0.0, 0.0, 0.0),
    q: Quat = (1.0, 0.0, 0.0, 0.0),
    vel_enu_mps: Vec3 = (0.0, 0.0, 0.0),
    omega_flu_radps: Vec3 = (0.0, 0.0, 0.0),
) -> list[float]:
    """A 13-element state vector (see module docstring)."""
    return [*pos_enu_m, *vel_enu_mps, *q, *omega_flu_radps]


class RigidBodyPlant:
    """RK4 integration of (13)-(16) driven by rotor speeds.

    Args:
        airframe: the plant's own airframe parameters.
        state: initial 13-element state (see :func:`initial_state`).
        disturbances: the (76) switches.
        dt_s: integration step, 1 ms in the paper.
        t0_s: initial simulation time; the sinusoids of (76) are functions of it.
    """

    def __init__(
        self,
        airframe: Airframe,
        state: Sequence[float] | None = None,
        disturbances: Disturbances | None = None,
        dt_s: float = 0.001,
        t0_s: float = 0.0,
    ) -> None:
        self.airframe = airframe
        self.disturbances = disturbances or Disturbances()
        self.dt_s = dt_s
        self.t_s = t0_s
        self.state: list[float] = list(state) if state is not None else initial_state()
        if len(self.state) != STATE_SIZE:
            raise ValueError(f"plant state must have {STATE_SIZE} elements, got {len(self.state)}")
        self._gamma = float_rows(airframe.gamma())
        self._pairs = tuple((j - 1, k - 1) for j, k in ROTOR_PAIRS)
        self.force_flu_n: Vec3 = (0.0, 0.0, 0.0)
        self.torque_flu_nm: Vec3 = (0.0, 0.0, 0.0)
        dist = self.disturbances
        # Unpacked once: attribute look-ups in the RK4 stages cost more than the arithmetic.
        self._constants = (
            airframe.mass_kg,
            airframe.mass_kg * airframe.gravity_mps2,
            dist.sinusoids,
            dist.drag,
            dist.drag_coefficients,
            airframe.inertia_kgm2,
            airframe.inertia_inverse,
        )

    def wrench(self, rotor_speeds: Sequence[float]) -> tuple[Vec3, Vec3]:
        """Body wrench ``Γ₀ Ω²`` of (18): F_a (N) and M_a (N·m), FLU.

        Uses the pair structure of Γ₀ (ERRATA 4): Γ₀ Ω² = Γ (Ω_j² - Ω_{j+2}²).
        """
        if len(rotor_speeds) != 12:
            raise ValueError(f"expected 12 rotor speeds, got {len(rotor_speeds)}")
        w = rotor_speeds
        d = [w[j] * w[j] - w[k] * w[k] for j, k in self._pairs]
        fx, fy, fz, mx, my, mz = matvec6(self._gamma, d)
        return (fx, fy, fz), (mx, my, mz)

    def step(self, rotor_speeds: Sequence[float]) -> list[float]:
        """Hold ``rotor_speeds`` (airframe units, ≥ 0) for one step and integrate with RK4."""
        force, torque = self.wrench(rotor_speeds)
        self.force_flu_n, self.torque_flu_nm = force, torque
        h = self.dt_s
        t = self.t_s
        x = self.state
        f = self._derivative
        k1 = f(t, x, force, torque)
        k2 = f(t + 0.5 * h, [xi + 0.5 * h * ki for xi, ki in zip(x, k1)], force, torque)
        k3 = f(t + 0.5 * h, [xi + 0.5 * h * ki for xi, ki in zip(x, k2)], force, torque)
        k4 = f(t + h, [xi + h * ki for xi, ki in zip(x, k3)], force, torque)
        h6 = h / 6.0
        new = [
            xi + h6 * (a + 2.0 * b + 2.0 * c + d)
            for xi, a, b, c, d in zip(x, k1, k2, k3, k4)
        ]
        # Keep Q on the unit sphere; RK4 drifts its norm by O(h⁵) per step.
        n = math.sqrt(new[6] ** 2 + new[7] ** 2 + new[8] ** 2 + new[9] ** 2)
        new[6] /= n
        new[7] /= n
        new[8] /= n
        new[9] /= n
        self.state = new
        self.t_s = t + h
        return new

    def _derivative(self, t: float, x: Sequence[float], force: Vec3, torque: Vec3) -> list[float]:
        m, weight, sinusoids, drag, (cx, cy, cz), j, jinv = self._constants
        _, _, _, vx, vy, vz, q0, q1, q2, q3, wx, wy, wz = x
        fx, fy, fz = force
        # ᴳCᴮ F_a, eq. (1), as v + 2 q0 (q×v) + 2 q×(q×v)
        tx = 2.0 * (q2 * fz - q3 * fy)
        ty = 2.0 * (q3 * fx - q1 * fz)
        tz = 2.0 * (q1 * fy - q2 * fx)
        gx = fx + q0 * tx + q2 * tz - q3 * ty
        gy = fy + q0 * ty + q3 * tx - q1 * tz
        gz = fz + q0 * tz + q1 * ty - q2 * tx - weight  # + W, eq. (5)
        mx, my, mz = torque
        if sinusoids:  # (76), ERRATA 11
            st, ct = math.sin(t), math.cos(t)
            gx += st
            gy += ct
            gz -= st
            mx += st
            my += ct
            mz -= st
        if drag:
            gx -= cx * vx
            gy -= cy * vy
            gz -= cz * vz
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = j
        hx = j00 * wx + j01 * wy + j02 * wz
        hy = j10 * wx + j11 * wy + j12 * wz
        hz = j20 * wx + j21 * wy + j22 * wz
        # (16) J ω̇ = M_a + D_M - ω×Jω
        rx = mx - (wy * hz - wz * hy)
        ry = my - (wz * hx - wx * hz)
        rz = mz - (wx * hy - wy * hx)
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = jinv
        return [
            vx, vy, vz,  # Ṗ
            gx / m, gy / m, gz / m,  # (13) m P̈ = ᴳCᴮ F_a + W + D_F (ERRATA 1)
            -0.5 * (q1 * wx + q2 * wy + q3 * wz),  # (14)
            0.5 * (q0 * wx + q2 * wz - q3 * wy),  # (15) ½ (q0 I + q×) ω
            0.5 * (q0 * wy + q3 * wx - q1 * wz),
            0.5 * (q0 * wz + q1 * wy - q2 * wx),
            i00 * rx + i01 * ry + i02 * rz,
            i10 * rx + i11 * ry + i12 * rz,
            i20 * rx + i21 * ry + i22 * rz,
        ]
