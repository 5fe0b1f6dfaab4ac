"""``fofro fc``: run the onboard flight controller against ``fofro sim``."""

from __future__ import annotations

import argparse
import signal
import sys

from fofro_fc.cliutil import EXIT_OK, CliError


def _address(text: str) -> tuple[str, int]:
    from fofro_fc.udp_link import parse_address

    try:
        return parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _origin(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"origin {text!r} is not LAT,LON,ALT") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and -1000.0 <= alt <= 10000.0):
        raise argparse.ArgumentTypeError(f"origin {text!r} is out of range (lat ±90, lon ±180 deg)")
    return lat, lon, alt


def cmd_fc(args: argparse.Namespace) -> int:
    from fofro_fc import airframe as airframe_mod
    from fofro_fc.onboard import Onboard, OnboardConfig
    from fofro_fc.params import ParamError, Parameters

    try:
        airframe = airframe_mod.load(args.airframe) if args.airframe else airframe_mod.paper()
    except airframe_mod.AirframeError as exc:
        raise CliError(str(exc)) from None
    params = Parameters()
    if args.params:
        try:
            params.load_file(args.params)
        except ParamError as exc:
            raise CliError(str(exc)) from None
    config = OnboardConfig(
        sim_address=args.sim,
        gcs_bind=args.gcs_bind,
        gcs_outputs=tuple(args.gcs_out) if args.gcs_out else OnboardConfig.gcs_outputs,
        origin=args.origin,
    )
    logger = None
    if args.log_dir:
        from logs.recorder import LoggerProcess, log_path

        logger = LoggerProcess(log_path(args.log_dir))
    try:
        fc = Onboard(airframe, params, config, recorder=logger.recorder if logger else None)
    except OSError as exc:
        if logger is not None:
            logger.close()
        raise CliError(
            f"cannot open UDP port {args.gcs_bind[0]}:{args.gcs_bind[1]}: {exc.strerror}"
        ) from None
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    if not args.quiet:
        host, port = fc.gcs.address
        outs = ", ".join(f"{h}:{p}" for h, p in config.gcs_outputs)
        print(
            f"fofro fc: GCS link {host}:{port} → {outs}; simulator {args.sim[0]}:{args.sim[1]}",
            file=sys.stderr,
            flush=True,
        )
    fc.check_gain_conditions()
    try:
        fc.run(lambda: bool(stop))
    finally:
        fc.close()
        if logger is not None:
            code = logger.close()
            if not args.quiet:
                print(
                    f"fofro fc: log {logger.path}" + ("" if code == 0 else f" (logger exited {code})"),
                    file=sys.stderr,
                )
    if not args.quiet:
        c = fc.counters
        print(
            f"fofro fc: stopped after {fc.steps} control steps, {fc.now_s:.3f} s vehicle time; "
            f"refused {c['refused']}, ignored {c['ignored']}, malformed "
            f"{fc.gcs.counters.malformed + fc.sim.counters.malformed}",
            file=sys.stderr,
        )
    return EXIT_OK


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fc",
        help="run the onboard flight controller (STSMC + allocation) over UDP MAVLink",
        description="The FOFRO flight controller: one control step per simulator state, "
        "GCS link on --gcs-bind, telemetry to every --gcs-out and to every peer that "
        "talks to it. Stops cleanly on SIGINT/SIGTERM.",
    )
    p.add_argument(
        "--sim",
        type=_address,
        default=("127.0.0.1", 4560),
        help="simulator address HOST:PORT (default: 127.0.0.1:4560)",
    )
    p.add_argument(
        "--gcs-bind",
        type=_address,
        default=("127.0.0.1", 14580),
        help="local GCS-link address (default: 127.0.0.1:14580)",
    )
    p.add_argument(
        "--gcs-out",
        type=_address,
        action="append",
        metavar="HOST:PORT",
        help="ground-station address to send to; repeatable (default: 127.0.0.1:14550 and 127.0.0.1:14540)",
    )
    p.add_argument("--airframe", help="airframe TOML file (default: the paper's)")
    p.add_argument("--params", help="parameter file to load at start (NAME VALUE lines, or QGC format)")
    p.add_argument(
        "--origin",
        type=_origin,
        default=(47.397742, 8.545594, 488.0),
        help="geodetic origin LAT,LON,ALT of the local frame (default: %(default)s)",
    )
    p.add_argument("--log-dir", help="write this run's MCAP flight log into this directory")
    p.add_argument("--quiet", action="store_true", help="no start/stop lines on stderr")
    p.set_defaults(func=cmd_fc)
