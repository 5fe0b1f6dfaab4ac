"""The plant of :mod:`sim_bridge.plant` for N vehicles at once: (13)-(17), (76) and RK4.

One call of :meth:`BatchRigidBodyPlant.step` advances every vehicle by one step with numpy
operations over the vehicle axis (:mod:`fofro_core.soa`), and each vehicle's arithmetic is
the scalar plant's, in the same order, so a vehicle of the batch follows the scalar
:class:`~sim_bridge.plant.RigidBodyPlant` with the same airframe and disturbances bit for bit.
Every vehicle has its own airframe and disturbance amplitudes; the switches of (76) are
shared. This is the paper's plant in still air, without ground contact, with the motors' speed
limit and idle of :class:`~sim_bridge.motors.MotorModel` (no failures) and ideal motors (no
lag: ``motor_time_constant_s`` = 0).

The RK4 state is kept as 16 rows ``[V(3), q0, q0, q0, q1, q2, q3, q1, q2, H(3), Hx, Hy]``:
V in ENU, Q body → ENU, and the body angular momentum H = Jω (as the scalar plant does). The
vector parts of Q and H are cyclic (see :mod:`fofro_core.soa`) and q0 is there three times,
so that ``q0 v`` is an operation on two (3, N) blocks. The repeated rows go through the same
arithmetic as their originals, so they stay equal without being copied back.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fofro_core import soa
from fofro_core.airframe import Airframe
from fofro_core.disturbances import Disturbances
from sim_bridge.plant import STATE_SIZE

_ROWS = 16
_V, _Q0, _Q, _QV, _H = slice(0, 3), slice(3, 6), slice(5, 9), slice(6, 11), slice(11, 16)
_Q_ALL = slice(3, 11)  # every row that holds a component of Q


@dataclass(frozen=True)
class BatchPlantModel:
    """Per-vehicle plant constants, last axis over the N vehicles.

    Built with :meth:`from_members` from each vehicle's airframe and disturbances, with the
    same derived constants as :class:`~sim_bridge.plant.RigidBodyPlant` (``1/m``, Γ, J⁻¹).
    """

    inverse_mass: np.ndarray  # 1/m, (3, N): the same row three times, for (3, N) operands
    gravity_mps2: np.ndarray  # (N,)
    gamma: np.ndarray  # Γ (22), (6, 6, N)
    inertia: np.ndarray  # J, (3, 3, N)
    inertia_inverse: np.ndarray  # J⁻¹, (3, 3, N)
    force_amplitude_n: np.ndarray  # a_F of (76), (N,)
    torque_amplitude_nm: np.ndarray  # a_M of (76), (N,)
    drag_coefficients: np.ndarray  # C_D, (3, N)
    sinusoids: bool
    drag: bool
    rotor_limit: np.ndarray  # the motors' omega_max, inf without one, (N,)
    rotor_idle: np.ndarray  # the motors' omega_min, (N,)
    motors_change_commands: bool  # some vehicle has a limit or an idle (MotorModel.changes_commands)

    @property
    def size(self) -> int:
        return self.inverse_mass.shape[-1]

    @classmethod
    def from_members(
        cls, airframes: Sequence[Airframe], disturbances: Sequence[Disturbances]
    ) -> BatchPlantModel:
        if len(airframes) != len(disturbances) or not airframes:
            raise ValueError(
                f"need one airframe and one disturbance model per vehicle, got "
                f"{len(airframes)} and {len(disturbances)}"
            )
        switches = {(d.sinusoids, d.drag) for d in disturbances}
        if len(switches) != 1:
            raise ValueError("the (76) switches (sinusoids, drag) must be the same for every vehicle")
        sinusoids, drag = switches.pop()
        lagging = [af.name for af in airframes if af.motor_time_constant_s > 0.0]
        if lagging:
            raise ValueError(f"the batched plant has ideal motors; {lagging[0]} has a motor lag")
        limit = np.array([math.inf if af.omega_max is None else af.omega_max for af in airframes])
        idle = np.array([af.omega_min for af in airframes])
        return cls(
            inverse_mass=soa.tiled(np.array([1.0 / af.mass_kg for af in airframes]), (3, len(airframes))),
            gravity_mps2=np.array([af.gravity_mps2 for af in airframes]),
            gamma=soa.matrices([af.gamma() for af in airframes]),
            inertia=soa.matrices([af.inertia_kgm2 for af in airframes]),
            inertia_inverse=soa.matrices([af.inertia_inverse for af in airframes]),
            force_amplitude_n=np.array([d.force_amplitude_n for d in disturbances], dtype=float),
            torque_amplitude_nm=np.array([d.torque_amplitude_nm for d in disturbances], dtype=float),
            drag_coefficients=soa.matrices([d.drag_coefficients for d in disturbances]),
            sinusoids=sinusoids,
            drag=drag,
            rotor_limit=limit,
            rotor_idle=idle,
            motors_change_commands=bool(np.any(np.isfinite(limit)) or np.any(idle > 0.0)),
        )


class _StageViews:
    """Views of one RK4 stage's state (rows of :data:`_ROWS`) and of its derivative."""

    def __init__(self, y: np.ndarray, k: np.ndarray) -> None:
        self.y, self.k = y, k
        self.vel, self.q0, self.qv, self.h = y[_V], y[_Q0], soa.Cyclic(y[_QV]), soa.Cyclic(y[_H])
        self.k_vel, self.k_vel_z, self.k_q0 = k[_V], k[2], k[_Q0]
        self.k_qv, self.k_h = soa.Cyclic(k[_QV]), soa.Cyclic(k[_H])


class BatchRigidBodyPlant:
    """RK4 integration of (13)-(16) for N vehicles driven by rotor speeds.

    Args:
        model: the vehicles' constants.
        state: the initial 13-element state (see ``sim_bridge.plant``), shared, or (13, N).
        dt_s: integration step.
        t0_s: initial simulation time (the sinusoids of (76) are functions of it).
    """

    def __init__(
        self, model: BatchPlantModel, state: Sequence[float] | np.ndarray, dt_s: float, t0_s: float = 0.0
    ) -> None:
        self.model = model
        self.dt_s = dt_s
        self.t_s = t0_s
        n = model.size
        self._y = np.empty((_ROWS, n))
        self._pos = np.empty((3, n))
        self._omega = soa.Cyclic.empty(n)
        self._k = np.empty((4, _ROWS, n))  # k1..k4
        self._stage_y = np.empty((_ROWS, n))
        # Stage 1 evaluates at y itself (y + 0·k1 is y), the others at y + c·k.
        self._stages = [_StageViews(self._y, self._k[0])] + [
            _StageViews(self._stage_y, self._k[i]) for i in (1, 2, 3)
        ]
        self._specific_force = soa.Cyclic.empty(n)
        self._stage_omega = soa.Cyclic.empty(n)
        self._t = soa.Cyclic.empty(n)
        self._work = np.empty((3, n))
        self._moment = np.empty((3, n))
        self._squares = np.empty((2, 6, n))
        self._pair_differences = np.empty((6, n))
        self._gamma = soa.MatVec(model.gamma, n)
        self._inertia_inverse = soa.MatVec(model.inertia_inverse, n)
        self._q_norm = np.empty(n)
        self._q0_dot = np.empty(n)
        self._q_work = np.empty((4, n))
        self._dp = np.empty((3, n))
        self.wrench = np.empty((6, n))
        """The body wrench ``Γ Ω²`` of the last step: F_a (N) then M_a (N·m), FLU, (6, N)."""
        self._sinusoid_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.set_state(state)

    @property
    def state(self) -> soa.BatchState:
        """The state as views of the plant's buffers, which :meth:`step` updates in place."""
        y = self._y
        return soa.BatchState(self._pos, y[_V], y[_Q], y[_Q0], soa.Cyclic(y[_QV]), self._omega)

    def set_state(self, state: Sequence[float] | np.ndarray) -> None:
        x = np.array(state, dtype=float)
        if x.shape[0] != STATE_SIZE:
            raise ValueError(f"plant state must have {STATE_SIZE} rows, got {x.shape[0]}")
        n = self.model.size
        x = np.broadcast_to(x.reshape(STATE_SIZE, -1), (STATE_SIZE, n))
        self._pos[:] = x[0:3]
        self._y[_V] = x[3:6]
        self._y[_Q] = x[6:10]
        self._y[_Q0] = x[6]
        soa.Cyclic(self._y[_QV]).wrap()
        self._omega.xyz[:] = x[10:13]
        self._omega.wrap()
        # H = J ω, as the scalar plant's state setter.
        soa.MatVec(self.model.inertia, n)(self._omega.xyz, self._y[11:14])
        soa.Cyclic(self._y[_H]).wrap()

    def step(self, rotor_pairs: np.ndarray) -> None:
        """Hold the rotor speeds (pair layout (2, 6, N), see :mod:`fofro_core.soa`) for one
        step and integrate with RK4, as :meth:`sim_bridge.plant.RigidBodyPlant.step`."""
        mul, add = np.multiply, np.add
        m = self.model
        if m.motors_change_commands:
            rotor_pairs = self._motor_targets(rotor_pairs)
        squares = mul(rotor_pairs, rotor_pairs, self._squares)
        # Γ₀ Ω² = Γ (Ω_j² - Ω_{j+2}²) (ERRATA 4)
        np.subtract(squares[0], squares[1], self._pair_differences)
        self._gamma(self._pair_differences, self.wrench)
        mul(self.wrench[:3], m.inverse_mass, self._specific_force.xyz)
        self._specific_force.wrap()
        torque = self.wrench[3:6]
        h = self.dt_s
        hh = 0.5 * h
        t = self.t_s
        y, ys, k = self._y, self._stage_y, self._k
        first, second, third, fourth = self._stages
        self._derivative(t, first, torque)
        add(y, mul(k[0], hh, ys), ys)
        self._derivative(t + hh, second, torque)
        add(y, mul(k[1], hh, ys), ys)
        self._derivative(t + hh, third, torque)
        add(y, mul(k[2], h, ys), ys)
        self._derivative(t + h, fourth, torque)
        h6 = h / 6.0
        hh6 = h * h6
        # P + h V + h²/6 (k1_V + k2_V + k3_V), before V moves on.
        dp = add(k[0, _V], k[1, _V], self._dp)
        add(dp, k[2, _V], dp)
        mul(dp, hh6, dp)
        pos = self._pos
        add(pos, mul(y[_V], h, self._work), pos)
        add(pos, dp, pos)
        # y + h/6 (k1 + 2 (k2 + k3) + k4)
        acc = add(k[1], k[2], ys)
        mul(acc, 2.0, acc)
        add(k[0], acc, acc)
        add(acc, k[3], acc)
        mul(acc, h6, acc)
        add(y, acc, y)
        # Keep Q on the unit sphere.
        norm = np.sqrt(soa.dot(y[_Q], y[_Q], self._q_norm, self._q_work), self._q_norm)
        np.divide(y[_Q_ALL], norm, y[_Q_ALL])
        self._inertia_inverse(y[11:14], self._omega.xyz)
        self._omega.wrap()
        self.t_s = t + h
        for old in [time for time in self._sinusoid_cache if time != self.t_s]:
            del self._sinusoid_cache[old]

    def _motor_targets(self, commanded: np.ndarray) -> np.ndarray:
        """:meth:`sim_bridge.motors.MotorModel.targets` without failures: a positive command
        runs at least at the idle and at most at the limit, anything else stops the rotor."""
        m = self.model
        held = np.where(
            commanded > m.rotor_limit,
            m.rotor_limit,
            np.where(commanded < m.rotor_idle, m.rotor_idle, commanded),
        )
        return np.where(commanded > 0.0, held, 0.0)

    def _sinusoids(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(76) at ``t``: ``a_F s(t) / m`` and ``a_M s(t)``, each (3, N), with
        ``s(t) = [sin t, cos t, -sin t]``. Stages 2 and 3 share a time and stage 4 is the
        next step's stage 1, so the last few are kept."""
        cached = self._sinusoid_cache.get(t)
        if cached is None:
            m = self.model
            st, ct = math.sin(t), math.cos(t)
            force, moment = np.empty((3, m.size)), np.empty((3, m.size))
            # Row by row with float operands: numpy's fast path, no broadcasting.
            for row, value in enumerate((st, ct, -st)):
                np.multiply(m.force_amplitude_n, value, force[row])
                np.multiply(m.torque_amplitude_nm, value, moment[row])
            force *= m.inverse_mass
            cached = self._sinusoid_cache[t] = (force, moment)
        return cached

    def _derivative(self, t: float, stage: _StageViews, torque: np.ndarray) -> None:
        """d/dt of the stage state into the stage's derivative, as
        ``RigidBodyPlant._derivative``."""
        mul, add, sub = np.multiply, np.add, np.subtract
        m = self.model
        work = self._work
        q0, qv, hv = stage.q0, stage.qv, stage.h
        w = self._stage_omega
        self._inertia_inverse(hv.xyz, w.xyz)
        w.wrap()
        a = stage.k_vel
        # ᴳCᴮ F_a / m (1), then + W/m (5)
        soa.rotate(q0, qv, self._specific_force, self._t, a, work)
        sub(stage.k_vel_z, m.gravity_mps2, stage.k_vel_z)
        moment = torque
        if m.sinusoids:  # (76), ERRATA 11: ax += a_F sin t / m, ..., mz -= a_M sin t
            force, sinusoid_moment = self._sinusoids(t)
            add(a, force, a)
            moment = add(torque, sinusoid_moment, self._moment)
        if m.drag:
            drag = mul(m.drag_coefficients, stage.vel, work)
            sub(a, mul(drag, m.inverse_mass, drag), a)
        # (14) q̇0 = -½ q·ω, into each of its three rows
        k_q0 = mul(soa.dot(qv.xyz, w.xyz, self._q0_dot, work), -0.5, self._q0_dot)
        for row in stage.k_q0:
            np.copyto(row, k_q0)
        # (15) q̇ = ½ (q0 ω + q × ω), evaluated as ((q0 ω + q_a ω_b) - q_c ω_d) / 2
        kq = stage.k_qv.xyz
        mul(q0, w.xyz, kq)
        add(kq, mul(qv.yzx, w.zxy, work), kq)
        sub(kq, mul(qv.zxy, w.yzx, work), kq)
        mul(kq, 0.5, kq)
        stage.k_qv.wrap()
        # (16) Ḣ = M_a + D_M - ω × H
        kh = soa.cross(w, hv, stage.k_h.xyz, work)
        sub(moment, kh, kh)
        stage.k_h.wrap()
