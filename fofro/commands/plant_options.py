"""The plant's fault, air and sensing options (issue 10), shared by ``fofro sim``, which flies
them, and ``fofro sitl``, which checks them and hands them to its sim.

Each option is parsed by the model that uses it (:class:`~sim_bridge.motors.RotorFailure`,
:mod:`sim_bridge.mismatch`, :class:`~sim_bridge.sensing.StateNoise`...), so a bad value gets the
same one-line error, exit 2, from either command.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from fofro_core.cliutil import parser_type
from fofro_core.quaternion import Vec3
from sim_bridge import mismatch
from sim_bridge.motors import RotorFailure
from sim_bridge.sensing import StateNoise
from sim_bridge.wind import SEVERITIES


def triple(text: str) -> Vec3:
    """argparse type: three comma-separated finite numbers."""
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three comma-separated numbers, got {text!r}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not three numbers: {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"values must be finite, got {text!r}")
    return (values[0], values[1], values[2])


def delay_ms(text: str) -> int:
    """argparse type: a whole number of milliseconds ≥ 0 (the plant steps at 1 ms)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value >= 0.0 and value == int(value)):
        raise argparse.ArgumentTypeError(
            f"must be a whole number of ms ≥ 0 (the plant steps at 1 ms), got {text}"
        )
    return int(value)


def seed(text: str) -> int:
    """argparse type: an integer."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


@dataclass(frozen=True)
class PlantOption:
    flag: str
    parse: Callable[[str], Any]
    options: dict[str, Any]


_MISMATCH_HELP = (
    "fly a plant airframe with these parameters changed from --airframe's, e.g. "
    f"mass=+10%%,Jxx=-20%%,CT=-5%%; keys: {', '.join(mismatch.KEYS)}"
)
PLANT_OPTIONS = (
    PlantOption(
        "--fail-rotor",
        parser_type(RotorFailure.parse),
        {
            "action": "append",
            "default": [],
            "metavar": "K@T",
            "help": "rotor K (1-12) stops at vehicle time T s, its speed decaying through the motor "
            "lag (repeatable)",
        },
    ),
    PlantOption("--wind", triple, {"metavar": "N,E,D", "help": "mean wind, m/s, NED (where it blows to)"}),
    PlantOption(
        "--turbulence",
        str,
        {"choices": SEVERITIES, "help": "Dryden turbulence (MIL-F-8785C low altitude) on the mean wind"},
    ),
    PlantOption("--seed", seed, {"default": 0, "help": "seed of turbulence and state noise (default: 0)"}),
    PlantOption("--mismatch", parser_type(mismatch.parse), {"metavar": "KEY=±P%,…", "help": _MISMATCH_HELP}),
    PlantOption(
        "--state-noise",
        parser_type(StateNoise.parse),
        {"metavar": "pos=M,att=DEG", "help": "noise on the reported position (m) and attitude (deg), 1σ"},
    ),
    PlantOption(
        "--state-delay-ms",
        delay_ms,
        {"default": 0, "metavar": "D", "help": "report the state of D ms ago (whole ms; default: 0)"},
    ),
)


def add_plant_options(parser: argparse.ArgumentParser, *, as_text: bool = False) -> None:
    """The :data:`PLANT_OPTIONS` on ``parser``. With ``as_text`` each value is checked by its
    parser but kept as given, for :func:`sim_arguments`."""
    for option in PLANT_OPTIONS:
        kwargs = dict(option.options)
        if "choices" not in kwargs:
            kwargs["type"] = _checked_text(option.parse) if as_text else option.parse
        if as_text and "default" in kwargs and kwargs.get("action") != "append":
            kwargs["default"] = None  # only what was given is handed on
        parser.add_argument(option.flag, **kwargs)


def sim_arguments(args: argparse.Namespace) -> list[str]:
    """The ``fofro sim`` arguments for the plant options given (parsed with ``as_text``)."""
    out: list[str] = []
    for option in PLANT_OPTIONS:
        value = getattr(args, option.flag[2:].replace("-", "_"))
        for text in value if isinstance(value, list) else [value]:
            if text is not None:
                out.append(f"{option.flag}={text}")  # one word: a value may start with '-'

    return out


def _checked_text(parse: Callable[[str], Any]) -> Callable[[str], str]:
    def check(text: str) -> str:
        parse(text)
        return text

    return check
