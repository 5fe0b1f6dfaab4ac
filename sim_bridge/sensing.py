"""What the sim reports as the vehicle's state: the truth, delayed and noisy, seeded (issue 10).

The FC has no estimator: the sim's ODOMETRY is its state. To fly it on an imperfect state, the
sim can report

- the state of ``delay`` whole plant steps ago (the newest one being the truth), stamped with
  the current time, as an estimator's latency looks to the loop that uses it;
- position noise: independent N(0, σ²) per ENU axis, m;
- attitude noise: Q ⊗ exp(δθ) with δθ ~ N(0, σ² I) in the body frame, a rotation error of
  σ (rad) 1σ about each body axis.

Velocities and body rates are reported as they are. The noise is drawn from a
``random.Random`` seeded by a string: the same on every platform.

The rotors' measured speeds go out as ESC telemetry (:func:`esc_status_frames`), exactly.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.constants import ESC_RPM_PER_SPEED_UNIT
from fofro_core.quaternion import exp_map, multiply
from fofro_core.state import ATTITUDE, X, Y, Z, attitude
from fofro_core.wire import ESC_STATUS

_UNMEASURED = (math.nan,) * 4  # ESC_STATUS voltage and current: the plant has no electrics


@dataclass(frozen=True)
class StateNoise:
    """1σ of the reported position (m, each axis) and attitude (degrees, each body axis)."""

    pos_m: float = 0.0
    att_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("pos_m", "att_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"state noise {name} must be a finite number ≥ 0, got {value}")

    @classmethod
    def parse(cls, text: str) -> StateNoise:
        """``pos=0.01,att=0.2`` (either may be left out); raises ValueError naming the part."""
        values: dict[str, float] = {}
        for part in text.split(","):
            key, eq, value = (piece.strip() for piece in part.partition("="))
            if key not in ("pos", "att") or not eq:
                raise ValueError(f"{part.strip()!r}: expected pos=METRES or att=DEGREES")
            if key in values:
                raise ValueError(f"{part.strip()!r}: {key} is given twice")
            try:
                values[key] = float(value)
            except ValueError:
                raise ValueError(f"{part.strip()!r}: {value!r} is not a number") from None
            if not (math.isfinite(values[key]) and values[key] >= 0.0):
                raise ValueError(f"{part.strip()!r}: must be a finite number ≥ 0")
        return cls(values.get("pos", 0.0), values.get("att", 0.0))

    @property
    def any(self) -> bool:
        return self.pos_m > 0.0 or self.att_deg > 0.0


class StateReport:
    """Turns the plant's true state into the reported one; call once per plant step.

    Args:
        noise: the noise levels.
        delay_steps: how many plant steps old the reported state is.
        seed: the noise seed.
    """

    def __init__(self, noise: StateNoise = StateNoise(), delay_steps: int = 0, seed: int | str = 0) -> None:
        if isinstance(delay_steps, bool) or not isinstance(delay_steps, int) or delay_steps < 0:
            raise ValueError(f"state delay must be a whole number of steps ≥ 0, got {delay_steps!r}")
        self.noise = noise
        self.delay_steps = delay_steps
        self._history: deque[list[float]] = deque(maxlen=delay_steps + 1)
        self._rng = random.Random(f"fofro-state-noise-{seed}")
        self._att_sigma_rad = math.radians(noise.att_deg)

    def __call__(self, state: Sequence[float]) -> list[float]:
        """The state to report now, given the true ``state`` now (13 elements, ENU/FLU)."""
        history = self._history
        history.append(list(state))
        # Until the delay has filled, the oldest state there is (the initial one).
        out = list(history[0])
        if not self.noise.any:
            return out
        gauss, sp, sa = self._rng.gauss, self.noise.pos_m, self._att_sigma_rad
        if sp > 0.0:
            out[X] += gauss(0.0, sp)
            out[Y] += gauss(0.0, sp)
            out[Z] += gauss(0.0, sp)
        if sa > 0.0:
            out[ATTITUDE] = multiply(attitude(out), exp_map((gauss(0.0, sa), gauss(0.0, sa), gauss(0.0, sa))))
        return out


def esc_status_frames(mav: mavlink.MAVLink, time_usec: int, rotor_speeds: Sequence[float]) -> bytes:
    """Three ESC_STATUS, ``index`` 0, 4, 8: rotors 1-4, 5-8, 9-12. ``rpm`` is each rotor's
    speed in thousandths of the airframe's unit (:data:`ESC_RPM_PER_SPEED_UNIT`, rounded);
    voltage and current are NaN (not modelled)."""
    scale = ESC_RPM_PER_SPEED_UNIT
    rpm = [round(w * scale) for w in rotor_speeds]
    return b"".join(
        ESC_STATUS.pack(mav, time_usec, *rpm[first : first + 4], *_UNMEASURED, *_UNMEASURED, first)
        for first in (0, 4, 8)
    )
