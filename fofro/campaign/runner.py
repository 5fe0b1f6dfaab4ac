"""Running a campaign: members in shards, each shard one batched flight, on this machine or
on a Dask cluster, and each member's row of results.

A shard is a range of member indices. :func:`fly_shard` samples its members, builds their
vehicles and flies them as one batch; it depends only on the spec and the range, so it is
what a Dask worker runs. Each member's numbers are the same whichever shard it is in.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from fofro.campaign.engine import METRICS, Vehicle, fly_paper_batch
from fofro.campaign.spec import CampaignSpec, Criteria, MemberInvalid

DEFAULT_BATCH = 512  # vehicles per numpy batch: past ~500 the arrays outgrow the caches

Row = dict[str, Any]  # one member: its values, metrics and verdict, by column name
INVALID = "invalid: "  # how the failure of a member that was never flown begins


def flew(row: Row) -> bool:
    """Whether the member was flown (its sampled values made a vehicle)."""
    return not str(row["failure"]).startswith(INVALID)


def shards(members: int, batch: int, at_least: int = 1) -> list[range]:
    """Member ranges of near-equal size, at most ``batch`` long, at least ``at_least`` of
    them (one per worker) when there are that many members."""
    count = max(math.ceil(members / batch), min(at_least, members))
    bounds = [round(i * members / count) for i in range(count + 1)]
    return [range(a, b) for a, b in itertools.pairwise(bounds)]


def judge(row: Row, plant_omega_max: float, criteria: Criteria) -> None:
    """Set ``ok``, ``score`` and ``failure`` of a flown member's row.

    ``score`` is the largest of pos_err_max / its bound, att_err_max / its bound and
    omega_peak / Ω_max: the member is ok when it is finite and at most 1.
    """
    ratios = {
        "pos_err_max_m": (row["pos_err_max_m"], criteria.pos_err_max_m, "m"),
        "att_err_max_rad": (row["att_err_max_rad"], criteria.att_err_max_rad, "rad"),
        "omega_peak": (row["omega_peak"], plant_omega_max, "(Ω_max)"),
    }
    score = 0.0
    reasons = []
    diverged = row["diverged_at_s"]
    if diverged is not None:
        reasons.append(f"diverged at t = {diverged:g} s")
        score = math.inf
    for name, (value, bound, unit) in ratios.items():
        ratio = float(value) / bound
        score = max(score, ratio) if not math.isnan(ratio) else math.inf
        if not ratio <= 1.0 and not reasons:
            reasons.append(f"{name} {float(value):.4g} > {bound:g} {unit}")
    row["score"] = score
    row["ok"] = score <= 1.0
    row["failure"] = "; ".join(reasons)


def fly_shard(
    spec: CampaignSpec, members: range, progress: Callable[[float], None] | None = None
) -> list[Row]:
    """Sample, fly and judge the members of one shard; one row per member, in order.

    ``progress(fraction)`` reports the shard's simulated time as a fraction of the duration.
    """
    rows: list[Row] = []
    vehicles: list[Vehicle] = []
    flown: list[Row] = []
    for k in members:
        values = spec.member_values(k)
        row: Row = {"member": k, **values}
        try:
            vehicle = spec.vehicle(values)
        except MemberInvalid as exc:
            row.update({m: math.nan for m in METRICS})
            row.update(diverged_at_s=None, ok=False, score=math.inf, failure=f"{INVALID}{exc}")
        else:
            vehicles.append(vehicle)
            flown.append(row)
        rows.append(row)
    if vehicles:
        report = (lambda t: progress(t / spec.duration_s)) if progress is not None else None
        metrics = fly_paper_batch(vehicles, spec.duration_s, report)
        for i, (row, vehicle) in enumerate(zip(flown, vehicles)):
            row.update({name: float(metrics[name][i]) for name in METRICS})
            diverged = float(metrics["diverged_at_s"][i])
            row["diverged_at_s"] = None if math.isnan(diverged) else diverged
            judge(row, vehicle.plant.rotor_speed_limit, spec.criteria)
    return rows


@dataclass
class CampaignRun:
    """A finished campaign: its rows in member order, how long it took and on what."""

    rows: list[Row]
    wall_s: float
    engine: str
    duration_s: float

    @property
    def vehicle_seconds(self) -> float:
        """Simulated seconds over the members that flew (invalid members did not)."""
        return sum(flew(r) for r in self.rows) * self.duration_s


def run_local(
    spec: CampaignSpec, batch: int = DEFAULT_BATCH, progress: Callable[[float], None] | None = None
) -> CampaignRun:
    """Fly every shard in this process, one after the other."""
    start = time.perf_counter()
    rows: list[Row] = []
    for shard in shards(spec.members, batch):
        report = None
        if progress is not None:
            done = len(rows)

            def report(fraction: float, done: int = done, size: int = len(shard)) -> None:
                progress((done + fraction * size) / spec.members)

        rows += fly_shard(spec, shard, report)
    return CampaignRun(rows, time.perf_counter() - start, "numpy batch, 1 process", spec.duration_s)
