"""Outputs of ``fofro campaign``: members.csv, summary.json, histograms, the worst member.

The worst member is re-flown with the scalar engine (:func:`fofro.inprocess.
run_paper_scenario`, as ``fofro paper``) for its time series; that flight also checks the
batched engine, and summary.json reports how far the two sets of metrics are apart.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from fofro.campaign.engine import METRICS, Vehicle
from fofro.campaign.runner import CampaignRun, Row, flew
from fofro.campaign.spec import QUANTITIES, CampaignSpec
from fofro.inprocess import COLUMNS, PaperRun, run_paper_scenario
from fofro.paper_report import quaternion_errors, summary
from fofro_fc.allocation import PairwiseOptimalAllocator
from logs.plot import save_figure

TAIL_COLUMNS = (*METRICS, "ok", "score", "diverged_at_s", "failure")


def columns(keys: Sequence[str], extra: Sequence[str] = ()) -> list[str]:
    return ["member", *keys, *TAIL_COLUMNS, *extra]


def _cell(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # round-trips: a replayed member gets exactly this value
    return str(value)


def write_members_csv(
    rows: Sequence[Row], keys: Sequence[str], path: Path, extra: Sequence[str] = ()
) -> None:
    names = columns(keys, extra)
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(names)
        for row in rows:
            writer.writerow([_cell(row[c]) for c in names])


def read_member(path: Path, member: int) -> dict[str, str]:
    """Row ``member`` of a members.csv, as text."""
    with path.open(newline="") as fh:
        for row in csv.DictReader(fh):
            if row["member"] == str(member):
                return row
    raise KeyError(member)


def scalar_metrics(run: PaperRun) -> dict[str, float]:
    """The campaign metrics of a scalar run, from ``fofro paper``'s summary."""
    s: dict[str, Any] = summary(run)
    pos, att = s["position_error_m"], s["attitude_error_rad"]
    return {
        "pos_err_rms_m": pos["rms"],
        "pos_err_max_m": pos["max"],
        "att_err_rms_rad": att["rms"],
        "att_err_max_rad": att["max"],
        "omega_peak": max(s["rotor_speed_peak"].values()),
    }


def fly_scalar(vehicle: Vehicle, duration_s: float) -> PaperRun:
    """One member with the scalar engine, as ``fofro paper`` flies it, but with the paper's
    allocation (23) + (33) as the batched engine has it: without the rotor limits the FC
    allocates within since issue 10 (the plant's motors still clip)."""
    return run_paper_scenario(
        duration_s=duration_s,
        controller_airframe=vehicle.controller,
        plant_airframe=vehicle.plant,
        disturbances=vehicle.disturbances,
        allocator=PairwiseOptimalAllocator(vehicle.controller),
    )


def relative_difference(a: float, b: float) -> float:
    if a == b:
        return 0.0
    return abs(a - b) / max(abs(a), abs(b))


def _stats(values: np.ndarray) -> dict[str, float | None]:
    finite = values[np.isfinite(values)]
    if not finite.size:
        return {"finite": 0}
    p5, p50, p95 = np.percentile(finite, (5, 50, 95))
    return {
        "finite": int(finite.size),
        "mean": float(finite.mean()),
        "std": float(finite.std()),
        "min": float(finite.min()),
        "p5": float(p5),
        "median": float(p50),
        "p95": float(p95),
        "max": float(finite.max()),
    }


def worst_member(rows: Sequence[Row]) -> Row | None:
    """The member with the highest score among those that flew and stayed finite (a diverged
    member has no time series to draw; the failures list it with its time), or None."""
    finite = [r for r in rows if flew(r) and r["diverged_at_s"] is None]
    return max(finite, key=lambda r: float(r["score"])) if finite else None


def summarise(spec: CampaignSpec, run: CampaignRun, command: Sequence[str]) -> dict[str, Any]:
    rows = run.rows
    table = {m: np.array([float(r[m]) for r in rows]) for m in METRICS}
    ok = sum(bool(r["ok"]) for r in rows)
    return {
        "campaign": {
            "scenario": spec.scenario,
            "members": spec.members,
            "seed": spec.seed,
            "vary": [str(v) for v in spec.variations],
            "vary_controller": spec.vary_controller,
            "duration_s": spec.duration_s,
            "ok_criteria": {
                "pos_err_max_m": spec.criteria.pos_err_max_m,
                "att_err_max_rad": spec.criteria.att_err_max_rad,
                "omega_peak": "≤ the plant airframe's rotor_speed_limit (omega_max, else rotor_speed_max)",
            },
        },
        "command": list(command),
        "engine": run.engine,
        "wall_s": run.wall_s,
        "vehicle_seconds": run.vehicle_seconds,
        "throughput_rtf": run.vehicle_seconds / run.wall_s if run.wall_s > 0 else None,
        "ok": ok,
        "not_ok": len(rows) - ok,
        "diverged": sum(r["diverged_at_s"] is not None for r in rows),
        "invalid": sum(not flew(r) for r in rows),
        "metrics": {m: _stats(v) for m, v in table.items()},
        "parameters": {k: _stats(np.array([float(r[k]) for r in rows])) for k in spec.keys},
        "failures": [{"member": r["member"], "failure": r["failure"]} for r in rows if not r["ok"]][:100],
    }


def plot_histograms(spec: CampaignSpec, rows: Sequence[Row], path: Path) -> None:
    """One panel per metric, then one per varied quantity; errors on a log axis."""
    panels = [*METRICS, *spec.keys]
    cols = 3
    fig, axes = plt.subplots(
        math.ceil(len(panels) / cols), cols, figsize=(12, 3.2 * math.ceil(len(panels) / cols))
    )
    for ax, name in zip(np.ravel(axes), panels):
        values = np.array([float(r[name]) for r in rows])
        values = values[np.isfinite(values)]
        log = name.startswith(("pos_err", "att_err")) and values.size and values.min() > 0
        if values.size:
            bins = np.geomspace(values.min(), values.max() * 1.0001, 30) if log else 30
            ax.hist(values, bins=bins, color="tab:blue" if name in METRICS else "tab:gray")
        if log:
            ax.set_xscale("log")
        unit = QUANTITIES[name].unit if name in QUANTITIES else ""
        ax.set_title(f"{name} [{unit}]" if unit else name, fontsize=10)
        ax.set_ylabel("members")
    for ax in np.ravel(axes)[len(panels) :]:
        ax.set_visible(False)
    fig.suptitle(f"{spec.members} members of the paper scenario, {spec.duration_s:g} s each")
    fig.tight_layout()
    save_figure(fig, path)


def plot_member(run: PaperRun, nominal: PaperRun, title: str, omega_max: float, path: Path) -> None:
    """Position error, attitude error and rotor speeds of one member against the nominal."""
    fig, (ax_p, ax_a, ax_w) = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    for r, style, label in ((nominal, "--", "nominal"), (run, "-", "member")):
        t = r.column("t")
        ax_p.semilogy(t, np.linalg.norm(r.table[:, 1:4] - r.table[:, 4:7], axis=1), style, label=label)
        qe = quaternion_errors(r)
        ax_a.semilogy(t, 2.0 * np.arccos(np.clip(qe[:, 0], -1.0, 1.0)), style, label=label)
    t = run.column("t")
    omega = run.table[:, COLUMNS.index("Omega1") :]
    ax_w.plot(t, omega, lw=0.7)
    ax_w.axhline(omega_max, color="k", ls=":", label="Ω_max")
    ax_p.set_ylabel("‖P - P_d‖ [m]")
    ax_a.set_ylabel("attitude error [rad]")
    ax_w.set_ylabel("rotor speeds Ω_1..Ω_12")
    ax_w.set_xlabel("t [s]")
    for ax in (ax_p, ax_a, ax_w):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)


def write_outputs(
    spec: CampaignSpec, run: CampaignRun, out_dir: Path, command: Sequence[str], plots: bool = True
) -> dict[str, Any]:
    """members.csv, summary.json and, with ``plots``, the PNGs; returns the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_members_csv(run.rows, spec.keys, out_dir / "members.csv")
    result = summarise(spec, run, command)
    worst = worst_member(run.rows)
    if worst is not None:
        values = {k: float(worst[k]) for k in spec.keys}
        result["worst_member"] = {
            "member": worst["member"],
            "score": worst["score"],
            "failure": worst["failure"],
            **values,
        }
    if worst is not None and plots:
        # Re-fly it with the scalar engine for its time series; that also checks the batch.
        vehicle = spec.vehicle(values)
        scalar = fly_scalar(vehicle, spec.duration_s)
        again = scalar_metrics(scalar)
        result["worst_member"]["scalar_check_max_rel_diff"] = max(
            relative_difference(float(worst[m]), again[m]) for m in METRICS
        )
        nominal = fly_scalar(spec.vehicle({}), spec.duration_s)
        detail = ", ".join(f"{k} = {v:.4g}" for k, v in values.items()) or "nominal"
        plot_member(
            scalar,
            nominal,
            f"worst member {worst['member']} (score {float(worst['score']):.3g}): {detail}",
            vehicle.plant.rotor_speed_limit,
            out_dir / "worst_member.png",
        )
    if plots:
        plot_histograms(spec, run.rows, out_dir / "histograms.png")
    write_summary(result, out_dir / "summary.json")
    return result


def write_summary(result: dict[str, object], path: Path) -> None:
    """JSON with NaN and infinities as null (JSON has neither)."""
    path.write_text(json.dumps(_finite(result), indent=2, allow_nan=False) + "\n")


def _finite(value: object) -> object:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value
