"""The paper's command path, prefilter (71)-(72) and Euler generation (63)-(70), for M
references at once (M = 1 when every vehicle of a batch flies the same commands from the same
start, which the controller then broadcasts)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from fofro_fc.reference import ReferenceError, attitude_from_euler123, prefilter_matrices


class BatchReference(NamedTuple):
    """M samples of :class:`fofro_fc.reference.Reference`; each field's last axis is M.

    Attributes:
        pos_enu_m, vel_enu_mps, acc_enu_mps2: P_d, V_d, A_d, each (3, M).
        q_d: Q_d, desired frame → ENU, scalar first, (4, M).
        omega_d_radps, omega_dot_d_radps2: ω_d and ω̇_d in the desired frame, each (3, M).
    """

    pos_enu_m: np.ndarray
    vel_enu_mps: np.ndarray
    acc_enu_mps2: np.ndarray
    q_d: np.ndarray
    omega_d_radps: np.ndarray
    omega_dot_d_radps2: np.ndarray


class BatchEulerReferenceGenerator:
    """:class:`fofro_fc.reference.EulerReferenceGenerator` for M references.

    The prefilter advances all 6·M channels with one product ``[A | B] · [z; u]``, the same
    product the scalar prefilter computes for its 6 channels; the BLAS computes each column
    of it alone, so a column gets the same rounding in both (the tests check it). The Euler
    generation (68)-(70) runs on arrays, or on floats for a single shared reference, where
    numpy's per-call cost would exceed the arithmetic.

    Args:
        initial_pos_enu_m: (3, M) or (3,), where each prefilter starts, at rest (ERRATA 13).
        initial_euler_rad: (3, M) or (3,), Euler 1-2-3 angles (φ, θ, ψ).
        order, cutoff_hz, dt_s: as the scalar generator.
    """

    def __init__(
        self,
        initial_pos_enu_m: np.ndarray | Sequence[float],
        initial_euler_rad: np.ndarray | Sequence[float],
        order: int,
        cutoff_hz: float,
        dt_s: float,
    ) -> None:
        a, b = prefilter_matrices(order, cutoff_hz, dt_s)
        self._step_matrix = np.hstack([a, b[:, None]])
        initial = np.concatenate(
            (np.asarray(initial_pos_enu_m, dtype=float).reshape(3, -1),
             np.asarray(initial_euler_rad, dtype=float).reshape(3, -1)),
        )  # fmt: skip
        if not np.all(np.isfinite(initial)):
            raise ReferenceError(f"prefilter initial values must be finite, got {initial.tolist()}")
        m = self.size = initial.shape[1]
        self._z = np.zeros((order + 1, 6, m))
        self._z[0] = initial
        self._channels = self._z.reshape(order + 1, 6 * m)
        self._advanced = np.empty((order, 6 * m))
        self._outputs = np.empty((3, 6, m))
        self._command = self._z[-1]
        o = self._outputs
        self._ref = BatchReference(
            o[0, :3], o[1, :3], o[2, :3], np.empty((4, m)), np.empty((3, m)), np.empty((3, m))
        )

    def step(
        self, pos_cmd_enu_m: np.ndarray | Sequence[float], euler_cmd_rad: np.ndarray | Sequence[float]
    ) -> BatchReference:
        """The references at the current step; the raw commands ((3, M) or (3,) each) are
        then held over the step. The returned arrays are buffers the next step overwrites."""
        z, outputs, command = self._z, self._outputs, self._command
        np.copyto(outputs, z[:3])
        command[:3] = np.reshape(pos_cmd_enu_m, (3, -1))
        command[3:] = np.reshape(euler_cmd_rad, (3, -1))
        np.matmul(self._step_matrix, self._channels, self._advanced)
        self._channels[:-1] = self._advanced
        ref = self._ref
        if self.size == 1:
            p, v, a = outputs[:, 3:, 0].tolist()
            q_d, omega_d, omega_dot_d = attitude_from_euler123(p, v, a)
            ref.q_d[:, 0] = q_d
            ref.omega_d_radps[:, 0] = omega_d
            ref.omega_dot_d_radps2[:, 0] = omega_dot_d
        else:
            p, v, a = outputs[:, 3:]
            q_d, omega_d, omega_dot_d = attitude_from_euler123(p, v, a, trig=np)
            ref.q_d[:] = q_d
            ref.omega_d_radps[:] = omega_d
            ref.omega_dot_d_radps2[:] = omega_dot_d
        return ref
