"""Shared pieces of the ``fofro`` command line: errors, argument types, exit codes, progress.

Every package adds its subcommands through a ``register(subparsers)`` function listed in
``fofro.cli.COMMAND_MODULES``; a subcommand handler takes the parsed namespace and returns
an exit code.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")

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


def parser_type(parse: Callable[[str], T]) -> Callable[[str], T]:
    """An argparse type from a parser that raises ValueError naming what is wrong: the message
    becomes argparse's one-line error."""

    def convert(text: str) -> T:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def host_port(text: str) -> tuple[str, int]:
    """argparse type: ``HOST:PORT``."""
    from fofro_core.udp_link import parse_host_port

    try:
        return parse_host_port(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def port_type(lowest: int = 0) -> Callable[[str], int]:
    """argparse type: a port number in ``lowest``..65535 (0 asks the system for a free one)."""

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
        if not lowest <= value <= 65535:
            raise argparse.ArgumentTypeError(f"port must be in {lowest}..65535, got {text}")
        return value

    return convert


def _int_at_least(text: str, lowest: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < lowest:
        raise argparse.ArgumentTypeError(f"must be ≥ {lowest}, got {text}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer ≥ 1."""
    return _int_at_least(text, 1)


def non_negative_int(text: str) -> int:
    """argparse type: an integer ≥ 0 (a seed, a count that may be zero)."""
    return _int_at_least(text, 0)


def output_directory(path: str | Path) -> Path:
    """``path`` made ready as an output directory (created with its parents); CliError naming
    it when it is an existing file or cannot be created."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CliError(f"{path}: exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"{path}: cannot create the directory: {exc.strerror}") from None
    return path


def output_file(path: str | Path) -> Path:
    """``path`` checked as a file to write later, so that a long run does not fail at its end:
    CliError naming it when it is a directory or its directory does not exist."""
    path = Path(path)
    if path.is_dir():
        raise CliError(f"{path}: is a directory, not a file")
    if not path.parent.is_dir():
        raise CliError(f"{path}: no such directory: {path.parent}")
    return path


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
