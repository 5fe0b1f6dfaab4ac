"""The ``--foxglove [PORT]`` option of ``fofro fc``, ``fofro sitl`` and ``fofro log play``:
a live Foxglove WebSocket view on loopback (:mod:`logs.foxglove_live`, docs/foxglove.md)."""

from __future__ import annotations

import argparse
import socket

from fofro_core.cliutil import CliError, port_type
from fofro_core.constants import FOXGLOVE_PORT
from fofro_core.constants import LOCALHOST as FOXGLOVE_HOST


def check_foxglove_port(port: int) -> None:
    """CliError naming the port unless it can be served on loopback now: the server starts in
    the logger process, whose failure the FC would only see later."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((FOXGLOVE_HOST, port))
        except OSError as exc:
            where = f"{FOXGLOVE_HOST}:{port}"
            raise CliError(f"--foxglove {port}: cannot serve on {where}: {exc.strerror}") from None


def add_foxglove_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--foxglove",
        nargs="?",
        type=port_type(1),  # 0 would be a port the user is not told
        const=FOXGLOVE_PORT,
        metavar="PORT",
        help=f"serve a live Foxglove WebSocket view on {FOXGLOVE_HOST}:PORT "
        f"(default port {FOXGLOVE_PORT}; see docs/foxglove.md)",
    )


def foxglove_banner(port: int) -> str:
    return (
        f"live Foxglove view on ws://{FOXGLOVE_HOST}:{port} (Foxglove: Open connection → "
        "Foxglove WebSocket; layout docs/foxglove-layout.json)"
    )
