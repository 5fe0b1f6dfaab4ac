"""Super-twisting sliding-mode control (STSMC) of attitude and position, Section III.

Attitude: sliding vector (45) and law (47). Position: sliding vector (56) and law (58).
The ``S/‖S‖^{1/2}`` term uses the Euclidean norm of the whole 3-vector and ``∫sgn(S)`` is
taken per element with sgn(0) = 0 (ERRATA 10). The integral is the controller's state and
advances once per control step (forward Euler), the control being held over the step
(zero-order hold, ERRATA 16).

All vectors are plain float 3-tuples: global frame ENU, body frame FLU.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from fofro_fc.airframe import Airframe
from fofro_fc.allocation import ControlAllocator, PairwiseOptimalAllocator, RotorSpeeds
from fofro_fc.quaternion import Quat, Vec3, rotate_inverse
from fofro_fc.reference import Reference


class GainError(ValueError):
    """A gain that is negative, zero where it must be positive, or not a number."""


class GainConditionWarning(UserWarning):
    """A gain violates the finite-time convergence condition (51) or (61)."""


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _check_vector(name: str, value: Sequence[float], positive: bool) -> tuple[float, float, float]:
    if len(value) != 3:
        raise GainError(f"gain {name} must have 3 elements, got {len(value)}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise GainError(f"gain {name}[{i}] must be a finite number, got {v!r}")
        if v < 0.0 or (positive and v == 0.0):
            raise GainError(f"gain {name}[{i}] must be {'> 0' if positive else '≥ 0'}, got {v}")
        out.append(float(v))
    return (out[0], out[1], out[2])


@dataclass(frozen=True)
class StsmcGains:
    """Gains of one super-twisting loop.

    Attributes:
        sliding: c of (45) (the same value on each axis) or diag(C) of (56).
        k1: diag(K₁) of (48) / (59).
        k2: diag(K₂) of (48) / (59).
    """

    sliding: Vec3
    k1: Vec3
    k2: Vec3
    name: str = "att"

    def __post_init__(self) -> None:
        object.__setattr__(self, "sliding", _check_vector(f"{self.name}.c", self.sliding, True))
        object.__setattr__(self, "k1", _check_vector(f"{self.name}.k1", self.k1, False))
        object.__setattr__(self, "k2", _check_vector(f"{self.name}.k2", self.k2, False))

    def check_conditions(self, disturbance_bound: Vec3, equation: str) -> list[str]:
        """Report each axis that violates ``k2 > ρ`` and ``k1² > 4 k2`` as a warning.

        Returns the warning texts as well, so callers can relay them (STATUSTEXT).
        """
        problems = []
        for i in range(3):
            k1, k2, rho = self.k1[i], self.k2[i], disturbance_bound[i]
            if not k2 > rho:
                problems.append(
                    f"gain {self.name}.k2[{i}] = {k2} violates ({equation}): needs k2 > ρ = {rho:.4g}"
                )
            if not k1 * k1 > 4.0 * k2:
                problems.append(
                    f"gain {self.name}.k1[{i}] = {k1} violates ({equation}): needs k1² > 4·k2 = "
                    f"{4.0 * k2:.4g}"
                )
        for text in problems:
            warnings.warn(text, GainConditionWarning, stacklevel=3)
        return problems


def paper_attitude_gains() -> StsmcGains:
    """Section VI: c = 7, k1 = 17.73/17.73/25.49, k2 = 70/70/150."""
    return StsmcGains((7.0, 7.0, 7.0), (17.73, 17.73, 25.49), (70.0, 70.0, 150.0), "att")


def paper_position_gains() -> StsmcGains:
    """Section VI: C = diag(7, 7, 7), k1' = 17.73/17.73/25.49, k2' = 70/70/150."""
    return StsmcGains((7.0, 7.0, 7.0), (17.73, 17.73, 25.49), (70.0, 70.0, 150.0), "pos")


def attitude_disturbance_bound(airframe: Airframe, torque_bound_nm: Vec3) -> Vec3:
    """ρ of (51): per-axis bound of ``|J⁻¹ D_M|`` for ``|D_M,i| ≤ torque_bound_nm[i]``."""
    jinv = airframe.inertia_inverse
    return tuple(sum(abs(jinv[r][c]) * torque_bound_nm[c] for c in range(3)) for r in range(3))  # type: ignore[return-value]


def position_disturbance_bound(airframe: Airframe, force_bound_n: Vec3) -> Vec3:
    """ρ' of (61): per-axis bound of ``|D_F / m|`` for ``|D_F,i| ≤ force_bound_n[i]``."""
    return tuple(f / airframe.mass_kg for f in force_bound_n)  # type: ignore[return-value]


def disturbance_bounds(airframe: Airframe, max_speed_mps: float) -> tuple[Vec3, Vec3]:
    """ρ of (51) and ρ' of (61) for the disturbance model (76) at speeds up to ``max_speed_mps``.

    The sinusoids are bounded by 1 N·m and 1 N per axis and the drag by C_D·v (ERRATA 11).
    As ERRATA 12 warns, super-twisting theory bounds the disturbance's derivative, so this
    is a sanity check, not a guarantee.
    """
    drag = (0.25, 0.25, 0.75)
    force = tuple(1.0 + c * max_speed_mps for c in drag)
    return attitude_disturbance_bound(airframe, (1.0, 1.0, 1.0)), position_disturbance_bound(airframe, force)  # type: ignore[arg-type]


class AttitudeController:
    """STSMC attitude law (45), (47): returns the body torque M_a (N·m, FLU).

    Args:
        airframe: the controller's model of the vehicle (J).
        gains: c, K₁, K₂.
        dt_s: the control period, for the ∫sgn(S) state.
        shortest_path: use the hemisphere q₀ₑ ≥ 0 so the vehicle never unwinds (ERRATA 15).
    """

    def __init__(
        self, airframe: Airframe, gains: StsmcGains, dt_s: float, shortest_path: bool = True
    ) -> None:
        self.j = airframe.inertia_kgm2
        self.gains = gains
        self.dt_s = dt_s
        self.shortest_path = shortest_path
        self.reset()

    def reset(self) -> None:
        """Clear the ∫sgn(S) state."""
        self.integral: list[float] = [0.0, 0.0, 0.0]
        self.sliding: Vec3 = (0.0, 0.0, 0.0)

    def update(self, q: Quat, omega_flu_radps: Vec3, ref: Reference) -> Vec3:
        """One control step; ``q`` is body → ENU, ``omega_flu_radps`` the body rates."""
        d0, d1, d2, d3 = ref.q_d
        b0, b1, b2, b3 = q
        # (36) Q_e = Q_d⁻¹ ⊗ Q: body → desired frame.
        e0 = d0 * b0 + d1 * b1 + d2 * b2 + d3 * b3
        e1 = d0 * b1 - d1 * b0 - d2 * b3 + d3 * b2
        e2 = d0 * b2 + d1 * b3 - d2 * b0 - d3 * b1
        e3 = d0 * b3 - d1 * b2 + d2 * b1 - d3 * b0
        if self.shortest_path and e0 < 0.0:
            e0, e1, e2, e3 = -e0, -e1, -e2, -e3
        q_e = (e0, e1, e2, e3)
        # R_eᵀ v for the desired-frame vectors ω_d and ω̇_d (C(Q_e)ᵀ = C(Q_e⁻¹)).
        wdx, wdy, wdz = rotate_inverse(q_e, ref.omega_d_radps)
        adx, ady, adz = rotate_inverse(q_e, ref.omega_dot_d_radps2)
        wx, wy, wz = omega_flu_radps
        # (39) ω_e = ω - R_eᵀ ω_d
        ex, ey, ez = wx - wdx, wy - wdy, wz - wdz
        g = self.gains
        c0, c1, c2 = g.sliding
        # (45) S = ω_e + c q_e
        s0, s1, s2 = ex + c0 * e1, ey + c1 * e2, ez + c2 * e3
        self.sliding = (s0, s1, s2)
        root = math.sqrt(math.sqrt(s0 * s0 + s1 * s1 + s2 * s2))
        inv_root = 1.0 / root if root > 0.0 else 0.0
        k1, k2, integ = g.k1, g.k2, self.integral
        # (47) M_a,N = -K₁ S/‖S‖^{1/2} - K₂ ∫sgn(S)
        n0 = -k1[0] * s0 * inv_root - k2[0] * integ[0]
        n1 = -k1[1] * s1 * inv_root - k2[1] * integ[1]
        n2 = -k1[2] * s2 * inv_root - k2[2] * integ[2]
        # (47) bracket: (R_e ω_e×)ᵀ ω_d = (R_eᵀ ω_d) × ω_e, + R_eᵀ ω̇_d, - c/2 (q0e I + q_e×) ω_e
        a0 = wdy * ez - wdz * ey + adx - 0.5 * c0 * (e0 * ex + e2 * ez - e3 * ey) + n0
        a1 = wdz * ex - wdx * ez + ady - 0.5 * c1 * (e0 * ey + e3 * ex - e1 * ez) + n1
        a2 = wdx * ey - wdy * ex + adz - 0.5 * c2 * (e0 * ez + e1 * ey - e2 * ex) + n2
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = self.j
        hx = j00 * wx + j01 * wy + j02 * wz
        hy = j10 * wx + j11 * wy + j12 * wz
        hz = j20 * wx + j21 * wy + j22 * wz
        dt = self.dt_s
        integ[0] += _sgn(s0) * dt
        integ[1] += _sgn(s1) * dt
        integ[2] += _sgn(s2) * dt
        # (47) M_a = ω×Jω + J [...]
        return (
            wy * hz - wz * hy + j00 * a0 + j01 * a1 + j02 * a2,
            wz * hx - wx * hz + j10 * a0 + j11 * a1 + j12 * a2,
            wx * hy - wy * hx + j20 * a0 + j21 * a1 + j22 * a2,
        )


class PositionController:
    """STSMC position law (56), (58): returns the body force F_a (N, FLU)."""

    def __init__(self, airframe: Airframe, gains: StsmcGains, dt_s: float) -> None:
        self.mass_kg = airframe.mass_kg
        self.weight_n = airframe.mass_kg * airframe.gravity_mps2
        self.gains = gains
        self.dt_s = dt_s
        self.reset()

    def reset(self) -> None:
        """Clear the ∫sgn(S') state."""
        self.integral: list[float] = [0.0, 0.0, 0.0]
        self.sliding: Vec3 = (0.0, 0.0, 0.0)

    def update(self, pos_enu_m: Vec3, vel_enu_mps: Vec3, q: Quat, ref: Reference) -> Vec3:
        """One control step; ``q`` is body → ENU."""
        px, py, pz = ref.pos_enu_m
        vx, vy, vz = ref.vel_enu_mps
        ax, ay, az = ref.acc_enu_mps2
        g = self.gains
        c0, c1, c2 = g.sliding
        # P_e = P - P_d, V_e = V - V_d; (56) S' = V_e + C P_e
        ex, ey, ez = vel_enu_mps[0] - vx, vel_enu_mps[1] - vy, vel_enu_mps[2] - vz
        s0 = ex + c0 * (pos_enu_m[0] - px)
        s1 = ey + c1 * (pos_enu_m[1] - py)
        s2 = ez + c2 * (pos_enu_m[2] - pz)
        self.sliding = (s0, s1, s2)
        root = math.sqrt(math.sqrt(s0 * s0 + s1 * s1 + s2 * s2))
        inv_root = 1.0 / root if root > 0.0 else 0.0
        k1, k2, integ = g.k1, g.k2, self.integral
        m = self.mass_kg
        # (58) -W + m (P̈_d - C Ṗ_e + F_a,N), with W = (0, 0, -mg) from (5)
        fx = m * (ax - c0 * ex - k1[0] * s0 * inv_root - k2[0] * integ[0])
        fy = m * (ay - c1 * ey - k1[1] * s1 * inv_root - k2[1] * integ[1])
        fz = self.weight_n + m * (az - c2 * ez - k1[2] * s2 * inv_root - k2[2] * integ[2])
        dt = self.dt_s
        integ[0] += _sgn(s0) * dt
        integ[1] += _sgn(s1) * dt
        integ[2] += _sgn(s2) * dt
        # (58) F_a = ᴮCᴳ [...] = C(Q)ᵀ [...]
        return rotate_inverse(q, (fx, fy, fz))


class ControlOutput(NamedTuple):
    """What one control step commands: the wrench of (47)/(58) and the rotor speeds of (33)."""

    force_flu_n: Vec3
    torque_flu_nm: Vec3
    rotor_speeds: RotorSpeeds


class PoseController:
    """The Fig. 4 chain after the reference: position and attitude STSMC, then allocation.

    Args:
        airframe: the controller's model of the vehicle.
        attitude_gains, position_gains: see :class:`StsmcGains`.
        dt_s: the control period.
        allocator: defaults to the paper's :class:`PairwiseOptimalAllocator`.
        shortest_path: see :class:`AttitudeController`.
    """

    def __init__(
        self,
        airframe: Airframe,
        attitude_gains: StsmcGains,
        position_gains: StsmcGains,
        dt_s: float,
        allocator: ControlAllocator | None = None,
        shortest_path: bool = True,
    ) -> None:
        self.attitude = AttitudeController(airframe, attitude_gains, dt_s, shortest_path)
        self.position = PositionController(airframe, position_gains, dt_s)
        self.allocator = allocator or PairwiseOptimalAllocator(airframe)

    def reset(self) -> None:
        """Clear both integral states."""
        self.attitude.reset()
        self.position.reset()

    def update(self, state: Sequence[float], ref: Reference) -> ControlOutput:
        """One step from the 13-element plant state (ENU/FLU, see ``sim_bridge.plant``)."""
        q = (state[6], state[7], state[8], state[9])
        force = self.position.update((state[0], state[1], state[2]), (state[3], state[4], state[5]), q, ref)
        torque = self.attitude.update(q, (state[10], state[11], state[12]), ref)
        return ControlOutput(force, torque, self.allocator.allocate(force, torque))
