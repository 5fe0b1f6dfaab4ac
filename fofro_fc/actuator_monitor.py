"""Actuator health as the FC sees it: rotor failures from ESC telemetry and sustained
saturation of the allocation (issue 10).

- **Rotor failures.** The simulator's ESC_STATUS carries each rotor's measured speed
  (:data:`~fofro_core.constants.ESC_RPM_PER_SPEED_UNIT`). The
  :class:`~fofro_fc.rotor_health.RotorFailureDetector` compares it with what the commands,
  through the airframe's motor lag, should have made. A rotor it declares failed stays failed
  for the rest of the run: a motor that stopped once is not trusted again. Each failure is a
  STATUSTEXT (CRITICAL) naming the rotor and a log event ``rotor_failure``; the loop then
  leaves the rotor out of the allocation and re-orients (:mod:`fofro_fc.reorientation`).
- **Sustained saturation.** A single saturated step is a transient the allocator handles; a
  vehicle that keeps asking for more than its rotors can make is in trouble and its ground
  station should know. A leaky bucket counts saturated steps up at 1 s/s and unsaturated ones
  down at :data:`SATURATION_DECAY` s/s; saturation is *sustained* once the bucket holds
  :data:`SATURATION_SUSTAINED_S`, which takes 0.1 s of saturation in a row or more than a
  third of the steps over a longer stretch, and over once it is empty again (at least 0.2 s
  without saturation). Both edges are a STATUSTEXT and a log event ``saturation``.

**Health bit.** SYS_STATUS reports ``MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS`` present and enabled;
it is *healthy* unless a rotor has failed or the saturation is sustained (:attr:`healthy`): in
both cases the motor outputs cannot do what the controller asks. The STATUSTEXTs say which.

Without ESC telemetry (the paper airframe's ideal rotors) the detector never runs and costs
nothing per step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from fofro_core.airframe import ROTOR_COUNT, Airframe
from fofro_core.constants import ESC_RPM_PER_SPEED_UNIT
from fofro_fc.control import ControlOutput
from fofro_fc.rotor_health import RotorFailureDetector

# MAV_SEVERITY numbering, for notify()
CRITICAL, WARNING, INFO = 2, 4, 6
SATURATION_SUSTAINED_S = 0.1
SATURATION_DECAY = 0.5
ESC_MAX_AGE_US = 100_000  # ESC samples older than the state by more than this are stale
ESC_INDICES = (0, 4, 8)  # ESC_STATUS.index of the three messages (DESIGN.md)


class ActuatorMonitor:
    """Rotor failures and sustained saturation, with their reports (module docstring).

    Args:
        airframe: the FC's airframe (the detector's motor lag and idle).
        notify: ``notify(severity, text)`` sends a STATUSTEXT (MAV_SEVERITY numbering).
        event: records a log event (a JSON-able dict).
    """

    def __init__(
        self,
        airframe: Airframe,
        notify: Callable[[int, str], None],
        event: Callable[[dict[str, object]], None],
    ) -> None:
        self._detector = RotorFailureDetector(airframe)
        self._notify = notify
        self._event = event
        self._esc_seen = False
        self._bucket_s = 0.0
        self._dt_s = 0.0
        self._last_step_s: float | None = None
        self.saturation_sustained = False
        self._saturated_since_s = 0.0
        self.esc_ignored = 0
        """ESC_STATUS samples ignored: an index other than 0, 4, 8, or stale."""

    @property
    def failed(self) -> frozenset[int]:
        """The rotors declared failed (1-based)."""
        return frozenset(self._detector.failed)

    @property
    def healthy(self) -> bool:
        """The SYS_STATUS motor-outputs health: no rotor failed, no sustained saturation."""
        return not self._detector.failed and not self.saturation_sustained

    def on_esc(self, state_time_us: int, sample_time_us: int, index: int, rpm: Sequence[int]) -> list[int]:
        """One ESC_STATUS, read before the control step of the state it came with
        (``state_time_us``); returns the rotors it shows to have failed, each reported."""
        if index not in ESC_INDICES or not 0 <= state_time_us - sample_time_us <= ESC_MAX_AGE_US:
            self.esc_ignored += 1
            return []
        self._esc_seen = True
        t_s = sample_time_us * 1e-6
        speeds = [r / ESC_RPM_PER_SPEED_UNIT for r in rpm]
        newly = self._detector.measure(t_s, index + 1, speeds)
        if newly:
            expected = self._detector.predicted(t_s)
            for rotor in newly:
                measured, should = speeds[rotor - 1 - index], expected[rotor - 1]
                running = ROTOR_COUNT - len(self._detector.failed)
                self._notify(
                    CRITICAL,
                    f"rotor {rotor} failed: measured {measured:.2f}, expected {should:.2f}; "
                    f"flying on {running} rotors",
                )
                self._event({"type": "rotor_failure", "rotor": rotor, "time_s": t_s,
                             "measured": measured, "expected": should})  # fmt: skip
        return newly

    def on_step(self, t_s: float, rotor_speeds: Sequence[float], out: ControlOutput | None) -> None:
        """The control step at vehicle time ``t_s`` commanded ``rotor_speeds``; ``out`` is its
        control output (None when disarmed)."""
        if self._esc_seen:
            self._detector.command(t_s, rotor_speeds)
        if self._last_step_s is not None:
            self._dt_s = t_s - self._last_step_s
        self._last_step_s = t_s
        saturated = out is not None and out.saturated
        if not (saturated or self._bucket_s):
            return  # the common case: nothing to count
        dt = self._dt_s
        bucket = self._bucket_s + dt if saturated else self._bucket_s - SATURATION_DECAY * dt
        self._bucket_s = min(max(bucket, 0.0), SATURATION_SUSTAINED_S)
        if out is not None and not self.saturation_sustained and self._bucket_s >= SATURATION_SUSTAINED_S:
            self.saturation_sustained = True
            self._saturated_since_s = t_s
            self._notify(WARNING, f"actuators saturated: the rotors cannot make the commanded wrench "
                                  f"(short by {_shortfall(out)})")  # fmt: skip
            self._event({"type": "saturation", "sustained": True, "time_s": t_s})
        elif self.saturation_sustained and self._bucket_s <= 0.0:
            self.saturation_sustained = False
            self._notify(INFO, f"actuator saturation over after {t_s - self._saturated_since_s:.2f} s")
            self._event({"type": "saturation", "sustained": False, "time_s": t_s})


def _shortfall(out: ControlOutput) -> str:
    """|ΔF| and |ΔM| of commanded − allocated, as text."""
    df = math.dist(out.force_flu_n, out.allocated_force_flu_n)
    dm = math.dist(out.torque_flu_nm, out.allocated_torque_flu_nm)
    return f"{df:.1f} N, {dm:.1f} N m"  # ASCII: STATUSTEXT is char[50]
