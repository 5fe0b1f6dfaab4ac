"""``fofro``: the one command-line entry point.

Each package contributes its subcommands through ``register(subparsers)`` in the modules of
:data:`COMMAND_MODULES`. Exit codes are those of :mod:`fofro_core.cliutil`.

Usage errors name the command whose arguments were wrong (see :class:`CommandParser`).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Iterable, Sequence
from typing import Any

from fofro_core import __version__
from fofro_core.cliutil import EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, CliError

COMMAND_MODULES = tuple(
    f"fofro.commands.{name}"
    for name in ("paper", "campaign", "bench", "sim", "fc", "sitl", "gcs", "log", "link_proxy")
)


class CommandParser(argparse.ArgumentParser):
    """The parser of ``fofro`` and of every subcommand (nested subcommands inherit the class).

    Plain argparse hands a subcommand's unrecognized arguments up to the top-level parser,
    whose message then names ``fofro`` (``fofro sim --nope`` → "fofro: error: unrecognized
    arguments"), and it reports ``fofro --nope`` as a missing subcommand. Here:

    - the subcommand that saw an unrecognized argument reports it under its own prog and
      usage ("fofro sim: error: unrecognized arguments: --nope"); the innermost parser runs
      first, so ``fofro gcs param get --nope`` is reported by ``fofro gcs param get``;
    - an option given before the subcommand that the command itself does not know is called
      an unknown option, with the hint that a subcommand's options go after its name
      (``fofro --speed max sitl``, ``fofro gcs --connect ADDR status``).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        # Set before argparse's __init__, which adds -h/--help through add_argument.
        self._takes_no_value: dict[str, bool] = {}  # option string → is a flag
        self._option_labels: list[str] = []  # "-h/--help", "--version"
        self._subcommands: Any = None  # the add_subparsers action (typeshed: a private class)
        self._subcommand_metavar = "<subcommand>"
        super().__init__(*args, **kwargs)

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action:
        # Options inherited through parents=[...] bypass this; only leaf parsers use parents,
        # and the pre-scan runs only on parsers with subcommands.
        action = super().add_argument(*args, **kwargs)
        self._takes_no_value.update({option: action.nargs == 0 for option in action.option_strings})
        if action.option_strings:
            self._option_labels.append("/".join(action.option_strings))
        return action

    def add_subparsers(self, **kwargs: Any) -> Any:
        self._subcommand_metavar = str(kwargs.get("metavar") or self._subcommand_metavar)
        self._subcommands = super().add_subparsers(**kwargs)
        return self._subcommands

    def parse_known_args(  # type: ignore[override]  # typeshed overloads it on the namespace type
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        arg_list = list(sys.argv[1:] if args is None else args)
        if self._subcommands is not None:
            unknown = self._unknown_leading_options(arg_list)
            if unknown:
                # An unknown option's value looks like a subcommand name: take a real one.
                subcommand = next((a for a in arg_list if a in self._subcommands.choices), None)
                own = " and ".join(self._option_labels)
                where = (
                    f"'{self.prog} {subcommand}'" if subcommand else f"{self.prog} {self._subcommand_metavar}"
                )
                plural = "s" if len(unknown) > 1 else ""
                self.error(
                    f"unknown option{plural} {' '.join(unknown)} ({self.prog} itself takes only {own}; "
                    f"the options of {where} go after its name)"
                )
        parsed, extras = super().parse_known_args(arg_list, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return parsed, extras

    def _unknown_leading_options(self, args: Iterable[str]) -> list[str]:
        """The option-like arguments before the subcommand that this parser lacks."""
        known = self._takes_no_value
        unknown = []
        tokens = iter(args)
        for token in tokens:
            if token == "--" or token == "-" or not token.startswith("-"):
                break  # the subcommand's name, or the end of the options
            name = token.split("=", 1)[0]
            # argparse accepts unique prefixes of long options (allow_abbrev).
            matches = [o for o in known if o == name] or [
                o for o in known if name.startswith("--") and o.startswith(name)
            ]
            if len(matches) != 1:
                unknown.append(token)
            elif not known[matches[0]] and "=" not in token:
                next(tokens, None)  # the option's value
        return unknown


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(
        prog="fofro",
        description="FOFRO flight-stack emulator: paper reproduction, simulator, flight "
        "controller, ground station and log tools.",
    )
    parser.add_argument("--version", action="version", version=f"fofro {__version__}")
    sub = parser.add_subparsers(
        dest="command", metavar="<subcommand>", required=True, parser_class=CommandParser
    )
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
