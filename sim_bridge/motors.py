"""What the plant's motors make of the commanded rotor speeds: limits, idle, failures (issue 10).

The motors of a plant airframe (:mod:`fofro_core.airframe`) have a speed limit ``omega_max``
(none when absent) and an idle ``omega_min``: a commanded speed above the limit runs at the limit,
a positive one below the idle runs at the idle, zero stops the rotor. A failed rotor stops
whatever it is commanded. The resulting target speeds are what the motor lag
(``motor_time_constant_s``, integrated by :class:`~sim_bridge.plant.RigidBodyPlant`) follows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from fofro_core.airframe import ROTOR_COUNT, Airframe


@dataclass(frozen=True)
class RotorFailure:
    """Rotor ``rotor`` (1..12) stops at vehicle time ``time_s`` and stays stopped."""

    rotor: int
    time_s: float

    def __post_init__(self) -> None:
        if (
            isinstance(self.rotor, bool)
            or not isinstance(self.rotor, int)
            or not 1 <= self.rotor <= ROTOR_COUNT
        ):
            raise ValueError(f"rotor {self.rotor!r} does not exist: rotors are numbered 1 to {ROTOR_COUNT}")
        if not (math.isfinite(self.time_s) and self.time_s >= 0.0):
            raise ValueError(f"failure time must be a finite number of seconds ≥ 0, got {self.time_s}")

    @classmethod
    def parse(cls, text: str) -> RotorFailure:
        """``K@T``: rotor K at T seconds; raises ValueError naming what is wrong."""
        rotor, at, time = text.partition("@")
        if not at:
            raise ValueError(f"expected ROTOR@SECONDS, e.g. 11@5, got {text!r}")
        try:
            k = int(rotor)
        except ValueError:
            raise ValueError(f"rotor {rotor!r} in {text!r} is not a whole number") from None
        try:
            t = float(time)
        except ValueError:
            raise ValueError(f"time {time!r} in {text!r} is not a number") from None
        return cls(k, t)


class MotorModel:
    """Commanded rotor speeds → target speeds of the plant's motors (module docstring).

    Args:
        airframe: the plant's airframe (its ``omega_max`` and ``omega_min``).
        failures: when each failing rotor stops.
        dt_s: the plant step. A failure at T takes effect from the first step starting at or
            after T − dt/2, so that T = k·dt is step k whatever the round-off of the clock.
    """

    def __init__(
        self, airframe: Airframe, failures: Sequence[RotorFailure] = (), dt_s: float = 0.001
    ) -> None:
        self.limit = math.inf if airframe.omega_max is None else airframe.omega_max
        self.idle = airframe.omega_min
        # Earliest failure per rotor, in time order.
        first: dict[int, float] = {}
        for f in failures:
            first[f.rotor] = min(f.time_s, first.get(f.rotor, math.inf))
        self._pending = sorted((t - 0.5 * dt_s, r) for r, t in first.items())
        self.failed: set[int] = set()
        self.changes_commands = bool(self._pending) or self.limit < math.inf or self.idle > 0.0
        """False: the targets are the commands themselves (the paper's ideal rotors)."""

    def targets(self, commanded: Sequence[float], t_s: float) -> Sequence[float]:
        """The target speeds for the step that starts at ``t_s`` (commands ≥ 0)."""
        if not self.changes_commands:
            return commanded
        pending = self._pending
        while pending and pending[0][0] <= t_s:
            self.failed.add(pending.pop(0)[1])
        limit, idle, failed = self.limit, self.idle, self.failed
        out = [0.0] * ROTOR_COUNT
        for i in range(ROTOR_COUNT):
            w = commanded[i]
            if w > 0.0 and i + 1 not in failed:
                out[i] = limit if w > limit else (idle if w < idle else w)
        return out
