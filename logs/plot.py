"""``fofro log plot``: Flight-Review-style PNG plots of a flight log, and the figure helpers
that ``fofro paper`` (:mod:`fofro.paper_report`) shares for the paper's Figs. 5-7.

Everything is drawn from the per-control-step records (``/fc/step``, :data:`STEP_FIELDS`), in
the controller's frames: position and references in ENU (m), the attitude quaternion Q from
body FLU to ENU (scalar first), body rates and F_a / M_a in FLU (rad/s, N, N·m), rotor speeds
in the airframe's unit. The time axis is vehicle time in seconds. Flight-mode intervals (the
STEP ``mode`` and ``armed`` fields) are shaded on every panel.

Long logs are decimated for drawing (at most :data:`MAX_PLOT_POINTS` points per line), but
error statistics are computed on every step.

The module is about 500 lines because it holds one function per figure, each a panel
layout over the same decimated step columns and helpers; the specialised figures live beside
it (:mod:`logs.actuator_plot`, :mod:`logs.whatif_plot`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from fofro_core.cliutil import CliError
from fofro_core.modes import FlightMode
from fofro_fc.recording import STEP_FIELDS, STEP_RECORD, Kind

if TYPE_CHECKING:
    from logs.mcap_log import FlightLog

MAX_PLOT_POINTS = 20_000
DPI = 110
TIME_LABEL = "vehicle time [s]"
# Rotor speed Ω is in the airframe's own unit (for the paper airframe, the paper's unstated
# one: ERRATA 14). Every figure names it the same way.
ROTOR_SPEED_UNIT = "airframe unit"
ROTOR_SPEED_LABEL = f"Ω [{ROTOR_SPEED_UNIT}]"
LEGEND_HEIGHT_IN = 0.5  # room kept under the panels for the mode legend
ROTOR_PAIR_PANELS = ((1, 3), (2, 4), (5, 7), (6, 8), (9, 11), (10, 12))  # opposed pairs (ERRATA 4)
PLOT_FILES = (
    "01_position.png",
    "02_attitude.png",
    "03_tracking_errors.png",  # Fig. 5
    "04_body_rates.png",
    "05_control.png",  # Fig. 6
    "06_rotor_speeds.png",  # Fig. 7
    "07_sliding_variables.png",
)
_COLUMN = {name: i for i, name in enumerate(STEP_FIELDS)}
_MODE_COLORS = {"HOLD": "tab:blue", "OFFBOARD": "tab:green", "TAKEOFF": "tab:purple", "LAND": "tab:orange"}
_MODE_ALPHA = 0.10


class PlotError(CliError):
    """The log holds nothing to plot (one line on stderr, exit 2)."""


class _StepLike(Protocol):
    """A log record or a replay output (read-only attributes: outputs are frozen)."""

    @property
    def kind(self) -> Kind: ...
    @property
    def step(self) -> int: ...
    @property
    def time_us(self) -> int: ...
    @property
    def payload(self) -> bytes: ...


# -- data ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class StepTable:
    """The STEP records of a log as arrays.

    Attributes:
        step: control step numbers, shape (n,).
        t_s: vehicle time of each step, s, shape (n,).
        values: the :data:`STEP_FIELDS` of each step, shape (n, len(STEP_FIELDS)).
    """

    step: np.ndarray
    t_s: np.ndarray
    values: np.ndarray

    @classmethod
    def from_records(cls, records: Iterable[_StepLike]) -> StepTable:
        """STEP records (log records or replay outputs), in the order given."""
        steps = [r for r in records if r.kind == Kind.STEP]
        values = np.frombuffer(b"".join(r.payload for r in steps), dtype="<f8")
        return cls(
            np.array([r.step for r in steps], dtype=np.int64),
            np.array([r.time_us for r in steps], dtype=np.float64) * 1e-6,
            values.reshape(len(steps), STEP_RECORD.size // 8),
        )

    def __len__(self) -> int:
        return len(self.step)

    def col(self, name: str) -> np.ndarray:
        """One STEP field, shape (n,)."""
        return self.values[:, _COLUMN[name]]

    def block(self, first: str, count: int) -> np.ndarray:
        """``count`` consecutive STEP fields from ``first``, shape (n, count)."""
        i = _COLUMN[first]
        return self.values[:, i : i + count]

    # The groups, by their meaning (frames and units in the module docstring).
    def position(self) -> np.ndarray:
        return self.block("X", 3)

    def position_ref(self) -> np.ndarray:
        return self.block("pos_d_x", 3)

    def attitude(self) -> np.ndarray:
        return self.block("q0", 4)

    def attitude_ref(self) -> np.ndarray:
        return self.block("q_d_0", 4)

    def rates(self) -> np.ndarray:
        return self.block("wx", 3)

    def rates_ref(self) -> np.ndarray:
        return self.block("omega_d_x", 3)

    def force(self) -> np.ndarray:
        return self.block("F_x", 3)

    def torque(self) -> np.ndarray:
        return self.block("M_x", 3)

    def rotor_speeds(self) -> np.ndarray:
        return self.block("Omega_1", 12)

    def sliding(self) -> np.ndarray:
        """S (45) then S' (56), shape (n, 6)."""
        return self.block("S_1", 6)

    def state(self) -> np.ndarray:
        """The vehicle state X..wz (P, V, Q, ω in ENU/FLU), shape (n, 13)."""
        return self.values[:, _COLUMN["X"] : _COLUMN["wz"] + 1]

    def subset(self, index: np.ndarray | slice) -> StepTable:
        return StepTable(self.step[index], self.t_s[index], self.values[index])


def step_table(records: Iterable[_StepLike]) -> StepTable:
    """Shorthand for :meth:`StepTable.from_records`."""
    return StepTable.from_records(records)


def quaternion_error(q: np.ndarray, q_d: np.ndarray) -> np.ndarray:
    """Q_e = Q_d⁻¹ ⊗ Q (36) per row, hemisphere q0e ≥ 0 (ERRATA 15), shape (n, 4).

    The same operations in the same order as :func:`fofro_core.quaternion.multiply`, so the
    result matches the scalar code bit for bit.
    """
    a0, a1, a2, a3 = q_d[:, 0], -q_d[:, 1], -q_d[:, 2], -q_d[:, 3]
    b0, b1, b2, b3 = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out = np.stack(
        (
            a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
        ),
        axis=1,
    )
    out[out[:, 0] < 0.0] *= -1.0
    return out


def attitude_angle(qe: np.ndarray) -> np.ndarray:
    """Rotation angle of error quaternions (rad), shape (n,): 2·acos|q0e| for a unit Q_e,
    computed as 2·atan2(‖(q1e, q2e, q3e)‖, |q0e|), which is exact for small angles and
    insensitive to the norm (logged states carry float32 quaternions, whose |Q|² ≠ 1 would
    put a 5e-4 rad floor under 2·acos q0e)."""
    return 2.0 * np.arctan2(np.linalg.norm(qe[:, 1:4], axis=1), np.abs(qe[:, 0]))


@dataclass(frozen=True)
class TrackingErrors:
    """Tracking errors of every step.

    Attributes:
        t_s: vehicle time, s.
        position_m: P − P_d, ENU, m, shape (n, 3).
        position_norm_m: ‖P − P_d‖, m.
        quaternion: Q_e (36), hemisphere q0e ≥ 0, shape (n, 4).
        attitude_rad: 2·acos|q0e|, rad.
    """

    t_s: np.ndarray
    position_m: np.ndarray
    position_norm_m: np.ndarray
    quaternion: np.ndarray
    attitude_rad: np.ndarray

    def stats(self) -> dict[str, dict[str, float]]:
        """RMS and max of the position (m) and attitude (rad) error norms over all steps."""
        return {
            "position_error_m": _rms_max(self.position_norm_m),
            "attitude_error_rad": _rms_max(self.attitude_rad),
        }


def _rms_max(x: np.ndarray) -> dict[str, float]:
    if x.size == 0 or np.all(np.isnan(x)):
        return {"rms": float("nan"), "max": float("nan")}
    return {"rms": float(np.sqrt(np.nanmean(x**2))), "max": float(np.nanmax(x))}


def tracking_errors(table: StepTable) -> TrackingErrors:
    """Position and attitude tracking errors of every step of ``table``."""
    pos_err = table.position() - table.position_ref()
    qe = quaternion_error(table.attitude(), table.attitude_ref())
    return TrackingErrors(table.t_s, pos_err, np.linalg.norm(pos_err, axis=1), qe, attitude_angle(qe))


def plot_stride(n: int, max_points: int = MAX_PLOT_POINTS) -> slice:
    """Every k-th sample, so that at most ``max_points`` remain (the last one kept)."""
    k = max(1, -(-n // max_points))
    return slice(None, None, k)


# -- flight modes -------------------------------------------------------------------------


@dataclass(frozen=True)
class ModeInterval:
    """A stretch of constant flight mode and arming state, vehicle time (s)."""

    start_s: float
    end_s: float
    label: str


def mode_label(custom_mode: float, armed: float) -> str:
    """'OFFBOARD', 'HOLD (disarmed)'... from the STEP mode (PX4 custom_mode) and armed fields."""
    try:
        name = FlightMode.from_custom_mode(int(custom_mode)).name
    except (ValueError, OverflowError):
        name = f"mode {custom_mode:g}"
    return name if armed else f"{name} (disarmed)"


def mode_intervals(table: StepTable) -> list[ModeInterval]:
    """The intervals of constant (mode, armed) of a step table, in time order."""
    if len(table) == 0:
        return []
    key = table.block("mode", 2)
    change = np.flatnonzero(np.any(key[1:] != key[:-1], axis=1)) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [len(table) - 1]))
    return [
        ModeInterval(float(table.t_s[a]), float(table.t_s[b]), mode_label(*key[a]))
        for a, b in zip(starts, ends)
    ]


def _mode_color(label: str, order: list[str]) -> str:
    base = label.split(" ")[0]
    if base in _MODE_COLORS and "disarmed" not in label:
        return _MODE_COLORS[base]
    return "0.5" if "disarmed" in label else f"C{order.index(label) % 10}"


def shade_modes(fig: Figure, intervals: Sequence[ModeInterval]) -> None:
    """Shade the mode intervals on every panel of ``fig`` and add a figure legend of modes."""
    labels = list(dict.fromkeys(i.label for i in intervals))
    colors = {label: _mode_color(label, labels) for label in labels}
    for ax in fig.axes:
        for iv in intervals:
            ax.axvspan(iv.start_s, iv.end_s, color=colors[iv.label], alpha=_MODE_ALPHA, lw=0, zorder=0)
    handles = [Patch(color=colors[label], alpha=0.3, label=label) for label in labels]
    if handles:
        fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 6), title="flight mode",
                   fontsize="small", title_fontsize="small", frameon=False)  # fmt: skip


# -- figure helpers shared with `fofro paper` ----------------------------------------------


def save_figure(fig: Figure, path: Path, legend_space: bool = False) -> Path:
    """Lay out, write as PNG (DPI 110) and close; ``legend_space`` keeps room for the mode legend."""
    if legend_space:
        fig.tight_layout(rect=(0.0, min(0.12, LEGEND_HEIGHT_IN / fig.get_figheight()), 1.0, 1.0))
    else:
        fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def figure_tracking_errors(
    t: np.ndarray,
    position_err: np.ndarray,
    qe: np.ndarray,
    xlabel: str = "time [s]",
    norms: tuple[np.ndarray, np.ndarray, str, str] | None = None,
) -> Figure:
    """Fig. 5: position error P − P_d (m, ENU) and quaternion error Q_e (36).

    With ``norms`` = (‖P − P_d‖ in m, attitude angle in rad, and a legend label for each),
    two more panels show the error norms under their component panels.
    """
    rows = 2 if norms is None else 4
    fig, axes = plt.subplots(rows, 1, figsize=(9, 6.5 if norms is None else 10.5), sharex=True)
    ax_p, ax_q = (axes[0], axes[1]) if norms is None else (axes[0], axes[2])
    for i, name in enumerate("XYZ"):
        ax_p.plot(t, position_err[:, i], label=f"{name} - {name}d")
    ax_p.set_ylabel("position error [m]")
    ax_p.set_title("Fig. 5: position and quaternion tracking errors")
    # Legends beside the panels, so that none hides the errors they label.
    ax_p.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small", frameon=False)
    ax_q.plot(t, qe[:, 0] - 1.0, label="q0e - 1")
    for i in range(1, 4):
        ax_q.plot(t, qe[:, i], label=f"q{i}e")
    ax_q.set_ylabel("quaternion error [-]")
    ax_q.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small", frameon=False)
    if norms is not None:
        pos_norm, att, pos_label, att_label = norms
        axes[1].plot(t, pos_norm, color="k", lw=1, label=pos_label)
        axes[1].set_ylabel("|P - Pd| [m]")
        axes[1].legend(loc="upper right")
        axes[3].plot(t, att, color="k", lw=1, label=att_label)
        axes[3].set_ylabel("attitude error 2 acos|q0e| [rad]")
        axes[3].legend(loc="upper right")
    axes[-1].set_xlabel(xlabel)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.align_ylabels(axes)
    return fig


def figure_control(t: np.ndarray, force: np.ndarray, torque: np.ndarray, xlabel: str = "time [s]") -> Figure:
    """Fig. 6: commanded body force F_a (N) and torque M_a (N·m), both FLU, one panel per
    component (forces left, torques right), each scaled to its own range.

    One shared scale hid components behind each other: in the paper scenario the 1206-N
    ``Fy`` spike at 5.09 s sits under the ``Fz`` trace, and the torques other than the 37-N·m
    ``My`` peak are flat lines. The legend of each panel names its peak |value| and when.
    """
    fig, axes = plt.subplots(3, 2, figsize=(11, 7.5), sharex=True)
    for column, (values, names, unit) in enumerate(
        ((force, ("Fx", "Fy", "Fz"), "N"), (torque, ("Mx", "My", "Mz"), "N·m"))
    ):
        for i, name in enumerate(names):
            ax = axes[i, column]
            peak = int(np.argmax(np.abs(values[:, i]))) if len(t) else 0
            label = f"{name}: peak {values[peak, i]:.4g} {unit} at {t[peak]:.2f} s" if len(t) else name
            ax.plot(t, values[:, i], color=f"C{i}", lw=1.0, label=label)
            ax.set_ylabel(f"{name} [{unit}]")
            ax.legend(loc="upper right", fontsize="small")
            ax.grid(True, alpha=0.3)
        axes[-1, column].set_xlabel(xlabel)
    axes[0, 0].set_title("force F_a (body FLU)")
    axes[0, 1].set_title("torque M_a (body FLU)")
    fig.suptitle("Fig. 6: control force and torque")
    fig.align_ylabels(axes[:, 0])
    fig.align_ylabels(axes[:, 1])
    return fig


def figure_rotor_speeds(t: np.ndarray, omega: np.ndarray, xlabel: str = "time [s]") -> Figure:
    """Fig. 7: the 12 rotor speeds Ω_1..Ω_12 (shape (n, 12), :data:`ROTOR_SPEED_UNIT`), one
    opposed pair (j, j+2) per panel."""
    fig, axes = plt.subplots(3, 2, figsize=(10, 7.5), sharex=True)
    for ax, (j, k) in zip(axes.flat, ROTOR_PAIR_PANELS):
        ax.plot(t, omega[:, j - 1], label=f"Ω{j}")
        ax.plot(t, omega[:, k - 1], label=f"Ω{k}")
        ax.set_ylabel(ROTOR_SPEED_LABEL)
        ax.legend(loc="upper right")
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel(xlabel)
    fig.align_ylabels(axes[:, 0])
    fig.align_ylabels(axes[:, 1])
    fig.suptitle(f"Fig. 7: rotor speeds Ω [{ROTOR_SPEED_UNIT}] (one rotor of each pair spins)")
    return fig


def figure_beside_reference(
    t: np.ndarray,
    actual: np.ndarray,
    reference: np.ndarray,
    names: Sequence[str],
    ylabels: Sequence[str],
    title: str,
    labels: tuple[str, str] = ("actual", "reference"),
    xlabel: str = TIME_LABEL,
) -> Figure:
    """One panel per column: ``actual`` (solid) beside ``reference`` (dashed), shape (n, k)."""
    k = len(names)
    fig, axes = plt.subplots(k, 1, figsize=(9, 2.1 * k + 1.0), sharex=True, squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        ax.plot(t, actual[:, i], color="C0", lw=1.2, label=f"{names[i]} {labels[0]}")
        ax.plot(t, reference[:, i], color="C3", lw=1.0, ls="--", label=f"{names[i]} {labels[1]}")
        ax.set_ylabel(ylabels[i])
        ax.legend(loc="upper right", fontsize="small")
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel(xlabel)
    fig.align_ylabels(axes[:, 0])  # tick labels of different widths put them at different x
    return fig


def figure_sliding(t: np.ndarray, sliding: np.ndarray, xlabel: str = TIME_LABEL) -> Figure:
    """The sliding variables: attitude S (45) and position S' (56), shape (n, 6)."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    for i in range(3):
        ax1.plot(t, sliding[:, i], label=f"S{i + 1}")
        ax2.plot(t, sliding[:, 3 + i], label=f"S'{i + 1}")
    ax1.set_ylabel("attitude S (45) [rad/s]")
    ax1.set_title("sliding variables")
    ax2.set_ylabel("position S' (56) [m/s]")
    ax2.set_xlabel(xlabel)
    for ax in (ax1, ax2):
        ax.legend(loc="upper right")
        ax.grid(True, alpha=0.3)
    fig.align_ylabels((ax1, ax2))
    return fig


def same_hemisphere(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``q`` with rows flipped to ±q so that q·reference ≥ 0 (Q and −Q are the same attitude)."""
    flip = np.einsum("ij,ij->i", q, reference) < 0.0
    out = q.copy()
    out[flip] *= -1.0
    return out


# -- fofro log plot -----------------------------------------------------------------------


def plot_log(log: FlightLog, out_dir: Path) -> list[Path]:
    """Write the Flight-Review-style PNGs (:data:`PLOT_FILES`) into ``out_dir``; their paths.

    Raises :class:`PlotError` when the log has no control-step records.
    """
    table = step_table(log.records)
    if len(table) == 0:
        raise PlotError(f"{log.path}: no control-step records (/fc/step) in the log: nothing to plot")
    out_dir.mkdir(parents=True, exist_ok=True)
    errors = tracking_errors(table)  # every step
    stats = errors.stats()
    modes = mode_intervals(table)
    e_view = plot_stride(len(table))
    view = table.subset(e_view)
    t = view.t_s
    figures: list[Figure] = []

    figures.append(figure_beside_reference(
        t, view.position(), view.position_ref(), ("X", "Y", "Z"),
        ("X east [m]", "Y north [m]", "Z up [m]"), "position P (ENU) and reference P_d",
        labels=("P", "P_d"),
    ))  # fmt: skip
    q = same_hemisphere(view.attitude(), view.attitude_ref())
    figures.append(figure_beside_reference(
        t, q, view.attitude_ref(), ("q0", "q1", "q2", "q3"), ("q0 [-]", "q1 [-]", "q2 [-]", "q3 [-]"),
        "attitude quaternion Q (body FLU → ENU, scalar first) and reference Q_d", labels=("Q", "Q_d"),
    ))  # fmt: skip
    pos, att = stats["position_error_m"], stats["attitude_error_rad"]
    figures.append(figure_tracking_errors(
        t, errors.position_m[e_view], errors.quaternion[e_view], xlabel=TIME_LABEL,
        norms=(
            errors.position_norm_m[e_view], errors.attitude_rad[e_view],
            f"|P - Pd|: RMS {pos['rms']:.3g} m, max {pos['max']:.3g} m ({len(table)} steps)",
            f"attitude error: RMS {att['rms']:.3g} rad, max {att['max']:.3g} rad",
        ),
    ))  # fmt: skip
    figures.append(figure_beside_reference(
        t, view.rates(), view.rates_ref(), ("ωx", "ωy", "ωz"),
        ("ωx [rad/s]", "ωy [rad/s]", "ωz [rad/s]"), "body rates ω (FLU) and reference ω_d",
        labels=("ω", "ω_d"),
    ))  # fmt: skip
    figures.append(figure_control(t, view.force(), view.torque(), xlabel=TIME_LABEL))
    figures.append(figure_rotor_speeds(t, view.rotor_speeds(), xlabel=TIME_LABEL))
    figures.append(figure_sliding(t, view.sliding()))

    paths = []
    span = (float(table.t_s[0]), float(table.t_s[-1]))
    for fig, name in zip(figures, PLOT_FILES):
        if span[1] > span[0]:
            fig.axes[0].set_xlim(*span)  # the axes share x within a figure; the same span for all
        shade_modes(fig, modes)
        paths.append(save_figure(fig, out_dir / name, legend_space=True))
    return paths
