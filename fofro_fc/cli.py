"""``fofro``: the one command-line entry point.

Each package contributes its subcommands through ``register(subparsers)`` in the modules of
:data:`COMMAND_MODULES`. Exit codes are those of :mod:`fofro_fc.cliutil`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from fofro_fc import __version__
from fofro_fc.cliutil import EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, CliError

COMMAND_MODULES = (
    "fofro_fc.commands",
    "fofro_fc.fc_cli",
    "fofro_fc.sitl",
    "sim_bridge.cli",
    "ground.cli",
    "logs.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fofro",
        description="FOFRO flight-stack emulator: paper reproduction, simulator, flight "
        "controller, ground station and log tools.",
    )
    parser.add_argument("--version", action="version", version=f"fofro {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="<subcommand>", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except CliError as exc:
        print(f"fofro {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # stdout went away (`fofro log info FILE | head`): not an error worth a traceback.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
