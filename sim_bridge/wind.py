"""Wind: a mean wind plus Dryden turbulence, seeded (issue 10).

**Turbulence.** The Dryden form of MIL-F-8785C §3.7.2 (and MIL-HDBK-1797 §A.3.7, whose
low-altitude scales are written as 2L_v = L_u, 2L_w = h but give the same spectra): gust
velocities u, v, w are white noise through the forming filters

    H_u(s) = σ_u √(2L_u/(πV)) / (1 + (L_u/V) s)
    H_v(s) = σ_v √(L_v/(πV)) (1 + √3 (L_v/V) s) / (1 + (L_v/V) s)²        (w likewise)

whose outputs have the one-sided spectra Φ(ω) = |H(jω)|² (σ² = ∫₀^∞ Φ dω), the frozen-field
spectra Φ(Ω) = V Φ(ω = VΩ), e.g. Φ_w(Ω) = σ_w² (L_w/π)(1 + 3L_w²Ω²)/(1 + L_w²Ω²)². The
low-altitude model (h < 1000 ft) gives, with h in feet, L_w = h, L_u = L_v = h/(0.177 +
0.000823 h)^1.2, σ_w = 0.1 W₂₀ and σ_u = σ_v = σ_w/(0.177 + 0.000823 h)^0.4, where W₂₀, the wind
at 20 ft, is 15, 30 and 45 kt for light, moderate and severe turbulence. Its axes: u along the
mean wind (horizontal), v horizontal to its right, w down.

Each filter is discretised exactly: its state follows x ← Φ x + L n (n standard normal), with
Φ = e^{A dt} and L Lᵀ = P − Φ P Φᵀ for the stationary covariance P, and the first state is drawn
from P. The samples are thus those of the continuous process at any dt, stationary from the
start. ``random.Random`` seeded by a string is the same stream on every platform.

**Airspeed V.** Taylor's frozen-field hypothesis maps space to time with the speed of the air
past the vehicle. A hovering vehicle sees the field carried by the mean wind, so V is the mean
wind speed, with a floor of :data:`MIN_AIRSPEED_MPS` so that turbulence in calm air still
changes, at the scales' own pace (L_w / V = h / 1 m/s).

Wind vectors are NED at the command line and ENU in the plant; :mod:`fofro_core.frames` converts.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

from fofro_core.frames import ned_to_enu, wind_axes_to_ned
from fofro_core.quaternion import Vec3

FT = 0.3048  # m
KNOT = 1852.0 / 3600.0  # m/s
W20_KNOTS = {"light": 15.0, "moderate": 30.0, "severe": 45.0}  # MIL-F-8785C Fig. 11
SEVERITIES = tuple(W20_KNOTS)
DEFAULT_ALTITUDE_M = 20.0 * FT  # where W20 is defined; the low-altitude model holds to 1000 ft
MIN_AIRSPEED_MPS = 1.0


@dataclass(frozen=True)
class DrydenParameters:
    """Intensities σ (m/s) and scale lengths L (m) of u, v, w, and the airspeed V (m/s)."""

    sigma_mps: Vec3
    length_m: Vec3
    airspeed_mps: float

    @classmethod
    def low_altitude(
        cls, severity: str, airspeed_mps: float, altitude_m: float = DEFAULT_ALTITUDE_M
    ) -> DrydenParameters:
        """MIL-F-8785C's low-altitude model (module docstring)."""
        if severity not in W20_KNOTS:
            raise ValueError(f"turbulence severity {severity!r} is not one of {', '.join(SEVERITIES)}")
        if not (10.0 * FT <= altitude_m <= 1000.0 * FT):
            raise ValueError(f"the low-altitude Dryden model holds from 10 to 1000 ft, got {altitude_m} m")
        if not (math.isfinite(airspeed_mps) and airspeed_mps > 0.0):
            raise ValueError(f"airspeed must be a positive number of m/s, got {airspeed_mps}")
        h = altitude_m / FT
        sigma_w = 0.1 * W20_KNOTS[severity] * KNOT
        sigma_uv = sigma_w / (0.177 + 0.000823 * h) ** 0.4
        l_uv = h / (0.177 + 0.000823 * h) ** 1.2 * FT
        return cls((sigma_uv, sigma_uv, sigma_w), (l_uv, l_uv, h * FT), airspeed_mps)


class _ExactFilter:
    """One forming filter, exactly discretised (module docstring)."""

    def __init__(self, a: np.ndarray, b: np.ndarray, c: np.ndarray, dt_s: float, rng: random.Random) -> None:
        # White noise of intensity π: then the output's one-sided spectrum is |H(jω)|².
        p = solve_continuous_lyapunov(a, -math.pi * np.outer(b, b))
        phi = expm(a * dt_s)
        q = p - phi @ p @ phi.T
        vals, vecs = np.linalg.eigh(0.5 * (q + q.T))
        root = vecs @ np.diag(np.sqrt(np.clip(vals, 0.0, None)))
        self.phi = [[float(v) for v in row] for row in phi]
        self.root = [[float(v) for v in row] for row in root]
        self.c = [float(v) for v in c]
        self.rng = rng
        vals, vecs = np.linalg.eigh(0.5 * (p + p.T))
        start = vecs @ (np.sqrt(np.clip(vals, 0.0, None)) * np.array([rng.gauss(0.0, 1.0) for _ in vals]))
        self.x = [float(v) for v in start]

    def output(self) -> float:
        return sum(ci * xi for ci, xi in zip(self.c, self.x))

    def step(self) -> float:
        """Advance one dt; returns the new output. Unrolled for the 1 and 2 states of the
        Dryden filters: this runs once per plant step."""
        gauss = self.rng.gauss
        if len(self.x) == 1:
            x = self.phi[0][0] * self.x[0] + self.root[0][0] * gauss(0.0, 1.0)
            self.x = [x]
            return self.c[0] * x
        (p00, p01), (p10, p11) = self.phi
        (r00, r01), (r10, r11) = self.root
        x0, x1 = self.x
        n0, n1 = gauss(0.0, 1.0), gauss(0.0, 1.0)
        x0, x1 = p00 * x0 + p01 * x1 + r00 * n0 + r01 * n1, p10 * x0 + p11 * x1 + r10 * n0 + r11 * n1
        self.x = [x0, x1]
        return self.c[0] * x0 + self.c[1] * x1


def _forming_filter(
    sigma: float, length: float, airspeed: float, second_order: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of H_u (first order) or H_v, H_w (second order), see the module docstring."""
    t = length / airspeed
    if not second_order:
        k = sigma * math.sqrt(2.0 * length / (math.pi * airspeed))
        return np.array([[-1.0 / t]]), np.array([1.0]), np.array([k / t])
    k = sigma * math.sqrt(length / (math.pi * airspeed))
    # K (1 + √3 T s) / (T s + 1)² = (K/T²)(1 + √3 T s) / (s² + (2/T) s + 1/T²)
    a = np.array([[0.0, 1.0], [-1.0 / t**2, -2.0 / t]])
    return a, np.array([0.0, 1.0]), np.array([k / t**2, k * math.sqrt(3.0) / t])


class DrydenTurbulence:
    """Gust velocities (u, v, w), m/s, in the turbulence axes, one sample per :meth:`step`."""

    def __init__(self, params: DrydenParameters, dt_s: float, seed: int | str = 0) -> None:
        self.params = params
        rng = random.Random(f"fofro-dryden-{seed}")
        self._filters = [
            _ExactFilter(*_forming_filter(s, length, params.airspeed_mps, second_order=i > 0), dt_s, rng)
            for i, (s, length) in enumerate(zip(params.sigma_mps, params.length_m))
        ]

    def current(self) -> Vec3:
        u, v, w = (f.output() for f in self._filters)
        return (u, v, w)

    def step(self) -> Vec3:
        u, v, w = (f.step() for f in self._filters)
        return (u, v, w)


class Wind:
    """The air's velocity over the vehicle: a mean wind plus optional turbulence.

    Args:
        mean_ned_mps: the mean wind, NED, m/s (the direction it blows toward).
        turbulence: a severity of :data:`SEVERITIES`, or None for a steady wind.
        dt_s: the plant step (one turbulence sample per step).
        seed: the turbulence's seed.
        altitude_m: the altitude of the low-altitude Dryden model.
    """

    def __init__(self, mean_ned_mps: Vec3, turbulence: str | None = None, dt_s: float = 0.001,
                 seed: int | str = 0, altitude_m: float = DEFAULT_ALTITUDE_M) -> None:  # fmt: skip
        if not all(math.isfinite(v) for v in mean_ned_mps):
            raise ValueError(f"mean wind must be finite, got {mean_ned_mps}")
        self.mean_ned_mps = mean_ned_mps
        self.mean_enu_mps = ned_to_enu(mean_ned_mps)
        self.heading_rad = math.atan2(mean_ned_mps[1], mean_ned_mps[0])
        speed = math.hypot(mean_ned_mps[0], mean_ned_mps[1], mean_ned_mps[2])
        self.turbulence = None
        if turbulence is not None:
            params = DrydenParameters.low_altitude(turbulence, max(speed, MIN_AIRSPEED_MPS), altitude_m)
            self.turbulence = DrydenTurbulence(params, dt_s, seed)

    def step(self) -> Vec3:
        """The ENU wind for the next plant step."""
        if self.turbulence is None:
            return self.mean_enu_mps
        gust = ned_to_enu(wind_axes_to_ned(self.turbulence.step(), self.heading_rad))
        m = self.mean_enu_mps
        return (m[0] + gust[0], m[1] + gust[1], m[2] + gust[2])
