"""Control allocation: body wrench [F_a; M_a] → 12 rotor speeds Ω_i ≥ 0.

Like PX4's ``ControlAllocation`` there is one small interface, :class:`ControlAllocator`,
and each method lives behind it. The paper's method is :class:`PairwiseOptimalAllocator`:
eq. (23) solves Γ c = w for the squared-speed differences of the six opposed rotor pairs,
then eq. (33) spins only one rotor of each pair. That is the exact minimum of Σ Ω_i² over
non-negative speeds (ERRATA 4, 5). A saturation-aware allocator can replace it later without
touching the controller.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from fofro_fc.airframe import ROTOR_PAIRS, Airframe, float_rows, matvec6
from fofro_fc.quaternion import Vec3

RotorSpeeds = tuple[float, ...]

WRENCH_FIELDS = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")


class AllocationError(ValueError):
    """A wrench that cannot be allocated, for example one with a NaN component."""


class ControlAllocator(ABC):
    """Maps a body wrench to rotor speeds for one airframe.

    Implementations must never return a non-finite or negative speed; bad input raises
    :class:`AllocationError` instead.
    """

    def __init__(self, airframe: Airframe) -> None:
        self.airframe = airframe
        self.effectiveness = airframe.gamma0()
        """Γ₀ (6×12): wrench = Γ₀ · Ω²."""

    @abstractmethod
    def allocate(self, force_flu_n: Vec3, torque_flu_nm: Vec3) -> RotorSpeeds:
        """Rotor speeds Ω_1..Ω_12 (airframe units) producing the body-FLU wrench."""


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
        # Rotor indices (0-based) of each pair, in the row order of Γ⁻¹.
        self._pairs = tuple((j - 1, k - 1) for j, k in ROTOR_PAIRS)

    def pair_differences(self, force_flu_n: Vec3, torque_flu_nm: Vec3) -> tuple[float, ...]:
        """c = Γ⁻¹ [F_a; M_a] of eq. (23): ``Ω_j² - Ω_{j+2}²`` for each pair."""
        return matvec6(self._gamma_inverse, (*force_flu_n, *torque_flu_nm))

    def allocate(self, force_flu_n: Vec3, torque_flu_nm: Vec3) -> RotorSpeeds:
        c = self.pair_differences(force_flu_n, torque_flu_nm)
        if not math.isfinite(sum(c)):
            check_wrench(force_flu_n, torque_flu_nm)
            raise AllocationError(f"wrench {force_flu_n}, {torque_flu_nm} overflows allocation")
        omega = [0.0] * 12
        sqrt = math.sqrt
        for ck, (j, k) in zip(c, self._pairs):
            # Eq. (33): the positive difference goes to rotor j, the negative to rotor j+2.
            if ck > 0.0:
                omega[j] = sqrt(ck)
            elif ck < 0.0:
                omega[k] = sqrt(-ck)
        return tuple(omega)
