"""``fofro log``: info, plot, export, replay and play for FOFRO MCAP flight logs.

Every subcommand reads the log best-effort (a truncated file yields what precedes the damage
and says so) and answers bad input with one line on stderr and exit code 2. Progress goes to
stderr, and only when stderr is a terminal, so piped stdout stays clean.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from fofro.foxglove_option import add_foxglove_option
from fofro_core.cliutil import (
    EXIT_FAILED,
    EXIT_OK,
    CliError,
    output_directory,
    positive_float,
    progress_printer,
)

if TYPE_CHECKING:
    from logs.mcap_log import FlightLog
    from logs.replay import ReplayResult


def _open(path: str) -> FlightLog:
    from logs.mcap_log import LogFormatError, read_log

    try:
        log = read_log(path)
    except LogFormatError as exc:
        raise CliError(str(exc)) from None
    if log.truncated and not log.records:
        raise CliError(f"{path}: truncated before any flight data: reading stopped early ({log.truncated})")
    if log.truncated:
        print(
            f"fofro log: {path}: truncated or damaged ({log.truncated}); "
            f"recovered {len(log.records)} records",
            file=sys.stderr,
        )
    return log


def _param_overrides(items: list[str]) -> dict[str, float]:
    from fofro_fc.params import ParameterError, Parameters

    table = Parameters()
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise CliError(f"--param {item!r} is not NAME=VALUE")
        try:
            out[name] = table.parse_value(name, value)
        except ParameterError as exc:
            raise CliError(f"--param {item!r}: {exc}") from None
    return out


def cmd_replay(args: argparse.Namespace) -> int:
    from logs.replay import ReplayError

    try:
        return _replay(args)
    except ReplayError as exc:  # a log without metadata (cut early) or the like: one line, exit 2
        raise CliError(str(exc)) from None


def _replay(args: argparse.Namespace) -> int:
    from logs.replay import replay

    log = _open(args.file)
    overrides = _param_overrides(args.param or [])
    # Checked before the work: a replay or a flight takes a while.
    out_dir = output_directory(args.out) if args.out and (overrides or args.closed_loop) else None
    if args.closed_loop:
        return _closed_loop(log, overrides, out_dir)
    progress = progress_printer(1.0, unit="of the log")
    result = replay(log, overrides, progress=progress, control_only=args.compare == "control")
    if progress is not None:
        print(file=sys.stderr)
    if overrides:
        _write_what_if(log, result, overrides, out_dir)
        return EXIT_OK
    if result.cut_step is not None:
        print(
            f"the log ends inside step {result.cut_step} (the FC was killed, or the file is cut): "
            "compared up to there; the outputs the log lacks are not a divergence"
        )
    if result.divergence is None:
        what = " (control steps and simulator frames)" if args.compare == "control" else ""
        print(f"replay matches the log bit for bit: {result.outputs_compared} outputs compared{what}")
        return EXIT_OK
    d = result.divergence
    print(f"replay diverges at step {d.step} (t = {d.time_s:.3f} s): {d.what}")
    return EXIT_FAILED


def _write_what_if(
    log: FlightLog, result: ReplayResult, overrides: dict[str, float], out: Path | None
) -> None:
    """The open-loop what-if: the replayed run as a new log and the output comparison PNG in
    ``out`` (default ``<log stem>-whatif/`` next to the log), and a summary on stdout."""
    from logs.plot import step_table
    from logs.whatif import default_out_dir, open_loop_summary, overrides_text, write_replayed_log
    from logs.whatif_plot import WHATIF_PNG, plot_output_comparison

    out_dir = output_directory(out or default_out_dir(log, "whatif"))
    new_log = write_replayed_log(log, result.replayed, overrides, out_dir / f"{log.path.stem}-whatif.mcap")
    original, replayed = step_table(log.records), step_table(result.replayed)
    print(f"what-if log: {new_log}")
    if len(original) and len(replayed):
        title = f"open-loop what-if: {overrides_text(overrides)}"
        png = plot_output_comparison(original, replayed, out_dir / WHATIF_PNG, title)
        print(f"comparison plot: {png}")
    else:
        print("comparison plot: none (no control-step records to compare)")
    for line in open_loop_summary(result, original, replayed):
        print(line)


def _closed_loop(log: FlightLog, overrides: dict[str, float], out: Path | None) -> int:
    from fofro.closed_loop import ClosedLoopError, closed_loop

    try:
        run = closed_loop(log, overrides, out)
    except ClosedLoopError as exc:
        print(f"fofro log replay --closed-loop: {exc}", file=sys.stderr)
        return EXIT_FAILED
    for line in run.summary():
        print(line)
    refused = run.refused_text()
    if refused is not None:
        print(f"fofro log replay --closed-loop: {refused}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def cmd_info(args: argparse.Namespace) -> int:
    from logs.info import print_info

    print_info(_open(args.file))
    return EXIT_OK


def cmd_plot(args: argparse.Namespace) -> int:
    from logs.actuator_plot import plot_actuators
    from logs.plot import plot_log

    log = _open(args.file)
    out = output_directory(args.out if args.out else Path(args.file).with_suffix(""))
    for path in [*plot_log(log, out), *plot_actuators(log, out)]:
        print(path)
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    from logs.export import export_csv, export_tlog

    log = _open(args.file)
    if args.format == "tlog":
        out = Path(args.out) if args.out else Path(args.file).with_suffix(".tlog")
        print(export_tlog(log, out))
    else:
        out = Path(args.out) if args.out else Path(args.file).with_suffix("")
        for path in export_csv(log, out):
            print(path)
    return EXIT_OK


def cmd_play(args: argparse.Namespace) -> int:
    from logs.play import play

    return play(_open(args.file), args.to, speed=args.speed, foxglove_port=args.foxglove)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "log",
        help="inspect, plot, export, replay and play MCAP flight logs",
        description="Tools for the FC's MCAP flight logs (see `fofro fc --log-dir`).",
    )
    log_sub = p.add_subparsers(dest="log_command", metavar="<action>", required=True)

    q = log_sub.add_parser(
        "info",
        help="duration, topics, modes, failsafes, parameter changes",
        description="Summarise a log: duration, topics with counts and rates, the mode "
        "timeline, failsafes, parameters changed, and whether the file was truncated.",
    )
    q.add_argument("file")
    q.set_defaults(func=cmd_info)

    q = log_sub.add_parser(
        "plot",
        help="Flight-Review-style PNG plots",
        description="PNG plots: position and attitude with their references, tracking "
        "errors, body rates, F_a and M_a, the 12 rotor speeds, S and S', modes shaded; with ESC "
        "telemetry in the log, also tilt, position and commanded and measured rotor speeds.",
    )
    q.add_argument("file")
    q.add_argument("--out", help="output directory (default: next to the log, named after it)")
    q.set_defaults(func=cmd_plot)

    q = log_sub.add_parser(
        "export",
        help="CSV per topic, or a .tlog of the raw MAVLink frames",
        description="Export a log as CSV files (one per topic) or as a MAVLink .tlog "
        "that pymavlink's mavlogdump.py and MAVProxy's playback read.",
    )
    q.add_argument("file")
    q.add_argument("--format", choices=("csv", "tlog"), required=True)
    q.add_argument("--out", help="output directory (csv) or file (tlog)")
    q.set_defaults(func=cmd_export)

    q = log_sub.add_parser(
        "replay",
        help="re-run the FC on the logged inputs and compare bit for bit",
        description="Re-run commander, reference, STSMC and allocation on the logged "
        "inputs, in logged order and time, and compare every output with the log. Exit 0 "
        "on a bit-exact match, 1 with the first diverging step and field. With --param, "
        "an open-loop what-if: writes a new log and a comparison plot. With --closed-loop, "
        "flies the logged GCS command stream again against the simulator.",
    )
    q.add_argument("file")
    q.add_argument("--param", action="append", metavar="NAME=VALUE", help="changed parameter (repeatable)")
    q.add_argument(
        "--closed-loop", action="store_true", help="fly the logged GCS commands again against the sim"
    )
    q.add_argument("--out", help="output directory for --param / --closed-loop results")
    q.add_argument(
        "--compare",
        choices=("all", "control"),
        default="all",
        help="'all' outputs (default), or 'control': the per-step records and the frames to the "
        "simulator only, for a log from an FC version whose telemetry differs",
    )
    q.set_defaults(func=cmd_replay)

    q = log_sub.add_parser(
        "play",
        help="send the logged telemetry to a ground station, or stream it to Foxglove, as if live",
        description="Send the FC's logged GCS-bound frames to a ground station "
        "(QGroundControl, MAVProxy), and/or stream the log's Foxglove view on a live Foxglove "
        "WebSocket server, at the logged pace, scaled by --speed. With --foxglove the playback "
        "starts when a Foxglove client subscribes.",
    )
    q.add_argument("file")
    q.add_argument("--to", metavar="udpout:HOST:PORT", help="where to send, e.g. udpout:127.0.0.1:14550")
    add_foxglove_option(q)
    q.add_argument("--speed", type=positive_float, default=1.0, help="playback speed factor (default: 1)")
    q.set_defaults(func=cmd_play)
