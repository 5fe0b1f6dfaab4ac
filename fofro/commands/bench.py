"""``fofro bench``: real-time factors of the closed loop (figures, not tests)."""

from __future__ import annotations

import argparse

from fofro.commands.sim import add_lockstep_link_options, lockstep_link_args
from fofro_core.cliutil import positive_int


def cmd_bench(args: argparse.Namespace) -> int:
    from fofro.bench import run_benchmarks, run_loss_benchmarks

    if args.rows == "loss":
        return run_loss_benchmarks(args.repeats, sim_args=lockstep_link_args(args))
    if args.rows == "faults":
        from fofro.fault_figures import run_fault_figures

        return run_fault_figures(args.repeats)
    return run_benchmarks(repeats=args.repeats, rows=args.rows)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="measure the closed loop's real-time factor",
        description="Run the 30-s paper scenario and report steps per second and the "
        "real-time factor (best and median of --repeats runs). A figure, not a test.",
    )
    p.add_argument("--repeats", type=positive_int, default=5, help="runs per row (default: %(default)s)")
    p.add_argument(
        "--rows",
        choices=("all", "in-process", "campaign", "user", "loss", "faults"),
        default="all",
        help="all rows (default); only the in-process loop (about a second); 'campaign': that and "
        "the batched campaign engine's rows (about a minute); 'user': the user's case only (sitl "
        "--speed max, logger on and off, a ground client streaming targets at 50 Hz) with the "
        "FC's step breakdown and the log size; 'loss': lockstep through a link-proxy at 0, 5, 10 "
        "and 20 %% loss each way; 'faults': wall time to recover from a simulator restart and "
        "from a 500-port heartbeat flood",
    )
    add_lockstep_link_options(p, "with --rows loss")
    p.set_defaults(func=cmd_bench)
