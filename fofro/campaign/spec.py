"""What a campaign varies and how: the ``--vary KEY=DIST`` table, the distributions, the
pass criteria, and the per-member sampling.

Member k's values come from its own random stream, seeded by ``(seed, k)`` (numpy's
``SeedSequence`` with spawn key k), drawn in the order of the ``--vary`` options. They depend
on nothing else, so any sharding of a campaign (batches, Dask workers) gives every member the
same values, and a member can be re-flown alone.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal, cast

import numpy as np

from fofro.campaign.engine import Vehicle
from fofro_core import airframe as airframe_mod
from fofro_core.airframe import Airframe, AirframeError
from fofro_core.disturbances import Disturbances


class CampaignSpecError(ValueError):
    """A --vary key or distribution, or a campaign setting, that cannot be used."""


class MemberInvalid(ValueError):
    """Sampled values that make no vehicle (a negative mass, an inertia that is not positive
    definite...): the member is reported, not flown."""


Part = Literal["airframe", "disturbances"]


@dataclass(frozen=True)
class Quantity:
    """One quantity a campaign can vary.

    Attributes:
        key: the name on the command line.
        unit: its unit, for tables and plots.
        part: the airframe (plant, and controller with --vary-controller) or the (76) model.
        read: the nominal value, from the airframe or disturbance model.
        write: a copy of the airframe or disturbance model with the value set.
    """

    key: str
    unit: str
    description: str
    part: Part
    read: Callable[[Any], float]
    write: Callable[[Any, float], Any]


Access = tuple[Callable[[Any], float], Callable[[Any, float], Any]]  # read, write


def _field(name: str) -> Access:
    return (lambda obj: float(getattr(obj, name))), (lambda obj, v: replace(obj, **{name: v}))


def _inertia(i: int) -> Access:
    def read(af: Any) -> float:
        return float(af.inertia_kgm2[i][i])

    def write(af: Any, value: float) -> Any:
        rows = [list(r) for r in af.inertia_kgm2]
        rows[i][i] = value
        return replace(af, inertia_kgm2=tuple(tuple(r) for r in rows))

    return read, write


def _rotor_limit() -> Access:
    """omega_max: nominally the speed the rotors can reach today (``rotor_speed_limit``); the
    actuator link's full scale grows with it where needed (it must carry the whole range)."""

    def write(af: Any, value: float) -> Any:
        return replace(af, omega_max=value, rotor_speed_max=max(af.rotor_speed_max, value))

    return (lambda af: float(af.rotor_speed_limit)), write


def _drag(i: int) -> Access:
    def read(d: Any) -> float:
        return float(d.drag_coefficients[i])

    def write(d: Any, value: float) -> Any:
        if value < 0.0:
            raise MemberInvalid(f"drag coefficient {'XYZ'[i]} = {value} < 0 would feed energy in")
        c = list(d.drag_coefficients)
        c[i] = value
        return replace(d, drag_coefficients=tuple(c))

    return read, write


def _quantity(key: str, unit: str, description: str, part: Part, access: Access) -> Quantity:
    return Quantity(key, unit, description, part, *access)


# Add a key here (one line) when the airframe or the plant gains a quantity worth varying.
QUANTITIES: dict[str, Quantity] = {
    q.key: q
    for q in (
        _quantity("mass", "kg", "mass m", "airframe", _field("mass_kg")),
        _quantity("Jxx", "kg·m²", "inertia J[0][0] (75)", "airframe", _inertia(0)),
        _quantity("Jyy", "kg·m²", "inertia J[1][1] (75)", "airframe", _inertia(1)),
        _quantity("Jzz", "kg·m²", "inertia J[2][2] (75)", "airframe", _inertia(2)),
        _quantity("CT", "N/unit²", "thrust coefficient C_T (17)", "airframe", _field("thrust_coefficient")),
        _quantity("CM", "N·m/unit²", "torque coefficient C_M (17)", "airframe", _field("torque_coefficient")),
        _quantity("L1", "m", "upper arm L_1 (4)", "airframe", _field("arm_top_m")),
        _quantity("L2", "m", "lower arm L_2 (4)", "airframe", _field("arm_bottom_m")),
        _quantity("omega_max", "rotor unit", "the motors' speed limit", "airframe", _rotor_limit()),
        _quantity("omega_min", "rotor unit", "the motors' idle speed", "airframe", _field("omega_min")),
        _quantity(
            "DF", "N", "amplitude of the force sinusoids of (76)", "disturbances", _field("force_amplitude_n")
        ),
        _quantity(
            "DM",
            "N·m",
            "amplitude of the torque sinusoids of (76)",
            "disturbances",
            _field("torque_amplitude_nm"),
        ),
        _quantity("CDX", "N·s/m", "drag coefficient C_DX of (76)", "disturbances", _drag(0)),
        _quantity("CDY", "N·s/m", "drag coefficient C_DY of (76)", "disturbances", _drag(1)),
        _quantity("CDZ", "N·s/m", "drag coefficient C_DZ of (76)", "disturbances", _drag(2)),
    )
}

_NUM = r"([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
_PERCENT = re.compile(rf"^(?:±|\+-|\+/-)\s*{_NUM}\s*%$")
_CALL = re.compile(rf"^(normal|uniform)\(\s*{_NUM}\s*,\s*{_NUM}\s*\)$")
_FIXED = re.compile(rf"^{_NUM}$")


@dataclass(frozen=True)
class Distribution:
    """``±P%`` (uniform within P % of the nominal value), ``normal(μ,σ)``, ``uniform(a,b)``,
    or a plain number (that value for every member, as a replayed member has)."""

    kind: Literal["percent", "normal", "uniform", "fixed"]
    a: float
    b: float = 0.0

    @classmethod
    def parse(cls, text: str) -> Distribution:
        t = text.strip()
        if m := _PERCENT.match(t):
            p = float(m.group(1))
            if not 0.0 < p < 100.0:
                raise CampaignSpecError(f"±{m.group(1)}% must be between 0 and 100 %")
            return cls("percent", p)
        if m := _CALL.match(t):
            kind, a, b = m.group(1), float(m.group(2)), float(m.group(3))
            if kind == "normal" and b < 0.0:
                raise CampaignSpecError(f"{t}: σ must be ≥ 0")
            if kind == "uniform" and b < a:
                raise CampaignSpecError(f"{t}: needs a ≤ b")
            return cls(cast(Literal["normal", "uniform"], kind), a, b)
        if _FIXED.match(t):
            return cls("fixed", float(t))
        raise CampaignSpecError(f"distribution {text!r}: use ±P%, normal(μ,σ), uniform(a,b) or a number")

    def sample(self, rng: np.random.Generator, nominal: float) -> float:
        if self.kind == "percent":
            return float(rng.uniform(nominal * (1.0 - self.a / 100.0), nominal * (1.0 + self.a / 100.0)))
        if self.kind == "normal":
            return float(rng.normal(self.a, self.b))
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        return self.a

    def __str__(self) -> str:
        if self.kind == "percent":
            return f"±{self.a:g}%"
        if self.kind == "fixed":
            return repr(self.a)
        return f"{self.kind}({self.a:g},{self.b:g})"


@dataclass(frozen=True)
class Variation:
    key: str
    distribution: Distribution

    @classmethod
    def parse(cls, text: str) -> Variation:
        """``KEY=DIST``; the error names the offending part."""
        key, sep, dist = text.partition("=")
        key = key.strip()
        if not sep or not key or not dist.strip():
            raise CampaignSpecError(f"--vary {text!r}: expected KEY=DIST")
        if key not in QUANTITIES:
            raise CampaignSpecError(f"--vary {text!r}: unknown key {key!r} (known: {', '.join(QUANTITIES)})")
        try:
            return cls(key, Distribution.parse(dist))
        except CampaignSpecError as exc:
            raise CampaignSpecError(f"--vary {text!r}: {exc}") from None

    def __str__(self) -> str:
        return f"{self.key}={self.distribution}"


@dataclass(frozen=True)
class Criteria:
    """When a member is ``ok``: it stayed finite, its largest position and attitude errors
    stayed within these bounds, and its peak rotor speed within the plant's Ω_max (above it
    the actuator link saturates, which the paper's plant does not model)."""

    pos_err_max_m: float = 0.5
    att_err_max_rad: float = 0.1


@dataclass(frozen=True)
class CampaignSpec:
    """Everything that decides a campaign's results (not how it is run)."""

    members: int
    seed: int = 0
    variations: tuple[Variation, ...] = ()
    vary_controller: bool = False
    duration_s: float = 30.0
    scenario: str = "paper"
    criteria: Criteria = field(default_factory=Criteria)

    def __post_init__(self) -> None:
        if self.scenario != "paper":
            raise CampaignSpecError(f"scenario {self.scenario!r}: only 'paper' (Section VI) exists")
        if self.members < 1:
            raise CampaignSpecError(f"members must be ≥ 1, got {self.members}")
        if self.seed < 0:
            raise CampaignSpecError(f"seed must be ≥ 0, got {self.seed}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise CampaignSpecError(f"duration must be positive, got {self.duration_s}")
        keys = [v.key for v in self.variations]
        twice = sorted({k for k in keys if keys.count(k) > 1})
        if twice:
            raise CampaignSpecError(f"--vary {twice[0]} is given more than once")

    @property
    def keys(self) -> list[str]:
        return [v.key for v in self.variations]

    def member_values(self, member: int) -> dict[str, float]:
        """Member ``member``'s sampled values, key by key."""
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(member,)))
        nominal = nominal_vehicle()
        values = {}
        for v in self.variations:
            q = QUANTITIES[v.key]
            values[v.key] = v.distribution.sample(rng, q.read(getattr(nominal, _SOURCE[q.part])))
        return values

    def vehicle(self, values: dict[str, float]) -> Vehicle:
        """The vehicle of a member's values; raises :class:`MemberInvalid` if there is none."""
        return vehicle_with(values, self.vary_controller)


_SOURCE = {"airframe": "plant", "disturbances": "disturbances"}


def nominal_vehicle() -> Vehicle:
    """The paper scenario's vehicle: the paper airframe in the disturbances (76)."""
    return Vehicle(airframe_mod.paper(), airframe_mod.paper(), Disturbances())


def vehicle_with(values: dict[str, float], vary_controller: bool) -> Vehicle:
    """The nominal vehicle with ``values`` applied to its plant (and, with
    ``vary_controller``, to its controller's model too)."""
    nominal = nominal_vehicle()
    plant: Any = nominal.plant
    disturbances: Any = nominal.disturbances
    try:
        for key, value in values.items():
            q = QUANTITIES[key]
            if not math.isfinite(value):
                raise MemberInvalid(f"{key} = {value}")
            if q.part == "airframe":
                plant = q.write(plant, value)
            else:
                disturbances = q.write(disturbances, value)
    except AirframeError as exc:
        raise MemberInvalid(str(exc).removeprefix("paper.toml: ")) from None
    assert isinstance(plant, Airframe) and isinstance(disturbances, Disturbances)
    return Vehicle(plant, plant if vary_controller else nominal.controller, disturbances)


def parse_variations(texts: Sequence[str]) -> tuple[Variation, ...]:
    return tuple(Variation.parse(t) for t in texts)
