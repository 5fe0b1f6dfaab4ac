"""``fofro campaign``: many variants of a scenario, batched in process, on a Dask cluster, or
as SITL stacks; ``--replay-member`` prints the command that re-flies one member alone."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the campaign modules load numpy and matplotlib: only when the command runs
    from fofro.campaign.runner import CampaignRun
    from fofro.campaign.spec import CampaignSpec

from fofro_core.cliutil import (
    EXIT_FAILED,
    EXIT_OK,
    CliError,
    non_negative_int,
    output_directory,
    positive_float,
    positive_int,
)

DEFAULT_OUT = "campaign-out"
# The keys of fofro.campaign.spec.QUANTITIES (a test keeps the two in step; importing the table
# here would load numpy for every `fofro --help`).
VARY_HELP = (
    "KEY: mass, Jxx, Jyy, Jzz, CT, CM, L1, L2, omega_max, omega_min (airframe), DF, DM (sinusoid "
    "amplitudes of (76)), "
    "CDX, CDY, CDZ (drag of (76)). DIST: ±P% (uniform within P % of the nominal), normal(μ,σ), "
    "uniform(a,b), or a number."
)


def _spec(args: argparse.Namespace) -> CampaignSpec:
    from fofro.campaign.spec import CampaignSpec, CampaignSpecError, Criteria, parse_variations

    try:
        return CampaignSpec(
            members=args.members,
            seed=args.seed,
            variations=parse_variations(args.vary or ()),
            vary_controller=args.vary_controller,
            duration_s=args.duration,
            scenario=args.scenario,
            criteria=Criteria(args.ok_pos_err, args.ok_att_err),
        )
    except CampaignSpecError as exc:
        raise CliError(str(exc)) from None


def cmd_campaign(args: argparse.Namespace) -> int:
    if args.replay_member is not None:
        print(replay_command(Path(args.replay_member[0]), args.replay_member[1]))
        return EXIT_OK
    from fofro.campaign.distributed import ClusterError, parse_local
    from fofro.campaign.progress import ProgressBar
    from fofro.campaign.spec import CampaignSpecError

    spec = _spec(args)
    if args.dask is not None:
        try:
            parse_local(args.dask)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    if args.sitl:
        from fofro.campaign.sitl import check_sitl_spec, resolve_mission

        try:
            check_sitl_spec(spec)
            resolve_mission(args.mission)
        except CampaignSpecError as exc:
            raise CliError(str(exc)) from None
    out = output_directory(args.out)  # before a long run, not at its end
    start = time.perf_counter()
    bar = None if args.quiet else ProgressBar(f"{spec.members} members")
    try:
        if args.sitl:
            from fofro.campaign.sitl import run_sitl

            run = run_sitl(spec, args.mission, out, args.dask, bar)
        elif args.dask is not None:
            from fofro.campaign.distributed import run_dask

            run = run_dask(spec, args.dask, args.batch, bar)
        else:
            from fofro.campaign.runner import run_local

            run = run_local(spec, args.batch, bar)
    except CampaignSpecError as exc:
        raise CliError(str(exc)) from None
    except ClusterError as exc:
        raise CliError(str(exc)) from None
    finally:
        if bar is not None:
            bar.close()
    result = _write(spec, run, out, args)
    result["total_wall_s"] = time.perf_counter() - start
    _print_summary(spec, result, out, plots=not (args.no_plots or args.sitl))
    return EXIT_OK if result["not_ok"] == 0 else EXIT_FAILED


def _write(spec: CampaignSpec, run: CampaignRun, out: Path, args: argparse.Namespace) -> dict[str, Any]:
    from fofro.campaign.report import summarise, write_members_csv, write_outputs, write_summary

    command = ["fofro", "campaign", *sys.argv[2:]] if sys.argv[1:2] == ["campaign"] else ["fofro", "campaign"]
    if args.sitl:
        out.mkdir(parents=True, exist_ok=True)
        write_members_csv(run.rows, spec.keys, out / "members.csv", extra=("log",))
        result = summarise(spec, run, command)
        result["mission"] = args.mission
        result["failures"] = [
            {"member": r["member"], "failure": r["failure"], "log": r["log"]} for r in run.rows if not r["ok"]
        ]
        write_summary(result, out / "summary.json")
        return result
    return write_outputs(spec, run, out, command, plots=not args.no_plots)


def _print_summary(spec: CampaignSpec, result: dict[str, Any], out: Path, plots: bool) -> None:
    metrics = result["metrics"]
    rtf = result["throughput_rtf"]
    print(
        f"{spec.members} members × {spec.duration_s:g} s in {result['wall_s']:.2f} s "
        f"({result['engine']}): {rtf:.0f}× real time aggregate"
    )
    for name in ("pos_err_max_m", "att_err_max_rad", "omega_peak"):
        stats = metrics[name]
        if stats.get("finite"):
            print(
                f"  {name:<16} median {stats['median']:.4g}  p95 {stats['p95']:.4g}  max {stats['max']:.4g}"
            )
    print(f"  ok {result['ok']} / {spec.members}")
    for failure in result["failures"][:10]:
        where = f"  (log {failure['log']})" if failure.get("log") else ""
        print(f"  member {failure['member']}: {failure['failure'] or 'not ok'}{where}")
    worst = result.get("worst_member")
    if worst:
        check = worst.get("scalar_check_max_rel_diff")
        print(
            f"  worst member {worst['member']} (score {worst['score']:.3g})"
            + (f"; its scalar re-flight agrees to {check:.1e} relative" if check is not None else "")
        )
    print(
        f"  wrote {out}/members.csv, summary.json" + (", histograms.png, worst_member.png" if plots else "")
    )


def replay_command(out_dir: Path, member_text: str) -> str:
    """The command that re-flies member K of the campaign in ``out_dir`` alone."""
    from fofro.campaign.report import read_member

    summary_path = out_dir / "summary.json"
    try:
        campaign = json.loads(summary_path.read_text())["campaign"]
    except FileNotFoundError:
        raise CliError(f"{summary_path}: no such file (is {out_dir} a campaign's --out?)") from None
    except (json.JSONDecodeError, KeyError, TypeError):
        raise CliError(f"{summary_path}: not a campaign summary") from None
    try:
        member = int(member_text)
        row = read_member(out_dir / "members.csv", member)
    except ValueError:
        raise CliError(f"member {member_text!r} is not an integer") from None
    except FileNotFoundError:
        raise CliError(f"{out_dir / 'members.csv'}: no such file") from None
    except KeyError:
        raise CliError(f"member {member_text} is not in {out_dir / 'members.csv'}") from None
    keys = [v.split("=", 1)[0] for v in campaign["vary"]]
    parts = ["fofro", "campaign", "--scenario", campaign["scenario"], "--members", "1"]
    parts += ["--duration", repr(float(campaign["duration_s"]))]
    for key in keys:
        parts += ["--vary", f"{key}={row[key]}"]
    if campaign["vary_controller"]:
        parts.append("--vary-controller")
    criteria = campaign["ok_criteria"]
    parts += [
        "--ok-pos-err",
        repr(criteria["pos_err_max_m"]),
        "--ok-att-err",
        repr(criteria["att_err_max_rad"]),
    ]
    parts += ["--out", str(out_dir / f"member-{member}")]
    return shlex.join(parts)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "campaign",
        help="fly many variants of the paper scenario (batched, on Dask, or as SITL stacks)",
        description="Fly --members variants of the paper's Section VI scenario with airframe and "
        "disturbance quantities drawn from --vary distributions (applied to the plant; the "
        "controller keeps its nominal model unless --vary-controller). Writes DIR/members.csv, "
        "summary.json, histograms.png and worst_member.png. Exit 0 when every member is ok, 1 "
        "when some are not, 2 on bad input. See docs/campaigns.md.",
        epilog=VARY_HELP,
    )
    p.add_argument("--scenario", default="paper", choices=("paper",), help="the scenario (default: paper)")
    p.add_argument(
        "--members", type=positive_int, default=64, help="number of members (default: %(default)s)"
    )
    p.add_argument(
        "--seed", type=non_negative_int, default=0, metavar="S", help="sampling seed (default: %(default)s)"
    )
    p.add_argument("--vary", action="append", metavar="KEY=DIST", help="vary KEY by DIST; repeatable")
    p.add_argument(
        "--vary-controller", action="store_true", help="give the controller the varied airframe too"
    )
    p.add_argument(
        "--duration", type=positive_float, default=30.0, metavar="S", help="simulated seconds (default: 30)"
    )
    p.add_argument(
        "--out", default=DEFAULT_OUT, metavar="DIR", help="output directory (default: %(default)s)"
    )
    p.add_argument(
        "--batch",
        type=positive_int,
        default=512,
        metavar="B",
        help="vehicles per numpy batch (default: %(default)s)",
    )
    p.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="run the shards on a Dask cluster: a scheduler address (tcp://HOST:8786) or local:N "
        "to start N worker processes here",
    )
    p.add_argument(
        "--ok-pos-err",
        type=positive_float,
        default=0.5,
        metavar="M",
        help="ok needs pos_err_max ≤ M (default: 0.5 m)",
    )
    p.add_argument(
        "--ok-att-err",
        type=positive_float,
        default=0.1,
        metavar="RAD",
        help="ok needs att_err_max ≤ RAD (default: 0.1 rad)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNGs and the worst member's re-flight")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--sitl", action="store_true", help="fly each member on a SITL stack (sim + FC processes)")
    p.add_argument(
        "--mission",
        default="paper",
        metavar="MISSION",
        help="with --sitl: the mission to fly (default: paper)",
    )
    p.add_argument(
        "--replay-member",
        nargs=2,
        metavar=("DIR", "K"),
        help="print the command that re-flies member K of the campaign in DIR alone, then exit",
    )
    p.set_defaults(func=cmd_campaign)
