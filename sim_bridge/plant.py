"""The 6-DoF FOFRO plant: rigid body (13)-(16), rotor model (17), disturbances (76), RK4.

The plant takes 12 rotor speeds and forms the body wrench itself from (3), (4) and (17)
through Γ₀ of its *own* airframe copy, so allocation is always in the loop and the plant can
be mismatched from the controller's model. The commands are held over the step (ZOH, ERRATA
16) and the state is integrated with classic RK4 (Section VI). An optional ground contact
(:mod:`sim_bridge.contact`, not part of the paper) adds a state-dependent wrench inside every
RK4 stage; without it the plant is exactly the paper's.

Real actuators and air (issue 10), all off for the paper airframe:

- the motors' limit, idle and failures turn commands into target speeds
  (:class:`~sim_bridge.motors.MotorModel`);
- with ``motor_time_constant_s`` τ > 0 the rotor speeds are 12 more RK4 states,
  Ω̇ = (Ω_target − Ω)/τ, and each stage's wrench comes from its stage speeds; with τ = 0 the
  rotors take their targets at once and the wrench is held over the step, bit for bit the
  paper plant;
- a wind (:mod:`sim_bridge.wind`), held over the step, enters the drag of (76) through the
  airspeed: −C_D (Ṗ − W), ENU.

State (:mod:`fofro_core.state`), global frame ENU (m, m/s), body frame FLU (rad/s):
``[X, Y, Z, Ẋ, Ẏ, Ż, q0, q1, q2, q3, ωx, ωy, ωz]`` with ``Q`` body → ENU.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from fofro_core import state as state_vector
from fofro_core.airframe import Airframe, float_rows, matvec6
from fofro_core.constants import DT_S
from fofro_core.disturbances import Disturbances
from fofro_core.quaternion import Quat, Vec3
from fofro_core.state import Q3, VX
from sim_bridge.contact import ContactModel
from sim_bridge.motors import MotorModel, RotorFailure
from sim_bridge.wind import Wind

STATE_SIZE = state_vector.SIZE
# Per rotor, RK4 on the lag gives stage speeds Ω_target + (Ω − Ω_target) pᵢ and the step's end
# Ω_target + (Ω − Ω_target) R(−h/τ), R the degree-4 Taylor polynomial of exp (see
# RigidBodyPlant._rotor_stages). For h/τ ≤ 1 every pᵢ and R are in [0, 1]: stage and step
# approach the target without overshoot, so no speed goes below 0. Faster lags are refused.
MIN_LAG_STEPS = 1.0


def initial_state(
    pos_enu_m: Vec3 = (0.0, 0.0, 0.0),
    q: Quat = (1.0, 0.0, 0.0, 0.0),
    vel_enu_mps: Vec3 = (0.0, 0.0, 0.0),
    omega_flu_radps: Vec3 = (0.0, 0.0, 0.0),
) -> list[float]:
    """A 13-element state vector (see module docstring)."""
    return state_vector.make(pos_enu_m, vel_enu_mps, q, omega_flu_radps)


class RigidBodyPlant:
    """RK4 integration of (13)-(16) driven by rotor speeds.

    Args:
        airframe: the plant's own airframe parameters.
        state: initial 13-element state (see :func:`initial_state`).
        disturbances: the (76) switches.
        dt_s: integration step, 1 ms in the paper.
        t0_s: initial simulation time; the sinusoids of (76) are functions of it.
        contact: the ground plane ENU Z = 0, or None for free flight (the paper scenario).
        failures: rotors that stop at given times (their speed decays through the lag).
        wind: the air's velocity, or None for still air (the paper scenario).
    """

    def __init__(
        self,
        airframe: Airframe,
        state: Sequence[float] | None = None,
        disturbances: Disturbances | None = None,
        dt_s: float = DT_S,
        t0_s: float = 0.0,
        contact: ContactModel | None = None,
        failures: Sequence[RotorFailure] = (),
        wind: Wind | None = None,
    ) -> None:
        self.airframe = airframe
        self.disturbances = disturbances or Disturbances()
        self.dt_s = dt_s
        self.t_s = t0_s
        self.contact = contact
        self._gamma = float_rows(airframe.gamma())
        self.force_flu_n: Vec3 = (0.0, 0.0, 0.0)
        self.torque_flu_nm: Vec3 = (0.0, 0.0, 0.0)
        self.motors = MotorModel(airframe, failures, dt_s)
        self.wind = wind
        self.wind_enu_mps: Vec3 = (0.0, 0.0, 0.0)
        """The wind over the last step (held through its RK4 stages)."""
        tau = airframe.motor_time_constant_s
        if 0.0 < tau < MIN_LAG_STEPS * dt_s:
            raise ValueError(
                f"motor_time_constant_s {tau} is below {MIN_LAG_STEPS:g} plant steps "
                f"({MIN_LAG_STEPS * dt_s:g} s): too fast a lag to integrate; 0 means ideal motors"
            )
        self._inv_tau = 1.0 / tau if tau > 0.0 else 0.0
        x = dt_s * self._inv_tau
        self._lag_factors = (
            1.0 - x / 2.0,
            1.0 - x / 2.0 + x * x / 4.0,
            1.0 - x + x * x / 2.0 - x**3 / 4.0,
            1.0 - x + x * x / 2.0 - x**3 / 6.0 + x**4 / 24.0,  # R(−x)
        )
        self._rotors: list[float] = [0.0] * 12
        dist = self.disturbances
        # Gathered once: attribute look-ups in the RK4 stages cost more than the arithmetic.
        self._constants = (
            1.0 / airframe.mass_kg,
            airframe.gravity_mps2,
            dist.sinusoids,
            dist.drag,
            dist.drag_coefficients,
            dist.force_amplitude_n,
            dist.torque_amplitude_nm,
            airframe.inertia_kgm2,
            airframe.inertia_inverse,
            contact,
            contact.reach_m if contact is not None else 0.0,
        )
        self.state = list(state) if state is not None else initial_state()

    @property
    def rotor_speeds(self) -> list[float]:
        """Ω_1..Ω_12 now, airframe units: what ESC telemetry measures. A copy."""
        return list(self._rotors)

    @property
    def models_motors(self) -> bool:
        """Whether the rotors are more than the paper's ideal ones: a limit, an idle, a lag or a
        failure. Only then does the simulator report ESC telemetry (DESIGN.md)."""
        return self.motors.changes_commands or self._inv_tau > 0.0

    @property
    def state(self) -> list[float]:
        """The 13-element state (see module docstring); a copy."""
        return list(self._state)

    @state.setter
    def state(self, state: Sequence[float]) -> None:
        if len(state) != STATE_SIZE:
            raise ValueError(f"plant state must have {STATE_SIZE} elements, got {len(state)}")
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = self.airframe.inertia_kgm2
        wx, wy, wz = state_vector.body_rates_flu_radps(state)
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
        targets = self.motors.targets(rotor_speeds, self.t_s)
        wind = self.wind.step() if self.wind is not None else self.wind_enu_mps
        self.wind_enu_mps = wind
        if self._inv_tau:
            (f1, m1), (f2, m2), (f3, m3), (f4, m4) = self._rotor_stages(targets)
        else:
            force, torque = self.wrench(targets)
            self.force_flu_n, self.torque_flu_nm = force, torque
            self._rotors = list(targets)
            inv_m = self._constants[0]
            f1 = f2 = f3 = f4 = (force[0] * inv_m, force[1] * inv_m, force[2] * inv_m)
            m1 = m2 = m3 = m4 = torque
        h = self.dt_s
        hh = 0.5 * h
        t = self.t_s
        x = self._state
        # Ṗ = V needs no evaluation: RK4 runs on y = (V, Q, H), and with the stage velocities
        # V + c·k_V the position update reduces to P + h V + h²/6 (k1_V + k2_V + k3_V).
        y = (*x[VX : Q3 + 1], *self._momentum)  # V and Q are adjacent in the state
        f = self._derivative
        # The contact needs the stage heights Z + c·k_Z, and k_Z of a stage is the previous
        # stage's velocity, Ż + c'·k'_Ż: these are RK4's own stage positions. Without contact
        # None is passed and nothing is computed.
        on = self.contact is not None
        z, vz = x[2], y[2]
        k1 = f(t, y, y, 0.0, f1, m1, wind, z if on else None)
        k2 = f(t + hh, y, k1, hh, f2, m2, wind, z + hh * vz if on else None)
        k3 = f(t + hh, y, k2, hh, f3, m3, wind, z + hh * (vz + hh * k1[2]) if on else None)
        k4 = f(t + h, y, k3, h, f4, m4, wind, z + h * (vz + hh * k2[2]) if on else None)
        h6 = h / 6.0
        vx, vy, vz, q0, q1, q2, q3, hx, hy, hz = [
            a + h6 * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(y, k1, k2, k3, k4)
        ]
        # Keep Q on the unit sphere; RK4 drifts its norm by O(h⁵) per step.
        n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = self._constants[8]
        hh6 = h * h6
        new = [  # in the order of fofro_core.state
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

    def _rotor_stages(self, targets: Sequence[float]) -> list[tuple[Vec3, Vec3]]:
        """The motor lag Ω̇ = (Ω_target − Ω)/τ as RK4 states: advances the rotor speeds one
        step and returns the specific force and torque of each RK4 stage's speeds.

        The lag does not depend on the body, so its stages come first. With the target held,
        RK4's stages are Ω_target + (Ω − Ω_target) pᵢ with p = 1, 1 − x/2, 1 − x/2 + x²/4,
        1 − x + x²/2 − x³/4 (x = h/τ), and the step ends at Ω_target + (Ω − Ω_target) R(−x).
        """
        p2, p3, p4, r = self._lag_factors
        w0 = self._rotors
        d = [w - g for w, g in zip(w0, targets)]
        self.force_flu_n, self.torque_flu_nm = self.wrench(w0)
        stages = [self._specific_wrench(w0)]
        for p in (p2, p3, p4):
            stages.append(self._specific_wrench([g + e * p for g, e in zip(targets, d)]))
        self._rotors = [g + e * r for g, e in zip(targets, d)]
        return stages

    def _specific_wrench(self, rotor_speeds: Sequence[float]) -> tuple[Vec3, Vec3]:
        (fx, fy, fz), torque = self.wrench(rotor_speeds)
        inv_m = self._constants[0]
        return (fx * inv_m, fy * inv_m, fz * inv_m), torque

    def _derivative(
        self,
        t: float,
        y: Sequence[float],
        k: Sequence[float],
        c: float,
        specific_force: Vec3,
        torque: Vec3,
        wind: Vec3,
        z: float | None,
    ) -> tuple[float, ...]:
        """d/dt of the RK4 stage state ``y + c·k``, with ``y = (V, Q, H)`` and H = Jω,
        for a body force per unit mass and a body torque, and the ENU wind; ``z`` is the
        stage's ENU height when the ground contact is on, else None."""
        inv_m, gravity, sinusoids, drag, (cx, cy, cz), a_f, a_m, _, jinv, contact, reach = self._constants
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
        if sinusoids:  # (76), ERRATA 11; with the paper's unit amplitudes the products are exact
            st, ct = math.sin(t), math.cos(t)
            fs, fc, ms, mc = a_f * st, a_f * ct, a_m * st, a_m * ct
            ax += fs * inv_m
            ay += fc * inv_m
            az -= fs * inv_m
            mx += ms
            my += mc
            mz -= ms
        if drag:  # (76) with the airspeed; still air subtracts 0.0, which leaves v's bits alone
            ax -= cx * (vx - wind[0]) * inv_m
            ay -= cy * (vy - wind[1]) * inv_m
            az -= cz * (vz - wind[2]) * inv_m
        if z is not None and z < reach and contact is not None:  # z is given only with a contact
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
