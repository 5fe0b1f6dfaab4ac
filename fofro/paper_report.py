"""Outputs of ``fofro paper``: timeseries.csv, the paper's Figs. 5-8 as PNGs, summary.json."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from fofro.inprocess import COLUMNS, PaperRun
from fofro_core.quaternion import Quat, to_dcm
from logs.plot import (
    figure_control,
    figure_rotor_speeds,
    figure_tracking_errors,
    quaternion_error,
    save_figure,
)

SUMMARY_AFTER_S = 10.0


def quaternion_errors(run: PaperRun) -> np.ndarray:
    """Q_e = Q_d⁻¹ ⊗ Q (36) per row, hemisphere q0e ≥ 0, shape (rows, 4)."""
    return quaternion_error(run.table[:, 7:11], run.table[:, 11:15])


def _stats(t: np.ndarray, err: np.ndarray, after_s: float) -> dict[str, float | None]:
    late = err[t >= after_s]  # empty for a run shorter than after_s: reported as null
    return {
        "rms": float(np.sqrt(np.mean(err**2))),
        "max": float(np.max(err)),
        f"rms_after_{after_s:g}s": float(np.sqrt(np.mean(late**2))) if late.size else None,
        f"max_after_{after_s:g}s": float(np.max(late)) if late.size else None,
    }


def summary(run: PaperRun) -> dict[str, object]:
    """Tracking and effort figures of a run (errors against the smoothed references)."""
    t = run.column("t")
    pos_err = np.linalg.norm(run.table[:, 1:4] - run.table[:, 4:7], axis=1)
    qe = quaternion_errors(run)
    # 2·acos q0e as published in summary.json (logs.plot.attitude_angle is the norm-robust form).
    att_err = 2.0 * np.arccos(np.clip(qe[:, 0], -1.0, 1.0))
    omega = run.table[:, COLUMNS.index("Omega1") :]
    force = run.table[:, COLUMNS.index("Fx") : COLUMNS.index("Fx") + 3]
    torque = run.table[:, COLUMNS.index("Mx") : COLUMNS.index("Mx") + 3]
    # Body x axis in ENU: its elevation (either sign) is the pitch the vehicle actually reached.
    # θ = +90° about body y (FLU) points the nose down, so the magnitude is what counts.
    body_x_up = np.abs([to_dcm(tuple(q))[2][0] for q in run.table[:, 7:11]])
    return {
        "duration_s": float(t[-1]),
        "control_steps": run.steps,
        "dt_s": run.dt_s,
        "position_error_m": _stats(t, pos_err, SUMMARY_AFTER_S),
        "attitude_error_rad": _stats(t, att_err, SUMMARY_AFTER_S),
        "rotor_speed_peak": {f"Omega{i + 1}": float(v) for i, v in enumerate(omega.max(axis=0))},
        "rotor_speed_min": float(omega.min()),
        "force_peak_n": {n: float(v) for n, v in zip(("Fx", "Fy", "Fz"), np.abs(force).max(0))},
        "torque_peak_nm": {n: float(v) for n, v in zip(("Mx", "My", "Mz"), np.abs(torque).max(0))},
        "max_nose_elevation_deg": float(np.degrees(np.arcsin(np.clip(body_x_up.max(), -1, 1)))),
    }


def write_csv(run: PaperRun, path: Path) -> None:
    np.savetxt(path, run.table, delimiter=",", header=",".join(COLUMNS), comments="", fmt="%.9g")


def plot_tracking_errors(run: PaperRun, path: Path) -> None:
    """Fig. 5: position error P - P_d (m) and quaternion error Q_e (36)."""
    position_err = run.table[:, 1:4] - run.table[:, 4:7]
    save_figure(figure_tracking_errors(run.column("t"), position_err, quaternion_errors(run)), path)


def plot_control(run: PaperRun, path: Path) -> None:
    """Fig. 6: commanded body force F_a (N) and torque M_a (N·m)."""
    i = COLUMNS.index("Fx")
    save_figure(figure_control(run.column("t"), run.table[:, i : i + 3], run.table[:, i + 3 : i + 6]), path)


def plot_rotor_speeds(run: PaperRun, path: Path) -> None:
    """Fig. 7: the 12 rotor speeds, one opposed pair (j, j+2) per panel."""
    omega = run.table[:, COLUMNS.index("Omega1") : COLUMNS.index("Omega1") + 12]
    save_figure(figure_rotor_speeds(run.column("t"), omega), path)


def plot_flight_pose(run: PaperRun, path: Path) -> None:
    """Fig. 8 (:func:`figure_flight_pose`) as a PNG."""
    save_figure(figure_flight_pose(run), path)


def figure_flight_pose(run: PaperRun, every_s: float = 1.0, axis_len_m: float = 4.0) -> Figure:
    """Fig. 8: 3D path (ENU) with the body axes x (red), y (green), z (blue) at intervals.

    The three axes share one scale (metres per pixel) and the projection is orthographic, so
    the body-axis triads are drawn orthogonal and of equal length, as they are: with the
    box a cube, X (140 m of path) and Z (20 m) were scaled 7:1 and the triads looked skewed.
    """
    t = run.column("t")
    pos = run.table[:, 1:4]
    ref = np.column_stack((run.column("Xd"), run.column("Yd"), run.column("Zd")))
    fig = plt.figure(figsize=(11, 6))
    ax = fig.add_subplot(projection="3d", proj_type="ortho")
    ax.plot(pos[:, 0], pos[:, 1], pos[:, 2], color="0.3", lw=1, label="path")
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=0.8, label="reference")
    step = max(1, round(every_s / (t[1] - t[0])))
    for row in range(0, len(t), step):
        q: Quat = tuple(run.table[row, 7:11])
        dcm = np.array(to_dcm(q))
        for col, color in enumerate(("r", "g", "b")):
            d = dcm[:, col] * axis_len_m
            ax.quiver(*pos[row], *d, color=color, lw=1.2, arrow_length_ratio=0.15)
    # Limits that hold the path, the reference and every triad, then one scale for all three.
    low = np.minimum(pos.min(axis=0), ref.min(axis=0)) - axis_len_m
    high = np.maximum(pos.max(axis=0), ref.max(axis=0)) + axis_len_m
    ax.set_xlim(low[0], high[0])
    ax.set_ylim(low[1], high[1])
    ax.set_zlim(low[2], high[2])
    # Box sides in proportion to the data spans: equal scale. The zoom fills the figure that
    # a flat box (140 × 60 × 30 m) would otherwise leave mostly empty.
    ax.set_box_aspect(tuple(high - low), zoom=1.3)
    ax.set_xlabel("X east [m]", labelpad=12)
    ax.set_ylabel("Y north [m]", labelpad=8)
    ax.set_zlabel("Z up [m]", labelpad=4)
    ax.set_title("Fig. 8: flight pose (body x red, y green, z blue, every 1 s; axes to scale)")
    ax.legend(loc="upper left")
    return fig


def write_outputs(run: PaperRun, out_dir: Path) -> dict[str, object]:
    """Write everything ``fofro paper`` promises into ``out_dir``; returns the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_csv(run, out_dir / "timeseries.csv")
    plot_tracking_errors(run, out_dir / "fig5_tracking_errors.png")
    plot_control(run, out_dir / "fig6_control.png")
    plot_rotor_speeds(run, out_dir / "fig7_rotor_speeds.png")
    plot_flight_pose(run, out_dir / "fig8_flight_pose.png")
    result = summary(run)
    (out_dir / "summary.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
