"""Airframe parameters and the rotor effectiveness matrices Γ₀ (19) and Γ (22).

An :class:`Airframe` is immutable and validated on construction; every error names the field.
The controller and the plant each hold their own instance, so they can be mismatched on
purpose. Rotor speed Ω is in the airframe's own unit (the paper's, for the paper airframe;
ERRATA 14), forces in N, torques in N·m, the body frame is FLU.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]

# Rotor pairs (j, j+2) of eq. (23), 1-based, in the column order of Γ (22).
ROTOR_PAIRS: tuple[tuple[int, int], ...] = ((1, 3), (5, 7), (2, 4), (6, 8), (9, 11), (10, 12))
ROTOR_COUNT = 12


Rows6 = tuple[tuple[float, float, float, float, float, float], ...]


def matvec6(rows: Rows6, v: tuple[float, ...] | list[float]) -> tuple[float, ...]:
    """``A v`` for a 6×6 ``A`` given as float rows, unrolled for the 1 kHz loop.

    Both the allocator (Γ⁻¹ of (23)) and the plant (Γ of (21)) apply one per step; a
    generator-based product costs ~4 µs, this ~0.6 µs.
    """
    v0, v1, v2, v3, v4, v5 = v
    (a0, a1, a2, a3, a4, a5), (b0, b1, b2, b3, b4, b5), (c0, c1, c2, c3, c4, c5) = rows[:3]
    (d0, d1, d2, d3, d4, d5), (e0, e1, e2, e3, e4, e5), (f0, f1, f2, f3, f4, f5) = rows[3:]
    return (
        a0 * v0 + a1 * v1 + a2 * v2 + a3 * v3 + a4 * v4 + a5 * v5,
        b0 * v0 + b1 * v1 + b2 * v2 + b3 * v3 + b4 * v4 + b5 * v5,
        c0 * v0 + c1 * v1 + c2 * v2 + c3 * v3 + c4 * v4 + c5 * v5,
        d0 * v0 + d1 * v1 + d2 * v2 + d3 * v3 + d4 * v4 + d5 * v5,
        e0 * v0 + e1 * v1 + e2 * v2 + e3 * v3 + e4 * v4 + e5 * v5,
        f0 * v0 + f1 * v1 + f2 * v2 + f3 * v3 + f4 * v4 + f5 * v5,
    )


def float_rows(matrix: np.ndarray) -> Rows6:
    """A numpy matrix as nested float tuples, for :func:`matvec6`."""
    return tuple(tuple(float(x) for x in row) for row in matrix)  # type: ignore[return-value]


class AirframeError(ValueError):
    """An airframe description is incomplete or physically impossible."""


@dataclass(frozen=True)
class Airframe:
    """Rigid-body and rotor parameters of a FOFRO airframe (Section II, VI).

    Attributes:
        name: human-readable airframe name.
        mass_kg: m.
        gravity_mps2: g, positive; gravity acts along -Z of ENU, eq. (5).
        thrust_coefficient: C_T of eq. (17), N per (rotor-speed unit)².
        torque_coefficient: C_M of eq. (17), N·m per (rotor-speed unit)².
        arm_top_m: L_1 of eq. (4), m.
        arm_bottom_m: L_2 of eq. (4), m.
        inertia_kgm2: J of eq. (75) about the centre of mass, body FLU, kg·m².
        rotor_speed_max: Ω_max, the rotor speed that maps to 1.0 on the actuator link.
    """

    name: str
    mass_kg: float
    gravity_mps2: float
    thrust_coefficient: float
    torque_coefficient: float
    arm_top_m: float
    arm_bottom_m: float
    inertia_kgm2: Matrix3
    rotor_speed_max: float
    source: str = field(default="<built-in>", compare=False)

    def __post_init__(self) -> None:
        _validate(self)

    @cached_property
    def inertia_inverse(self) -> Matrix3:
        """J⁻¹, body FLU, 1/(kg·m²)."""
        inv = np.linalg.inv(np.array(self.inertia_kgm2))
        return tuple(tuple(float(x) for x in row) for row in inv)  # type: ignore[return-value]

    def gamma0(self) -> np.ndarray:
        """Γ₀ ∈ R^{6×12} of eq. (18), built from (3), (4) and (17) (ERRATA 2).

        Row order [Fx, Fy, Fz, Mx, My, Mz] (body FLU), column i is rotor i+1 and multiplies
        Ω_{i+1}².
        """
        ct, cm = self.thrust_coefficient, self.torque_coefficient
        l1, l2 = self.arm_top_m, self.arm_bottom_m
        g0 = np.zeros((6, ROTOR_COUNT))
        # Rotors 1, 5, 2, 6, 9, 10 as written in (3), (4); rotors j+2 are their negatives
        # (ERRATA 4).
        g0[:, 0] = (-ct, 0.0, 0.0, cm, -ct * l1, 0.0)
        g0[:, 4] = (-ct, 0.0, 0.0, -cm, ct * l2, 0.0)
        g0[:, 1] = (0.0, -ct, 0.0, ct * l1, -cm, 0.0)
        g0[:, 5] = (0.0, -ct, 0.0, -ct * l2, cm, 0.0)
        g0[:, 8] = (0.0, 0.0, -ct, 0.0, 0.0, cm)
        g0[:, 9] = (0.0, 0.0, -ct, 0.0, 0.0, -cm)
        for j, k in ROTOR_PAIRS:
            g0[:, k - 1] = -g0[:, j - 1]
        return g0

    def gamma(self) -> np.ndarray:
        """The force distribution matrix Γ ∈ R^{6×6} of eq. (22).

        Column k multiplies ``Ω_j² - Ω_{j+2}²`` for the k-th pair of :data:`ROTOR_PAIRS`.
        """
        g0 = self.gamma0()
        return g0[:, [j - 1 for j, _ in ROTOR_PAIRS]]

    def to_dict(self) -> dict[str, object]:
        """Plain-data form, for logs and metadata."""
        return {
            "name": self.name,
            "mass_kg": self.mass_kg,
            "gravity_mps2": self.gravity_mps2,
            "thrust_coefficient": self.thrust_coefficient,
            "torque_coefficient": self.torque_coefficient,
            "arm_top_m": self.arm_top_m,
            "arm_bottom_m": self.arm_bottom_m,
            "inertia_kgm2": [list(r) for r in self.inertia_kgm2],
            "rotor_speed_max": self.rotor_speed_max,
        }


_SCALAR_FIELDS = (
    "mass_kg",
    "gravity_mps2",
    "thrust_coefficient",
    "torque_coefficient",
    "arm_top_m",
    "arm_bottom_m",
    "rotor_speed_max",
)
_REQUIRED = ("name", *_SCALAR_FIELDS, "inertia_kgm2")


def _validate(af: Airframe) -> None:
    where = af.source
    for name in _SCALAR_FIELDS:
        value = getattr(af, name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise AirframeError(f"{where}: '{name}' must be a number, got {value!r}")
        if not math.isfinite(value):
            raise AirframeError(f"{where}: '{name}' must be finite, got {value}")
        if value <= 0.0:
            raise AirframeError(f"{where}: '{name}' must be positive, got {value}")
    j = af.inertia_kgm2
    if len(j) != 3 or any(len(row) != 3 for row in j):
        raise AirframeError(f"{where}: 'inertia_kgm2' must be a 3×3 matrix, got {j!r}")
    for r in range(3):
        for c in range(3):
            v = j[r][c]
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise AirframeError(f"{where}: 'inertia_kgm2[{r}][{c}]' must be finite, got {v!r}")
    for r in range(3):
        if j[r][r] <= 0.0:
            raise AirframeError(f"{where}: 'inertia_kgm2[{r}][{r}]' must be positive, got {j[r][r]}")
    for r, c in ((0, 1), (0, 2), (1, 2)):
        if not math.isclose(j[r][c], j[c][r], rel_tol=1e-9, abs_tol=1e-12):
            raise AirframeError(
                f"{where}: 'inertia_kgm2' is not symmetric: [{r}][{c}]={j[r][c]} but [{c}][{r}]={j[c][r]}"
            )
    eig = np.linalg.eigvalsh(np.array(j, dtype=float))
    if eig.min() <= 0.0:
        raise AirframeError(f"{where}: 'inertia_kgm2' is not positive definite (eigenvalues {eig.tolist()})")
    cond = np.linalg.cond(af.gamma())
    if not np.isfinite(cond) or cond > 1e12:
        raise AirframeError(
            f"{where}: the force distribution matrix Γ (22) is singular for "
            f"thrust_coefficient={af.thrust_coefficient}, torque_coefficient="
            f"{af.torque_coefficient}, arm_top_m={af.arm_top_m}, arm_bottom_m={af.arm_bottom_m}"
        )


def from_mapping(data: dict[str, object], source: str = "<mapping>") -> Airframe:
    """Build an airframe from a TOML-like mapping; unknown or missing keys are errors."""
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise AirframeError(f"{source}: missing key(s) {', '.join(repr(k) for k in missing)}")
    unknown = sorted(set(data) - set(_REQUIRED))
    if unknown:
        raise AirframeError(f"{source}: unknown key(s) {', '.join(repr(k) for k in unknown)}")
    inertia = data["inertia_kgm2"]
    if not isinstance(inertia, list) or not all(isinstance(row, list) for row in inertia):
        raise AirframeError(f"{source}: 'inertia_kgm2' must be a 3×3 array, got {inertia!r}")
    kwargs = {k: data[k] for k in _SCALAR_FIELDS}
    return Airframe(
        name=str(data["name"]),
        inertia_kgm2=tuple(tuple(row) for row in inertia),  # type: ignore[arg-type]
        source=source,
        **kwargs,  # type: ignore[arg-type]
    )


def load(path: str | Path) -> Airframe:
    """Load and validate an airframe TOML file."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError as exc:
        raise AirframeError(f"{path}: no such airframe file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise AirframeError(f"{path}: not valid TOML: {exc}") from exc
    return from_mapping(data, source=str(path))


def paper() -> Airframe:
    """The Section VI airframe (m = 5.3 kg, J of eq. (75), C_T = 0.5, C_M = 0.3)."""
    text = resources.files("fofro_fc.airframes").joinpath("paper.toml").read_text()
    return from_mapping(tomllib.loads(text), source="paper.toml")
