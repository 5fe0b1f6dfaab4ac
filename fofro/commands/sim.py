"""``fofro sim``: the simulated plant served over UDP MAVLink 2 (issue 3, DESIGN.md).

The initial pose is given at the MAVLink boundary, in NED/FRD: ``--init-ned`` is the centre
of mass in LOCAL_NED (m) and ``--init-euler`` the roll, pitch, yaw of body FRD relative to
NED (degrees, the MAVLink ATTITUDE convention: yaw about D, then pitch, then roll). The
default attitude, yaw 90°, is the paper's initial attitude (Q = identity in ENU/FLU, nose
east); :mod:`fofro_core.frames` turns the pose into the plant's ENU/FLU state.

Real actuators and faults (issue 10): ``--fail-rotor K@T`` stops rotor K at vehicle time T;
``--wind N,E,D`` blows a mean wind (m/s, NED) and ``--turbulence`` adds Dryden gusts, both
through the drag of (76); ``--mismatch`` flies a plant airframe that differs from the FC's;
``--state-noise`` and ``--state-delay-ms`` degrade the state the sim reports. ``--seed`` seeds
the turbulence and the noise.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from fofro.commands.plant_options import add_plant_options, triple
from fofro_core import airframe as airframe_mod
from fofro_core.cliutil import EXIT_OK, CliError, port_type, positive_float
from fofro_core.constants import SIM_PORT
from fofro_core.disturbances import Disturbances
from fofro_core.frames import odometry_to_state, quat_ned_frd_from_euler_deg, quat_ned_frd_to_enu_flu
from fofro_core.state import Z, attitude
from sim_bridge import mismatch
from sim_bridge.contact import ContactModel
from sim_bridge.plant import RigidBodyPlant
from sim_bridge.resend import DUPLICATION_MODES
from sim_bridge.sensing import StateNoise, StateReport
from sim_bridge.server import SimServer, open_socket
from sim_bridge.wind import Wind

# A hull corner deeper than this at start is a user error, not a pose to be shot out of.
MAX_START_PENETRATION_M = 0.01


def _speed(text: str) -> float | None:
    """``max`` → None (lockstep as fast as possible), else a real-time factor > 0."""
    if text.strip().lower() == "max":
        return None
    try:
        return positive_float(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be 'max' or a positive number, got {text!r}") from None


def add_lockstep_link_options(p: argparse.ArgumentParser, scope: str) -> None:
    """``--resend-timeout`` and ``--duplicate`` for a command that starts ``fofro sim``
    (``scope`` says where they apply); :func:`lockstep_link_args` turns them into sim options."""
    p.add_argument(
        "--resend-timeout",
        type=resend_timeout,
        default=None,
        metavar="{auto,MS}",
        help=f"{scope}: the sim resends a state after MS wall-clock ms without an answer; 'auto' "
        "(default) follows the round trip",
    )
    p.add_argument(
        "--duplicate",
        choices=DUPLICATION_MODES,
        default="auto",
        help=f"{scope}: the sim sends each state twice: 'auto' (default) while rounds are being "
        "lost, 'on', 'off'",
    )


def lockstep_link_args(args: argparse.Namespace) -> tuple[str, ...]:
    """The ``fofro sim`` options of :func:`add_lockstep_link_options`' values."""
    timeout = "auto" if args.resend_timeout is None else f"{args.resend_timeout * 1000.0:g}"
    return ("--timeout", timeout, "--duplicate", args.duplicate)


def resend_timeout(text: str) -> float | None:
    """``auto`` → None (follow the round trip), else a fixed timeout in ms → seconds."""
    if text.strip().lower() == "auto":
        return None
    try:
        return positive_float(text) / 1000.0
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be 'auto' or a positive number of ms, got {text!r}") from None


def build_plant(args: argparse.Namespace) -> RigidBodyPlant:
    """The plant the options describe; raises :class:`CliError` on a bad airframe or pose."""
    try:
        af = airframe_mod.load(args.airframe) if args.airframe else airframe_mod.paper()
        if args.mismatch:
            af = mismatch.apply(af, args.mismatch)
    except (airframe_mod.AirframeError, mismatch.MismatchError) as exc:
        raise CliError(str(exc)) from None
    ground = not args.no_ground and args.scenario != "paper"
    contact = ContactModel.for_airframe(af) if ground else None
    q_ned_frd = quat_ned_frd_from_euler_deg(*args.init_euler)
    if args.init_ned is not None:
        pos_ned = args.init_ned
    elif contact is not None:
        pos_ned = (0.0, 0.0, -contact.resting_height_m(quat_ned_frd_to_enu_flu(q_ned_frd)))
    else:
        pos_ned = (0.0, 0.0, 0.0)
    state = odometry_to_state(pos_ned, q_ned_frd, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    if contact is not None:
        low = contact.lowest_point_m(state[Z], attitude(state))
        if low < -MAX_START_PENETRATION_M:
            raise CliError(
                f"--init-ned {','.join(f'{v:g}' for v in pos_ned)} puts the hull {-low:.3f} m "
                f"below the ground (NED D = 0); start with D ≤ {pos_ned[2] + low:.3f}, or use "
                "--no-ground"
            )
    dist = Disturbances(
        sinusoids=not (args.no_sinusoids or args.no_disturbances),
        drag=not (args.no_drag or args.no_disturbances),
    )
    wind = None
    if args.wind is not None or args.turbulence is not None:
        if not dist.drag:
            given = "--wind" if args.wind is not None else "--turbulence"
            raise CliError(f"{given} acts through the drag term of (76): drop --no-drag / --no-disturbances")
        wind = Wind(args.wind or (0.0, 0.0, 0.0), args.turbulence, seed=args.seed)
    try:
        return RigidBodyPlant(af, state, dist, contact=contact, failures=args.fail_rotor, wind=wind)
    except ValueError as exc:  # a motor lag too fast for the step
        raise CliError(str(exc)) from None


def build_state_report(args: argparse.Namespace) -> StateReport | None:
    """The degraded state report the options ask for, or None for the truth."""
    noise = args.state_noise or StateNoise()
    if not noise.any and not args.state_delay_ms:
        return None
    return StateReport(noise, args.state_delay_ms, seed=args.seed)


def _describe(plant: RigidBodyPlant, args: argparse.Namespace) -> str:
    """The issue-10 additions for the start line ('' when there are none)."""
    parts = []
    for f in args.fail_rotor:
        parts.append(f"rotor {f.rotor} fails at {f.time_s:g} s")
    if args.wind is not None:
        parts.append("wind " + ",".join(f"{v:g}" for v in args.wind) + " m/s NED")
    if args.turbulence is not None:
        parts.append(f"{args.turbulence} turbulence (seed {args.seed})")
    if args.state_noise is not None and args.state_noise.any:
        n = args.state_noise
        parts.append(f"state noise {n.pos_m:g} m, {n.att_deg:g}° (seed {args.seed})")
    if args.state_delay_ms:
        parts.append(f"state delay {args.state_delay_ms} ms")
    return "".join(f", {p}" for p in parts)


def cmd_sim(args: argparse.Namespace) -> int:
    plant = build_plant(args)
    report = build_state_report(args)
    try:
        sock = open_socket(args.port)
    except OSError as exc:
        raise CliError(f"cannot bind UDP 127.0.0.1:{args.port}: {exc.strerror or exc}") from None
    server = SimServer(plant, sock, speed=args.speed, resend_timeout_s=args.timeout,
                       duration_s=args.duration, state_report=report,
                       duplication=args.duplicate)  # fmt: skip
    previous = {s: signal.signal(s, lambda *_: server.stop()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if not args.quiet:
            pacing = "lockstep, as fast as possible" if args.speed is None else f"{args.speed:g}× real time"
            d = plant.disturbances
            parts = [n for n, on in (("sinusoids", d.sinusoids), ("drag", d.drag)) if on]
            print(
                f"fofro sim: listening on udp 127.0.0.1:{sock.getsockname()[1]}, {pacing}, "
                f"airframe {plant.airframe.name}, ground {'on' if plant.contact else 'off'}, "
                f"disturbances {'+'.join(parts) or 'off'}{_describe(plant, args)}",
                file=sys.stderr,
                flush=True,
            )
        server.run()
    finally:
        server.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    if not args.quiet:
        print(f"fofro sim: {server.summary()}", file=sys.stderr, flush=True)
    if args.stats:
        Path(args.stats).write_text(json.dumps(server.stats(), indent=2) + "\n")
    return EXIT_OK


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim",
        help="serve the simulated plant over UDP MAVLink 2 (ODOMETRY out, HIL_ACTUATOR_CONTROLS in)",
        description="Serve the FOFRO plant (RK4 at 1 ms, disturbances (76), ground plane) to a "
        "flight controller over UDP MAVLink 2 on 127.0.0.1:PORT. The FC sends first; the sim "
        "answers its address with ODOMETRY each step and integrates the HIL_ACTUATOR_CONTROLS "
        "that answer it. Stops on SIGINT/SIGTERM or after --duration, with a one-line summary "
        "of the link counters on stderr.",
    )
    p.add_argument(
        "--port",
        type=port_type(0),
        default=SIM_PORT,
        help="UDP port on 127.0.0.1; 0 picks a free one, shown at start (default: %(default)s)",
    )
    pace = p.add_mutually_exclusive_group()
    pace.add_argument(
        "--speed",
        type=_speed,
        default=None,
        metavar="{max,N}",
        help="'max': lockstep as fast as possible (default); N: paced at N× real "
        "time, holding the last command when an answer is late",
    )
    pace.add_argument("--realtime", dest="speed", action="store_const", const=1.0, help="same as --speed 1")
    p.add_argument(
        "--timeout",
        type=resend_timeout,
        default=None,
        metavar="{auto,MS}",
        help="lockstep: resend the state after this many wall-clock ms without an answer; "
        "'auto' (default): the one that wastes least time given the measured round trips and "
        "losses, 0.3 to 20 ms, backing off on repeats",
    )
    p.add_argument(
        "--duplicate",
        choices=DUPLICATION_MODES,
        default="auto",
        help="send each state twice: 'auto' (default) only while more than 6 %% of rounds "
        "lose a datagram, 'on' always, 'off' never",
    )
    p.add_argument("--airframe", metavar="FILE.toml", help="plant airframe (default: the paper's)")
    p.add_argument(
        "--scenario",
        choices=("paper",),
        help="'paper': the Section VI conditions: no ground, start at the origin, "
        "level, disturbances (76) on",
    )
    p.add_argument(
        "--init-ned",
        type=triple,
        metavar="N,E,D",
        help="initial centre of mass, LOCAL_NED, m (default: resting on the ground at "
        "the origin; the origin itself without ground)",
    )
    p.add_argument(
        "--init-euler",
        type=triple,
        default=(0.0, 0.0, 90.0),
        metavar="R,P,Y",
        help="initial roll,pitch,yaw of body FRD in NED, degrees (default: 0,0,90, "
        "the paper's attitude: nose east)",
    )
    p.add_argument("--no-sinusoids", action="store_true", help="drop the sinusoids of (76)")
    p.add_argument("--no-drag", action="store_true", help="drop the drag term of (76)")
    p.add_argument("--no-disturbances", action="store_true", help="drop all of (76)")
    p.add_argument("--no-ground", action="store_true", help="no ground plane (free flight)")
    add_plant_options(p)
    p.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="stop after S seconds of sim time (default: run until stopped)",
    )
    p.add_argument(
        "--stats", metavar="FILE.json", help="write the counters and step-period statistics as JSON at exit"
    )
    p.add_argument(
        "--quiet", action="store_true", help="no start line and no exit summary on stderr (see --stats)"
    )
    p.set_defaults(func=cmd_sim)
