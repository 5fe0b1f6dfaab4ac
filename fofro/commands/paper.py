"""``fofro paper``: Section VI in process, with its figures and flight log.

``--airframe`` flies the mission on another airframe (the FC's model and the plant alike; e.g.
``realistic``, whose rotor limit the t = 0 climb and the t = 5 s jump saturate),
``--mismatch`` changes the plant's from it, and ``--no-anti-windup`` turns the STSMC's
conditional integration off (:class:`~fofro_fc.control.PoseController`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fofro.commands.plant_options import PLANT_OPTIONS
from fofro_core import airframe as airframe_mod
from fofro_core.airframe import Airframe
from fofro_core.cliutil import EXIT_OK, CliError, output_directory, positive_float, progress_printer


def _stats(result: dict[str, object], key: str) -> dict[str, float]:
    """One error's statistics from the summary (:func:`fofro.paper_report.summary`)."""
    stats = result[key]
    if not isinstance(stats, dict):
        raise TypeError(f"summary[{key!r}] is not a table of statistics: {stats!r}")
    return stats


def _airframes(args: argparse.Namespace) -> tuple[Airframe, Airframe]:
    """(controller, plant) airframes; CliError naming a bad airframe or mismatch."""
    from sim_bridge import mismatch

    try:
        controller = airframe_mod.load(args.airframe) if args.airframe else airframe_mod.paper()
        plant = mismatch.apply(controller, args.mismatch) if args.mismatch else controller
    except (airframe_mod.AirframeError, mismatch.MismatchError) as exc:
        raise CliError(str(exc)) from None
    return controller, plant


def cmd_paper(args: argparse.Namespace) -> int:
    from fofro.inprocess import run_paper_scenario
    from fofro.paper_report import write_outputs

    controller, plant = _airframes(args)
    out = output_directory(args.out)
    progress = progress_printer(args.duration, enabled=None if not args.quiet else False)
    log = None if args.no_log else _paper_log(out / "flight.mcap", controller)
    try:
        run = run_paper_scenario(
            duration_s=args.duration, controller_airframe=controller, plant_airframe=plant,
            progress=progress, log=log, anti_windup=not args.no_anti_windup,
        )  # fmt: skip
    finally:
        if log is not None:
            log.close()
    if progress is not None:
        print(file=sys.stderr)
    result = write_outputs(run, out)
    pos, att = _stats(result, "position_error_m"), _stats(result, "attitude_error_rad")
    flown = "" if plant == airframe_mod.paper() else f" on {plant.name}"
    print(f"Section VI reproduced{flown} over {result['duration_s']:.1f} s ({run.steps} steps of 1 ms)")
    print(f"  position error  RMS {pos['rms']:.3e} m    max {pos['max']:.3e} m")
    print(f"  attitude error  RMS {att['rms']:.3e} rad  max {att['max']:.3e} rad")
    print(
        f"  nose elevation reached {result['max_nose_elevation_deg']:.1f}°, "
        f"min rotor speed {result['rotor_speed_min']:.3g}"
    )
    print(
        f"  wrote {args.out}/timeseries.csv, fig5-fig8 PNGs, summary.json"
        + ("" if args.no_log else " and flight.mcap")
    )
    return EXIT_OK


def _paper_log(path: Path, controller: Airframe):
    """An MCAP log of the in-process run, with the same metadata an FC log has."""
    from fofro_fc.params import Parameters
    from fofro_fc.recording import Kind, encode_json, run_metadata
    from logs.mcap_log import McapLogWriter

    log = McapLogWriter(path)
    meta = run_metadata(controller.to_dict(), Parameters().as_dict(), sys.argv)
    log.write(Kind.META, 0, 0, encode_json(meta | {"source": "fofro paper (in process, no MAVLink)"}))
    return log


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
    p.add_argument(
        "--airframe", metavar="FILE|NAME", help="airframe of the FC and the plant (default: the paper's)"
    )
    mismatch = next(o for o in PLANT_OPTIONS if o.flag == "--mismatch")
    p.add_argument(mismatch.flag, type=mismatch.parse, **mismatch.options)
    p.add_argument(
        "--no-anti-windup", action="store_true", help="let the STSMC integrals wind up while rotors saturate"
    )
    p.set_defaults(func=cmd_paper)
