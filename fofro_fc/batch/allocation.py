"""The paper's optimal allocation, (23) and (33), for N vehicles: :class:`fofro_fc.allocation.
PairwiseOptimalAllocator` with one numpy operation per arithmetic step."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fofro_core import soa
from fofro_core.airframe import Airframe


class BatchPairwiseAllocator:
    """Body wrenches (6, N) → rotor speeds in pair layout (2, 6, N) (:mod:`fofro_core.soa`).

    Args:
        airframes: the controllers' models, one per vehicle or a single one for all.
        size: N, the number of vehicles.
    """

    def __init__(self, airframes: Sequence[Airframe], size: int) -> None:
        # The same Γ⁻¹ as the scalar allocator: one LAPACK inverse per airframe.
        self.gamma_inverse = soa.matrices([np.linalg.inv(af.gamma()) for af in airframes])
        self._gamma_inverse = soa.MatVec(self.gamma_inverse, size)
        self._pairs = np.empty((2, 6, size))

    def pair_differences(self, wrench: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """c = Γ⁻¹ [F_a; M_a] of (23), (6, N): ``Ω_j² - Ω_{j+2}²`` per pair."""
        return self._gamma_inverse(wrench, np.empty_like(wrench) if out is None else out)

    def allocate(self, wrench: np.ndarray) -> np.ndarray:
        """Eq. (33): a positive difference spins rotor j, a negative one rotor j+2.

        Returns a buffer that the next call overwrites. A non-finite wrench gives non-finite
        speeds for that vehicle only (the scalar allocator raises instead; a campaign flags
        the vehicle as diverged).
        """
        pairs = self._pairs
        c = self.pair_differences(wrench, pairs[0])
        np.negative(c, pairs[1])
        # sqrt(c) if c > 0 else 0: sqrt(max(c, 0)) is the same number (a zero may be -0.0).
        np.maximum(pairs, 0.0, out=pairs)
        return np.sqrt(pairs, pairs)
