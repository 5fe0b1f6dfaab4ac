"""Wind (issue 10): mean wind through the drag of (76), and Dryden turbulence against its
analytic spectrum (MIL-F-8785C)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.signal import welch

from fofro_core import airframe
from fofro_core.frames import enu_to_ned, wind_axes_to_ned
from sim_bridge.plant import Disturbances, RigidBodyPlant, initial_state
from sim_bridge.wind import FT, KNOT, DrydenParameters, DrydenTurbulence, Wind

AF = airframe.paper()
DRAG = Disturbances(sinusoids=False, drag=True)


def test_mean_wind_is_given_ned_and_used_enu():
    wind = Wind((3.0, -4.0, 0.5))
    assert wind.mean_enu_mps == (-4.0, 3.0, -0.5)
    assert wind.step() == (-4.0, 3.0, -0.5)
    assert wind.heading_rad == pytest.approx(math.atan2(-4.0, 3.0))


def test_wind_drags_as_the_formula_with_the_airspeed():
    """Rotors off in a steady wind W: per ENU axis v̇ = −C_D (v − W)/m (− g on Z), so
    v(t) = v∞ + (v0 − v∞) e^{−C_D t/m} with v∞ = W (W_Z − m g/C_DZ on Z)."""
    wind_ned = (2.0, -1.5, 0.3)
    plant = RigidBodyPlant(AF, initial_state((0.0, 0.0, 500.0), vel_enu_mps=(1.0, 0.0, 0.0)), DRAG,
                           wind=Wind(wind_ned))  # fmt: skip
    for _ in range(2000):
        state = plant.step([0.0] * 12)
    w_enu = (-1.5, 2.0, -0.3)
    m, g, cd = AF.mass_kg, AF.gravity_mps2, DRAG.drag_coefficients
    v0 = (1.0, 0.0, 0.0)
    v_inf = (w_enu[0], w_enu[1], w_enu[2] - m * g / cd[2])
    for i in range(3):
        exact = v_inf[i] + (v0[i] - v_inf[i]) * math.exp(-cd[i] * 2.0 / m)
        assert state[3 + i] == pytest.approx(exact, abs=1e-12)
    assert plant.wind_enu_mps == w_enu


def test_still_air_drag_is_the_papers():
    a = RigidBodyPlant(AF, initial_state(vel_enu_mps=(3.0, -2.0, 1.0)), DRAG)
    b = RigidBodyPlant(AF, initial_state(vel_enu_mps=(3.0, -2.0, 1.0)), DRAG, wind=Wind((0.0, 0.0, 0.0)))
    for _ in range(100):
        assert a.step([6.0] * 12) == b.step([6.0] * 12)


@given(st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3), st.floats(-10.0, 10.0))
def test_wind_axes_turn_about_down(v, heading):
    ned = wind_axes_to_ned(tuple(v), heading)
    assert math.hypot(*ned) == pytest.approx(math.hypot(*v), rel=1e-12, abs=1e-12)
    assert ned[2] == v[2]
    # x along the heading: (1, 0, 0) goes to (cos ψ, sin ψ, 0), y 90° clockwise of it.
    assert wind_axes_to_ned((1.0, 0.0, 0.0), heading) == pytest.approx(
        (math.cos(heading), math.sin(heading), 0.0)
    )
    assert wind_axes_to_ned((0.0, 1.0, 0.0), heading) == pytest.approx(
        (-math.sin(heading), math.cos(heading), 0.0)
    )


def test_low_altitude_parameters_are_mil_f_8785c():
    """At h = 20 ft, moderate (W20 = 30 kt): σ_w = 3 kt, L_w = 20 ft, and the u, v scales and
    intensities from the spec's low-altitude formulas, computed here by hand."""
    p = DrydenParameters.low_altitude("moderate", airspeed_mps=5.0, altitude_m=20.0 * FT)
    base = 0.177 + 0.000823 * 20.0  # 0.193 46
    assert p.sigma_mps[2] == pytest.approx(3.0 * KNOT)
    assert p.sigma_mps[0] == p.sigma_mps[1] == pytest.approx(3.0 * KNOT / base**0.4)
    assert p.length_m[2] == pytest.approx(20.0 * FT)
    assert p.length_m[0] == p.length_m[1] == pytest.approx(20.0 / base**1.2 * FT)
    assert p.length_m[0] == pytest.approx(43.77, abs=0.01)  # m: 20 ft / 0.193 46^1.2 = 143.6 ft
    light, severe = (DrydenParameters.low_altitude(s, 5.0) for s in ("light", "severe"))
    assert light.sigma_mps[2] * 3.0 == pytest.approx(severe.sigma_mps[2])  # 15 kt vs 45 kt


@pytest.mark.parametrize("bad", [("violent", 5.0, 6.0), ("light", 0.0, 6.0), ("light", 5.0, 1.0),
                                 ("light", 5.0, 400.0), ("light", math.nan, 6.0)])  # fmt: skip
def test_bad_turbulence_parameters_are_refused(bad):
    with pytest.raises(ValueError):
        DrydenParameters.low_altitude(*bad)


def dryden_one_sided_psd_hz(
    f: np.ndarray, sigma: float, length: float, v: float, vertical_form: bool
) -> np.ndarray:
    """The Dryden spectrum in m²/s²/Hz (one-sided): 2π Φ(ω = 2πf), with Φ written from the spec's
    spatial forms, Φ(ω) = Φ(Ω = ω/V)/V."""
    big_omega = 2.0 * np.pi * f / v
    lo2 = (length * big_omega) ** 2
    if vertical_form:
        spatial = sigma**2 * length / np.pi * (1.0 + 3.0 * lo2) / (1.0 + lo2) ** 2
    else:
        spatial = sigma**2 * 2.0 * length / np.pi / (1.0 + lo2)
    return 2.0 * np.pi * spatial / v


def sampled_psd(f: np.ndarray, fs: float, **kw) -> np.ndarray:
    """The spectrum of the process sampled at fs: the continuous one folded about fs/2."""
    return sum(dryden_one_sided_psd_hz(np.abs(f + k * fs), **kw) for k in range(-40, 41))


def test_dryden_spectrum_matches_the_analytic_psd():
    """Welch over 2¹⁸ seeded samples against the analytic PSD, band by band.

    Welch with a Hann window, 50 % overlap and K segments has a relative standard error per bin
    of about 1/√(K/1.06) (Welch 1967); averaging B neighbouring bins (Hann leaves neighbours
    correlated: count B/1.5 independent) divides it by √(B/1.5). Each band must be within 5 of
    those standard errors of the analytic value.
    """
    dt, n, nperseg = 0.05, 2**18, 4096
    params = DrydenParameters.low_altitude("moderate", airspeed_mps=10.0)
    turb = DrydenTurbulence(params, dt, seed=7)
    samples = np.array([turb.step() for _ in range(n)])
    fs = 1.0 / dt
    k_segments = 2 * n // nperseg - 1
    for axis in range(3):
        f, pxx = welch(samples[:, axis], fs=fs, window="hann", nperseg=nperseg, noverlap=nperseg // 2)
        model = sampled_psd(f, fs, sigma=params.sigma_mps[axis], length=params.length_m[axis],
                            v=params.airspeed_mps, vertical_form=axis > 0)  # fmt: skip
        edges = np.unique(np.geomspace(4, len(f) - 2, 25).astype(int))
        for lo, hi in itertools.pairwise(edges):
            bins = hi - lo
            ratio = pxx[lo:hi].mean() / model[lo:hi].mean()
            stderr = 1.0 / math.sqrt(k_segments / 1.06 * max(bins / 1.5, 1.0))
            assert abs(ratio - 1.0) < 5.0 * stderr, (axis, f[lo], f[hi], ratio, stderr)
        # The variance is σ²: the estimate of a process with correlation time T over a record
        # of length D has a relative standard error of about √(2T/D).
        t_corr = params.length_m[axis] / params.airspeed_mps
        var = samples[:, axis].var()
        assert var / params.sigma_mps[axis] ** 2 == pytest.approx(
            1.0, abs=5.0 * math.sqrt(2.0 * t_corr / (n * dt))
        )


def test_turbulence_is_stationary_and_exactly_discretised_at_the_plant_step():
    """At dt = 1 ms the longitudinal gust is an exact AR(1): lag-one correlation e^{−dt V/L}."""
    params = DrydenParameters.low_altitude("severe", airspeed_mps=20.0)
    turb = DrydenTurbulence(params, 0.001, seed=3)
    u = np.array([turb.step()[0] for _ in range(100_000)])
    phi = math.exp(-0.001 * params.airspeed_mps / params.length_m[0])
    # Least-squares AR(1) coefficient from the innovations.
    estimate = float(u[1:] @ u[:-1] / (u[:-1] @ u[:-1]))
    innovations = u[1:] - phi * u[:-1]
    assert estimate == pytest.approx(phi, abs=5.0 * math.sqrt((1 - phi**2) / len(u)))
    assert innovations.std() == pytest.approx(params.sigma_mps[0] * math.sqrt(1 - phi**2), rel=0.01)


def test_turbulence_is_seeded():
    a, b, c = (Wind((5.0, 0.0, 0.0), "light", seed=s) for s in (1, 1, 2))
    first = [a.step() for _ in range(100)]
    assert first == [b.step() for _ in range(100)]
    assert first != [c.step() for _ in range(100)]


def test_gusts_are_along_the_mean_wind():
    """u is along the mean wind: with a wind toward the east, the longitudinal gust (σ_u twice
    σ_w at 20 ft) shows as the larger spread on ENU X."""
    wind = Wind((0.0, 8.0, 0.0), "moderate", dt_s=0.05, seed=5)
    gusts = np.array([wind.step() for _ in range(40_000)]) - np.array(wind.mean_enu_mps)
    p = wind.turbulence.params
    assert gusts[:, 0].std() == pytest.approx(p.sigma_mps[0], rel=0.15)
    assert gusts[:, 2].std() == pytest.approx(p.sigma_mps[2], rel=0.15)
    assert enu_to_ned(wind.mean_enu_mps) == (0.0, 8.0, 0.0)
