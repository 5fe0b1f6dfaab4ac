"""Shared pieces of the ``fofro`` command line: errors, argument types, exit codes, progress.

Every package adds its subcommands through a ``register(subparsers)`` function listed in
``fofro_fc.cli.COMMAND_MODULES``; a subcommand handler takes the parsed namespace and returns
an exit code.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable

EXIT_OK = 0
EXIT_FAILED = 1  # the job ran but failed (a check, a part, a comparison)
EXIT_USAGE = 2  # bad usage or bad input, as argparse does
EXIT_INTERRUPTED = 130


class CliError(Exception):
    """A user error: printed as one line on stderr with exit code 2, never a traceback."""


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (value > 0.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer ≥ 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be ≥ 1, got {text}")
    return value


def progress_printer(
    total: float, unit: str = "s", enabled: bool | None = None
) -> Callable[[float], None] | None:
    """A callback printing ``done / total`` on stderr, or None when stderr is not a terminal."""
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        return None

    def report(done: float) -> None:
        print(f"\r  {done:7.1f} / {total:.1f} {unit}", end="", file=sys.stderr, flush=True)

    return report
