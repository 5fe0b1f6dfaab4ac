"""``fofro sitl``: the simulator and the flight controller as two processes, optionally a
mission, and a clean shutdown of everything it started (see :mod:`fofro.stack`).

``--airframe`` goes to both (the sim flies it, the FC controls it); the plant options of issue
10 (:mod:`fofro.commands.plant_options`: rotor failures, wind, mismatch, state noise and
delay) go to the sim, each checked here first so that a bad value is refused before anything
starts, with the same one-line error as ``fofro sim`` gives.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from fofro.commands.fc import add_log_options
from fofro.commands.link_proxy import percent
from fofro.commands.plant_options import add_plant_options, sim_arguments
from fofro.commands.sim import add_lockstep_link_options, lockstep_link_args
from fofro.foxglove_option import add_foxglove_option, check_foxglove_port, foxglove_banner
from fofro.stack import Stack, free_udp_port
from fofro_core import airframe as airframe_mod
from fofro_core.cliutil import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    CliError,
    output_directory,
    output_file,
    positive_float,
)
from fofro_core.constants import FC_GCS_BIND_PORT, GCS_OUTPUTS, SIM_PORT
from fofro_core.signing import SigningKeyError, read_key_file
from fofro_core.udp_link import format_host_port


def cmd_sitl(args: argparse.Namespace) -> int:
    speed = args.speed
    if speed != "max":
        try:
            if not float(speed) > 0:
                raise ValueError
        except ValueError:
            raise CliError(f"--speed must be 'max' or a positive factor, got {speed!r}") from None
    extra_sim, extra_fc = _plant_and_airframe_arguments(args)
    mission_port = free_udp_port() if args.mission else None
    outputs = list(args.gcs_out or [format_host_port(a) for a in GCS_OUTPUTS])
    if mission_port is not None:
        outputs.append(f"127.0.0.1:{mission_port}")
    log_dir = None if args.no_log else args.log_dir
    # Checked here: the FC would fail on them only after the mission started waiting for it.
    if log_dir is not None:
        output_directory(log_dir)
    if args.out:
        output_file(args.out)
    if args.foxglove is not None:
        check_foxglove_port(args.foxglove)
    signing_key = None
    if args.signing_key:
        try:
            signing_key = read_key_file(args.signing_key)
        except SigningKeyError as exc:
            raise CliError(str(exc)) from None
    stack = Stack(
        speed=speed,
        scenario="paper" if args.mission == "paper" else args.scenario,
        sim_port=args.sim_port,
        gcs_bind_port=args.gcs_bind_port,
        gcs_outputs=outputs,
        log_dir=log_dir,
        quiet=not args.verbose,
        extra_sim_args=(*extra_sim, *lockstep_link_args(args)),
        extra_fc_args=(
            *extra_fc,
            *(() if args.foxglove is None else ("--foxglove", str(args.foxglove))),
            *(_log_args(args) if log_dir is not None else ()),
            *(() if signing_key is None else ("--signing-key", args.signing_key)),
        ),
        link_impairment=None
        if args.link_loss is None
        else ("--loss", f"{args.link_loss * 100.0:g}", "--seed", str(args.link_seed)),
    )
    interrupted = []
    signal.signal(signal.SIGTERM, lambda *_: interrupted.append(True))
    print(
        f"fofro sitl: sim on 127.0.0.1:{stack.sim_port}, FC GCS link 127.0.0.1:{stack.gcs_bind_port}, "
        f"telemetry to {', '.join(outputs)}; speed {speed}"
        + (
            ""
            if stack.proxy_port is None
            else f"; simulator link through a link-proxy dropping {args.link_loss:.1%} each way"
        ),
        file=sys.stderr,
        flush=True,
    )
    if args.foxglove is not None:
        print(f"fofro sitl: {foxglove_banner(args.foxglove)}", file=sys.stderr, flush=True)
    stack.start()
    status = EXIT_OK
    try:
        if mission_port is not None:
            status = _run_mission(args, mission_port, signing_key)
        else:
            print("fofro sitl: running; Ctrl-C stops it", file=sys.stderr, flush=True)
            while not interrupted and not stack.failed():
                time.sleep(0.2)
    except KeyboardInterrupt:
        status = EXIT_INTERRUPTED
    finally:
        problems = stack.failed()
        codes = stack.stop()
    if log_dir is not None:
        logs = sorted(Path(log_dir).glob("fofro-*.mcap"))
        if logs:
            print(f"fofro sitl: flight log {logs[-1]}", file=sys.stderr)
    # A part that exited by itself during the run, or with an error when stopped (the FC
    # exits 1 when its logger died); each part has printed its own reason above.
    bad = problems or [f"{n} exited with {c}" for n, c in codes.items() if c not in (0, -signal.SIGTERM)]
    if bad:
        print(f"fofro sitl: part failed: {'; '.join(bad)}", file=sys.stderr)
        return EXIT_FAILED
    return status if not interrupted else EXIT_INTERRUPTED


def _plant_and_airframe_arguments(args: argparse.Namespace) -> tuple[list[str], list[str]]:
    """(sim, FC) arguments for ``--airframe`` and the plant options; CliError (exit 2) for an
    airframe or mismatch the sim would refuse."""
    from sim_bridge import mismatch

    sim_args = sim_arguments(args)
    if args.airframe is None:
        airframe = airframe_mod.paper()
        fc_args: list[str] = []
    else:
        try:
            airframe = airframe_mod.load(args.airframe)
        except airframe_mod.AirframeError as exc:
            raise CliError(str(exc)) from None
        sim_args += ["--airframe", args.airframe]
        fc_args = ["--airframe", args.airframe]
    if args.mismatch is not None:
        try:
            mismatch.apply(airframe, mismatch.parse(args.mismatch))
        except mismatch.MismatchError as exc:
            raise CliError(str(exc)) from None
    return sim_args, fc_args


def _log_args(args: argparse.Namespace) -> tuple[str, ...]:
    """The log options for ``fofro fc``."""
    limit = () if args.log_max_mb is None else ("--log-max-mb", f"{args.log_max_mb:g}")
    return ("--log-profile", args.log_profile, *limit)


def _run_mission(args: argparse.Namespace, port: int, signing_key: bytes | None) -> int:
    from ground.client import GroundClient
    from ground.errors import GroundError
    from ground.hover_mission import fly_hover_mission
    from ground.mission import fly_paper_mission

    try:
        with GroundClient.connect(
            f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=20.0, signing_key=signing_key
        ) as client:
            summary: object
            if args.mission == "hover":
                summary = fly_hover_mission(client, altitude_m=args.altitude, duration_s=args.duration)
            else:
                summary = fly_paper_mission(client, duration_s=args.duration, rate_hz=args.rate)
    except GroundError as exc:
        print(f"fofro sitl: mission failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    text = json.dumps(summary, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return EXIT_OK


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sitl",
        help="run sim + FC as processes, optionally fly a mission, stop cleanly",
        description="Start `fofro sim` and `fofro fc`, optionally fly a mission over MAVLink, "
        "and stop both by PID on exit (SIGINT/SIGTERM). Exit code 1 if a part failed.",
    )
    p.add_argument(
        "--speed",
        default="1",
        help="real-time factor N, or 'max' for lockstep as fast as possible (default: 1)",
    )
    p.add_argument(
        "--mission",
        choices=("paper", "hover"),
        help="fly a mission, print its summary, then stop: 'paper' is Section VI, 'hover' climbs to "
        "--altitude and holds it level for --duration (ground/hover_mission.py)",
    )
    p.add_argument("--duration", type=positive_float, default=30.0, help="mission duration, vehicle seconds")
    p.add_argument(
        "--altitude", type=positive_float, default=5.0, help="hover mission: metres above the origin (5)"
    )
    p.add_argument(
        "--airframe", metavar="FILE|NAME", help="airframe of both sim and FC: a TOML file or a shipped name"
    )
    add_plant_options(p, as_text=True)
    p.add_argument("--rate", type=float, default=50.0, help="mission target rate in vehicle Hz")
    p.add_argument("--out", help="write the mission summary JSON here too")
    p.add_argument("--scenario", choices=("paper",), help="simulator scenario without a mission")
    p.add_argument("--sim-port", type=int, default=SIM_PORT, help="simulator port (default: %(default)s)")
    p.add_argument(
        "--gcs-bind-port", type=int, default=FC_GCS_BIND_PORT, help="FC GCS-link port (default: %(default)s)"
    )
    p.add_argument(
        "--gcs-out",
        action="append",
        metavar="HOST:PORT",
        help="ground-station address for the FC; repeatable (default: "
        + " and ".join(format_host_port(a) for a in GCS_OUTPUTS)
        + ")",
    )
    p.add_argument(
        "--log-dir",
        default="flight-logs",
        help="directory for the FC's MCAP flight log (default: %(default)s)",
    )
    p.add_argument("--no-log", action="store_true", help="run the FC without its onboard MCAP log")
    add_log_options(p)
    add_foxglove_option(p)
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing with the key in FILE (64 hex characters): the FC signs and "
        "checks its GCS link (state kept in FILE.state), and the mission signs too",
    )
    p.add_argument(
        "--link-loss",
        type=percent,
        metavar="PCT",
        help="put a `fofro link-proxy` between FC and sim that drops PCT %% of the datagrams "
        "in each direction (default: a direct link)",
    )
    p.add_argument("--link-seed", type=int, default=0, help="seed of the link loss (default: %(default)s)")
    add_lockstep_link_options(p, "lockstep")
    p.add_argument("--verbose", action="store_true", help="let sim and FC print their own start/stop lines")
    p.set_defaults(func=cmd_sitl)
