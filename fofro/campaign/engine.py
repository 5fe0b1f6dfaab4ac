"""The batched closed loop: Section VI for N vehicles, one numpy step for all of them.

Fig. 4's chain as :func:`fofro.inprocess.run_paper_scenario` composes it (reference →
STSMC → allocation → RK4 plant), built from the batched pieces of :mod:`fofro_fc.batch` and
:mod:`sim_bridge.batch_plant`. Each vehicle has its own plant (the truth) and its own
controller model; all fly the paper's commands (73)-(74) from the same start, so they share
one reference. A vehicle's metrics are those ``fofro paper`` reports for the same airframes,
sampled at the same 10-ms rows, and equal them (the tests hold them to 1e-9 relative).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from fofro_core import airframe as airframe_mod
from fofro_core.airframe import Airframe
from fofro_core.constants import DT_S
from fofro_core.disturbances import Disturbances
from fofro_fc import paper
from fofro_fc.batch.control import BatchPoseController
from fofro_fc.batch.reference import BatchEulerReferenceGenerator
from fofro_fc.control import paper_attitude_gains, paper_position_gains
from sim_bridge.batch_plant import BatchPlantModel, BatchRigidBodyPlant
from sim_bridge.plant import initial_state

RECORD_EVERY = 10  # steps between metric samples: the rows of `fofro paper` (10 ms)
METRICS = ("pos_err_rms_m", "pos_err_max_m", "att_err_rms_rad", "att_err_max_rad", "omega_peak")


@dataclass(frozen=True)
class Vehicle:
    """One campaign member: its plant airframe (the truth), its controller's model of it and
    the disturbances (76) it flies in."""

    plant: Airframe = field(default_factory=airframe_mod.paper)
    controller: Airframe = field(default_factory=airframe_mod.paper)
    disturbances: Disturbances = field(default_factory=Disturbances)


class TrackingMetrics:
    """Running RMS and maximum of the tracking errors and the rotor-speed peak, per vehicle.

    Errors are those of ``fofro paper``'s summary: ‖P - P_d‖ (m) and 2·acos q0e (rad), with
    Q_e in the hemisphere q0e ≥ 0; the peak is the largest Ω over the 12 rotors. A vehicle
    whose errors or rotor speeds stop being finite is marked diverged at that sample time,
    and its metrics become NaN or infinite: NaN propagates through the running maxima.
    """

    def __init__(self, size: int) -> None:
        self.samples = 0
        self._pos_sq = np.zeros(size)
        self._att_sq = np.zeros(size)
        self._pos_max = np.zeros(size)
        self._att_max = np.zeros(size)
        self._omega_peak = np.zeros(size)
        self.diverged_at_s = np.full(size, np.nan)

    def add(self, t_s: float, pos_err_m: np.ndarray, att_err_rad: np.ndarray, omega_peak: np.ndarray) -> None:
        self.samples += 1
        self._pos_sq += pos_err_m * pos_err_m
        self._att_sq += att_err_rad * att_err_rad
        np.maximum(self._pos_max, pos_err_m, out=self._pos_max)
        np.maximum(self._att_max, att_err_rad, out=self._att_max)
        np.maximum(self._omega_peak, omega_peak, out=self._omega_peak)
        bad = ~(np.isfinite(pos_err_m) & np.isfinite(att_err_rad) & np.isfinite(omega_peak))
        self.diverged_at_s[bad & np.isnan(self.diverged_at_s)] = t_s

    def result(self) -> dict[str, np.ndarray]:
        n = max(self.samples, 1)
        return {
            "pos_err_rms_m": np.sqrt(self._pos_sq / n),
            "pos_err_max_m": self._pos_max.copy(),
            "att_err_rms_rad": np.sqrt(self._att_sq / n),
            "att_err_max_rad": self._att_max.copy(),
            "omega_peak": self._omega_peak.copy(),
            "diverged_at_s": self.diverged_at_s.copy(),
        }


def _shared_or_each(airframes: list[Airframe]) -> list[Airframe]:
    """One airframe when all are equal (the model then broadcasts), else all of them."""
    first = airframes[0]
    return [first] if all(af == first for af in airframes) else airframes


def fly_paper_batch(
    vehicles: Sequence[Vehicle],
    duration_s: float = paper.DURATION_S,
    progress: Callable[[float], None] | None = None,
) -> dict[str, np.ndarray]:
    """Fly Section VI with every vehicle at once; returns :data:`METRICS` and
    ``diverged_at_s`` (NaN where the vehicle never diverged), each of shape (N,).

    ``progress(t)`` is called with the simulated time every simulated second.
    """
    if not vehicles:
        raise ValueError("a batch needs at least one vehicle")
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError(f"duration must be positive, got {duration_s}")
    dt = DT_S
    n = len(vehicles)
    model = BatchPlantModel.from_members([v.plant for v in vehicles], [v.disturbances for v in vehicles])
    start = initial_state()
    plant = BatchRigidBodyPlant(model, start, dt)
    controller = BatchPoseController(
        _shared_or_each([v.controller for v in vehicles]),
        paper_attitude_gains(),
        paper_position_gains(),
        dt,
        n,
    )
    # Every vehicle starts at the same state and flies the same commands: one reference,
    # its prefilter starting at that state, at rest (ERRATA 13).
    reference = BatchEulerReferenceGenerator(
        np.array(start[0:3]), np.zeros(3), paper.PREFILTER_ORDER, paper.PREFILTER_CUTOFF_HZ, dt
    )
    metrics = TrackingMetrics(n)
    state = plant.state
    steps = round(duration_s / dt)
    pos_cmd, euler_cmd = paper.position_command_enu_m, paper.euler_command_rad
    with np.errstate(all="ignore"):  # a diverging vehicle must not stop the others
        for k in range(steps + 1):
            t = k * dt
            ref = reference.step(pos_cmd(t), euler_cmd(t))
            out = controller.update(state, ref)
            if k % RECORD_EVERY == 0:
                pos_err = np.sqrt(np.sum(np.square(state.pos_enu_m - ref.pos_enu_m), axis=0))
                att_err = 2.0 * np.arccos(np.clip(out.q_error[0], -1.0, 1.0))
                metrics.add(t, pos_err, att_err, out.rotor_pairs.max(axis=(0, 1)))
                if progress is not None and k % 1000 == 0:
                    progress(t)
            if k < steps:
                plant.step(out.rotor_pairs)
    return metrics.result()
