"""Rotor failure detection from commanded vs measured speed (issue 10).

The sim reports each rotor's measured speed as ESC telemetry (ESC_STATUS, four rotors per
message). The FC knows what it commanded and its airframe's motor lag τ, so it predicts what
each healthy rotor should be spinning at: the command through the same first-order lag,
integrated exactly between control steps (a ZOH command: Ω̂ ← Ω_cmd + (Ω̂ − Ω_cmd) e^{−dt/τ}).
A rotor whose measured speed stays below that prediction by more than :attr:`gap_fraction`
of it, for :attr:`persistence_s` of vehicle time, has failed.

Timing: a rotor that stops at T decays as Ω̂ e^{−(t−T)/τ}, so the gap passes a fraction f at
T + τ ln(1/(1 − f)); with f = 0.5 and τ = 25 ms that is 17 ms, 27 ms with the 10 ms of
persistence, and at most one ESC period (10 ms at 100 Hz) more: within the 50 ms the issue
asks. With ideal motors (τ = 0) the stop shows at the first sample.

A rotor commanded below :attr:`min_speed` cannot show a failure (a stopped rotor looks the same
as one asked to stand still), so it is not judged; the idle of a running rotor is well above.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from fofro_core.airframe import ROTOR_COUNT, Airframe

DEFAULT_GAP_FRACTION = 0.5
DEFAULT_PERSISTENCE_S = 0.010
# Vehicle times are whole µs, but as float seconds their differences carry round-off
# (8.04 − 8.03 = 0.00999999999999979): a persistence of exactly one ESC period must count.
TIME_TOLERANCE_S = 1e-7


class RotorFailureDetector:
    """Declares rotors failed when their measured speed falls behind the predicted one.

    Args:
        airframe: the FC's airframe (its ``motor_time_constant_s`` and ``omega_min``).
        gap_fraction: how far below the prediction, as a fraction of it, counts as behind.
        persistence_s: how long a rotor must stay behind to be declared failed.
        min_speed: predictions below this are not judged; default half the idle, or 5 % of the
            rotor speed limit when the idle is 0.
    """

    def __init__(
        self,
        airframe: Airframe,
        gap_fraction: float = DEFAULT_GAP_FRACTION,
        persistence_s: float = DEFAULT_PERSISTENCE_S,
        min_speed: float | None = None,
    ) -> None:
        if not 0.0 < gap_fraction < 1.0:
            raise ValueError(f"gap_fraction must be in (0, 1), got {gap_fraction}")
        if not (math.isfinite(persistence_s) and persistence_s >= 0.0):
            raise ValueError(f"persistence_s must be a finite number ≥ 0, got {persistence_s}")
        self.tau_s = airframe.motor_time_constant_s
        self.gap_fraction = gap_fraction
        self.persistence_s = persistence_s
        default = 0.5 * airframe.omega_min if airframe.omega_min > 0.0 else 0.05 * airframe.rotor_speed_limit
        self.min_speed = default if min_speed is None else min_speed
        self.failed: set[int] = set()
        # The prediction at the last command's time, and that command, held since.
        self._command_s: float | None = None
        self._at_command = [0.0] * ROTOR_COUNT
        self._command = [0.0] * ROTOR_COUNT
        self._behind_since: list[float | None] = [None] * ROTOR_COUNT

    def predicted(self, t_s: float) -> list[float]:
        """What each rotor should be spinning at at vehicle time ``t_s`` (airframe units)."""
        if self._command_s is None:
            return list(self._at_command)
        elapsed = max(t_s - self._command_s, 0.0)
        decay = math.exp(-elapsed / self.tau_s) if self.tau_s > 0.0 else (1.0 if elapsed == 0.0 else 0.0)
        return [c + (p - c) * decay for p, c in zip(self._at_command, self._command)]

    def command(self, t_s: float, commanded: Sequence[float]) -> None:
        """The control step at vehicle time ``t_s`` commanded these speeds, held from then on.

        Call :meth:`measure` for the ESC samples of ``t_s`` first: they show the commands
        before it.
        """
        self._at_command = self.predicted(t_s)
        self._command_s = t_s
        self._command = list(commanded)

    def measure(self, t_s: float, first_rotor: int, speeds: Sequence[float]) -> list[int]:
        """ESC telemetry at vehicle time ``t_s`` for rotors ``first_rotor``.. (1-based); returns
        the rotors newly declared failed."""
        newly = []
        predicted = self.predicted(t_s)
        for offset, measured in enumerate(speeds):
            rotor = first_rotor + offset
            if not 1 <= rotor <= ROTOR_COUNT or rotor in self.failed:
                continue
            i = rotor - 1
            expected = predicted[i]
            behind = expected >= self.min_speed and measured < (1.0 - self.gap_fraction) * expected
            if not behind:
                self._behind_since[i] = None
                continue
            since = self._behind_since[i]
            if since is None:
                self._behind_since[i] = since = t_s
            if t_s - since >= self.persistence_s - TIME_TOLERANCE_S:
                self.failed.add(rotor)
                newly.append(rotor)
        return newly
