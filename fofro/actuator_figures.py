"""The figures of docs/actuators-and-faults.md (issue 10), each made by one command:

- ``python -m fofro.actuator_figures anti-windup --out FILE.png``: the paper mission on
  ``fofro-realistic`` without and with the STSMC anti-windup (the same runs as ``fofro paper
  --airframe realistic [--no-anti-windup]``): position and attitude error, the saturated steps,
  and the position integrals ∫sgn(S') that wind up;
- ``python -m fofro.actuator_figures mismatch --out FILE.png``: tracking error against
  model mismatch, the paper mission flown on a plant whose mass, C_T, J_xx or J_zz differs from
  the FC's by −40 % … +40 % (the runs of ``fofro paper --mismatch KEY=±P%``);

and prints the numbers it draws. The rotor-loss figure comes from a flight log, by
``fofro log plot`` (:mod:`logs.actuator_plot`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from fofro.inprocess import PaperRun, run_paper_scenario
from fofro.paper_report import quaternion_errors
from fofro_core import airframe as airframe_mod
from fofro_core.airframe import Airframe
from fofro_core.cliutil import EXIT_OK, EXIT_USAGE, CliError, output_file
from fofro_fc.control import paper_position_gains
from logs.plot import DPI
from sim_bridge import mismatch

TARGET_M, TARGET_RAD, TARGET_BY_S = 1e-2, 1e-2, 10.0  # issue 10's anti-windup target
MISMATCH_KEYS = ("mass", "CT", "Jxx", "Jzz")
MISMATCH_LEVELS = (-0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4)
AFTER_S = 10.0  # errors after the initial transient, as summary.json's *_after_10s


def errors(run: PaperRun) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, |P − P_d| in m, attitude error angle 2 acos q0e in rad) per recorded row."""
    t = run.column("t")
    pos = np.linalg.norm(run.table[:, 1:4] - run.table[:, 4:7], axis=1)
    att = 2.0 * np.arccos(np.clip(quaternion_errors(run)[:, 0], -1.0, 1.0))
    return t, pos, att


def settled_time_s(t: np.ndarray, error: np.ndarray, tolerance: float, after_s: float = 0.0) -> float:
    """The time from which ``error`` stays within ``tolerance`` (t ≥ after_s)."""
    late = (error > tolerance) & (t >= after_s)
    return float(t[np.nonzero(late)[0][-1] + 1]) if late.any() else after_s


def anti_windup_figure(out: Path, duration_s: float = 30.0) -> list[str]:
    """The before/after figure (module docstring); returns the lines of numbers it printed."""
    af = airframe_mod.realistic()
    runs = {aw: run_paper_scenario(duration_s, 10, af, af, anti_windup=aw) for aw in (False, True)}
    k2 = paper_position_gains().k2
    fig, (ax_p, ax_a, ax_i) = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    lines = []
    for aw, run in runs.items():
        t, pos, att = errors(run)
        name = "with anti-windup" if aw else "without anti-windup"
        style = {"color": "C0" if aw else "C3", "lw": 1.2 if aw else 1.0}
        ax_p.semilogy(t, np.maximum(pos, 1e-7), label=name, **style)
        ax_a.semilogy(t, np.maximum(att, 1e-7), label=name, **style)
        integral_term = np.abs(run.integrals[:, 3:] * np.array(k2)).max(axis=1)
        ax_i.plot(t, integral_term, label=name, **style)
        late = t >= TARGET_BY_S
        settled = settled_time_s(t, pos, TARGET_M, 5.0)
        lines.append(
            f"{name}: after {TARGET_BY_S:g} s max |P - Pd| {pos[late].max():.2e} m, max attitude error "
            f"{att[late].max():.2e} rad; within 1e-2 m from t = {settled:.2f} s; peak |K2' int sgn S'| "
            f"{integral_term.max():.1f} m/s^2; saturated in {run.saturated.mean() * 100:.1f} % of 10 ms rows"
        )
    t = runs[True].column("t")
    for ax in (ax_p, ax_a, ax_i):
        _shade(ax, t, runs[False].saturated, "0.6", "saturated, without")
        _shade(ax, t, runs[True].saturated, "C0", "saturated, with")
        ax.axvline(TARGET_BY_S, color="k", ls=":", lw=0.8)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    ax_p.axhline(TARGET_M, color="k", ls="--", lw=0.8)
    ax_a.axhline(TARGET_RAD, color="k", ls="--", lw=0.8)
    ax_p.set_ylabel("|P − P_d| [m]")
    ax_a.set_ylabel("attitude error [rad]")
    ax_i.set_ylabel("max_i |k2'_i ∫sgn(S'_i)| [m/s²]")
    ax_i.set_xlabel("time [s]")
    ax_p.set_title("Section VI on fofro-realistic (Ω ≤ 25, idle 2.5, τ = 25 ms): STSMC anti-windup off / on")
    fig.align_ylabels((ax_p, ax_a, ax_i))
    fig.tight_layout()
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return lines


def _shade(ax: plt.Axes, t: np.ndarray, mask: np.ndarray, color: str, label: str) -> None:
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(int), [0]))))
    for n, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
        end = t[min(b, len(t) - 1)]
        ax.axvspan(t[a], end, color=color, alpha=0.15, lw=0, label=label if n == 0 else None)


def mismatch_figure(out: Path, duration_s: float = 30.0, base: Airframe | None = None) -> list[str]:
    """Tracking error against mismatch level (module docstring): RMS after the initial
    transient (t ≥ 10 s) and the maximum over the whole flight (the t = 5 s jump); the printed
    lines."""
    base = base or airframe_mod.paper()
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), sharex=True)
    lines = []
    levels = 100.0 * np.array(MISMATCH_LEVELS)
    for n, key in enumerate(MISMATCH_KEYS):
        table = []
        for level in MISMATCH_LEVELS:
            plant = mismatch.apply(base, {key: level}) if level else base
            t, pos, att = errors(run_paper_scenario(duration_s, 10, base, plant))
            late = t >= AFTER_S
            table.append((_rms(pos[late]), _rms(att[late]), float(pos.max()), float(att.max())))
        for ax, column in zip(axes.flat, np.array(table).T):
            ax.semilogy(levels, column, "o-", color=f"C{n}", label=key)
        lines.append(f"{key}: " + "; ".join(
            f"{100 * lv:+.0f}% rms {p:.1e} m {a:.1e} rad, max {pm:.1e} m {am:.1e} rad"
            for lv, (p, a, pm, am) in zip(MISMATCH_LEVELS, table)
        ))  # fmt: skip
    labels = (
        f"RMS |P − P_d|, t ≥ {AFTER_S:g} s [m]", f"RMS attitude error, t ≥ {AFTER_S:g} s [rad]",
        "max |P − P_d|, whole flight [m]", "max attitude error, whole flight [rad]",
    )  # fmt: skip
    for ax, label in zip(axes.flat, labels):
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small")
    for ax in axes[1]:
        ax.set_xlabel("plant parameter − FC's model [%]")
    fig.suptitle(f"Section VI with model mismatch: {base.name} in the FC, one plant parameter changed")
    fig.tight_layout()
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return lines


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fofro.actuator_figures", description="Make a figure of docs/actuators-and-faults.md."
    )
    parser.add_argument("figure", choices=("anti-windup", "mismatch"))
    parser.add_argument("--out", required=True, metavar="FILE.png")
    parser.add_argument("--duration", type=float, default=30.0, help="simulated s per run (default: 30)")
    args = parser.parse_args(argv)
    try:
        out = output_file(args.out)
    except CliError as exc:  # a directory, or no such directory
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    make = anti_windup_figure if args.figure == "anti-windup" else mismatch_figure
    for line in make(out, args.duration):
        print(line)
    print(f"wrote {out}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
