"""Super-twisting sliding-mode control (STSMC) of attitude and position, Section III.

Attitude: sliding vector (45) and law (47). Position: sliding vector (56) and law (58).
The ``S/‖S‖^{1/2}`` term uses the Euclidean norm of the whole 3-vector and ``∫sgn(S)`` is
taken per element with sgn(0) = 0 (ERRATA 10). The integral is the controller's state and
advances once per control step (forward Euler), the control being held over the step
(zero-order hold, ERRATA 16): each law's ``update`` computes the control from the integral as
it is, and its ``integrate`` then advances it, after the allocation, so that the anti-windup
(:meth:`PoseController.update`) can hold the axes the rotors cannot follow.

All vectors are plain float 3-tuples: global frame ENU, body frame FLU.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from fofro_core.airframe import Airframe
from fofro_core.disturbances import Disturbances
from fofro_core.quaternion import Quat, Vec3, rotate, rotate_inverse
from fofro_core.state import Q0, Q1, Q2, Q3, VX, VY, VZ, WX, WY, WZ, X, Y, Z
from fofro_fc.allocation import ControlAllocator, RotorSpeeds
from fofro_fc.reference import Reference
from fofro_fc.saturating_allocation import SaturatingPairAllocator


class GainError(ValueError):
    """A gain that is negative, zero where it must be positive, or not a number."""


class GainConditionWarning(UserWarning):
    """A gain violates the finite-time convergence condition (51) or (61)."""


def super_twisting(
    sliding: Vec3, k1: Vec3, k2: Vec3, integral: Sequence[float]
) -> tuple[float, float, float, float, float, float]:
    """The super-twisting core of (47) and (58), ``-K₁ S/‖S‖^{1/2} - K₂ ∫sgn(S)``, for one step.

    ``‖S‖`` is the Euclidean norm of the whole vector (ERRATA 10). Returns
    ``(-K₁ S/‖S‖^{1/2}, K₂ ∫sgn(S))`` per axis, flat, with the integral as it is before this
    step; :func:`integrate_sign` then advances it. A law subtracts the second part from the
    first; they come apart so that each law keeps its own order of floating-point operations,
    which bit-exact replay of old logs relies on.
    """
    s0, s1, s2 = sliding
    root = math.sqrt(math.sqrt(s0 * s0 + s1 * s1 + s2 * s2))
    inv_root = 1.0 / root if root > 0.0 else 0.0
    i0, i1, i2 = integral
    return (
        -k1[0] * s0 * inv_root, -k1[1] * s1 * inv_root, -k1[2] * s2 * inv_root,
        k2[0] * i0, k2[1] * i1, k2[2] * i2,
    )  # fmt: skip


def integrate_sign(
    integral: list[float], sliding: Vec3, dt_s: float, hold: Sequence[bool] | None = None
) -> None:
    """One forward-Euler step of ``∫sgn(S)`` (ERRATA 16), per element with sgn(0) = 0 (ERRATA 10).

    An axis whose ``hold`` is true keeps its value: the anti-windup's conditional integration
    (:meth:`PoseController.update`).
    """
    s0, s1, s2 = sliding
    if hold is None:
        # sgn(S_i)·dt, written out: a call per element costs more than the rest of the update.
        integral[0] += dt_s if s0 > 0.0 else (-dt_s if s0 < 0.0 else 0.0)
        integral[1] += dt_s if s1 > 0.0 else (-dt_s if s1 < 0.0 else 0.0)
        integral[2] += dt_s if s2 > 0.0 else (-dt_s if s2 < 0.0 else 0.0)
        return
    for i, s in enumerate(sliding):
        if not hold[i]:
            integral[i] += dt_s if s > 0.0 else (-dt_s if s < 0.0 else 0.0)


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
    bx, by, bz = torque_bound_nm
    rx, ry, rz = (abs(a) * bx + abs(b) * by + abs(c) * bz for a, b, c in airframe.inertia_inverse)
    return (rx, ry, rz)


def position_disturbance_bound(airframe: Airframe, force_bound_n: Vec3) -> Vec3:
    """ρ' of (61): per-axis bound of ``|D_F / m|`` for ``|D_F,i| ≤ force_bound_n[i]``."""
    m = airframe.mass_kg
    return (force_bound_n[0] / m, force_bound_n[1] / m, force_bound_n[2] / m)


def disturbance_bounds(
    airframe: Airframe, max_speed_mps: float, model: Disturbances | None = None
) -> tuple[Vec3, Vec3]:
    """ρ of (51) and ρ' of (61) for the disturbance model (76) (the paper's by default, the
    plant's own model) at speeds up to ``max_speed_mps``.

    The sinusoids are bounded by their amplitudes and the drag by C_D·v (ERRATA 11). As
    ERRATA 12 warns, super-twisting theory bounds the disturbance's derivative, so this is a
    sanity check, not a guarantee.
    """
    model = model or Disturbances()
    return (
        attitude_disturbance_bound(airframe, model.torque_bound_nm()),
        position_disturbance_bound(airframe, model.force_bound_n(max_speed_mps)),
    )


class _SuperTwistingLaw:
    """The state both STSMC laws keep: the sliding variable of the last step and its ∫sgn."""

    def __init__(self, gains: StsmcGains, dt_s: float) -> None:
        self.gains = gains
        self.dt_s = dt_s
        self.reset()

    def reset(self) -> None:
        """Clear the ∫sgn state."""
        self.integral: list[float] = [0.0, 0.0, 0.0]
        self.sliding: Vec3 = (0.0, 0.0, 0.0)

    def integrate(self, hold: Sequence[bool] | None = None) -> None:
        """Advance ∫sgn over the step ``update`` computed; ``hold``: see :func:`integrate_sign`."""
        integrate_sign(self.integral, self.sliding, self.dt_s, hold)


class AttitudeController(_SuperTwistingLaw):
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
        self.shortest_path = shortest_path
        super().__init__(gains, dt_s)

    def update(self, q: Quat, omega_flu_radps: Vec3, ref: Reference) -> Vec3:
        """The control of one step; ``q`` is body → ENU, ``omega_flu_radps`` the body rates.
        :meth:`integrate` then advances the integral."""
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
        self.sliding = sliding = (ex + c0 * e1, ey + c1 * e2, ez + c2 * e3)
        # (47) M_a,N = -K₁ S/‖S‖^{1/2} - K₂ ∫sgn(S)
        r0, r1, r2, i0, i1, i2 = super_twisting(sliding, g.k1, g.k2, self.integral)
        n0, n1, n2 = r0 - i0, r1 - i1, r2 - i2
        # (47) bracket: (R_e ω_e×)ᵀ ω_d = (R_eᵀ ω_d) × ω_e, + R_eᵀ ω̇_d, - c/2 (q0e I + q_e×) ω_e
        a0 = wdy * ez - wdz * ey + adx - 0.5 * c0 * (e0 * ex + e2 * ez - e3 * ey) + n0
        a1 = wdz * ex - wdx * ez + ady - 0.5 * c1 * (e0 * ey + e3 * ex - e1 * ez) + n1
        a2 = wdx * ey - wdy * ex + adz - 0.5 * c2 * (e0 * ez + e1 * ey - e2 * ex) + n2
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = self.j
        hx = j00 * wx + j01 * wy + j02 * wz
        hy = j10 * wx + j11 * wy + j12 * wz
        hz = j20 * wx + j21 * wy + j22 * wz
        # (47) M_a = ω×Jω + J [...]
        return (
            wy * hz - wz * hy + j00 * a0 + j01 * a1 + j02 * a2,
            wz * hx - wx * hz + j10 * a0 + j11 * a1 + j12 * a2,
            wx * hy - wy * hx + j20 * a0 + j21 * a1 + j22 * a2,
        )


class PositionController(_SuperTwistingLaw):
    """STSMC position law (56), (58): returns the body force F_a (N, FLU)."""

    def __init__(self, airframe: Airframe, gains: StsmcGains, dt_s: float) -> None:
        self.mass_kg = airframe.mass_kg
        self.weight_n = airframe.mass_kg * airframe.gravity_mps2
        super().__init__(gains, dt_s)

    def update(self, pos_enu_m: Vec3, vel_enu_mps: Vec3, q: Quat, ref: Reference) -> Vec3:
        """The control of one step; ``q`` is body → ENU. :meth:`integrate` then advances the
        integral."""
        px, py, pz = ref.pos_enu_m
        vx, vy, vz = ref.vel_enu_mps
        ax, ay, az = ref.acc_enu_mps2
        g = self.gains
        c0, c1, c2 = g.sliding
        # P_e = P - P_d, V_e = V - V_d; (56) S' = V_e + C P_e
        ex, ey, ez = vel_enu_mps[0] - vx, vel_enu_mps[1] - vy, vel_enu_mps[2] - vz
        self.sliding = sliding = (
            ex + c0 * (pos_enu_m[0] - px),
            ey + c1 * (pos_enu_m[1] - py),
            ez + c2 * (pos_enu_m[2] - pz),
        )
        # F_a,N = -K₁' S'/‖S'‖^{1/2} - K₂' ∫sgn(S') of (58)
        r0, r1, r2, i0, i1, i2 = super_twisting(sliding, g.k1, g.k2, self.integral)
        m = self.mass_kg
        # (58) -W + m (P̈_d - C Ṗ_e + F_a,N), with W = (0, 0, -mg) from (5)
        fx = m * (ax - c0 * ex + r0 - i0)
        fy = m * (ay - c1 * ey + r1 - i1)
        fz = self.weight_n + m * (az - c2 * ez + r2 - i2)
        # (58) F_a = ᴮCᴳ [...] = C(Q)ᵀ [...]
        return rotate_inverse(q, (fx, fy, fz))


class ControlOutput(NamedTuple):
    """What one control step commands: the wrench of (47)/(58), the rotor speeds of the
    allocation, and the wrench those speeds make (body FLU).

    ``allocated_force_flu_n`` and ``allocated_torque_flu_nm`` equal the commanded wrench unless
    ``saturated``: the rotors could not make it, and the allocator chose the reachable wrench
    with the torque closest to the command, then the force
    (:mod:`fofro_fc.saturating_allocation`).
    """

    force_flu_n: Vec3
    torque_flu_nm: Vec3
    rotor_speeds: RotorSpeeds
    allocated_force_flu_n: Vec3 = (0.0, 0.0, 0.0)
    allocated_torque_flu_nm: Vec3 = (0.0, 0.0, 0.0)
    saturated: bool = False


class PoseController:
    """The Fig. 4 chain after the reference: position and attitude STSMC, then allocation.

    Args:
        airframe: the controller's model of the vehicle.
        attitude_gains, position_gains: see :class:`StsmcGains`.
        dt_s: the control period.
        allocator: defaults to :class:`~fofro_fc.saturating_allocation.SaturatingPairAllocator`
            within the airframe's ``rotor_speed_limit``: the paper's (23) + (33) bit for bit
            while no rotor would exceed it.
        shortest_path: see :class:`AttitudeController`.
        anti_windup: hold the ∫sgn(S) of the axes that saturate (:meth:`update`).
    """

    def __init__(
        self,
        airframe: Airframe,
        attitude_gains: StsmcGains,
        position_gains: StsmcGains,
        dt_s: float,
        allocator: ControlAllocator | None = None,
        shortest_path: bool = True,
        anti_windup: bool = True,
    ) -> None:
        self.attitude = AttitudeController(airframe, attitude_gains, dt_s, shortest_path)
        self.position = PositionController(airframe, position_gains, dt_s)
        self.allocator = allocator or SaturatingPairAllocator(airframe)
        self.anti_windup = anti_windup
        self._j = airframe.inertia_kgm2

    def reset(self) -> None:
        """Clear both integral states."""
        self.attitude.reset()
        self.position.reset()

    def set_gains(self, attitude_gains: StsmcGains, position_gains: StsmcGains) -> None:
        """New gains from the next step on; the integral states carry over."""
        self.attitude.gains = attitude_gains
        self.position.gains = position_gains

    def check_gain_conditions(self, attitude_bound: Vec3, position_bound: Vec3) -> list[str]:
        """(51) and (61) for the disturbance bounds ρ and ρ' (:func:`disturbance_bounds`); the
        texts of the violations, also warned as :class:`GainConditionWarning`."""
        problems = self.attitude.gains.check_conditions(attitude_bound, "51")
        return problems + self.position.gains.check_conditions(position_bound, "61")

    def update(self, state: Sequence[float], ref: Reference) -> ControlOutput:
        """One step from the vehicle state (:mod:`fofro_core.state`, ENU/FLU).

        **Anti-windup** by conditional integration (Åström & Hägglund, *Advanced PID Control*,
        ISA 2006, §3.5; Visioli, *Practical PID Control*, Springer 2006, §3.3): while the
        allocation is saturated, an axis of ∫sgn(S) does not take this step's increment when
        that increment would drive the control further into saturation; it still unwinds. The
        allocator's unallocated wrench ΔW = commanded − allocated is the outward direction at
        the reachable wrench it chose (its torque, and its force given the torque, are
        Euclidean projections), so an increment δW drives deeper exactly when δW · ΔW > 0:

        - position axis i (ENU), δF = −m k₂ sgn(S'_i) dt C(Q)ᵀ e_i: held when
          sgn(S'_i) (C(Q) ΔF)_i < 0, ΔF rotated from body FLU to ENU;
        - attitude axis i, δM = −k₂ sgn(S_i) dt J e_i (47): held when sgn(S_i) (J ΔM)_i < 0.
        """
        # Indexed in place: this runs every step, and the accessors would cost a call each.
        q = (state[Q0], state[Q1], state[Q2], state[Q3])
        pos, vel = (state[X], state[Y], state[Z]), (state[VX], state[VY], state[VZ])
        position, attitude = self.position, self.attitude
        force = position.update(pos, vel, q, ref)
        torque = attitude.update(q, (state[WX], state[WY], state[WZ]), ref)
        alloc = self.allocator.allocate_wrench(force, torque)
        if alloc.saturated and self.anti_windup:
            f, m = alloc.force_flu_n, alloc.torque_flu_nm
            d_force = rotate(q, (force[0] - f[0], force[1] - f[1], force[2] - f[2]))
            dmx, dmy, dmz = torque[0] - m[0], torque[1] - m[1], torque[2] - m[2]
            d_accel = tuple(a * dmx + b * dmy + c * dmz for a, b, c in self._j)
            position.integrate(_winding(position.sliding, d_force))
            attitude.integrate(_winding(attitude.sliding, d_accel))
        else:
            position.integrate()
            attitude.integrate()
        return ControlOutput(
            force, torque, alloc.rotor_speeds, alloc.force_flu_n, alloc.torque_flu_nm, alloc.saturated
        )


def _winding(sliding: Vec3, unallocated: Sequence[float]) -> tuple[bool, bool, bool]:
    """Per axis: whether this step's sgn(S_i) increment would wind further into saturation,
    given the unallocated effort of that axis (see :meth:`PoseController.update`)."""
    return (
        sliding[0] * unallocated[0] < 0.0,
        sliding[1] * unallocated[1] < 0.0,
        sliding[2] * unallocated[2] < 0.0,
    )
