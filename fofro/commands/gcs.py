"""``fofro gcs …``: a command-line ground station over :class:`ground.client.GroundClient`.

Exit codes (:mod:`fofro_core.cliutil`): 0 done, 1 the vehicle refused, failed or timed out,
2 bad usage or bad input (nothing is sent then).

The module is long because it is the whole ``fofro gcs`` command tree (status, arming, modes,
targets, parameters, missions, fences, signing): each action is its argparse declaration and a
handler of a few lines over the client, and the argument types they share. The protocol logic
is in :mod:`ground`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from fofro_core import frames
from fofro_core.cliutil import (
    EXIT_FAILED,
    EXIT_OK,
    CliError,
    output_file,
    positive_float,
    progress_printer,
)
from fofro_core.constants import FORCE_DISARM_MAGIC
from fofro_core.modes import FlightMode
from fofro_core.quaternion import Quat, quat_to_euler123
from fofro_core.signing import read_key_file
from ground.client import DEFAULT_CONNECT, GroundClient, Telemetry
from ground.errors import GroundError, VehicleTimeout
from ground.mission import DEFAULT_RATE_HZ, fly_paper_mission
from ground.mission_plan import Plan, PlanFileError, PlanItem, load_plan, save_plan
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


def unit_quaternion(text: str) -> Quat:
    """argparse type: ``w,x,y,z``, a unit quaternion (within the vehicle's 1 %)."""
    w, x, y, z = float_list(4)(text)
    q = (w, x, y, z)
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
        key = read_key_file(args.signing_key) if args.signing_key else None
        client = GroundClient(args.connect, signing_key=key)
    except ValueError as exc:  # a bad address or key file (SigningKeyError is one)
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


def _run(
    action: Callable[[GroundClient, argparse.Namespace], None],
    check: Callable[[argparse.Namespace], None] | None = None,
) -> Callable[[argparse.Namespace], int]:
    """A handler: ``check`` the arguments (CliError), connect, run ``action``, close; vehicle
    failures are exit 1, bad input exit 2."""

    def handler(args: argparse.Namespace) -> int:
        if check is not None:
            check(args)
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


def landed_state_name(value: int) -> str:
    """MAV_LANDED_STATE by name without its prefix (``ON_GROUND``), or the number named as such."""
    entry = mavlink.enums["MAV_LANDED_STATE"].get(value)
    if entry is None or entry.name.endswith("ENUM_END"):
        return f"MAV_LANDED_STATE {value}"
    return entry.name.removeprefix("MAV_LANDED_STATE_")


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
        print(f"landed    {landed_state_name(landed.landed_state)}")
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


def _check_out(args: argparse.Namespace) -> None:
    """Before the flight, not after it."""
    if args.out is not None:
        output_file(args.out)


def _setup_signing(client: GroundClient, args: argparse.Namespace) -> None:
    client.setup_signing(None if args.off else args.new_key.key)
    print("signing off" if args.off else f"signing on with the key in {args.new_key.path}")


class KeyFile(NamedTuple):
    path: str
    key: bytes


def _key_file(text: str) -> KeyFile:
    """argparse type: a signing key file, read at once so that a bad one is a usage error."""
    try:
        return KeyFile(text, read_key_file(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _mission_paper(client: GroundClient, args: argparse.Namespace) -> None:
    progress = progress_printer(args.duration)
    result = fly_paper_mission(
        client, duration_s=args.duration, rate_hz=args.rate, disarm=args.disarm, progress=progress
    )
    if progress is not None:
        print(file=sys.stderr)
    print(f"Section VI over MAVLink: {args.duration:g} s of mission time, targets at {args.rate:g} Hz")
    for name, unit, stats in (
        ("position", "m", result["position_error_m"]),
        ("attitude", "rad", result["attitude_error_rad"]),
    ):
        late = (
            ""
            if stats["rms_after_10s"] is None
            else f"   after 10 s: RMS {stats['rms_after_10s']:.3e}  max {stats['max_after_10s']:.3e}"
        )
        print(
            f"  {name:<8} error  RMS {stats['rms']:.3e} {unit:<3} "
            f" max {stats['max']:.3e} {unit:<3}{late}  ({stats['samples']} samples)"
        )
    if args.out is not None:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
        print(f"  wrote {args.out}")


def _check_plan_file(args: argparse.Namespace) -> None:
    """Read the plan before connecting: a bad file is exit 2 and nothing is sent."""
    try:
        args.plan = load_plan(args.file)
    except PlanFileError as exc:
        raise CliError(str(exc)) from None
    part = args.plan.fence if args.action == "fence" else args.plan.mission
    if not part:
        raise CliError(
            f"{args.file}: the plan has no {'geofence' if args.action == 'fence' else 'mission items'}"
        )


def _check_download_out(args: argparse.Namespace) -> None:
    if args.out is not None and Path(args.out).suffix not in (".plan", ".waypoints"):
        raise CliError(f"--out {args.out}: the name must end in .plan or .waypoints")


def _print_items(items: list[PlanItem]) -> None:
    from fofro_fc.mission_items import COMMANDS

    for seq, item in enumerate(items):
        spec = COMMANDS.get(item.command)
        name = spec.name if spec is not None else str(item.command)
        values = " ".join("nan" if math.isnan(v) else f"{v:.8g}" for v in item.params)
        print(f"{seq:>4}  {name:<30} frame {item.frame:<2} {values}")


def _mission_upload(client: GroundClient, args: argparse.Namespace) -> None:
    plan: Plan = args.plan
    client.upload_mission(plan)
    print(f"uploaded {len(plan.mission)} mission items from {args.file}")
    if plan.fence:
        print(f"the file also has a geofence: fofro gcs fence upload {args.file}")


def _mission_download(client: GroundClient, args: argparse.Namespace) -> None:
    items = client.download_mission()
    _print_items(items)
    if args.out is not None:
        save_plan(Plan(mission=items), args.out)
        print(f"wrote {len(items)} items to {args.out}")


def _mission_clear(client: GroundClient, args: argparse.Namespace) -> None:
    client.clear_mission()
    print("mission cleared")


def _mission_start(client: GroundClient, args: argparse.Namespace) -> None:
    client.start_mission()
    print("mission started")
    if args.wait is not None:
        reached = client.wait_mission_finished(args.wait)
        for r in reached:
            at = math.nan if r.vehicle_time_s is None else r.vehicle_time_s
            print(f"reached item {r.seq} at {at:.2f} s, NED {_fmt(r.position_ned_m)} m")
        print(f"mission complete: {len(reached)} items reached")


def _mission_status(client: GroundClient, args: argparse.Namespace) -> None:
    try:
        client.wait_until(
            lambda t: t.get("MISSION_CURRENT") is not None, 2.0, wall_timeout_s=2.0, what="status"
        )
    except VehicleTimeout:
        raise GroundError("no MISSION_CURRENT from the vehicle within 2 s") from None
    status = client.missions.status()
    assert status is not None
    total = "no mission" if status.total == 0xFFFF else f"item {status.seq} of {status.total}"
    mode = client.telemetry().mode
    print(f"mission   {total}, {status.state_name}; mode {mode.name if mode else '?'}")


def _fence_upload(client: GroundClient, args: argparse.Namespace) -> None:
    client.upload_fence(args.plan)
    print(f"uploaded {len(args.plan.fence)} fence items from {args.file}")


def _fence_download(client: GroundClient, args: argparse.Namespace) -> None:
    _print_items(client.download_fence())


def _fence_clear(client: GroundClient, args: argparse.Namespace) -> None:
    client.clear_fence()
    print("fence cleared")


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
    common.add_argument(
        "--signing-key",
        metavar="FILE",
        help="sign with the MAVLink 2 key in FILE (64 hex characters) and take only frames "
        "signed with it from the vehicle",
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
        "--force",
        action="store_true",
        help=f"force a disarm in the air (param2 = {FORCE_DISARM_MAGIC}): the vehicle drops",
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
    p = add(
        "setup-signing",
        _setup_signing,
        "give the vehicle a new MAVLink 2 signing key (SETUP_SIGNING), or turn signing off",
        "Send SETUP_SIGNING: the vehicle signs with the new key from then on and takes only "
        "frames signed with it. The key travels in the clear, as MAVLink specifies: do this on "
        "a link you trust. While signing is on, pass the current key with --signing-key; the "
        "vehicle refuses any change while armed.",
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--new-key", type=_key_file, metavar="FILE", help="the new key (64 hex characters)")
    which.add_argument("--off", action="store_true", help="clear the key: signing off")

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
        "mission",
        help="upload, download, clear, start or watch a mission; fly the paper's scripted one",
        description="The vehicle's mission (MAVLink mission protocol), and the paper's scripted "
        "Section VI mission flown in vehicle time.",
    )
    missions = mission.add_subparsers(dest="mission", metavar="<action>", required=True)
    p = missions.add_parser(
        "upload", parents=[common], help="upload a .plan or .waypoints mission (all or nothing)"
    )
    p.add_argument("file", metavar="FILE", help="QGC .plan (JSON) or QGC WPL 110 .waypoints")
    p.set_defaults(func=_run(_mission_upload, check=_check_plan_file))
    p = missions.add_parser(
        "download", parents=[common], help="print the vehicle's mission, optionally save it"
    )
    p.add_argument("--out", metavar="FILE", help="also write it as .plan or .waypoints (by the name)")
    p.set_defaults(func=_run(_mission_download, check=_check_download_out))
    p = missions.add_parser("clear", parents=[common], help="clear the vehicle's mission")
    p.set_defaults(func=_run(_mission_clear))
    p = missions.add_parser(
        "start",
        parents=[common],
        help="arm if needed and fly the mission (AUTO.MISSION) from its current item",
    )
    p.add_argument(
        "--wait",
        type=positive_float,
        metavar="S",
        help="wait up to S vehicle seconds for the end; print the items reached",
    )
    p.set_defaults(func=_run(_mission_start))
    p = missions.add_parser(
        "status", parents=[common], help="print the current item, the count and the mission state"
    )
    p.set_defaults(func=_run(_mission_status))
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
    p.set_defaults(func=_run(_mission_paper, check=_check_out))

    fence = actions.add_parser(
        "fence", help="upload, download or clear the geofence", description="The vehicle's geofence."
    )
    fences = fence.add_subparsers(dest="fence", metavar="<action>", required=True)
    p = fences.add_parser("upload", parents=[common], help="upload the geofence of a .plan (all or nothing)")
    p.add_argument("file", metavar="FILE", help="QGC .plan with a geoFence section")
    p.set_defaults(func=_run(_fence_upload, check=_check_plan_file))
    p = fences.add_parser("download", parents=[common], help="print the vehicle's fence items")
    p.set_defaults(func=_run(_fence_download))
    p = fences.add_parser("clear", parents=[common], help="clear the vehicle's geofence")
    p.set_defaults(func=_run(_fence_clear))
