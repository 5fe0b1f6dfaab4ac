"""SITL members: each member a full ``fofro sim`` + ``fofro fc`` stack in lockstep on its own
loopback ports, flying a mission from a ground client, keeping its flight log.

For mission suites where the real flight stack matters (the MAVLink links, the commander,
the onboard loop), not for Monte-Carlo numbers: a member costs seconds, not milliseconds.
Members run one after another here, or as tasks on a Dask cluster (one member per task,
each on the worker that runs it). Airframe variations reach the stack as airframe files
(``fofro sim --airframe``, and ``fofro fc --airframe`` with --vary-controller); the
disturbance amplitudes have no command-line option on the simulator, so they are refused.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from fofro.campaign.engine import METRICS
from fofro.campaign.runner import INVALID, CampaignRun, Row, judge
from fofro.campaign.spec import QUANTITIES, CampaignSpec, CampaignSpecError, MemberInvalid, nominal_vehicle
from fofro.stack import Stack, free_udp_port
from fofro_core.airframe import Airframe
from fofro_fc.recording import STEP_FIELDS, STEP_RECORD, Kind

if TYPE_CHECKING:  # ground.mission loads pymavlink: only when a SITL campaign runs
    from ground.mission import MissionSummary

CONNECT_TIMEOUT_S = 20.0
_OMEGA = slice(STEP_FIELDS.index("Omega_1"), STEP_FIELDS.index("Omega_12") + 1)


@dataclass(frozen=True)
class Mission:
    """A mission a SITL member flies: the simulator scenario it needs and how a ground
    client flies it (returning a summary with ``position_error_m`` and
    ``attitude_error_rad`` statistics and ``vehicle_time_start_s``, as
    :func:`ground.mission.fly_paper_mission` does)."""

    name: str
    sim_scenario: str | None
    fly: Callable[..., MissionSummary]


def resolve_mission(text: str) -> Mission:
    """The mission named on the command line. Today that is ``paper`` (Section VI over
    MAVLink); a mission file (issue 9) will resolve here to its own :class:`Mission`."""
    if text == "paper":
        from ground.mission import fly_paper_mission

        return Mission("paper", "paper", fly_paper_mission)
    raise CampaignSpecError(
        f"--mission {text!r}: no such mission (missions today: paper; mission files come later)"
    )


def check_sitl_spec(spec: CampaignSpec) -> None:
    """Refuse variations that a SITL stack cannot apply."""
    for key in spec.keys:
        if QUANTITIES[key].part != "airframe":
            raise CampaignSpecError(
                f"--vary {key}: the simulator has no option for the (76) amplitudes; "
                "with --sitl vary airframe keys only"
            )


def airframe_toml(af: Airframe) -> str:
    """An airframe file for ``--airframe`` (floats as repr, so they load back exactly)."""

    def value(v: object) -> str:
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(float(v))  # type: ignore[arg-type]  # the remaining values are numbers

    return "".join(f"{k} = {value(v)}\n" for k, v in af.to_dict().items())


def _newest_log(directory: Path) -> Path | None:
    logs = sorted(directory.glob("fofro-*.mcap"), key=lambda p: p.stat().st_mtime)
    return logs[-1] if logs else None


def omega_peak_from_log(path: Path, start_s: float, duration_s: float) -> float:
    """The largest commanded rotor speed in the log's STEP records over the mission."""
    from logs.mcap_log import read_log

    t0_us, t1_us = start_s * 1e6, (start_s + duration_s) * 1e6
    peak = math.nan
    for record in read_log(path).of(Kind.STEP):
        if t0_us <= record.time_us <= t1_us:
            values = STEP_RECORD.unpack(record.payload)[_OMEGA]
            peak = max(max(values), peak) if not math.isnan(peak) else max(values)
    return peak


def fly_sitl_member(spec: CampaignSpec, mission_name: str, member: int, out_dir: str) -> Row:
    """Fly member ``member`` on a SITL stack; its log and airframe files go to
    ``out_dir/member-K``. Never raises for a failed flight: the row says what went wrong."""
    from ground.client import GroundClient
    from ground.errors import GroundError

    mission = resolve_mission(mission_name)
    values = spec.member_values(member)
    row: Row = {"member": member, **values, **{m: math.nan for m in METRICS}, "diverged_at_s": None}
    row.update(ok=False, score=math.inf, failure="", log="")
    try:
        vehicle = spec.vehicle(values)
    except MemberInvalid as exc:
        row["failure"] = f"{INVALID}{exc}"
        return row
    where = Path(out_dir) / f"member-{member}"
    where.mkdir(parents=True, exist_ok=True)
    nominal = nominal_vehicle()
    sim_args: list[str] = []
    fc_args: list[str] = []
    for role, af, args in (("plant", vehicle.plant, sim_args), ("controller", vehicle.controller, fc_args)):
        if af != getattr(nominal, role):
            path = where / f"{role}_airframe.toml"
            path.write_text(airframe_toml(af))
            args += ["--airframe", str(path)]
    # Every control step's record: omega_peak is read from them (the lean profile keeps 50 Hz).
    fc_args += ["--log-profile", "full"]
    port = free_udp_port()
    stack = Stack(
        speed="max",
        scenario=mission.sim_scenario,
        gcs_outputs=(f"127.0.0.1:{port}",),
        log_dir=str(where),
        extra_sim_args=sim_args,
        extra_fc_args=fc_args,
    )
    if stack.lockstep_cpu is not None:
        # Members that run side by side (one per Dask worker) each get a core of their own.
        cpus = sorted(os.sched_getaffinity(0))
        stack.lockstep_cpu = cpus[member % len(cpus)]
    summary: MissionSummary | None = None
    with stack:
        try:
            with GroundClient.connect(
                f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=CONNECT_TIMEOUT_S
            ) as client:
                summary = mission.fly(client, duration_s=spec.duration_s, disarm=True)
        except (GroundError, OSError, TimeoutError) as exc:
            row["failure"] = f"mission failed: {exc}"
        problems = stack.failed()
    log = _newest_log(where)
    row["log"] = str(log) if log is not None else ""
    if problems:
        row["failure"] = "; ".join(filter(None, [str(row["failure"]), *problems]))
    if summary is None or problems:
        return row
    pos, att = summary["position_error_m"], summary["attitude_error_rad"]
    row.update(
        pos_err_rms_m=pos["rms"],
        pos_err_max_m=pos["max"],
        att_err_rms_rad=att["rms"],
        att_err_max_rad=att["max"],
    )
    if log is not None:
        row["omega_peak"] = omega_peak_from_log(log, float(summary["vehicle_time_start_s"]), spec.duration_s)
    judge(row, vehicle.plant.rotor_speed_limit, spec.criteria)
    return row


def run_sitl(
    spec: CampaignSpec,
    mission_name: str,
    out_dir: Path,
    dask: str | None = None,
    progress: Callable[[float], None] | None = None,
) -> CampaignRun:
    """Fly every member on its own stack: here one after another, or on a Dask cluster."""
    check_sitl_spec(spec)
    resolve_mission(mission_name)
    start = time.perf_counter()
    rows: list[Row] = []
    if dask is None:
        for k in range(spec.members):
            rows.append(fly_sitl_member(spec, mission_name, k, str(out_dir)))
            if progress is not None:
                progress(len(rows) / spec.members)
        engine = "SITL stacks, one at a time"
    else:
        from dask.distributed import as_completed

        from fofro.campaign.distributed import client_for

        with client_for(dask) as client:
            futures = client.map(
                fly_sitl_member,
                [spec] * spec.members,
                [mission_name] * spec.members,
                range(spec.members),
                [str(out_dir)] * spec.members,
                pure=False,
            )
            for future in as_completed(futures):
                rows.append(future.result())
                if progress is not None:
                    progress(len(rows) / spec.members)
        rows.sort(key=lambda r: r["member"])
        engine = f"SITL stacks on Dask ({dask})"
    return CampaignRun(rows, time.perf_counter() - start, engine, spec.duration_s)
