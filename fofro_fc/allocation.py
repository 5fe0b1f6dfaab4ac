"""Control allocation: body wrench [F_a; M_a] → 12 rotor speeds Ω_i ≥ 0.

Like PX4's ``ControlAllocation`` there is one small interface, :class:`ControlAllocator`,
and each method lives behind it. The paper's method is :class:`PairwiseOptimalAllocator`:
eq. (23) solves Γ c = w for the squared-speed differences of the six opposed rotor pairs,
then eq. (33) spins only one rotor of each pair. That is the exact minimum of Σ Ω_i² over
non-negative speeds (ERRATA 4, 5). It knows no rotor limit. The saturation-aware allocator
for rotors with limits and failures is :class:`fofro_fc.saturating_allocation.SaturatingPairAllocator`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np

from fofro_core.airframe import Airframe, float_rows, matvec6
from fofro_core.quaternion import Vec3
from fofro_fc.rotor_limits import RotorSpeeds

WRENCH_FIELDS = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")


class AllocationError(ValueError):
    """A wrench that cannot be allocated, for example one with a NaN component."""


class Allocation(NamedTuple):
    """One allocation: the rotor speeds and the wrench they make (body FLU).

    Attributes:
        rotor_speeds: Ω_1..Ω_12, airframe units.
        force_flu_n, torque_flu_nm: the wrench actually allocated. Equal to the commanded
            wrench unless ``saturated``.
        saturated: the commanded wrench was out of reach and a reachable one was allocated.
    """

    rotor_speeds: RotorSpeeds
    force_flu_n: Vec3
    torque_flu_nm: Vec3
    saturated: bool


class ControlAllocator(ABC):
    """Maps a body wrench to rotor speeds for one airframe.

    Implementations must never return a non-finite or negative speed; bad input raises
    :class:`AllocationError` instead.
    """

    def __init__(self, airframe: Airframe) -> None:
        self.airframe = airframe

    @abstractmethod
    def allocate(self, force_flu_n: Vec3, torque_flu_nm: Vec3) -> RotorSpeeds:
        """Rotor speeds Ω_1..Ω_12 (airframe units) producing the body-FLU wrench."""

    def allocate_wrench(self, force_flu_n: Vec3, torque_flu_nm: Vec3) -> Allocation:
        """The rotor speeds with the wrench they make. An allocator without limits makes the
        commanded wrench; one with limits overrides this."""
        return Allocation(self.allocate(force_flu_n, torque_flu_nm), force_flu_n, torque_flu_nm, False)


def check_wrench(force_flu_n: Vec3, torque_flu_nm: Vec3) -> None:
    """Raise :class:`AllocationError` naming the first non-finite wrench component."""
    for name, value in zip(WRENCH_FIELDS, (*force_flu_n, *torque_flu_nm), strict=True):
        if not math.isfinite(value):
            raise AllocationError(f"cannot allocate wrench: {name} = {value}")


class PairwiseOptimalAllocator(ControlAllocator):
    """The paper's optimal allocation, eqs. (23) and (33)."""

    def __init__(self, airframe: Airframe) -> None:
        super().__init__(airframe)
        self._gamma_inverse = float_rows(np.linalg.inv(airframe.gamma()))

    def pair_differences(self, force_flu_n: Vec3, torque_flu_nm: Vec3) -> tuple[float, ...]:
        """c = Γ⁻¹ [F_a; M_a] of eq. (23): ``Ω_j² - Ω_{j+2}²`` for each pair."""
        return matvec6(self._gamma_inverse, (*force_flu_n, *torque_flu_nm))

    def finite_pair_differences(self, force_flu_n: Vec3, torque_flu_nm: Vec3) -> tuple[float, ...]:
        """:meth:`pair_differences`, raising :class:`AllocationError` unless all are finite."""
        c = self.pair_differences(force_flu_n, torque_flu_nm)
        if not math.isfinite(sum(c)):
            check_wrench(force_flu_n, torque_flu_nm)
            raise AllocationError(f"wrench {force_flu_n}, {torque_flu_nm} overflows allocation")
        return c

    def allocate(self, force_flu_n: Vec3, torque_flu_nm: Vec3) -> RotorSpeeds:
        return speeds_33(self.finite_pair_differences(force_flu_n, torque_flu_nm))


def speeds_33(c: tuple[float, ...]) -> RotorSpeeds:
    """Eq. (33): a positive difference spins rotor j, a negative one rotor j+2.

    Unrolled in the pair order of ROTOR_PAIRS, (1,3), (5,7), (2,4), (6,8), (9,11), (10,12).
    """
    c1, c2, c3, c4, c5, c6 = c
    sqrt = math.sqrt
    return (
        sqrt(c1) if c1 > 0.0 else 0.0,  # Ω1
        sqrt(c3) if c3 > 0.0 else 0.0,  # Ω2
        sqrt(-c1) if c1 < 0.0 else 0.0,  # Ω3
        sqrt(-c3) if c3 < 0.0 else 0.0,  # Ω4
        sqrt(c2) if c2 > 0.0 else 0.0,  # Ω5
        sqrt(c4) if c4 > 0.0 else 0.0,  # Ω6
        sqrt(-c2) if c2 < 0.0 else 0.0,  # Ω7
        sqrt(-c4) if c4 < 0.0 else 0.0,  # Ω8
        sqrt(c5) if c5 > 0.0 else 0.0,  # Ω9
        sqrt(c6) if c6 > 0.0 else 0.0,  # Ω10
        sqrt(-c5) if c5 < 0.0 else 0.0,  # Ω11
        sqrt(-c6) if c6 < 0.0 else 0.0,  # Ω12
    )
