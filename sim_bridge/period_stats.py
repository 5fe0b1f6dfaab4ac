"""Step-period statistics of the paced simulator: how far each step's release was from its
slot, in constant memory for any run length (``fofro sim --stats``, ``fofro bench``)."""

from __future__ import annotations

import math


class PeriodStats:
    """Histogram of ``|period - nominal|`` in 1 µs bins (constant memory for any run length);
    deviations of :data:`MAX_US` and more share the last bin."""

    MAX_US = 100_000

    def __init__(self, nominal_s: float) -> None:
        self.nominal_s = nominal_s
        self.bins = [0] * (self.MAX_US + 1)
        self.count = 0
        self.max_us = 0.0

    def record(self, period_s: float) -> None:
        dev_us = abs(period_s - self.nominal_s) * 1e6
        self.bins[min(int(dev_us), self.MAX_US)] += 1
        self.count += 1
        if dev_us > self.max_us:
            self.max_us = dev_us

    def percentile_us(self, p: float) -> float:
        """Upper edge of the bin holding the p-th percentile (µs), NaN when empty."""
        if self.count == 0:
            return math.nan
        rank = p / 100.0 * self.count
        seen = 0
        for us, n in enumerate(self.bins):
            seen += n
            if seen >= rank:
                return float(us + 1)
        return float(self.MAX_US)

    def to_dict(self) -> dict[str, float]:
        return {
            "nominal_period_us": self.nominal_s * 1e6,
            "periods": self.count,
            "p50_abs_dev_us": self.percentile_us(50.0),
            "p99_abs_dev_us": self.percentile_us(99.0),
            "max_abs_dev_us": self.max_us,
        }
