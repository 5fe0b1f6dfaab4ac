"""Airframe parameters and the rotor effectiveness matrices Γ₀ (19) and Γ (22).

An :class:`Airframe` is immutable and validated on construction; every error names the field.
The controller and the plant each hold their own instance, so they can be mismatched on
purpose. Rotor speed Ω is in the airframe's own unit (the paper's, for the paper airframe;
ERRATA 14), forces in N, torques in N·m, the body frame is FLU.

Rotor limits and dynamics (issue 10) are optional keys, absent in the paper airframe:

- ``omega_max``: the motors' speed limit. Absent means the motors have no limit of their own.
- ``omega_min``: the idle speed of a running rotor (default 0). An armed rotor spins at least
  this fast; a stopped rotor (disarmed, failed) is at 0.
- ``motor_time_constant_s``: the first-order lag Ω̇ = (Ω_cmd − Ω)/τ (default 0: ideal motors).

``rotor_speed_max`` is the full scale of the actuator link (HIL_ACTUATOR_CONTROLS 1.0). With
``omega_max`` given it defaults to ``omega_max`` and may not be below it (the link must carry
the whole range). Whatever the motors, the FC can command no more than the link carries, so the
speed the FC allocates up to is :attr:`Airframe.rotor_speed_limit`: ``omega_max`` when there is
one, else ``rotor_speed_max``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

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
    """A numpy matrix of six columns as nested float tuples, for :func:`matvec6`."""
    if matrix.ndim != 2 or matrix.shape[1] != 6:
        raise ValueError(f"float_rows needs six columns, got shape {matrix.shape}")
    return tuple((float(a), float(b), float(c), float(d), float(e), float(f)) for a, b, c, d, e, f in matrix)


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
        rotor_speed_max: the rotor speed that maps to 1.0 on the actuator link.
        omega_max: the motors' speed limit, or None for motors without one.
        omega_min: idle speed of a running rotor, ≥ 0 and below the limit.
        motor_time_constant_s: τ of the motor lag Ω̇ = (Ω_cmd − Ω)/τ, s; 0 for ideal motors.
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
    omega_max: float | None = None
    omega_min: float = 0.0
    motor_time_constant_s: float = 0.0
    source: str = field(default="<built-in>", compare=False)

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def rotor_speed_limit(self) -> float:
        """The highest rotor speed the FC may command: ``omega_max``, else the link's full scale."""
        return self.rotor_speed_max if self.omega_max is None else self.omega_max

    @cached_property
    def inertia_inverse(self) -> Matrix3:
        """J⁻¹, body FLU, 1/(kg·m²)."""
        (a, b, c), (d, e, f), (g, h, i) = np.linalg.inv(np.array(self.inertia_kgm2)).tolist()
        return ((a, b, c), (d, e, f), (g, h, i))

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
            # TOML has no null: an absent limit is an absent key.
            **({} if self.omega_max is None else {"omega_max": self.omega_max}),
            "omega_min": self.omega_min,
            "motor_time_constant_s": self.motor_time_constant_s,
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
_OPTIONAL = ("omega_max", "omega_min", "motor_time_constant_s")


def _number(where: str, name: str, value: object) -> float:
    """``value`` as a finite number, else an :class:`AirframeError` naming it."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise AirframeError(f"{where}: '{name}' must be a number, got {value!r}")
    if not math.isfinite(value):
        raise AirframeError(f"{where}: '{name}' must be finite, got {value}")
    return float(value)


def _validate(af: Airframe) -> None:
    where = af.source
    for name in _SCALAR_FIELDS:
        if _number(where, name, getattr(af, name)) <= 0.0:
            raise AirframeError(f"{where}: '{name}' must be positive, got {getattr(af, name)}")
    _validate_rotor_limits(af)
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


def _validate_rotor_limits(af: Airframe) -> None:
    where = af.source
    tau = _number(where, "motor_time_constant_s", af.motor_time_constant_s)
    if tau < 0.0:
        raise AirframeError(f"{where}: 'motor_time_constant_s' must be ≥ 0 (0: ideal motors), got {tau}")
    idle = _number(where, "omega_min", af.omega_min)
    if idle < 0.0:
        raise AirframeError(f"{where}: 'omega_min' must be ≥ 0, got {idle}")
    if af.omega_max is None:
        if idle >= af.rotor_speed_max:
            raise AirframeError(
                f"{where}: 'omega_min' {idle} must be below 'rotor_speed_max' {af.rotor_speed_max}"
            )
        return
    limit = _number(where, "omega_max", af.omega_max)
    if limit <= idle:
        raise AirframeError(f"{where}: 'omega_max' {limit} must be above 'omega_min' {idle}")
    if af.rotor_speed_max < limit:
        raise AirframeError(
            f"{where}: 'rotor_speed_max' {af.rotor_speed_max} is below 'omega_max' {limit}: the "
            "actuator link could not command the whole speed range"
        )


def from_mapping(data: dict[str, object], source: str = "<mapping>") -> Airframe:
    """Build an airframe from a TOML-like mapping; unknown or missing keys are errors.

    ``rotor_speed_max`` may be left out when ``omega_max`` is given: it defaults to it.
    """
    if "rotor_speed_max" not in data and "omega_max" in data:
        data = {**data, "rotor_speed_max": data["omega_max"]}
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise AirframeError(f"{source}: missing key(s) {', '.join(repr(k) for k in missing)}")
    unknown = sorted(set(data) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise AirframeError(f"{source}: unknown key(s) {', '.join(repr(k) for k in unknown)}")
    inertia = data["inertia_kgm2"]
    if not isinstance(inertia, list) or not all(isinstance(row, list) for row in inertia):
        raise AirframeError(f"{source}: 'inertia_kgm2' must be a 3×3 array, got {inertia!r}")
    # Values as the file gives them: Airframe checks each one (_validate) and names the key.
    kwargs: dict[str, Any] = {k: data[k] for k in (*_SCALAR_FIELDS, *_OPTIONAL) if k in data}
    rows: Any = tuple(tuple(row) for row in inertia)
    return Airframe(name=str(data["name"]), inertia_kgm2=rows, source=source, **kwargs)


SHIPPED = ("paper", "realistic")
"""Airframes that come with FOFRO, loadable by name (``fofro sim --airframe realistic``)."""


def load(path: str | Path) -> Airframe:
    """Load and validate an airframe TOML file, or a shipped airframe by name (:data:`SHIPPED`,
    with or without the ``fofro-`` prefix) when no such file exists."""
    path = Path(path)
    name = str(path).removeprefix("fofro-")
    if name in SHIPPED and not path.exists():
        return _shipped(f"{name}.toml")
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError as exc:
        names = ", ".join(SHIPPED)
        raise AirframeError(f"{path}: no such airframe file (shipped airframes: {names})") from exc
    except OSError as exc:
        raise AirframeError(f"{path}: cannot read airframe file: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise AirframeError(f"{path}: not a text airframe file (byte {exc.start} is not UTF-8)") from exc
    except tomllib.TOMLDecodeError as exc:
        raise AirframeError(f"{path}: not valid TOML: {exc}") from exc
    return from_mapping(data, source=str(path))


def _shipped(filename: str) -> Airframe:
    text = resources.files("fofro_core.airframes").joinpath(filename).read_text()
    return from_mapping(tomllib.loads(text), source=filename)


def paper() -> Airframe:
    """The Section VI airframe (m = 5.3 kg, J of eq. (75), C_T = 0.5, C_M = 0.3): no rotor
    limit of its own, no lag."""
    return _shipped("paper.toml")


def realistic() -> Airframe:
    """``fofro-realistic``: the paper's vehicle with a rotor limit, an idle speed and motor lag
    (``airframes/realistic.toml`` says where the numbers come from)."""
    return _shipped("realistic.toml")
