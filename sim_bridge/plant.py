"""The 6-DoF FOFRO plant: rigid body (13)-(16), rotor model (17), disturbances (76), RK4.

The plant takes 12 rotor speeds and forms the body wrench itself from (3), (4) and (17)
through Γ₀ of its *own* airframe copy, so allocation is always in the loop and the plant can
be mismatched from the controller's model. The wrench is held over the step (ZOH, ERRATA 16)
and the state is integrated with classic RK4 (Section VI). An optional ground contact
(:mod:`sim_bridge.contact`, not part of the paper) adds a state-dependent wrench inside every
RK4 stage; without it the plant is exactly the paper's.

State, global frame ENU (m, m/s), body frame FLU (rad/s):
``[X, Y, Z, Ẋ, Ẏ, Ż, q0, q1, q2, q3, ωx, ωy, ωz]`` with ``Q`` body → ENU.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from fofro_fc.airframe import Airframe, float_rows, matvec6
from fofro_fc.quaternion import Quat, Vec3
from sim_bridge.contact import ContactModel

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
        contact: the ground plane ENU Z = 0, or None for free flight (the paper scenario).
    """

    def __init__(
        self,
        airframe: Airframe,
        state: Sequence[float] | None = None,
        disturbances: Disturbances | None = None,
        dt_s: float = 0.001,
        t0_s: float = 0.0,
        contact: ContactModel | None = None,
    ) -> None:
        self.airframe = airframe
        self.disturbances = disturbances or Disturbances()
        self.dt_s = dt_s
        self.t_s = t0_s
        self.contact = contact
        self._gamma = float_rows(airframe.gamma())
        self.force_flu_n: Vec3 = (0.0, 0.0, 0.0)
        self.torque_flu_nm: Vec3 = (0.0, 0.0, 0.0)
        dist = self.disturbances
        # Gathered once: attribute look-ups in the RK4 stages cost more than the arithmetic.
        self._constants = (
            1.0 / airframe.mass_kg,
            airframe.gravity_mps2,
            dist.sinusoids,
            dist.drag,
            dist.drag_coefficients,
            airframe.inertia_kgm2,
            airframe.inertia_inverse,
            contact,
            contact.reach_m if contact is not None else 0.0,
        )
        self.state = list(state) if state is not None else initial_state()

    @property
    def state(self) -> list[float]:
        """The 13-element state (see module docstring); a copy."""
        return list(self._state)

    @state.setter
    def state(self, state: Sequence[float]) -> None:
        if len(state) != STATE_SIZE:
            raise ValueError(f"plant state must have {STATE_SIZE} elements, got {len(state)}")
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = self.airframe.inertia_kgm2
        wx, wy, wz = state[10], state[11], state[12]
        self._state = [float(v) for v in state]
        # RK4 runs on the body angular momentum H = Jω rather than on ω: the map is linear
        # and constant, so the iterates are the same, and each stage saves a 3×3 product.
        self._momentum = (
            j00 * wx + j01 * wy + j02 * wz,
            j10 * wx + j11 * wy + j12 * wz,
            j20 * wx + j21 * wy + j22 * wz,
        )

    def wrench(self, rotor_speeds: Sequence[float]) -> tuple[Vec3, Vec3]:
        """Body wrench ``Γ₀ Ω²`` of (18): F_a (N) and M_a (N·m), FLU.

        Uses the pair structure of Γ₀ (ERRATA 4): Γ₀ Ω² = Γ (Ω_j² - Ω_{j+2}²), with the pairs
        in the column order of Γ (22): (1,3), (5,7), (2,4), (6,8), (9,11), (10,12).
        """
        if len(rotor_speeds) != 12:
            raise ValueError(f"expected 12 rotor speeds, got {len(rotor_speeds)}")
        w1, w2, w3, w4, w5, w6, w7, w8, w9, w10, w11, w12 = rotor_speeds
        fx, fy, fz, mx, my, mz = matvec6(
            self._gamma,
            (
                w1 * w1 - w3 * w3, w5 * w5 - w7 * w7, w2 * w2 - w4 * w4,
                w6 * w6 - w8 * w8, w9 * w9 - w11 * w11, w10 * w10 - w12 * w12,
            ),
        )  # fmt: skip
        return (fx, fy, fz), (mx, my, mz)

    def step(self, rotor_speeds: Sequence[float]) -> list[float]:
        """Hold ``rotor_speeds`` (airframe units, ≥ 0) for one step and integrate with RK4.

        Returns the new state (a list the caller may keep).
        """
        force, torque = self.wrench(rotor_speeds)
        self.force_flu_n, self.torque_flu_nm = force, torque
        inv_m = self._constants[0]
        specific_force = (force[0] * inv_m, force[1] * inv_m, force[2] * inv_m)
        h = self.dt_s
        hh = 0.5 * h
        t = self.t_s
        x = self._state
        # Ṗ = V needs no evaluation: RK4 runs on y = (V, Q, H), and with the stage velocities
        # V + c·k_V the position update reduces to P + h V + h²/6 (k1_V + k2_V + k3_V).
        y = (*x[3:10], *self._momentum)
        f = self._derivative
        # The contact needs the stage heights Z + c·k_Z, and k_Z of a stage is the previous
        # stage's velocity, Ż + c'·k'_Ż: these are RK4's own stage positions. Without contact
        # None is passed and nothing is computed.
        on = self.contact is not None
        z, vz = x[2], y[2]
        k1 = f(t, y, y, 0.0, specific_force, torque, z if on else None)
        k2 = f(t + hh, y, k1, hh, specific_force, torque, z + hh * vz if on else None)
        k3 = f(t + hh, y, k2, hh, specific_force, torque, z + hh * (vz + hh * k1[2]) if on else None)
        k4 = f(t + h, y, k3, h, specific_force, torque, z + h * (vz + hh * k2[2]) if on else None)
        h6 = h / 6.0
        vx, vy, vz, q0, q1, q2, q3, hx, hy, hz = [
            a + h6 * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(y, k1, k2, k3, k4)
        ]
        # Keep Q on the unit sphere; RK4 drifts its norm by O(h⁵) per step.
        n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = self._constants[6]
        hh6 = h * h6
        new = [
            x[0] + h * y[0] + hh6 * (k1[0] + k2[0] + k3[0]),
            x[1] + h * y[1] + hh6 * (k1[1] + k2[1] + k3[1]),
            x[2] + h * y[2] + hh6 * (k1[2] + k2[2] + k3[2]),
            vx, vy, vz, q0 / n, q1 / n, q2 / n, q3 / n,
            i00 * hx + i01 * hy + i02 * hz,
            i10 * hx + i11 * hy + i12 * hz,
            i20 * hx + i21 * hy + i22 * hz,
        ]  # fmt: skip
        self._state = new
        self._momentum = (hx, hy, hz)
        self.t_s = t + h
        return new

    def _derivative(
        self,
        t: float,
        y: Sequence[float],
        k: Sequence[float],
        c: float,
        specific_force: Vec3,
        torque: Vec3,
        z: float | None,
    ) -> tuple[float, ...]:
        """d/dt of the RK4 stage state ``y + c·k``, with ``y = (V, Q, H)`` and H = Jω,
        for a body force per unit mass and a body torque held over the step; ``z`` is the
        stage's ENU height when the ground contact is on, else None."""
        inv_m, gravity, sinusoids, drag, (cx, cy, cz), _, jinv, contact, reach = self._constants
        vx, vy, vz = y[0] + c * k[0], y[1] + c * k[1], y[2] + c * k[2]
        q0, q1, q2, q3 = y[3] + c * k[3], y[4] + c * k[4], y[5] + c * k[5], y[6] + c * k[6]
        hx, hy, hz = y[7] + c * k[7], y[8] + c * k[8], y[9] + c * k[9]
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = jinv
        wx = i00 * hx + i01 * hy + i02 * hz
        wy = i10 * hx + i11 * hy + i12 * hz
        wz = i20 * hx + i21 * hy + i22 * hz
        fx, fy, fz = specific_force
        # ᴳCᴮ F_a / m, eq. (1), as v + 2 q0 (q×v) + 2 q×(q×v)
        tx = 2.0 * (q2 * fz - q3 * fy)
        ty = 2.0 * (q3 * fx - q1 * fz)
        tz = 2.0 * (q1 * fy - q2 * fx)
        ax = fx + q0 * tx + q2 * tz - q3 * ty
        ay = fy + q0 * ty + q3 * tx - q1 * tz
        az = fz + q0 * tz + q1 * ty - q2 * tx - gravity  # + W/m, eq. (5)
        mx, my, mz = torque
        if sinusoids:  # (76), ERRATA 11
            st, ct = math.sin(t), math.cos(t)
            ax += st * inv_m
            ay += ct * inv_m
            az -= st * inv_m
            mx += st
            my += ct
            mz -= st
        if drag:
            ax -= cx * vx * inv_m
            ay -= cy * vy * inv_m
            az -= cz * vz * inv_m
        if z is not None and z < reach:
            hit = contact.wrench(z, (vx, vy, vz), (q0, q1, q2, q3), (wx, wy, wz))
            if hit is not None:
                (gx, gy, gz), (nx, ny, nz) = hit
                ax += gx * inv_m
                ay += gy * inv_m
                az += gz * inv_m
                mx += nx
                my += ny
                mz += nz
        return (
            ax, ay, az,  # (13) m P̈ = ᴳCᴮ F_a + W + D_F (ERRATA 1)
            -0.5 * (q1 * wx + q2 * wy + q3 * wz),  # (14)
            0.5 * (q0 * wx + q2 * wz - q3 * wy),  # (15) ½ (q0 I + q×) ω
            0.5 * (q0 * wy + q3 * wx - q1 * wz),
            0.5 * (q0 * wz + q1 * wy - q2 * wx),
            mx - (wy * hz - wz * hy),  # (16) Ḣ = J ω̇ = M_a + D_M - ω×Jω
            my - (wz * hx - wx * hz),
            mz - (wx * hy - wy * hx),
        )  # fmt: skip
