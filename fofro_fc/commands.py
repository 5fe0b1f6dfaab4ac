"""``fofro paper`` and ``fofro bench``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fofro_fc.cliutil import EXIT_OK, positive_float, positive_int, progress_printer


def cmd_paper(args: argparse.Namespace) -> int:
    from logs.paper_report import write_outputs
    from sim_bridge.inprocess import run_paper_scenario

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = progress_printer(args.duration, enabled=None if not args.quiet else False)
    log = None if args.no_log else _paper_log(out / "flight.mcap")
    try:
        run = run_paper_scenario(duration_s=args.duration, progress=progress, log=log)
    finally:
        if log is not None:
            log.close()
    if progress is not None:
        print(file=sys.stderr)
    result = write_outputs(run, out)
    pos, att = result["position_error_m"], result["attitude_error_rad"]
    print(f"Section VI reproduced over {result['duration_s']:.1f} s ({run.steps} steps of 1 ms)")
    print(f"  position error  RMS {pos['rms']:.3e} m    max {pos['max']:.3e} m")  # type: ignore[index]
    print(f"  attitude error  RMS {att['rms']:.3e} rad  max {att['max']:.3e} rad")  # type: ignore[index]
    print(
        f"  nose elevation reached {result['max_nose_elevation_deg']:.1f}°, "
        f"min rotor speed {result['rotor_speed_min']:.3g}"
    )
    print(
        f"  wrote {args.out}/timeseries.csv, fig5-fig8 PNGs, summary.json"
        + ("" if args.no_log else " and flight.mcap")
    )
    return EXIT_OK


def _paper_log(path: Path):
    """An MCAP log of the in-process run, with the same metadata an FC log has."""
    from fofro_fc import airframe
    from fofro_fc.params import Parameters
    from logs.mcap_log import McapLogWriter
    from logs.recorder import run_metadata
    from logs.records import Kind, encode_json

    log = McapLogWriter(path)
    meta = run_metadata(airframe.paper().to_dict(), Parameters().as_dict(), sys.argv)
    log.write(Kind.META, 0, 0, encode_json(meta | {"source": "fofro paper (in process, no MAVLink)"}))
    return log


def cmd_bench(args: argparse.Namespace) -> int:
    from fofro_fc.bench import run_benchmarks

    return run_benchmarks(repeats=args.repeats, rows=args.rows)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "paper",
        help="reproduce the paper's Section VI in process (CSV, Figs. 5-8, summary)",
        description="Fly Section VI in process (reference → STSMC → allocation → RK4 plant) "
        "and write timeseries.csv, fig5-fig8 PNGs and summary.json into --out.",
    )
    p.add_argument("--out", default="paper-out", help="output directory (default: %(default)s)")
    p.add_argument(
        "--duration", type=positive_float, default=30.0, help="simulated seconds (default: %(default)s)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--no-log", action="store_true", help="do not write DIR/flight.mcap")
    p.set_defaults(func=cmd_paper)

    p = sub.add_parser(
        "bench",
        help="measure the closed loop's real-time factor",
        description="Run the 30-s paper scenario and report steps per second and the "
        "real-time factor (best and median of --repeats runs). A figure, not a test.",
    )
    p.add_argument("--repeats", type=positive_int, default=5, help="runs per row (default: %(default)s)")
    p.add_argument(
        "--rows",
        choices=("all", "in-process"),
        default="all",
        help="all rows (default), or only the in-process loop (about a second)",
    )
    p.set_defaults(func=cmd_bench)
