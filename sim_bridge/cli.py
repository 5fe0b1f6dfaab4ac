"""``fofro sim``: the simulated plant served over UDP MAVLink 2 (issue 3, DESIGN.md).

The initial pose is given at the MAVLink boundary, in NED/FRD: ``--init-ned`` is the centre
of mass in LOCAL_NED (m) and ``--init-euler`` the roll, pitch, yaw of body FRD relative to
NED (degrees, the MAVLink ATTITUDE convention: yaw about D, then pitch, then roll). The
default attitude, yaw 90°, is the paper's initial attitude (Q = identity in ENU/FLU, nose
east); :mod:`fofro_fc.frames` turns the pose into the plant's ENU/FLU state.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from pathlib import Path

from fofro_fc import airframe as airframe_mod
from fofro_fc.cliutil import EXIT_OK, CliError, positive_float
from fofro_fc.frames import odometry_to_state, quat_ned_frd_to_enu_flu
from fofro_fc.quaternion import Quat, Vec3, axis_angle, multiply
from sim_bridge.contact import ContactModel
from sim_bridge.plant import Disturbances, RigidBodyPlant
from sim_bridge.server import DEFAULT_PORT, DEFAULT_RESEND_TIMEOUT_S, SimServer, open_socket

# A hull corner deeper than this at start is a user error, not a pose to be shot out of.
MAX_START_PENETRATION_M = 0.01


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port must be in 0..65535, got {text}")
    return value


def _speed(text: str) -> float | None:
    """``max`` → None (lockstep as fast as possible), else a real-time factor > 0."""
    if text.strip().lower() == "max":
        return None
    try:
        return positive_float(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be 'max' or a positive number, got {text!r}") from None


def _triple(text: str) -> Vec3:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three comma-separated numbers, got {text!r}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not three numbers: {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"values must be finite, got {text!r}")
    return values  # type: ignore[return-value]


def _ned_frd_from_euler_deg(roll: float, pitch: float, yaw: float) -> Quat:
    """q NED←FRD for the aerospace yaw-pitch-roll sequence, ``q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)``."""
    r, p, y = (math.radians(a) for a in (roll, pitch, yaw))
    return multiply(multiply(axis_angle((0.0, 0.0, 1.0), y), axis_angle((0.0, 1.0, 0.0), p)),
                    axis_angle((1.0, 0.0, 0.0), r))  # fmt: skip


def build_plant(args: argparse.Namespace) -> RigidBodyPlant:
    """The plant the options describe; raises :class:`CliError` on a bad airframe or pose."""
    try:
        af = airframe_mod.load(args.airframe) if args.airframe else airframe_mod.paper()
    except airframe_mod.AirframeError as exc:
        raise CliError(str(exc)) from None
    ground = not args.no_ground and args.scenario != "paper"
    contact = ContactModel.for_airframe(af) if ground else None
    q_ned_frd = _ned_frd_from_euler_deg(*args.init_euler)
    if args.init_ned is not None:
        pos_ned = args.init_ned
    elif contact is not None:
        pos_ned = (0.0, 0.0, -contact.resting_height_m(quat_ned_frd_to_enu_flu(q_ned_frd)))
    else:
        pos_ned = (0.0, 0.0, 0.0)
    state = odometry_to_state(pos_ned, q_ned_frd, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    if contact is not None:
        low = contact.lowest_point_m(state[2], tuple(state[6:10]))  # type: ignore[arg-type]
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
    return RigidBodyPlant(af, state, dist, contact=contact)


def cmd_sim(args: argparse.Namespace) -> int:
    plant = build_plant(args)
    try:
        sock = open_socket(args.port)
    except OSError as exc:
        raise CliError(f"cannot bind UDP 127.0.0.1:{args.port}: {exc.strerror or exc}") from None
    server = SimServer(plant, sock, speed=args.speed, resend_timeout_s=args.timeout / 1000.0,
                       duration_s=args.duration)  # fmt: skip
    previous = {s: signal.signal(s, lambda *_: server.stop()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if not args.quiet:
            pacing = "lockstep, as fast as possible" if args.speed is None else f"{args.speed:g}× real time"
            d = plant.disturbances
            parts = [n for n, on in (("sinusoids", d.sinusoids), ("drag", d.drag)) if on]
            print(
                f"fofro sim: listening on udp 127.0.0.1:{sock.getsockname()[1]}, {pacing}, "
                f"airframe {plant.airframe.name}, ground {'on' if plant.contact else 'off'}, "
                f"disturbances {'+'.join(parts) or 'off'}",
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
        type=_port,
        default=DEFAULT_PORT,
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
        type=positive_float,
        default=DEFAULT_RESEND_TIMEOUT_S * 1000.0,
        metavar="MS",
        help="lockstep: resend the state after this many wall-clock ms "
        "without an answer (default: %(default)g)",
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
        type=_triple,
        metavar="N,E,D",
        help="initial centre of mass, LOCAL_NED, m (default: resting on the ground at "
        "the origin; the origin itself without ground)",
    )
    p.add_argument(
        "--init-euler",
        type=_triple,
        default=(0.0, 0.0, 90.0),
        metavar="R,P,Y",
        help="initial roll,pitch,yaw of body FRD in NED, degrees (default: 0,0,90, "
        "the paper's attitude: nose east)",
    )
    p.add_argument("--no-sinusoids", action="store_true", help="drop the sinusoids of (76)")
    p.add_argument("--no-drag", action="store_true", help="drop the drag term of (76)")
    p.add_argument("--no-disturbances", action="store_true", help="drop all of (76)")
    p.add_argument("--no-ground", action="store_true", help="no ground plane (free flight)")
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
