"""The actuator figure of ``fofro log plot`` (issue 10): what the rotors did, for a log whose
simulator reported ESC telemetry.

Three panels over vehicle time: the attitude as the tilt of the body z axis from ENU up
(degrees; 0 level, 180 upside down), flown and referenced; the position (ENU) with its
reference; the twelve rotor speeds as commanded (STEP records) and, for each rotor that
failed, as measured (ESC_STATUS in the simulator's datagrams, :data:`~fofro_core.constants.
ESC_RPM_PER_SPEED_UNIT`), with the speed limit. Rotor failures (log events) are marked with
vertical lines, sustained saturation is shaded.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from fofro_core.constants import ESC_RPM_PER_SPEED_UNIT
from fofro_core.udp_link import split_frames
from fofro_core.wire import ESC_STATUS
from fofro_fc.recording import Kind
from logs.mcap_log import FlightLog
from logs.plot import ROTOR_SPEED_LABEL, TIME_LABEL, plot_stride, save_figure, step_table

ACTUATOR_PNG = "08_actuators.png"


def esc_speeds(log: FlightLog) -> tuple[np.ndarray, np.ndarray]:
    """Measured rotor speeds from the ESC_STATUS the simulator sent: (t_s (n,), Ω (n, 12)),
    airframe units, one row per ESC time (all three messages of it)."""
    rows: dict[int, list[float]] = {}
    for rec in log.of(Kind.SIM_IN):
        frames = split_frames(rec.payload) or []
        for frame in frames:
            fields = ESC_STATUS.unpack(frame)
            if fields is None:
                continue
            time_us, index = fields[0], fields[13]
            if index not in (0, 4, 8):
                continue
            row = rows.setdefault(time_us, [np.nan] * 12)
            row[index : index + 4] = [r / ESC_RPM_PER_SPEED_UNIT for r in fields[1:5]]
    times = sorted(rows)
    return np.array(times, dtype=float) * 1e-6, np.array([rows[t] for t in times]).reshape(len(times), 12)


def _events(log: FlightLog, kind: str) -> list[dict[str, object]]:
    out = []
    for rec in log.of(Kind.EVENT):
        event = json.loads(rec.payload)
        if event.get("type") == kind:
            out.append(event)
    return out


def tilt_deg(q: np.ndarray) -> np.ndarray:
    """Angle between body z (FLU) and ENU up, degrees, for quaternions (n, 4) body → ENU."""
    x, y = q[:, 1], q[:, 2]
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))


def figure_actuators(log: FlightLog, omega_max: float | None) -> Figure | None:
    """The figure (module docstring), or None for a log without ESC telemetry."""
    esc_t, esc = esc_speeds(log)
    if not len(esc_t):
        return None
    table = step_table(log.records)
    view = table.subset(plot_stride(len(table)))
    t = view.t_s
    fig, (ax_att, ax_pos, ax_rot) = plt.subplots(3, 1, figsize=(10, 9.5), sharex=True)
    ax_att.plot(t, tilt_deg(view.attitude()), color="C0", label="tilt flown")
    ax_att.plot(t, tilt_deg(view.attitude_ref()), color="C3", ls="--", label="tilt referenced")
    ax_att.set_ylabel("body z from up [deg]")
    ax_att.set_title("attitude, position and rotors")
    for i, name in enumerate("XYZ"):
        ax_pos.plot(t, view.position()[:, i], color=f"C{i}", label=f"{name}")
        ax_pos.plot(t, view.position_ref()[:, i], color=f"C{i}", ls="--", lw=0.8)
    ax_pos.set_ylabel("position ENU [m] (dashed: P_d)")
    omega = view.rotor_speeds()
    failures = _events(log, "rotor_failure")
    failed = {int(str(e["rotor"])) for e in failures}
    for i in range(12):
        ax_rot.plot(t, omega[:, i], lw=0.6, alpha=0.6, color=f"C{i % 10}", label=f"Ω{i + 1} cmd")
    for rotor in sorted(failed):
        ax_rot.plot(esc_t, esc[:, rotor - 1], color="k", lw=1.5, label=f"Ω{rotor} measured (ESC)")
    if omega_max is not None:
        ax_rot.axhline(omega_max, color="k", ls=":", lw=1.0, label="Ω_max")
    ax_rot.set_ylabel(ROTOR_SPEED_LABEL)
    ax_rot.set_xlabel(TIME_LABEL)
    _shade_saturation(log, (ax_att, ax_pos, ax_rot), float(table.t_s[-1]))
    for event in failures:
        for ax in (ax_att, ax_pos, ax_rot):
            ax.axvline(float(str(event["time_s"])), color="r", lw=1.0)
    note = "red: rotor failure detected; grey: sustained saturation"
    ax_rot.text(0.01, 0.97, note, transform=ax_rot.transAxes, va="top", fontsize="small")
    for ax in (ax_att, ax_pos, ax_rot):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="x-small", ncol=3 if ax is ax_rot else 1)
    fig.align_ylabels((ax_att, ax_pos, ax_rot))
    return fig


def _shade_saturation(log: FlightLog, axes: tuple[plt.Axes, ...], end_s: float) -> None:
    start: float | None = None
    spans = []
    for event in _events(log, "saturation"):
        time_s = float(str(event["time_s"]))
        if event.get("sustained"):
            start = time_s
        elif start is not None:
            spans.append((start, time_s))
            start = None
    if start is not None:
        spans.append((start, end_s))
    for a, b in spans:
        for ax in axes:
            ax.axvspan(a, b, color="0.5", alpha=0.15, lw=0)


def plot_actuators(log: FlightLog, out_dir: Path) -> list[Path]:
    """Write :data:`ACTUATOR_PNG` into ``out_dir`` when the log has ESC telemetry; its path."""
    airframe = log.metadata.get("airframe")
    limit = airframe.get("omega_max") if isinstance(airframe, dict) else None
    fig = figure_actuators(log, float(limit) if isinstance(limit, int | float) else None)
    if fig is None:
        return []
    out_dir.mkdir(parents=True, exist_ok=True)
    return [save_figure(fig, out_dir / ACTUATOR_PNG)]
