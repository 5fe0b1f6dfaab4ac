"""The vehicle's parameters: every gain, prefilter setting, timeout and limit.

Each parameter has a type, a range, a unit and a description. All are sent as
MAV_PARAM_TYPE_REAL32 (the only encoding whose meaning every ground station agrees on);
integer-valued ones must be set to a whole number. Names are at most 16 characters, as
PARAM_VALUE allows, and follow PX4's style (COM_*, MIS_*, MPC_*) where PX4 has the concept.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from fofro_fc.control import GainError, StsmcGains, paper_attitude_gains, paper_position_gains


class ParameterError(ValueError):
    """A parameter name or value that is refused; the message names both."""


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    minimum: float
    maximum: float
    unit: str
    description: str
    integer: bool = False
    choices: tuple[float, ...] = ()  # the only values allowed, when given

    def check(self, value: float) -> float:
        """The value as stored, or ParameterError naming the parameter and the value."""
        if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
            raise ParameterError(f"{self.name}: value {value!r} is not a finite number")
        if not self.minimum <= value <= self.maximum:
            raise ParameterError(
                f"{self.name}: {value:g} is out of range [{self.minimum:g}, {self.maximum:g}] {self.unit}"
            )
        if self.integer and value != int(value):
            raise ParameterError(f"{self.name}: {value:g} must be a whole number")
        if self.choices and value not in self.choices:
            allowed = ", ".join(f"{c:g}" for c in self.choices)
            raise ParameterError(f"{self.name}: {value:g} is not one of {allowed} ({self.description})")
        return float(value)


def _gain_specs() -> list[ParamSpec]:
    att, pos = paper_attitude_gains(), paper_position_gains()
    specs = [ParamSpec("ATT_C", att.sliding[0], 1e-3, 1e3, "1/s", "attitude sliding gain c of (45)")]
    for prefix, gains, eq in (("ATT", att, "(48)"), ("POS", pos, "(59)")):
        for i, axis in enumerate("XYZ"):
            specs.append(
                ParamSpec(
                    f"{prefix}_K1_{axis}",
                    gains.k1[i],
                    0.0,
                    1e4,
                    "-",
                    f"super-twisting gain k1 {eq}, {axis} axis",
                )
            )
            specs.append(
                ParamSpec(
                    f"{prefix}_K2_{axis}",
                    gains.k2[i],
                    0.0,
                    1e5,
                    "-",
                    f"super-twisting gain k2 {eq}, {axis} axis",
                )
            )
    for i, axis in enumerate("XYZ"):
        specs.append(
            ParamSpec(
                f"POS_C_{axis}",
                pos.sliding[i],
                1e-3,
                1e3,
                "1/s",
                f"position sliding gain diag(C) of (56), {axis} axis (ENU)",
            )
        )
    return specs


SPECS: tuple[ParamSpec, ...] = (
    *_gain_specs(),
    ParamSpec("REF_ORDER", 3, 3, 8, "-", "prefilter order p of (71)", integer=True),
    ParamSpec("REF_POS_FC_HZ", 1.0, 0.01, 50.0, "Hz", "position prefilter cut-off f_c of (71)"),
    ParamSpec("REF_ATT_FC_HZ", 1.0, 0.01, 50.0, "Hz", "attitude prefilter cut-off (SO(3) form of (71))"),
    ParamSpec("COM_OF_LOSS_T", 0.5, 0.05, 60.0, "s", "offboard stream loss → HOLD"),
    ParamSpec("COM_DL_LOSS_T", 10.0, 0.0, 300.0, "s", "GCS heartbeat loss → HOLD; 0 disables"),
    ParamSpec("COM_SIM_LOSS_T", 0.5, 0.05, 60.0, "s", "simulator link loss (wall time) → outputs zero"),
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, 0.2, 1000.0, "m", "TAKEOFF climbs this far above the start"),
    ParamSpec("MPC_LAND_SPEED", 0.7, 0.05, 5.0, "m/s", "LAND descent speed"),
    ParamSpec(
        "TGT_MAX_DIST", 10000.0, 1.0, 1e6, "m", "targets farther than this from the origin are refused"
    ),
    ParamSpec("TGT_MAX_VEL", 50.0, 0.1, 500.0, "m/s", "velocity targets above this are refused"),
    ParamSpec("TGT_MAX_ACC", 50.0, 0.1, 500.0, "m/s^2", "acceleration targets above this are refused"),
    ParamSpec("TGT_MAX_RATE", 20.0, 0.1, 100.0, "rad/s", "body-rate targets above this are refused"),
    ParamSpec(
        "MPC_XY_CRUISE", 5.0, 0.1, 50.0, "m/s", "horizontal mission speed (DO_CHANGE_SPEED changes it)"
    ),
    ParamSpec("MPC_Z_V_AUTO_UP", 3.0, 0.1, 20.0, "m/s", "climb speed in missions, TAKEOFF legs and RTL"),
    ParamSpec("MPC_Z_V_AUTO_DN", 1.5, 0.1, 20.0, "m/s", "descent speed in missions and RTL (not landing)"),
    ParamSpec("NAV_ACC_RAD", 1.0, 0.05, 200.0, "m", "acceptance radius of items that do not give one"),
    ParamSpec("MIS_YAW_ERR", 12.0, 0.5, 90.0, "deg", "CONDITION_YAW is done within this of its heading"),
    ParamSpec("RTL_RETURN_ALT", 10.0, 0.0, 1000.0, "m", "RTL climbs to this height above home first"),
    ParamSpec(
        "GF_ACTION",
        2,
        0,
        5,
        "-",
        "geofence breach action: 0 none, 1 warning, 2 hold, 3 return, 5 land",
        integer=True,
        choices=(0.0, 1.0, 2.0, 3.0, 5.0),
    ),
    ParamSpec(
        "FD_HOVER_MARGIN",
        0.05,
        0.0,
        0.5,
        "-",
        "after a rotor failure, re-orient to the nearest attitude that hovers with this share of "
        "each remaining rotor's speed² range free at both ends",
    ),
)

_BY_NAME = {spec.name: spec for spec in SPECS}
assert all(len(name) <= 16 for name in _BY_NAME), "PARAM_VALUE names are at most 16 characters"


class Parameters:
    """The live parameter table. Listeners hear every accepted change."""

    def __init__(self) -> None:
        self._values = {spec.name: float(spec.default) for spec in SPECS}
        self._listeners: list[Callable[[str, float], None]] = []

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def index(self, name: str) -> int:
        return list(self._values).index(name)

    def name_at(self, index: int) -> str:
        names = list(self._values)
        if not 0 <= index < len(names):
            raise ParameterError(f"parameter index {index} out of range [0, {len(names) - 1}]")
        return names[index]

    def spec(self, name: str) -> ParamSpec:
        try:
            return _BY_NAME[name]
        except KeyError:
            raise ParameterError(f"unknown parameter {name!r}") from None

    def on_change(self, listener: Callable[[str, float], None]) -> None:
        self._listeners.append(listener)

    def set(self, name: str, value: float, validate: Callable[[str, float], None] | None = None) -> float:
        """Set one parameter; refused values leave the table unchanged.

        ``validate`` may veto a value that is in range but inconsistent with others
        (for example a gain set the controller refuses) by raising ParameterError.
        """
        stored = self.spec(name).check(value)
        if validate is not None:
            validate(name, stored)
        self._values[name] = stored
        for listener in self._listeners:
            listener(name, stored)
        return stored

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)

    def parse_value(self, name: str, text: str) -> float:
        """``text`` as a value of parameter ``name``, checked; ParameterError names both."""
        spec = self.spec(name)
        try:
            value = float(text)
        except ValueError:
            raise ParameterError(f"{name}: value {text!r} is not a number") from None
        return spec.check(value)

    def load_file(self, path: str | Path) -> list[str]:
        """Load ``NAME VALUE`` lines (MAVProxy's format) or QGroundControl's tab-separated
        ``sysid compid NAME VALUE type`` lines; ``#`` starts a comment. All or nothing:
        any bad line raises ParameterError naming the file, line and parameter."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ParameterError(f"{path}: cannot read parameter file: {exc.strerror}") from None
        except UnicodeDecodeError as exc:
            raise ParameterError(
                f"{path}: not a text parameter file (byte {exc.start} is not UTF-8)"
            ) from None
        updates: list[tuple[str, float]] = []
        for number, raw in enumerate(text.splitlines(), start=1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            fields = line.split("\t") if line.count("\t") >= 4 else line.split()
            if len(fields) >= 5:
                name, value_text = fields[2].strip(), fields[3].strip()
            elif len(fields) == 2:
                name, value_text = fields
            else:
                raise ParameterError(f"{path}:{number}: expected 'NAME VALUE', got {raw.strip()!r}")
            try:
                updates.append((name, self.parse_value(name, value_text)))
            except ParameterError as exc:
                raise ParameterError(f"{path}:{number}: {exc}") from None
        for name, value in updates:
            self.set(name, value)
        return [name for name, _ in updates]


def stsmc_gains(params: Mapping[str, float] | Parameters, loop: str) -> StsmcGains:
    """The gains of one loop, ``"ATT"`` or ``"POS"``, from the parameters; GainError if the
    controller would refuse them. The attitude sliding gain c is one scalar (45), the position
    one diag(C) (56)."""
    if loop == "ATT":
        c = params["ATT_C"]
        sliding = (c, c, c)
    else:
        sliding = (params["POS_C_X"], params["POS_C_Y"], params["POS_C_Z"])
    k1 = (params[f"{loop}_K1_X"], params[f"{loop}_K1_Y"], params[f"{loop}_K1_Z"])
    k2 = (params[f"{loop}_K2_X"], params[f"{loop}_K2_Y"], params[f"{loop}_K2_Z"])
    return StsmcGains(sliding, k1, k2, loop.lower())


def check_gain_change(params: Parameters, name: str, value: float) -> None:
    """For :meth:`Parameters.set`: veto a gain value the controller would refuse, by
    ParameterError naming it."""
    if name.startswith(("ATT_", "POS_")):
        trial = params.as_dict() | {name: value}
        try:
            for loop in ("ATT", "POS"):
                stsmc_gains(trial, loop)
        except GainError as exc:
            raise ParameterError(str(exc)) from None
