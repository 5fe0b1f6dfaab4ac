"""Airframe parameters, Γ₀ (18)/(19) and Γ (22), and refusal of bad airframes."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from paper_model import wrench_eq3_eq4
from scipy.optimize import brentq

from fofro_core import airframe
from fofro_core.airframe import ROTOR_PAIRS, AirframeError

PAPER_MAPPING = {
    "name": "test",
    "mass_kg": 5.3,
    "gravity_mps2": 9.807,
    "thrust_coefficient": 0.5,
    "torque_coefficient": 0.3,
    "arm_top_m": 0.35,
    "arm_bottom_m": 0.15,
    "inertia_kgm2": [[2.5, 0.50, -0.84], [0.50, 2.5, 0.52], [-0.84, 0.52, 1.7]],
    "rotor_speed_max": 50.0,
}


def mapping(**changes):
    data = copy.deepcopy(PAPER_MAPPING)
    data.update(changes)
    return data


def toml_text(data: dict) -> str:
    lines = []
    for key, value in data.items():
        if isinstance(value, str):
            lines.append(f'{key} = "{value}"')
        elif isinstance(value, list):
            rows = ", ".join("[" + ", ".join(_toml_num(x) for x in row) + "]" for row in value)
            lines.append(f"{key} = [{rows}]")
        else:
            lines.append(f"{key} = {_toml_num(value)}")
    return "\n".join(lines) + "\n"


def _toml_num(x) -> str:
    if isinstance(x, float) and math.isnan(x):
        return "nan"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(x)


def gamma_eq22(ct: float, cm: float, l1: float, l2: float) -> np.ndarray:
    """The FDM Γ exactly as printed in (22)."""
    return np.array([
        [-ct, -ct, 0, 0, 0, 0],
        [0, 0, -ct, -ct, 0, 0],
        [0, 0, 0, 0, -ct, -ct],
        [cm, -cm, ct * l1, -ct * l2, 0, 0],
        [-ct * l1, ct * l2, -cm, cm, 0, 0],
        [0, 0, 0, 0, cm, -cm],
    ], dtype=float)  # fmt: skip


# ---------------------------------------------------------------- the paper airframe


def test_shipped_paper_airframe_has_section_vi_values():
    af = airframe.paper()
    assert af.mass_kg == 5.3
    assert af.gravity_mps2 == 9.807
    assert af.thrust_coefficient == 0.5
    assert af.torque_coefficient == 0.3
    assert af.arm_top_m == 0.35
    assert af.arm_bottom_m == 0.15
    np.testing.assert_array_equal(np.array(af.inertia_kgm2), np.array(PAPER_MAPPING["inertia_kgm2"]))
    np.testing.assert_allclose(
        np.array(af.inertia_inverse) @ np.array(af.inertia_kgm2), np.eye(3), atol=1e-14
    )
    assert af.rotor_speed_max > 0.0


def test_load_toml_file_equals_from_mapping(tmp_path):
    path = tmp_path / "af.toml"
    path.write_text(toml_text(PAPER_MAPPING))
    af = airframe.load(path)
    assert af == airframe.from_mapping(PAPER_MAPPING)
    assert af.name == "test"
    assert af.to_dict()["inertia_kgm2"] == PAPER_MAPPING["inertia_kgm2"]
    # A TOML written from to_dict loads back to the same airframe.
    path2 = tmp_path / "again.toml"
    path2.write_text(toml_text(af.to_dict()))
    assert airframe.load(path2) == af


# ---------------------------------------------------------------- Γ₀ and Γ


@pytest.mark.parametrize("params", [(0.5, 0.3, 0.35, 0.15), (1.7, 0.02, 0.2, 0.6), (0.01, 0.9, 1.3, 0.05)])
def test_gamma0_matches_eq3_eq4_for_random_rotor_speeds(params):
    ct, cm, l1, l2 = params
    af = airframe.from_mapping(
        mapping(thrust_coefficient=ct, torque_coefficient=cm, arm_top_m=l1, arm_bottom_m=l2)
    )
    g0 = af.gamma0()
    assert g0.shape == (6, 12)
    rng = np.random.default_rng(2)
    for _ in range(500):
        omega = rng.uniform(0.0, 40.0, 12)
        expected = wrench_eq3_eq4(omega, ct, cm, l1, l2)
        np.testing.assert_allclose(g0 @ omega**2, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    # Each column on its own (a unit Ω_i² excites exactly column i).
    for i in range(12):
        e = np.zeros(12)
        e[i] = 1.0
        np.testing.assert_allclose(g0[:, i], wrench_eq3_eq4(e, ct, cm, l1, l2), atol=1e-15)


def test_gamma0_pair_columns_are_negatives():
    g0 = airframe.paper().gamma0()
    for j, k in ROTOR_PAIRS:
        np.testing.assert_array_equal(g0[:, k - 1], -g0[:, j - 1])
    assert np.linalg.matrix_rank(g0) == 6


def test_gamma_is_printed_eq22_and_agrees_with_gamma0():
    af = airframe.paper()
    ct, cm, l1, l2 = 0.5, 0.3, 0.35, 0.15
    printed_22 = gamma_eq22(ct, cm, l1, l2)
    gamma = af.gamma()
    assert gamma.shape == (6, 6)
    np.testing.assert_allclose(gamma, printed_22, atol=1e-15)
    g0 = af.gamma0()
    # Columns 1, 5, 2, 6, 9, 10 of Γ₀ (1-based) are Γ; the partners are their negatives.
    np.testing.assert_array_equal(gamma, g0[:, [0, 4, 1, 5, 8, 9]])
    np.testing.assert_array_equal(-gamma, g0[:, [2, 6, 3, 7, 10, 11]])
    # (21): Γ₀ Ω² = Γ (Ω_j² − Ω_{j+2}²).
    rng = np.random.default_rng(3)
    for _ in range(200):
        u = rng.uniform(0.0, 1000.0, 12)
        d = np.array([u[j - 1] - u[k - 1] for j, k in ROTOR_PAIRS])
        np.testing.assert_allclose(g0 @ u, gamma @ d, atol=1e-10)
    # Non-singular, and well conditioned for the paper's numbers.
    assert abs(np.linalg.det(gamma)) > 1e-3
    assert np.linalg.cond(gamma) < 100.0
    # Closed form from the block structure (up to the sign of the row/column permutation):
    # |det Γ| = 2 C_T C_M · C_T² |(C_T(L1+L2))² − 4 C_M²|.
    det_closed = 2 * ct * cm * ct**2 * abs((ct * (l1 + l2)) ** 2 - 4 * cm**2)
    assert abs(np.linalg.det(gamma)) == pytest.approx(det_closed, rel=1e-12)


# ---------------------------------------------------------------- bad input


def _refused(data, *fragments):
    with pytest.raises(AirframeError) as info:
        airframe.from_mapping(data, source="bad.toml")
    text = str(info.value)
    for fragment in fragments:
        assert fragment in text, text
    return text


@pytest.mark.parametrize("key", list(PAPER_MAPPING))
def test_missing_key_is_named(key):
    data = mapping()
    del data[key]
    _refused(data, "missing", repr(key), "bad.toml")


def test_unknown_key_is_named():
    _refused(mapping(wingspan_m=2.0), "unknown", "'wingspan_m'")


@pytest.mark.parametrize(
    "key",
    ["mass_kg", "gravity_mps2", "thrust_coefficient", "torque_coefficient", "arm_top_m",
     "arm_bottom_m", "rotor_speed_max"],
)  # fmt: skip
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf, "5", True])
def test_bad_scalar_is_named(key, value):
    _refused(mapping(**{key: value}), f"'{key}'")


@pytest.mark.parametrize("r", [0, 1, 2])
def test_non_positive_inertia_is_named(r):
    j = copy.deepcopy(PAPER_MAPPING["inertia_kgm2"])
    j[r][r] = 0.0
    _refused(mapping(inertia_kgm2=j), f"inertia_kgm2[{r}][{r}]", "positive")
    j[r][r] = -2.5
    _refused(mapping(inertia_kgm2=j), f"inertia_kgm2[{r}][{r}]")


def test_nan_inertia_entry_is_named():
    j = copy.deepcopy(PAPER_MAPPING["inertia_kgm2"])
    j[1][2] = math.nan
    _refused(mapping(inertia_kgm2=j), "inertia_kgm2[1][2]", "finite")


def test_non_symmetric_inertia_is_named():
    j = copy.deepcopy(PAPER_MAPPING["inertia_kgm2"])
    j[0][2] = -0.80
    _refused(mapping(inertia_kgm2=j), "'inertia_kgm2'", "not symmetric")


def test_non_positive_definite_inertia_is_named():
    j = [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # symmetric, eigenvalues −1, 1, 3
    assert np.linalg.eigvalsh(np.array(j)).min() < 0.0
    _refused(mapping(inertia_kgm2=j), "'inertia_kgm2'", "positive definite")


@pytest.mark.parametrize(
    "j", [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [1.0, 2.0, 3.0], "J"]
)
def test_malformed_inertia_is_named(j):
    _refused(mapping(inertia_kgm2=j), "'inertia_kgm2'")


def test_singular_gamma_is_refused_naming_the_fields():
    """Find C_M making det Γ = 0 numerically (for C_T, L1, L2 of the paper), then load it."""
    ct, l1, l2 = 0.5, 0.35, 0.15

    def det_gamma(cm: float) -> float:
        return float(np.linalg.det(gamma_eq22(ct, cm, l1, l2)))

    # det Γ changes sign between C_M = 0.01 and C_M = 0.3 (the paper's, non-singular).
    assert det_gamma(0.01) * det_gamma(0.3) < 0.0
    cm_singular = brentq(det_gamma, 0.01, 0.3, xtol=1e-16, rtol=4 * np.finfo(float).eps)
    assert cm_singular == pytest.approx(ct * (l1 + l2) / 2.0, rel=1e-12)  # C_T (L1+L2) = 2 C_M
    text = _refused(mapping(torque_coefficient=cm_singular), "singular", "torque_coefficient")
    for name in ("thrust_coefficient", "arm_top_m", "arm_bottom_m"):
        assert name in text
    # The same arm lengths with the paper's C_M are fine.
    airframe.from_mapping(mapping())


def test_bad_toml_files(tmp_path):
    missing = mapping()
    del missing["mass_kg"]
    path = tmp_path / "missing.toml"
    path.write_text(toml_text(missing))
    with pytest.raises(AirframeError, match=r"missing\.toml: missing key\(s\) 'mass_kg'"):
        airframe.load(path)

    path = tmp_path / "nan.toml"
    path.write_text(toml_text(mapping(mass_kg=math.nan)))
    with pytest.raises(AirframeError, match="'mass_kg' must be finite"):
        airframe.load(path)

    path = tmp_path / "negative.toml"
    path.write_text(toml_text(mapping(arm_top_m=-0.35)))
    with pytest.raises(AirframeError, match="'arm_top_m' must be positive"):
        airframe.load(path)

    j = copy.deepcopy(PAPER_MAPPING["inertia_kgm2"])
    j[2][0] = 0.84
    path = tmp_path / "asym.toml"
    path.write_text(toml_text(mapping(inertia_kgm2=j)))
    with pytest.raises(AirframeError, match="'inertia_kgm2' is not symmetric"):
        airframe.load(path)

    path = tmp_path / "unknown.toml"
    path.write_text(toml_text(mapping(colour="red")))
    with pytest.raises(AirframeError, match="unknown key\\(s\\) 'colour'"):
        airframe.load(path)

    path = tmp_path / "broken.toml"
    path.write_text("mass_kg = = 5\n")
    with pytest.raises(AirframeError, match="not valid TOML"):
        airframe.load(path)

    with pytest.raises(AirframeError, match="no such airframe file"):
        airframe.load(tmp_path / "absent.toml")


def test_airframe_is_immutable():
    af = airframe.paper()
    with pytest.raises(AttributeError):
        af.mass_kg = 1.0  # type: ignore[misc]  # the frozen dataclass's refusal is what is tested


# ---------------------------------------------------------------- rotor limits and lag (issue 10)


def test_paper_airframe_has_no_motor_limit_and_no_lag():
    af = airframe.paper()
    assert af.omega_max is None and af.omega_min == 0.0 and af.motor_time_constant_s == 0.0
    # The FC can still command no more than the actuator link's full scale.
    assert af.rotor_speed_limit == af.rotor_speed_max == 50.0
    assert "omega_max" not in af.to_dict()


def test_realistic_airframe_limits_below_the_paper_peak_and_lags():
    af = airframe.realistic()
    paper = airframe.paper()
    assert af.name == "fofro-realistic"
    # The paper vehicle with actuators added: every rigid-body and rotor coefficient is the same.
    same = ("mass_kg", "gravity_mps2", "thrust_coefficient", "torque_coefficient", "arm_top_m",
            "arm_bottom_m", "inertia_kgm2")  # fmt: skip
    assert all(getattr(af, k) == getattr(paper, k) for k in same)
    assert af.omega_max is not None and af.omega_max < 36.3  # the paper's peak demand (t = 5.09 s)
    hover = math.sqrt(af.mass_kg * af.gravity_mps2 / (2.0 * af.thrust_coefficient))
    assert af.omega_min < hover < af.omega_max
    assert 0.01 <= af.motor_time_constant_s <= 0.1  # a few tens of ms
    assert af.rotor_speed_max == af.omega_max == af.rotor_speed_limit  # link full scale defaults to it


@pytest.mark.parametrize("name", ["realistic", "fofro-realistic", "paper", "fofro-paper"])
def test_shipped_airframes_load_by_name(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no file of that name here
    expected = airframe.realistic() if "realistic" in name else airframe.paper()
    assert airframe.load(name) == expected


def test_a_file_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "realistic").write_text(toml_text(mapping(name="mine")))
    assert airframe.load("realistic").name == "mine"


def test_rotor_limit_keys_round_trip_through_toml(tmp_path):
    data = mapping(omega_max=30.0, omega_min=3.0, motor_time_constant_s=0.02, rotor_speed_max=40.0)
    af = airframe.from_mapping(data)
    assert (af.omega_max, af.omega_min, af.motor_time_constant_s) == (30.0, 3.0, 0.02)
    assert af.rotor_speed_limit == 30.0 and af.rotor_speed_max == 40.0
    path = tmp_path / "limits.toml"
    path.write_text(toml_text(af.to_dict()))
    assert airframe.load(path) == af


def test_link_full_scale_defaults_to_omega_max():
    data = mapping(omega_max=30.0)
    del data["rotor_speed_max"]
    assert airframe.from_mapping(data).rotor_speed_max == 30.0


@pytest.mark.parametrize("data, fragments", [
    (mapping(omega_max=5.0, omega_min=5.0), ["'omega_max' 5.0", "'omega_min' 5.0"]),
    (mapping(omega_max=4.0, omega_min=5.0), ["'omega_max' 4.0", "above 'omega_min' 5.0"]),
    (mapping(omega_max=0.0), ["'omega_max' 0.0"]),
    (mapping(omega_max=-3.0), ["'omega_max' -3.0"]),
    (mapping(omega_max=math.nan), ["'omega_max'", "nan"]),
    (mapping(omega_max="25"), ["'omega_max'", "'25'"]),
    (mapping(omega_min=-1.0), ["'omega_min'", "-1.0"]),
    (mapping(omega_min=math.inf), ["'omega_min'", "inf"]),
    (mapping(omega_min=50.0), ["'omega_min' 50.0", "'rotor_speed_max' 50.0"]),
    (mapping(motor_time_constant_s=-0.01), ["'motor_time_constant_s'", "-0.01"]),
    (mapping(motor_time_constant_s=math.nan), ["'motor_time_constant_s'", "nan"]),
    (mapping(omega_max=60.0), ["'rotor_speed_max' 50.0", "'omega_max' 60.0"]),
])  # fmt: skip
def test_bad_rotor_limits_are_refused_naming_the_value(data, fragments):
    text = _refused(data, *fragments)
    assert "\n" not in text


def test_missing_link_scale_without_omega_max_names_it():
    data = mapping()
    del data["rotor_speed_max"]
    _refused(data, "missing", "'rotor_speed_max'")
