"""The onboard reference generator for arbitrary 6-DoF targets from a ground station.

Position: a bare position target goes through the prefilter (71)-(72), which makes V_d and
A_d; a velocity-only target moves the filtered target at that velocity; a target with
velocity (and acceleration) is a trajectory the GCS already smoothed, so it is tracked as
given, extrapolated between messages.

Attitude: the paper smooths Euler angles (63)-(70), which is singular at θ = ±90° in the
kinematic inverse and wraps at ±π. Here the same filter 1/(τs+1)^p runs on SO(3) instead:
in coordinates local to the current reference Q_r, the target is the rotation vector
``log(Q_r⁻¹ ⊗ Q_t)`` (the short way round, so it never unwinds, ERRATA 15); the filter's
value is re-centred on Q_r every step, and its derivatives are ω_d and ω̇_d in the desired
frame. For rotations about a fixed axis this is exactly the paper's prefilter; it is defined
for every target quaternion. A target with body rates is tracked as given, propagated
between messages.

Every attitude target passes the :attr:`PoseReferenceGenerator.attitude_gate` first, when
there is one: after a rotor loss it replaces a target the remaining rotors cannot hover at
(:mod:`fofro_fc.reorientation`). A target with body rates that the gate changes is held at
the gate's attitude, without the rates, which would turn it out of the feasible region.

Frames: ENU (m, m/s, m/s²) and body FLU (rad/s); quaternions body → ENU, scalar first.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from fofro_core.quaternion import Quat, Vec3, exp_map, log_map, multiply, normalized
from fofro_core.state import POSITION, attitude, body_rates_flu_radps, position_enu_m, velocity_enu_mps
from fofro_fc.reference import Prefilter, Reference

ZERO: Vec3 = (0.0, 0.0, 0.0)


class PoseReferenceGenerator:
    """Turns held 6-DoF targets into the smooth :class:`Reference` the STSMC tracks.

    Args:
        order: prefilter order p ≥ 3.
        pos_cutoff_hz, att_cutoff_hz: f_c of the position and attitude filters.
        dt_s: the control period.
        state: the vehicle's state (:mod:`fofro_core.state`) to start from, at rest.
    """

    def __init__(
        self, order: int, pos_cutoff_hz: float, att_cutoff_hz: float, dt_s: float, state: Sequence[float]
    ) -> None:
        self.dt_s = dt_s
        self.attitude_gate: Callable[[Quat], Quat] | None = None
        """Maps each attitude target to the one flown (module docstring); None: as given."""
        self._trajectory: tuple[Vec3, Vec3, Vec3, float] | None = None
        self._make_filters(state[POSITION], order, pos_cutoff_hz, att_cutoff_hz)
        self.hold(state)

    def _make_filters(
        self, pos: Sequence[float], order: int, pos_cutoff_hz: float, att_cutoff_hz: float
    ) -> None:
        self._pos_filter = Prefilter(pos, order, pos_cutoff_hz, self.dt_s)
        self._att_filter = Prefilter(ZERO, order, att_cutoff_hz, self.dt_s)
        # A ramp through 1/(τs+1)^p lags by pτ: the distance to stop from steady motion.
        self._pos_lead_s = order / (2.0 * math.pi * pos_cutoff_hz)
        self._att_lead_s = order / (2.0 * math.pi * att_cutoff_hz)

    def configure(self, order: int, pos_cutoff_hz: float, att_cutoff_hz: float) -> None:
        """New filter settings, continuing from the current reference without a jump."""
        ref = self.current
        self._make_filters(ref.pos_enu_m, order, pos_cutoff_hz, att_cutoff_hz)
        self._pos_filter.reset(ref.pos_enu_m, ref.vel_enu_mps, ref.acc_enu_mps2)
        self._att_filter.reset(ZERO, ref.omega_d_radps, ref.omega_dot_d_radps2)

    # -- targets -------------------------------------------------------------------------

    def hold(self, state: Sequence[float]) -> None:
        """Hold: stop smoothly from the motion of ``state`` and stay where that ends.

        The reference restarts at the vehicle's pose and velocity (no jump for the STSMC to
        chase) as if it had been following a steady ramp, and the held target is where the
        filter comes to rest from there: pτ·V ahead, and pτ·ω turned. Since the filter's
        impulse response is non-negative, the stop is monotone, without overshoot. A vehicle
        at rest holds exactly its pose.

        The filters are reset lazily, at the next :meth:`step`: a disarmed vehicle holds its
        pose every control step, and resetting them each time costs more than the rest of
        a disarmed step.
        """
        pos, vel = position_enu_m(state), velocity_enu_mps(state)
        q, omega = attitude(state), body_rates_flu_radps(state)
        lead, turn = self._pos_lead_s, self._att_lead_s
        self._q_ref = q
        self.current = Reference(pos, vel, ZERO, q, omega, ZERO)
        self._filters_stale = True
        self._trajectory = None
        self.set_position((pos[0] + lead * vel[0], pos[1] + lead * vel[1], pos[2] + lead * vel[2]))
        self.set_attitude(multiply(q, exp_map((turn * omega[0], turn * omega[1], turn * omega[2]))))

    @property
    def position_target_enu_m(self) -> Vec3:
        """The position the prefilter is heading for now (its input), ENU, m."""
        return self._pos_target

    def set_position(self, pos_enu_m: Vec3) -> None:
        """A position target, smoothed by the prefilter."""
        self._resume_filter_from_trajectory()
        self._pos_target = pos_enu_m
        self._vel_target: Vec3 | None = None

    def set_velocity(self, vel_enu_mps: Vec3) -> None:
        """A velocity target: the filtered position target moves at ``vel_enu_mps``."""
        self._resume_filter_from_trajectory()
        if self._vel_target is None:
            self._pos_target = self.current.pos_enu_m
        self._vel_target = vel_enu_mps

    def set_trajectory(self, pos_enu_m: Vec3, vel_enu_mps: Vec3, acc_enu_mps2: Vec3 = ZERO) -> None:
        """Position with velocity (and acceleration) feed-forward, tracked as given."""
        self._trajectory = (pos_enu_m, vel_enu_mps, acc_enu_mps2, 0.0)

    def set_attitude(self, q: Quat) -> None:
        """An attitude target (body → ENU), smoothed on SO(3)."""
        q = normalized(q)
        self._requested: tuple[Quat, Vec3 | None] = (q, None)
        self._q_target = q if self.attitude_gate is None else self.attitude_gate(q)
        self._rate_target: Vec3 | None = None

    def set_attitude_with_rates(self, q: Quat, omega_flu_radps: Vec3) -> None:
        """An attitude target moving at body rates ``omega_flu_radps``, tracked as given."""
        q = normalized(q)
        gated = q if self.attitude_gate is None else self.attitude_gate(q)
        self._requested = (q, omega_flu_radps)
        self._q_target = gated
        self._rate_target = omega_flu_radps if gated == q else None

    def reapply_attitude_target(self) -> None:
        """Pass the attitude target as it was asked for through the gate again (the gate
        changed, e.g. a rotor failed)."""
        q, rates = self._requested
        if rates is None:
            self.set_attitude(q)
        else:  # a moving target: from where it has moved to
            self.set_attitude_with_rates(self._q_target if self._rate_target is not None else q, rates)

    def _resume_filter_from_trajectory(self) -> None:
        if self._trajectory is not None:
            ref = self.current
            self._pos_filter.reset(ref.pos_enu_m, ref.vel_enu_mps, ref.acc_enu_mps2)
        self._trajectory = None

    # -- the step ------------------------------------------------------------------------

    def step(self) -> Reference:
        """The reference for the current control step; then advance the filters one step."""
        dt = self.dt_s
        if self._filters_stale:
            self._filters_stale = False
            ref = self.current
            self._pos_filter.reset(ref.pos_enu_m, ref.vel_enu_mps)
            self._att_filter.reset(ZERO, ref.omega_d_radps)
        pos, vel, acc = self._position_step(dt)
        q_d, omega_d, omega_dot_d = self._attitude_step(dt)
        self.current = Reference(pos, vel, acc, q_d, omega_d, omega_dot_d)
        return self.current

    def _position_step(self, dt: float) -> tuple[Vec3, Vec3, Vec3]:
        if self._trajectory is not None:
            p, v, a, age = self._trajectory
            self._trajectory = (p, v, a, age + dt)
            h = 0.5 * age * age
            return (
                (p[0] + v[0] * age + a[0] * h, p[1] + v[1] * age + a[1] * h, p[2] + v[2] * age + a[2] * h),
                (v[0] + a[0] * age, v[1] + a[1] * age, v[2] + a[2] * age),
                a,
            )
        if self._vel_target is not None:
            t, v = self._pos_target, self._vel_target
            self._pos_target = (t[0] + v[0] * dt, t[1] + v[1] * dt, t[2] + v[2] * dt)
        x_f, v_f, a_f = self._pos_filter.step(self._pos_target)
        return (x_f[0], x_f[1], x_f[2]), (v_f[0], v_f[1], v_f[2]), (a_f[0], a_f[1], a_f[2])

    def _attitude_step(self, dt: float) -> tuple[Quat, Vec3, Vec3]:
        if self._rate_target is not None:
            q, w = self._q_target, self._rate_target
            self._q_target = multiply(q, exp_map((w[0] * dt, w[1] * dt, w[2] * dt)))
            self._q_ref = q
            self._att_filter.reset(ZERO, w)
            return q, w, ZERO
        q_ref = self._q_ref
        r = q_ref
        error = log_map(multiply((r[0], -r[1], -r[2], -r[3]), self._q_target))
        _, omega, omega_dot = self._att_filter.step(error)
        # The filter value after the step is the rotation increment of the reference; it is
        # folded into Q_r and the filter re-centred. The derivatives stay in the desired
        # frame, which turns by only ω·dt over the step.
        delta = self._att_filter.recentre()
        self._q_ref = normalized(multiply(q_ref, exp_map((delta[0], delta[1], delta[2]))))
        return q_ref, (omega[0], omega[1], omega[2]), (omega_dot[0], omega_dot[1], omega_dot[2])
