"""``fofro gcs …``: a command-line ground station over :class:`ground.client.GroundClient`.

Exit codes (:mod:`fofro_fc.cliutil`): 0 done, 1 the vehicle refused, failed or timed out,
2 bad usage or bad input (nothing is sent then).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path

from fofro_fc import frames
from fofro_fc.cliutil import EXIT_FAILED, EXIT_OK, CliError, positive_float, progress_printer
from fofro_fc.modes import FlightMode
from fofro_fc.quaternion import quat_to_euler123
from ground.client import DEFAULT_CONNECT, GroundClient, Telemetry
from ground.errors import GroundError, VehicleTimeout
from ground.mission import DEFAULT_RATE_HZ, fly_paper_mission
from ground.targets import AttitudeTarget

_SEVERITY = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value


def non_negative_float(text: str) -> float:
    """argparse type: a finite number ≥ 0."""
    value = finite_float(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"must be ≥ 0, got {text}")
    return value


def float_list(count: int) -> Callable[[str], tuple[float, ...]]:
    """argparse type: ``count`` finite numbers separated by commas."""

    def parse(text: str) -> tuple[float, ...]:
        parts = text.split(",")
        if len(parts) != count:
            raise argparse.ArgumentTypeError(f"need {count} comma-separated numbers, got {text!r}")
        return tuple(finite_float(p) for p in parts)

    return parse


def unit_quaternion(text: str) -> tuple[float, ...]:
    """argparse type: ``w,x,y,z``, a unit quaternion (within the vehicle's 1 %)."""
    q = float_list(4)(text)
    try:
        AttitudeTarget(q)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return q


def mode_name(text: str) -> FlightMode:
    """argparse type: a mode name, case-insensitive."""
    try:
        return FlightMode.from_name(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def param_value(text: str) -> int | float:
    """argparse type: an integer if it reads as one, else a finite float (the vehicle's type
    decides how it is sent)."""
    try:
        return int(text)
    except ValueError:
        return finite_float(text)


def _connect(args: argparse.Namespace) -> GroundClient:
    try:
        client = GroundClient(args.connect)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise GroundError(
            f"cannot open {args.connect}: {exc.strerror or exc} "
            "(another ground station on that port? try --connect udpin:127.0.0.1:14540)"
        ) from None
    try:
        client.wait_heartbeat(args.timeout)
    except BaseException:
        client.close()
        raise
    return client


def _run(action: Callable[[GroundClient, argparse.Namespace], None]) -> Callable[[argparse.Namespace], int]:
    """A handler: connect, run ``action``, close; vehicle failures are exit 1, bad input exit 2."""

    def handler(args: argparse.Namespace) -> int:
        try:
            with _connect(args) as client:
                try:
                    action(client, args)
                except ValueError as exc:
                    raise CliError(str(exc)) from None
        except GroundError as exc:
            print(f"fofro gcs {args.action}: error: {exc}", file=sys.stderr)
            return EXIT_FAILED
        return EXIT_OK

    return handler


def _fmt(values: tuple[float, ...] | None, digits: int = 3) -> str:
    return "-" if values is None else "(" + ", ".join(f"{v:.{digits}f}" for v in values) + ")"


def _print_status(tel: Telemetry, client: GroundClient) -> None:
    mode = tel.mode.name if tel.mode is not None else f"custom {tel.get('HEARTBEAT').custom_mode:#x}"
    print(f"mode      {mode}, {'ARMED' if tel.armed else 'disarmed'}")
    print(
        f"time      {tel.vehicle_time_s:.3f} s (vehicle)"
        if tel.vehicle_time_s is not None
        else "time      - (no time-stamped telemetry)"
    )
    print(f"position  NED {_fmt(tel.position_ned_m)} m, velocity NED {_fmt(tel.velocity_ned_mps)} m/s")
    q = tel.q_ned_frd
    if q is not None:
        euler = tuple(math.degrees(a) for a in quat_to_euler123(frames.quat_ned_frd_to_enu_flu(q)))
        print(f"attitude  q NED/FRD {_fmt(q, 4)}, Euler 1-2-3 ENU/FLU {_fmt(euler, 1)} deg")
    else:
        print("attitude  -")
    print(f"target    NED {_fmt(tel.position_target_ned_m)} m, q NED/FRD {_fmt(tel.q_target_ned_frd, 4)}")
    print(f"rotors    {_fmt(tel.rotor_speeds, 1)}")
    sys_status = tel.get("SYS_STATUS")
    if sys_status is not None:
        prearm = sys_status.onboard_control_sensors_health & (1 << 28)  # MAV_SYS_STATUS_PREARM_CHECK
        print(f"pre-arm   {'ok' if prearm else 'not ok'}, load {sys_status.load / 10:.1f} %")
    landed = tel.get("EXTENDED_SYS_STATE")
    if landed is not None:
        print(f"landed    state {landed.landed_state}")
    for status in client.statustexts()[-5:]:
        print(f"text      [{_SEVERITY[min(status.severity, 7)]}] {status.text}")


def _status(client: GroundClient, args: argparse.Namespace) -> None:
    # Give the 1 Hz messages a chance to arrive, then print whatever is there.
    wanted = {"HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"}
    try:
        tel = client.wait_until(
            lambda t: wanted <= t.messages.keys(), timeout_s=1.5, wall_timeout_s=1.5, what="telemetry"
        )
    except VehicleTimeout:
        tel = client.telemetry()
    _print_status(tel, client)


def _arm(client: GroundClient, args: argparse.Namespace) -> None:
    client.arm()
    print("armed")


def _disarm(client: GroundClient, args: argparse.Namespace) -> None:
    client.disarm(force=args.force)
    print("disarmed")


def _mode(client: GroundClient, args: argparse.Namespace) -> None:
    client.set_mode(args.mode)
    print(f"mode {args.mode.name}")


def _require_armed(client: GroundClient) -> None:
    if not client.telemetry().armed:
        raise GroundError("vehicle is disarmed: arm it first (fofro gcs arm)")


def _after_reached(client: GroundClient, args: argparse.Namespace, tel: Telemetry) -> None:
    print(f"reached: NED {_fmt(tel.position_ned_m)} m, q NED/FRD {_fmt(tel.q_ned_frd, 4)}")
    if args.hold_for > 0:
        client.wait_vehicle_time(args.hold_for)


def _goto(client: GroundClient, args: argparse.Namespace) -> None:
    _require_armed(client)
    a, b, c = args.c1, args.c2, args.c3
    options = {"tolerance_m": args.tolerance, "timeout_s": args.reach_timeout, "rate_hz": args.rate}
    yaw = None if args.yaw is None else math.radians(args.yaw)
    goto = client.goto_enu if args.enu else client.goto_ned
    _after_reached(client, args, goto(a, b, c, yaw, **options))


def _attitude(client: GroundClient, args: argparse.Namespace) -> None:
    _require_armed(client)
    options = {
        "tolerance_rad": math.radians(args.tolerance),
        "timeout_s": args.reach_timeout,
        "rate_hz": args.rate,
    }
    if args.quat is not None:
        tel = client.attitude_ned_frd(args.quat, **options)
    else:
        tel = client.attitude_euler123_enu(*(math.radians(a) for a in args.euler), **options)
    _after_reached(client, args, tel)


def _param_get(client: GroundClient, args: argparse.Namespace) -> None:
    print(f"{args.name} = {client.param_get(args.name)}")


def _param_set(client: GroundClient, args: argparse.Namespace) -> None:
    print(f"{args.name} = {client.param_set(args.name, args.value)}")


def _param_list(client: GroundClient, args: argparse.Namespace) -> None:
    for name, value in client.param_list().items():
        print(f"{name:<16} {value}")


def _mission_paper(client: GroundClient, args: argparse.Namespace) -> None:
    progress = progress_printer(args.duration)
    result = fly_paper_mission(
        client, duration_s=args.duration, rate_hz=args.rate, disarm=args.disarm, progress=progress
    )
    if progress is not None:
        print(file=sys.stderr)
    print(f"Section VI over MAVLink: {args.duration:g} s of mission time, targets at {args.rate:g} Hz")
    for key, unit in (("position_error_m", "m"), ("attitude_error_rad", "rad")):
        stats = result[key]
        late = (
            ""
            if stats["rms_after_10s"] is None
            else f"   after 10 s: RMS {stats['rms_after_10s']:.3e}  max {stats['max_after_10s']:.3e}"
        )
        print(
            f"  {key.split('_')[0]:<8} error  RMS {stats['rms']:.3e} {unit:<3} "
            f" max {stats['max']:.3e} {unit:<3}{late}  ({stats['samples']} samples)"
        )
    if args.out is not None:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
        print(f"  wrote {args.out}")


def register(sub: argparse._SubParsersAction) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--connect",
        default=DEFAULT_CONNECT,
        metavar="ADDR",
        help="udpin:HOST:PORT (listen; the vehicle sends to 127.0.0.1:14550 and "
        ":14540) or udpout:HOST:PORT (default: %(default)s)",
    )
    common.add_argument(
        "--timeout",
        type=positive_float,
        default=10.0,
        metavar="S",
        help="wall seconds to wait for the vehicle's heartbeat (default: %(default)s)",
    )
    streaming = argparse.ArgumentParser(add_help=False)
    streaming.add_argument(
        "--rate",
        type=positive_float,
        default=20.0,
        metavar="HZ",
        help="target stream rate in vehicle time (default: %(default)s)",
    )
    streaming.add_argument(
        "--reach-timeout",
        type=positive_float,
        default=60.0,
        metavar="S",
        help="vehicle seconds allowed to reach the target (default: %(default)s)",
    )
    streaming.add_argument(
        "--hold-for",
        type=non_negative_float,
        default=0.0,
        metavar="S",
        help="keep streaming this many vehicle seconds after reaching it",
    )

    gcs = sub.add_parser(
        "gcs",
        help="ground station: status, arm, modes, goto, attitude, parameters, missions",
        description="Talk to the vehicle over MAVLink as a ground station (system 255, "
        "component 190). Exit 0 done, 1 refused/failed/timed out, 2 bad usage or input. "
        "A negative number in exponent form reads as an option: put `--` before it.",
    )
    actions = gcs.add_subparsers(dest="action", metavar="<action>", required=True)

    def add(
        name: str,
        action: Callable[[GroundClient, argparse.Namespace], None],
        help_text: str,
        description: str | None = None,
        parents: tuple[argparse.ArgumentParser, ...] = (),
    ) -> argparse.ArgumentParser:
        p = actions.add_parser(
            name, help=help_text, description=description or help_text, parents=[common, *parents]
        )
        p.set_defaults(func=_run(action))
        return p

    add("status", _status, "print mode, arming, pose, targets, rotors and recent STATUSTEXTs")
    add("arm", _arm, "arm (the vehicle runs its pre-arm checks)")
    p = add("disarm", _disarm, "disarm")
    p.add_argument(
        "--force", action="store_true", help="force a disarm in the air (param2 = 21196): the vehicle drops"
    )
    p = add(
        "mode",
        _mode,
        "switch mode: offboard, hold, takeoff or land",
        "Switch mode (PX4 numbering). OFFBOARD is refused unless targets stream, which a "
        "one-shot command cannot do: use `goto` or `attitude` for offboard flight.",
    )
    p.add_argument("mode", type=mode_name, metavar="NAME", help="offboard | hold | takeoff | land")

    stream_note = (
        " Streams the target while switching to OFFBOARD and until the vehicle is "
        "there (plus --hold-for), then exits; without the stream the vehicle falls "
        "back to HOLD 0.5 s later, holding that pose. The vehicle must be armed."
    )
    p = add(
        "goto",
        _goto,
        "fly to a position (NED, or ENU with --enu), optionally with a heading",
        "Fly to N E D (metres, NED: D = -20 is 20 m up), or E N U with --enu." + stream_note,
        (streaming,),
    )
    for dest, ned, enu in (("c1", "N", "E"), ("c2", "E", "N"), ("c3", "D", "U")):
        p.add_argument(dest, type=finite_float, metavar=ned, help=f"m ({enu} with --enu)")
    p.add_argument(
        "--yaw",
        type=finite_float,
        metavar="DEG",
        help="heading, deg (NED: from north clockwise; --enu: from east counter-clockwise); "
        "asks for a level attitude",
    )
    p.add_argument("--enu", action="store_true", help="coordinates and heading are ENU")
    p.add_argument(
        "--tolerance",
        type=positive_float,
        default=0.2,
        metavar="M",
        help="arrival radius, m (default: %(default)s)",
    )

    p = add(
        "attitude",
        _attitude,
        "hold an attitude at the current position target",
        "Hold an attitude, given as a quaternion body FRD → NED or as the paper's Euler 1-2-3 "
        "angles of body FLU in ENU (degrees)." + stream_note,
        (streaming,),
    )
    group = p.add_mutually_exclusive_group(required=True)
    group.add_argument(
        "--quat", type=unit_quaternion, metavar="W,X,Y,Z", help="unit quaternion body FRD → NED, scalar first"
    )
    group.add_argument(
        "--euler",
        type=float_list(3),
        metavar="ROLL,PITCH,YAW",
        help="Euler 1-2-3 (φ, θ, ψ) of FLU in ENU, deg, as eq. (63)",
    )
    p.add_argument(
        "--tolerance",
        type=positive_float,
        default=3.0,
        metavar="DEG",
        help="arrival tolerance, deg (default: %(default)s)",
    )

    # Groups take no common options: a sub-parser's defaults would override the group's values.
    param = actions.add_parser(
        "param", help="get, set or list parameters", description="Get, set or list the vehicle's parameters."
    )
    param_actions = param.add_subparsers(dest="param_action", metavar="<get|set|list>", required=True)
    p = param_actions.add_parser("get", help="print one parameter", parents=[common])
    p.add_argument("name", metavar="NAME")
    p.set_defaults(func=_run(_param_get))
    p = param_actions.add_parser(
        "set", help="set one parameter; exit 1 if the vehicle refuses", parents=[common]
    )
    p.add_argument("name", metavar="NAME")
    p.add_argument(
        "value",
        type=param_value,
        metavar="VALUE",
        help="sent in the type the vehicle reports (`-- -1e3` for negative exponents)",
    )
    p.set_defaults(func=_run(_param_set))
    p = param_actions.add_parser("list", help="print all parameters", parents=[common])
    p.set_defaults(func=_run(_param_list))

    mission = actions.add_parser(
        "mission", help="fly a scripted mission", description="Fly a scripted mission in vehicle time."
    )
    missions = mission.add_subparsers(dest="mission", metavar="<mission>", required=True)
    p = missions.add_parser(
        "paper",
        parents=[common],
        help="fly Section VI's commands (73)-(74) and print the tracking summary",
        description="From HOLD at the origin: arm, stream P_d(t) (position only, ENU → NED) and "
        "θ_d(t) (as quaternions) in vehicle time, OFFBOARD for --duration s, then HOLD. Prints "
        "RMS/max position and attitude errors of the vehicle's telemetry against the targets it "
        "reports tracking.",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        default=30.0,
        metavar="S",
        help="mission seconds (default: %(default)s)",
    )
    p.add_argument(
        "--rate",
        type=positive_float,
        default=DEFAULT_RATE_HZ,
        metavar="HZ",
        help="target rate in vehicle time; above 50 Hz the LOCAL_POSITION_NED rate is "
        "raised to match for the mission (default: %(default)s)",
    )
    p.add_argument("--out", metavar="FILE", help="also write the summary as JSON")
    p.add_argument(
        "--disarm", action="store_true", help="force-disarm at the end (the paper scenario has no ground)"
    )
    p.set_defaults(func=_run(_mission_paper))
