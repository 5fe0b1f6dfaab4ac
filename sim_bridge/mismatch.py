"""Model mismatch: the plant flies an airframe that differs from the FC's (issue 10).

``mass=+10%,Jxx=-20%,CT=-5%`` scales the named parameters of the plant's airframe by the given
percentages; the FC keeps its own airframe. The keys and the fields they scale:

=======  ================================  =======  =======================
key      field                             key      field
=======  ================================  =======  =======================
mass     ``mass_kg``                       CT       ``thrust_coefficient``
Jxx      ``inertia_kgm2[0][0]``             CM       ``torque_coefficient``
Jyy      ``inertia_kgm2[1][1]``             L1       ``arm_top_m``
Jzz      ``inertia_kgm2[2][2]``             L2       ``arm_bottom_m``
Jxy      ``inertia_kgm2[0][1]`` and [1][0]  tau      ``motor_time_constant_s``
Jxz      ``inertia_kgm2[0][2]`` and [2][0]
Jyz      ``inertia_kgm2[1][2]`` and [2][1]
=======  ================================  =======  =======================

The result is validated as any airframe is, so a mismatch that makes the mass or the inertia
non-physical (J not positive definite, Γ singular...) is refused, naming it.
"""

from __future__ import annotations

import math
from dataclasses import replace

from fofro_core.airframe import Airframe, AirframeError

SCALAR_KEYS = {
    "mass": "mass_kg",
    "CT": "thrust_coefficient",
    "CM": "torque_coefficient",
    "L1": "arm_top_m",
    "L2": "arm_bottom_m",
    "tau": "motor_time_constant_s",
}
INERTIA_KEYS = {"Jxx": (0, 0), "Jyy": (1, 1), "Jzz": (2, 2), "Jxy": (0, 1), "Jxz": (0, 2), "Jyz": (1, 2)}
KEYS = (*SCALAR_KEYS, *INERTIA_KEYS)


class MismatchError(ValueError):
    """A mismatch that cannot be parsed or makes the airframe non-physical."""


def parse(text: str) -> dict[str, float]:
    """``KEY=±P%,...`` → {key: relative change}; raises :class:`MismatchError` naming the part."""
    changes: dict[str, float] = {}
    for part in text.split(","):
        key, eq, value = (piece.strip() for piece in part.partition("="))
        if not eq or not value.endswith("%"):
            raise MismatchError(f"{part.strip()!r}: expected KEY=±PERCENT%, e.g. mass=+10%")
        if key not in KEYS:
            raise MismatchError(f"{part.strip()!r}: unknown key {key!r}; keys are {', '.join(KEYS)}")
        if key in changes:
            raise MismatchError(f"{part.strip()!r}: {key} is given twice")
        try:
            percent = float(value[:-1])
        except ValueError:
            raise MismatchError(f"{part.strip()!r}: {value!r} is not a percentage") from None
        if not math.isfinite(percent):
            raise MismatchError(f"{part.strip()!r}: {value!r} is not a finite percentage")
        changes[key] = percent / 100.0
    return changes


def apply(airframe: Airframe, changes: dict[str, float]) -> Airframe:
    """The airframe with each parameter scaled by (1 + change); validated."""
    fields: dict[str, object] = {}
    for key, field in SCALAR_KEYS.items():
        if key in changes:
            fields[field] = getattr(airframe, field) * (1.0 + changes[key])
    inertia = [list(row) for row in airframe.inertia_kgm2]
    for key, (r, c) in INERTIA_KEYS.items():
        if key in changes:
            inertia[r][c] *= 1.0 + changes[key]
            inertia[c][r] = inertia[r][c]
    label = ",".join(f"{k}={100.0 * v:+g}%" for k, v in changes.items())
    try:
        return replace(
            airframe,
            name=f"{airframe.name} ({label})",
            inertia_kgm2=tuple(tuple(row) for row in inertia),  # type: ignore[arg-type]  # 3×3 by construction
            source=f"{airframe.source} with --mismatch {label}",
            **fields,  # type: ignore[arg-type]  # the float fields named in SCALAR_KEYS
        )
    except AirframeError as exc:
        raise MismatchError(f"mismatch {label} makes the airframe non-physical: {exc}") from None
