"""The paper's closed loop in one process (Fig. 4): reference → STSMC → allocation → plant.

No MAVLink and no sockets: this is the reproduction of Section VI and the in-process
benchmark. The controller and the plant each get their own airframe instance.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from fofro_core import airframe as airframe_mod
from fofro_core.airframe import Airframe
from fofro_core.constants import DT_S, DT_US
from fofro_core.disturbances import Disturbances
from fofro_core.modes import FlightMode
from fofro_core.state import ATTITUDE, POSITION, position_enu_m
from fofro_fc import paper
from fofro_fc.allocation import ControlAllocator
from fofro_fc.control import PoseController, StsmcGains, paper_attitude_gains, paper_position_gains
from fofro_fc.recording import Kind, pack_step
from fofro_fc.reference import EulerReferenceGenerator
from sim_bridge.plant import RigidBodyPlant, initial_state

OFFBOARD_MODE = FlightMode.OFFBOARD.custom_mode  # the paper's commands, as if streamed


class RecordWriter(Protocol):
    def write(self, kind: int, step: int, time_us: int, payload: bytes) -> None: ...


# Columns of timeseries.csv, in the paper's frames (ENU/FLU); see issue 2.
COLUMNS = (
    "t", "X", "Y", "Z", "Xd", "Yd", "Zd",
    "q0", "q1", "q2", "q3", "q0d", "q1d", "q2d", "q3d",
    "Fx", "Fy", "Fz", "Mx", "My", "Mz",
    *(f"Omega{i}" for i in range(1, 13)),
)  # fmt: skip


@dataclass
class PaperRun:
    """The recorded run: one row per ``record_every`` steps.

    Attributes:
        table: shape (rows, len(COLUMNS)), columns as :data:`COLUMNS`.
        sliding: shape (rows, 6): attitude S (45) then position S' (56).
        steps: control steps executed.
        integrals: shape (rows, 6): the attitude ∫sgn(S) then the position ∫sgn(S') after the
            row's step (empty when not recorded).
        saturated: shape (rows,): whether any step since the previous row had its commanded
            wrench out of the rotors' reach.
    """

    table: np.ndarray
    sliding: np.ndarray
    steps: int
    dt_s: float
    columns: tuple[str, ...] = field(default=COLUMNS)
    integrals: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    saturated: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def column(self, name: str) -> np.ndarray:
        return self.table[:, self.columns.index(name)]


def run_paper_scenario(
    duration_s: float = paper.DURATION_S,
    record_every: int = 10,
    controller_airframe: Airframe | None = None,
    plant_airframe: Airframe | None = None,
    attitude_gains: StsmcGains | None = None,
    position_gains: StsmcGains | None = None,
    disturbances: Disturbances | None = None,
    progress: Callable[[float], None] | None = None,
    log: RecordWriter | None = None,
    anti_windup: bool = True,
    allocator: ControlAllocator | None = None,
) -> PaperRun:
    """Fly Section VI in process and record every ``record_every``-th step (10 ms default).

    With ``log`` (e.g. a :class:`logs.mcap_log.McapLogWriter`), every control step also goes
    to the flight log as a STEP record, the same per-step record the onboard FC logs.
    ``allocator`` defaults to the FC's, within the controller airframe's rotor limits
    (:class:`~fofro_fc.control.PoseController`); ``anti_windup`` as there.
    """
    dt = DT_S
    ctl_af = controller_airframe or airframe_mod.paper()
    plant_af = plant_airframe or airframe_mod.paper()
    controller = PoseController(
        ctl_af,
        attitude_gains or paper_attitude_gains(),
        position_gains or paper_position_gains(),
        dt,
        allocator=allocator,
        anti_windup=anti_windup,
    )
    plant = RigidBodyPlant(plant_af, initial_state(), disturbances or Disturbances(), dt_s=dt)
    state = plant.state
    # Prefilter states start at the vehicle's initial state, at rest (ERRATA 13).
    reference = EulerReferenceGenerator(
        position_enu_m(state),
        (0.0, 0.0, 0.0),
        paper.PREFILTER_ORDER,
        paper.PREFILTER_CUTOFF_HZ,
        dt,
    )
    steps = round(duration_s / dt)
    rows: list[list[float]] = []
    sliding: list[tuple[float, ...]] = []
    integrals: list[tuple[float, ...]] = []
    saturated: list[bool] = []
    saturated_since_row = False
    pos_cmd, euler_cmd = paper.position_command_enu_m, paper.euler_command_rad
    for k in range(steps + 1):
        t = k * dt
        ref = reference.step(pos_cmd(t), euler_cmd(t))
        out = controller.update(state, ref)
        saturated_since_row = saturated_since_row or out.saturated
        if k % record_every == 0:
            rows.append(
                [
                    t,
                    *state[POSITION],
                    *ref.pos_enu_m,
                    *state[ATTITUDE],
                    *ref.q_d,
                    *out.force_flu_n,
                    *out.torque_flu_nm,
                    *out.rotor_speeds,
                ]
            )
            sliding.append((*controller.attitude.sliding, *controller.position.sliding))
            integrals.append((*controller.attitude.integral, *controller.position.integral))
            saturated.append(saturated_since_row)
            saturated_since_row = False
            if progress is not None and k % 1000 == 0:
                progress(t)
        if log is not None:
            record = pack_step(
                OFFBOARD_MODE, True, ref, controller.attitude.sliding, controller.position.sliding,
                out.force_flu_n, out.torque_flu_nm, out.rotor_speeds, state, out.allocated_force_flu_n,
                out.allocated_torque_flu_nm, out.saturated,
            )  # fmt: skip
            log.write(Kind.STEP, k, k * DT_US, record)
        if k < steps:
            state = plant.step(out.rotor_speeds)
    return PaperRun(
        np.array(rows), np.array(sliding), steps, dt, integrals=np.array(integrals),
        saturated=np.array(saturated),
    )  # fmt: skip
