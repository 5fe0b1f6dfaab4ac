"""The what-if figures: a replayed or re-flown run against its log (:mod:`logs.whatif`).

Each figure shows the log (solid) beside the new run (dashed, same colour) on the left and their
difference on the right, on vehicle time, with the log's flight modes shaded; drawn with the
helpers of :mod:`logs.plot` and decimated the same way.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from logs.plot import (
    TIME_LABEL,
    ModeInterval,
    StepTable,
    mode_intervals,
    plot_stride,
    same_hemisphere,
    save_figure,
    shade_modes,
)
from logs.whatif import OUTPUT_GROUPS, aligned, attitude_difference, position_difference

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

WHATIF_PNG = "whatif_outputs.png"
CLOSED_LOOP_PNG = "closedloop_trajectories.png"
_LEGEND_ENTRIES_MAX = 4  # more overlaid components than this: one legend entry per line style
_DIFFERENCE_LEGEND_MAX = 6


def _overlay(
    ax: Axes,
    t: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    names: Sequence[str],
    ylabel: str,
    labels: tuple[str, str],
) -> None:
    """Columns of ``a`` (solid) and ``b`` (dashed, same colour), shape (n, k)."""
    each = len(names) <= _LEGEND_ENTRIES_MAX
    for i, name in enumerate(names):
        color = f"C{i % 10}"
        ax.plot(t, a[:, i], color=color, lw=1.1, label=f"{name} {labels[0]}" if each else None)
        ax.plot(t, b[:, i], color=color, lw=1.0, ls="--", label=f"{name} {labels[1]}" if each else None)
    if not each:  # too many for one legend entry each: say which style is which
        ax.plot([], [], color="k", lw=1.1, label=labels[0])
        ax.plot([], [], color="k", lw=1.0, ls="--", label=labels[1])
    ax.set_ylabel(ylabel)
    ax.legend(loc="upper right", fontsize="x-small", ncol=2)
    ax.grid(True, alpha=0.3)


def _difference(ax: Axes, t: np.ndarray, diff: np.ndarray, names: Sequence[str], ylabel: str) -> None:
    """Columns of ``diff``, shape (n, k)."""
    each = len(names) <= _DIFFERENCE_LEGEND_MAX
    for i, name in enumerate(names):
        ax.plot(t, diff[:, i], color=f"C{i % 10}", lw=1.0, label=name if each else None)
    ax.set_ylabel(ylabel)
    if each:
        ax.legend(loc="upper right", fontsize="x-small", ncol=3)
    ax.grid(True, alpha=0.3)


def _finish(fig: Figure, axes: np.ndarray, title: str, modes: Sequence[ModeInterval], path: Path) -> Path:
    """Label the bottom row's time axes, title the figure, shade the modes and save it."""
    for ax in axes[-1]:
        ax.set_xlabel(TIME_LABEL)
    fig.suptitle(title)
    shade_modes(fig, modes)
    return save_figure(fig, path, legend_space=True)


def plot_output_comparison(original: StepTable, replayed: StepTable, path: Path, title: str) -> Path:
    """Original against replayed outputs (left) and their difference (right), modes shaded."""
    a, b = aligned(original, replayed)
    modes = mode_intervals(a)
    stride = plot_stride(len(a))
    a, b = a.subset(stride), b.subset(stride)
    fig, axes = plt.subplots(len(OUTPUT_GROUPS), 2, figsize=(14, 13), sharex=True)
    for row, group in zip(axes, OUTPUT_GROUPS):
        name, names, unit = group.title, group.components, group.unit
        _overlay(row[0], a.t_s, group.get(a), group.get(b), names, f"{name} [{unit}]", ("log", "replay"))
        _difference(row[1], a.t_s, group.get(b) - group.get(a), names, f"Δ{name} [{unit}]")
    axes[0, 0].set_title("original (solid) and replayed (dashed)")
    axes[0, 1].set_title("replayed − original")
    return _finish(fig, axes, title, modes, path)


def plot_trajectory_comparison(original: StepTable, new: StepTable, path: Path, title: str) -> Path:
    """Position and attitude, log (solid) against closed loop (dashed), and their differences."""
    a, b = aligned(original, new)
    modes = mode_intervals(a)
    dp, da = position_difference(a, b), attitude_difference(a, b)
    stride = plot_stride(len(a))
    a, b, dp, da = a.subset(stride), b.subset(stride), dp[stride], da[stride]
    t = a.t_s
    fig, axes = plt.subplots(5, 2, figsize=(14, 13), sharex=True)
    labels = ("log", "closed loop")
    qa = same_hemisphere(a.attitude(), a.attitude_ref())
    qb = same_hemisphere(b.attitude(), qa)
    pa, pb = a.position(), b.position()
    for i, (name, unit) in enumerate((("X east", "m"), ("Y north", "m"), ("Z up", "m"))):
        column = slice(i, i + 1)
        _overlay(axes[i, 0], t, pa[:, column], pb[:, column], (name.split()[0],), f"{name} [{unit}]", labels)
    for i in range(4):
        _overlay(axes[i, 1], t, qa[:, i : i + 1], qb[:, i : i + 1], (f"q{i}",), f"q{i} [-]", labels)
    _difference(axes[3, 0], t, dp[:, None], ("|ΔP|",), "|P_new - P_log| [m]")
    _difference(axes[4, 1], t, da[:, None], ("Δθ",), "attitude difference [rad]")
    _difference(axes[4, 0], t, pb - pa, ("ΔX", "ΔY", "ΔZ"), "P_new - P_log (ENU) [m]")
    axes[0, 0].set_title("position P (ENU)")
    axes[0, 1].set_title("attitude Q (body FLU → ENU)")
    return _finish(fig, axes, title, modes, path)
