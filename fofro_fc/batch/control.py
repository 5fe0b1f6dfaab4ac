"""STSMC of attitude (45)/(47) and position (56)/(58), then allocation (23)/(33), for N
vehicles: :class:`fofro_fc.control.PoseController` with numpy operations over the vehicles.

Every vehicle computes the scalar controller's arithmetic in the same order (ERRATA 10, 15
and 16 included), so its sliding variables, and the sign of each, match the scalar run bit
for bit. Both loops' super-twisting terms are evaluated together as (2, 3, N) arrays, row 0
attitude and row 1 position.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from fofro_core import soa
from fofro_core.airframe import Airframe
from fofro_fc.batch.allocation import BatchPairwiseAllocator
from fofro_fc.batch.reference import BatchReference
from fofro_fc.control import StsmcGains

# Q_e = Q_d⁻¹ ⊗ Q (36) as Σ_k d_k · (±b_j): for each term k, the signed component of Q that
# d_k multiplies in the rows [e0, e0, e0, e1, e2, e3, e1, e2] (e0 three times and the
# vector part cyclic, see fofro_core.soa). Index i < 4 is b_i, 4 + i is -b_i, in the term
# order of the scalar expressions (e1 = d0 b1 - d1 b0 - d2 b3 + d3 b2).
_QE_TERMS = np.array(
    [
        [0, 0, 0, 1, 2, 3, 1, 2],  # d0 · (b0, b1, b2, b3)
        [1, 1, 1, 4, 3, 6, 4, 3],  # d1 · (b1, -b0, b3, -b2)
        [2, 2, 2, 7, 4, 1, 7, 4],  # d2 · (b2, -b3, -b0, b1)
        [3, 3, 3, 2, 5, 4, 2, 5],  # d3 · (b3, b2, -b1, -b0)
    ]
).reshape(-1)


class BatchControlOutput(NamedTuple):
    """One step's commands for N vehicles; the arrays are buffers the next step overwrites.

    Attributes:
        wrench: F_a (N) and M_a (N·m), FLU, (6, N).
        rotor_pairs: rotor speeds in pair layout (2, 6, N).
        q_error: Q_e (36) in the hemisphere q0e ≥ 0, (4, N).
        sliding: S (45) and S' (56), (2, 3, N).
    """

    wrench: np.ndarray
    rotor_pairs: np.ndarray
    q_error: np.ndarray
    sliding: np.ndarray


class BatchPoseController:
    """Position and attitude STSMC, then allocation, for N vehicles.

    Args:
        airframes: the controllers' models of the vehicles, one per vehicle or one for all.
        attitude_gains, position_gains: shared by every vehicle.
        dt_s: the control period.
        size: N, the number of vehicles.
    """

    def __init__(
        self,
        airframes: Sequence[Airframe],
        attitude_gains: StsmcGains,
        position_gains: StsmcGains,
        dt_s: float,
        size: int,
    ) -> None:
        n = size
        tiled = soa.tiled
        self.dt_s = dt_s
        # Constants at full size (N on the last axis): see fofro_core.soa, "Speed".
        self.mass_kg = tiled(np.array([af.mass_kg for af in airframes]), (3, n))
        self.weight_n = tiled(np.array([af.mass_kg * af.gravity_mps2 for af in airframes]), (n,))
        inertia = soa.matrices([af.inertia_kgm2 for af in airframes])
        self._momentum_of = soa.MatVec(inertia, n)
        self._inertia_columns = np.ascontiguousarray(np.broadcast_to(inertia, (3, 3, n)).transpose(1, 0, 2))
        self.allocator = BatchPairwiseAllocator(airframes, n)

        def column(v: Sequence[float], sign: float = 1.0) -> np.ndarray:
            return tiled(sign * np.array(v, dtype=float).reshape(3, 1), (3, n))

        self.att_c = column(attitude_gains.sliding)
        self.att_half_c = 0.5 * self.att_c  # (47): 0.5 * c0 * (...)
        self.pos_c = column(position_gains.sliding)
        # Row 0 carries -k1 of (47), row 1 +k1 of (58): (-k1 s) r and (k1 s) r are exact negatives.
        self.k1 = np.stack((column(attitude_gains.k1, -1.0), column(position_gains.k1)))
        self.k2 = np.stack((column(attitude_gains.k2), column(position_gains.k2)))
        self.integral = np.zeros((2, 3, n))
        """∫sgn(S) of (47) (row 0) and ∫sgn(S') of (58) (row 1)."""

        # Buffers and their views, made once.
        self._sliding = np.zeros((2, 3, n))
        self._vel_err = np.empty((3, n))
        self._signed_q = np.empty((8, n))
        self._terms = np.empty((len(_QE_TERMS), n))
        self._terms_by_d = self._terms.reshape(4, 8, n)
        self._q_error_rows = np.empty((8, n))
        qe = self._q_error_rows
        self._e0, self._e_vec, self._q_error = qe[0:3], soa.Cyclic(qe[3:8]), qe[2:6]
        self._flip = np.empty(n, dtype=bool)
        self._desired = soa.Cyclic.empty(n)  # ω_d, then ω̇_d, at full size
        self._w_d = soa.Cyclic.empty(n)  # R_eᵀ ω_d
        self._w_dot_d = soa.Cyclic.empty(n)  # R_eᵀ ω̇_d
        self._omega_e = soa.Cyclic.empty(n)
        self._squares = np.empty((2, 3, n))
        self._norm = np.empty((2, n))
        self._positive = np.empty((2, n), dtype=bool)
        self._inv_root = np.zeros((2, n))
        self._inv_root_col = self._inv_root[:, None, :]
        self._twist = np.empty((2, 3, n))
        self._integral_term = np.empty((2, 3, n))
        self._force = soa.Cyclic.empty(n)
        self._t = soa.Cyclic.empty(n)
        self._work = np.empty((3, n))
        self._n_term = np.empty((3, n))
        self._a = np.empty((3, n))
        self._bracket = np.empty((3, n))
        self._momentum = soa.Cyclic.empty(n)
        self._j_a = np.empty((3, 3, n))
        self._sign = np.empty((2, 3, n))
        self._wrench = np.empty((6, n))

    def update(self, state: soa.BatchState, ref: BatchReference) -> BatchControlOutput:
        """One control step for every vehicle, as :meth:`fofro_fc.control.PoseController.update`."""
        mul, add, sub = np.multiply, np.add, np.subtract
        s, work = self._sliding, self._work
        # (56) S' = V_e + C P_e, V_e = V - V_d
        vel_err = sub(state.vel_enu_mps, ref.vel_enu_mps, self._vel_err)
        sub(state.pos_enu_m, ref.pos_enu_m, s[1])
        mul(s[1], self.pos_c, s[1])
        add(s[1], vel_err, s[1])

        # (36) Q_e = Q_d⁻¹ ⊗ Q, hemisphere q0e ≥ 0 (ERRATA 15)
        signed = self._signed_q
        signed[:4] = state.q
        np.negative(state.q, signed[4:])
        np.take(signed, _QE_TERMS, axis=0, out=self._terms, mode="clip")
        terms = mul(self._terms_by_d, ref.q_d[:, None, :], self._terms_by_d)
        qe = add(terms[0], terms[1], self._q_error_rows)
        add(qe, terms[2], qe)
        add(qe, terms[3], qe)
        mul(qe, np.where(np.less(qe[0], 0.0, self._flip), -1.0, 1.0), qe)
        e0, ev = self._e0, self._e_vec

        # R_eᵀ ω_d and R_eᵀ ω̇_d
        desired, w_d = self._desired, self._w_d
        np.copyto(desired.xyz, ref.omega_d_radps)
        soa.rotate_inverse(e0, ev, desired.wrap(), self._t, w_d.xyz, work)
        w_d.wrap()
        np.copyto(desired.xyz, ref.omega_dot_d_radps2)
        w_dot_d = soa.rotate_inverse(e0, ev, desired.wrap(), self._t, self._w_dot_d.xyz, work)
        # (39) ω_e = ω - R_eᵀ ω_d; (45) S = ω_e + c q_e
        omega = state.omega_flu_radps
        omega_e = self._omega_e
        sub(omega.rows, w_d.rows, omega_e.rows)
        mul(self.att_c, ev.xyz, s[0])
        add(s[0], omega_e.xyz, s[0])

        # Super-twisting terms of (47) and (58): ∓K₁ S/‖S‖^{1/2} and K₂ ∫sgn(S)
        squares = mul(s, s, self._squares)
        norm = self._norm
        for loop in (0, 1):
            add(squares[loop, 0], squares[loop, 1], norm[loop])
            add(norm[loop], squares[loop, 2], norm[loop])
        root = np.sqrt(np.sqrt(norm, norm), norm)
        inv_root = self._inv_root
        inv_root.fill(0.0)
        np.divide(1.0, root, inv_root, where=np.greater(root, 0.0, self._positive))
        twist = mul(self.k1, s, self._twist)
        mul(twist, self._inv_root_col, twist)
        integral_term = mul(self.k2, self.integral, self._integral_term)

        # (58) F_a = ᴮCᴳ [-W + m (P̈_d - C Ṗ_e + F_a,N)], W = (0, 0, -mg)
        f = self._force
        fv = mul(self.pos_c, vel_err, f.xyz)
        sub(ref.acc_enu_mps2, fv, fv)
        sub(fv, twist[1], fv)
        sub(fv, integral_term[1], fv)
        mul(fv, self.mass_kg, fv)
        add(fv[2], self.weight_n, fv[2])
        wrench = self._wrench
        soa.rotate_inverse(state.q0, state.qv, f.wrap(), self._t, wrench[0:3], work)

        # (47) M_a = ω×Jω + J [(R_eᵀ ω_d) × ω_e + R_eᵀ ω̇_d - c/2 (q0e I + q_e×) ω_e + M_a,N]
        n_term = sub(twist[0], integral_term[0], self._n_term)
        a = soa.cross(w_d, omega_e, self._a, work)
        add(a, w_dot_d, a)
        bracket = mul(e0, omega_e.xyz, self._bracket)
        add(bracket, mul(ev.yzx, omega_e.zxy, work), bracket)
        sub(bracket, mul(ev.zxy, omega_e.yzx, work), bracket)
        mul(bracket, self.att_half_c, bracket)
        sub(a, bracket, a)
        add(a, n_term, a)
        h = self._momentum
        self._momentum_of(omega.xyz, h.xyz)
        torque = soa.cross(omega, h.wrap(), wrench[3:6], work)
        j_a = mul(self._inertia_columns, a[:, None, :], self._j_a)  # j_a[c, r] = J[r, c] a[c]
        add(torque, j_a[0], torque)
        add(torque, j_a[1], torque)
        add(torque, j_a[2], torque)

        # ∫sgn(S) advances once per step (forward Euler, sgn(0) = 0: ERRATA 10, 16)
        step = np.sign(s, self._sign)
        mul(step, self.dt_s, step)
        add(self.integral, step, self.integral)
        return BatchControlOutput(wrench, self.allocator.allocate(wrench), self._q_error, s)
