"""What the rotors that remain can do: bounds on the pair efforts c_k of (23), and speeds from them.

The twelve rotors act in the six opposed pairs (j, j+2) of :data:`ROTOR_PAIRS` (ERRATA 4), and
Γ (22) maps the signed pair efforts ``c_k = Ω_j² − Ω_{j+2}²`` to the body wrench. A rotor spins
in ``[Ω_min, Ω_max]`` (``omega_min`` the idle, ``Ω_max`` the airframe's
:attr:`~fofro_core.airframe.Airframe.rotor_speed_limit`) or, failed, not at all. So each pair
effort lives in an interval:

========================  ================================  ===========================
pair                      c_k                               rotor speeds for a given c_k
========================  ================================  ===========================
both rotors running       [−(Ω²max − Ω²min), Ω²max − Ω²min]  the busy one √(Ω²min + |c|),
                                                            the other idles at Ω_min
rotor j failed            [−Ω²max, −Ω²min]                   Ω_{j+2} = √(−c)
rotor j+2 failed          [Ω²min, Ω²max]                     Ω_j = √c
both failed               [0, 0]                             none
========================  ================================  ===========================

With both running, the speeds are the minimum of Ω_j² + Ω_{j+2}² above the idle floor: the
paper's (26)/(33), which is the case Ω_min = 0.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from fofro_core.airframe import ROTOR_COUNT, ROTOR_PAIRS, Airframe

RotorSpeeds = tuple[float, ...]


class RotorIndexError(ValueError):
    """A rotor number outside 1..12."""


def check_rotors(rotors: Iterable[int]) -> frozenset[int]:
    """The rotor numbers (1-based) as a set; raises :class:`RotorIndexError` naming a bad one."""
    out = set()
    for r in rotors:
        if isinstance(r, bool) or not isinstance(r, int) or not 1 <= r <= ROTOR_COUNT:
            raise RotorIndexError(f"rotor {r!r} does not exist: rotors are numbered 1 to {ROTOR_COUNT}")
        out.add(r)
    return frozenset(out)


@dataclass(frozen=True)
class RotorLimits:
    """Pair-effort bounds for one airframe and one set of failed rotors (see module docstring).

    Attributes:
        limit: Ω_max, the highest speed commanded (the airframe's ``rotor_speed_limit``).
        idle: Ω_min, the lowest speed of a running rotor.
        failed: the failed rotors, 1-based.
        bounds: ``(lo, hi)`` of each pair effort, in the pair order of :data:`ROTOR_PAIRS`.
        rotor_bounds: ``(lo, hi)`` of each rotor's Ω² (rotor i at index i-1); ``(0, 0)`` for a
            failed rotor.
    """

    limit: float
    idle: float
    failed: frozenset[int]
    bounds: tuple[tuple[float, float], ...]
    rotor_bounds: tuple[tuple[float, float], ...]

    @classmethod
    def for_airframe(cls, airframe: Airframe, failed: Iterable[int] = ()) -> RotorLimits:
        failed = check_rotors(failed)
        limit, idle = airframe.rotor_speed_limit, airframe.omega_min
        top, floor = limit * limit, idle * idle
        bounds = []
        for j, k in ROTOR_PAIRS:
            if j in failed and k in failed:
                bounds.append((0.0, 0.0))
            elif j in failed:
                bounds.append((-top, -floor))
            elif k in failed:
                bounds.append((floor, top))
            else:
                bounds.append((floor - top, top - floor))
        rotor_bounds = tuple((0.0, 0.0) if i in failed else (floor, top) for i in range(1, ROTOR_COUNT + 1))
        return cls(limit, idle, failed, tuple(bounds), rotor_bounds)

    def contains(self, efforts: Sequence[float]) -> bool:
        """Whether every pair effort is within its bounds."""
        return all(lo <= c <= hi for c, (lo, hi) in zip(efforts, self.bounds, strict=True))

    def speeds(self, efforts: Sequence[float]) -> RotorSpeeds:
        """Rotor speeds Ω_1..Ω_12 realising pair efforts already within :attr:`bounds`.

        Never above :attr:`limit`: ``√(Ω²min + (Ω²max − Ω²min))`` can round one ulp above Ω_max.
        """
        failed, limit = self.failed, self.limit
        floor = self.idle * self.idle
        if not failed:
            return _speeds_all_running(efforts, floor, self.idle, limit)
        out = [0.0] * ROTOR_COUNT
        for (j, k), c in zip(ROTOR_PAIRS, efforts, strict=True):
            j_runs, k_runs = j not in failed, k not in failed
            base = floor if j_runs and k_runs else 0.0
            if j_runs:
                out[j - 1] = min(math.sqrt(base + c if c > 0.0 else base), limit)
            if k_runs:
                out[k - 1] = min(math.sqrt(base - c if c < 0.0 else base), limit)
        return tuple(out)


def _speeds_all_running(c: Sequence[float], floor: float, idle: float, limit: float) -> RotorSpeeds:
    """:meth:`RotorLimits.speeds` with no rotor failed, unrolled for the 1 kHz loop in the pair
    order (1,3), (5,7), (2,4), (6,8), (9,11), (10,12)."""
    c1, c2, c3, c4, c5, c6 = c
    sqrt = math.sqrt
    return (
        min(sqrt(floor + c1), limit) if c1 > 0.0 else idle,  # Ω1
        min(sqrt(floor + c3), limit) if c3 > 0.0 else idle,  # Ω2
        min(sqrt(floor - c1), limit) if c1 < 0.0 else idle,  # Ω3
        min(sqrt(floor - c3), limit) if c3 < 0.0 else idle,  # Ω4
        min(sqrt(floor + c2), limit) if c2 > 0.0 else idle,  # Ω5
        min(sqrt(floor + c4), limit) if c4 > 0.0 else idle,  # Ω6
        min(sqrt(floor - c2), limit) if c2 < 0.0 else idle,  # Ω7
        min(sqrt(floor - c4), limit) if c4 < 0.0 else idle,  # Ω8
        min(sqrt(floor + c5), limit) if c5 > 0.0 else idle,  # Ω9
        min(sqrt(floor + c6), limit) if c6 > 0.0 else idle,  # Ω10
        min(sqrt(floor - c5), limit) if c5 < 0.0 else idle,  # Ω11
        min(sqrt(floor - c6), limit) if c6 < 0.0 else idle,  # Ω12
    )
