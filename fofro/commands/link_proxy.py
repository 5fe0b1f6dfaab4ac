"""``fofro link-proxy``: relay a UDP link through loss, duplication, reordering and delay."""

from __future__ import annotations

import argparse
import math
import signal
import sys

from fofro_core.cliutil import EXIT_OK, CliError, host_port


def percent(text: str) -> float:
    """argparse type: a percentage in [0, 100], returned as a probability."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and 0.0 <= value <= 100.0):
        raise argparse.ArgumentTypeError(f"must be a percentage in [0, 100], got {text}")
    return value / 100.0


def delay_ms(text: str) -> float:
    """argparse type: a delay in [0, 10000] ms, returned in seconds."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and 0.0 <= value <= 10000.0):
        raise argparse.ArgumentTypeError(f"must be in [0, 10000] ms, got {text}")
    return value / 1000.0


def cmd_link_proxy(args: argparse.Namespace) -> int:
    from fofro.link_proxy import Impairment, LinkProxy

    impairment = Impairment(args.loss, args.dup, args.reorder, args.delay_ms)
    try:
        proxy = LinkProxy(args.listen, args.to, impairment, seed=args.seed)
    except OSError as exc:
        raise CliError(f"cannot bind UDP {args.listen[0]}:{args.listen[1]}: {exc.strerror or exc}") from None
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: proxy.stop())
    host, port = proxy.address
    if not args.quiet:
        print(
            f"fofro link-proxy: {host}:{port} → {args.to[0]}:{args.to[1]}; loss {args.loss:.1%}, "
            f"dup {args.dup:.1%}, reorder {args.reorder:.1%}, delay {args.delay_ms * 1000:g} ms, "
            f"seed {args.seed}",
            file=sys.stderr,
            flush=True,
        )
    try:
        counters = proxy.run(args.duration)
    finally:
        proxy.close()
    if not args.quiet:
        print(f"fofro link-proxy: {counters.summary()}", file=sys.stderr, flush=True)
    return EXIT_OK


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "link-proxy",
        help="relay a UDP link with loss, duplication, reordering and delay (for fault tests)",
        description="Listen on --listen and relay every client's datagrams to --to (one upstream "
        "socket per client, so the target sees each client as its own peer), and the answers "
        "back, impairing both directions with a seeded random stream. Prints its counters on "
        "exit (SIGINT/SIGTERM or --duration).",
    )
    p.add_argument(
        "--listen", type=host_port, required=True, metavar="HOST:PORT", help="address clients send to"
    )
    p.add_argument(
        "--to", type=host_port, required=True, metavar="HOST:PORT", help="where datagrams are relayed"
    )
    p.add_argument(
        "--loss", type=percent, default=0.0, metavar="PCT", help="drop this %% of datagrams (default 0)"
    )
    p.add_argument("--dup", type=percent, default=0.0, metavar="PCT", help="send this %% twice (default 0)")
    p.add_argument(
        "--reorder",
        type=percent,
        default=0.0,
        metavar="PCT",
        help="hold this %% back behind the next (default 0)",
    )
    p.add_argument(
        "--delay-ms", type=delay_ms, default=0.0, metavar="MS", help="fixed one-way delay (default 0)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the impairment's random stream (default 0)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S wall seconds")
    p.add_argument("--quiet", action="store_true", help="no start line and no exit counters on stderr")
    p.set_defaults(func=cmd_link_proxy)
