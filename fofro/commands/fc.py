"""``fofro fc``: run the onboard flight controller against ``fofro sim``."""

from __future__ import annotations

import argparse
import signal
import sys
from typing import TYPE_CHECKING

from fofro.foxglove_option import add_foxglove_option, check_foxglove_port, foxglove_banner
from fofro_core.cliutil import EXIT_FAILED, EXIT_OK, CliError, host_port, output_directory, positive_float
from fofro_core.constants import DEFAULT_ORIGIN, FC_GCS_BIND_PORT, GCS_OUTPUTS, LOCALHOST, SIM_PORT
from fofro_core.signing import SigningKeyError, read_key_file
from fofro_core.udp_link import format_host_port

if TYPE_CHECKING:
    from fofro_fc.sign_control import SignControl


def _origin(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"origin {text!r} is not LAT,LON,ALT") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and -1000.0 <= alt <= 10000.0):
        raise argparse.ArgumentTypeError(f"origin {text!r} is out of range (lat ±90, lon ±180 deg)")
    return lat, lon, alt


def cmd_fc(args: argparse.Namespace) -> int:
    from fofro_core import airframe as airframe_mod
    from fofro_fc.onboard import Onboard, OnboardConfig
    from fofro_fc.params import ParameterError, Parameters
    from fofro_fc.recording import LOG_PROFILES

    try:
        airframe = airframe_mod.load(args.airframe) if args.airframe else airframe_mod.paper()
    except airframe_mod.AirframeError as exc:
        raise CliError(str(exc)) from None
    params = Parameters()
    if args.params:
        try:
            params.load_file(args.params)
        except ParameterError as exc:
            raise CliError(str(exc)) from None
    try:
        signing_key = read_key_file(args.signing_key) if args.signing_key else None
    except SigningKeyError as exc:
        raise CliError(str(exc)) from None
    config = OnboardConfig(
        sim_address=args.sim,
        sim_bind=args.sim_bind,
        gcs_bind=args.gcs_bind,
        gcs_outputs=tuple(args.gcs_out) if args.gcs_out else OnboardConfig.gcs_outputs,
        origin=args.origin,
        step_record_every=LOG_PROFILES[args.log_profile].step_record_every,
        signing_key=signing_key,
        signing_state=args.signing_state or (f"{args.signing_key}.state" if args.signing_key else None),
    )
    logger = None
    if args.foxglove is not None:
        check_foxglove_port(args.foxglove)
    if args.log_dir or args.foxglove is not None:
        from logs.recorder import LoggerProcess, log_path

        path = log_path(output_directory(args.log_dir)) if args.log_dir else None
        logger = LoggerProcess(path, args.foxglove, args.log_profile, args.log_max_mb)
    try:
        fc = Onboard(airframe, params, config, recorder=logger.recorder if logger else None)
    except SigningKeyError as exc:  # the signing-state file
        if logger is not None:
            logger.close()
        raise CliError(str(exc)) from None
    except OSError as exc:
        if logger is not None:
            logger.close()
        raise CliError(
            f"cannot open the UDP links (GCS {format_host_port(args.gcs_bind)}, simulator "
            f"{format_host_port(args.sim_bind)} → {format_host_port(args.sim)}): {exc.strerror or exc}"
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
        if args.foxglove is not None:
            print(f"fofro fc: {foxglove_banner(args.foxglove)}", file=sys.stderr, flush=True)
        print(f"fofro fc: {_signing_summary(fc.signing)}", file=sys.stderr, flush=True)
    fc.check_gain_conditions()
    status = EXIT_OK
    try:
        fc.run(lambda: bool(stop))
    finally:
        unsaved = fc.close()
        if unsaved is not None:
            print(f"fofro fc: signing state not saved: {unsaved}", file=sys.stderr)
        if logger is not None:
            logger.close()
            outcome = logger.outcome()
            if outcome is not None:
                # A flight without its log is a failed run, whatever else went well; said
                # even with --quiet, so that fofro sitl can tell which part failed.
                status = EXIT_FAILED
                print(f"fofro fc: {outcome}", file=sys.stderr)
            elif not args.quiet:
                print(
                    f"fofro fc: {f'log {logger.path}' if logger.path else 'live view stopped'}",
                    file=sys.stderr,
                )
    if not args.quiet:
        c = fc.counters
        print(
            f"fofro fc: stopped after {fc.steps} control steps, {fc.now_s:.3f} s vehicle time; "
            f"refused {c['refused']}, ignored {c['ignored']}, malformed "
            f"{fc.gcs.counters.malformed + fc.sim.counters.malformed}; simulator states: "
            f"repeated {c['repeated_states']}, late {c['late_states']}, refused "
            f"{c['refused_states']} (time jumps {c['time_jumps']}), new sessions {c['sim_sessions']}",
            file=sys.stderr,
        )
    return status


def _signing_summary(signing: SignControl) -> str:
    kept = f"kept in {signing.store_path}" if signing.store_path else "not kept across restarts"
    if not signing.enabled:
        return f"MAVLink signing off until a SETUP_SIGNING sets a key ({kept})"
    replaced = "; it replaces the key the state file held" if signing.replaced_stored_key else ""
    return f"MAVLink signing on, key from the {signing.source} ({kept}){replaced}"


def add_log_options(p: argparse.ArgumentParser) -> None:
    """``--log-profile`` and ``--log-max-mb`` (``fofro fc``, and ``fofro sitl`` passes them on)."""
    from fofro_fc.recording import DEFAULT_LOG_PROFILE, LOG_PROFILES

    p.add_argument(
        "--log-profile",
        choices=sorted(LOG_PROFILES),
        default=DEFAULT_LOG_PROFILE,
        help="lean (default): every input and frame out, control-step records at 50 Hz, columnar "
        "batches, a few MiB per vehicle-minute; full: control-step records at every step, one "
        "MCAP message per record (several times larger)",
    )
    p.add_argument(
        "--log-max-mb",
        type=positive_float,
        metavar="MIB",
        help="finish the log cleanly once it holds this many MiB; the flight goes on unlogged",
    )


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
        type=host_port,
        default=(LOCALHOST, SIM_PORT),
        help=f"simulator address HOST:PORT (default: {LOCALHOST}:{SIM_PORT})",
    )
    p.add_argument(
        "--sim-bind",
        type=host_port,
        default=(LOCALHOST, 0),
        help=f"local address of the simulator link; port 0 picks a free one (default: {LOCALHOST}:0)",
    )
    p.add_argument(
        "--gcs-bind",
        type=host_port,
        default=(LOCALHOST, FC_GCS_BIND_PORT),
        help=f"local GCS-link address (default: {LOCALHOST}:{FC_GCS_BIND_PORT})",
    )
    p.add_argument(
        "--gcs-out",
        type=host_port,
        action="append",
        metavar="HOST:PORT",
        help="ground-station address to send to; repeatable (default: "
        + " and ".join(format_host_port(a) for a in GCS_OUTPUTS)
        + ")",
    )
    p.add_argument("--airframe", help="airframe TOML file (default: the paper's)")
    p.add_argument("--params", help="parameter file to load at start (NAME VALUE lines, or QGC format)")
    p.add_argument(
        "--origin",
        type=_origin,
        default=DEFAULT_ORIGIN,
        help="geodetic origin LAT,LON,ALT of the local frame (default: %(default)s)",
    )
    p.add_argument("--log-dir", help="write this run's MCAP flight log into this directory")
    add_log_options(p)
    add_foxglove_option(p)
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="turn MAVLink 2 signing on with the key in FILE (64 hex characters): the FC signs "
        "what it sends on the GCS link and takes only frames signed with the key (HEARTBEAT and "
        "RADIO_STATUS excepted); the key wins over the one in the signing-state file",
    )
    p.add_argument(
        "--signing-state",
        metavar="FILE",
        help="where the FC keeps its signing key (also one set by SETUP_SIGNING), its signing "
        "clock and the ground stations' last timestamps across restarts, mode 0600 "
        "(default: the --signing-key file's name + '.state'; without either, in memory only)",
    )
    p.add_argument("--quiet", action="store_true", help="no start/stop lines on stderr")
    p.set_defaults(func=cmd_fc)
